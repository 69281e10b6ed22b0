"""Your own photos: a COLMAP sparse model -> poses_bounds.npy of the LLFF layout.

    python -m scripts.colmap_to_llff --colmap_dir DIR/sparse/0 --out DIR

Reads cameras, images and points3D (.bin or .txt) and writes OUT/poses_bounds.npy: one row per
registered image in sorted name order, the pose in LLFF's [down, right, back] columns with
[h, w, focal], and near/far from the depths of the points the image sees (0.1 and 99.9
percentiles, as LLFF's imgs2poses.py). Then train with configs/llff_*.gin and
Config.data_dir = 'OUT' (see docs/data.md, "Your own photos").
"""
import os
import sys

import numpy as np

from internal.data import colmap
from internal.data import colmap_llff
from internal.data import llff
from internal.run import cli


def make_parser():
  parser = cli.parser('python -m scripts.colmap_to_llff', __doc__)
  parser.add_argument('--colmap_dir', required=True,
                      help='the COLMAP model folder with cameras, images, points3D (.bin or .txt)')
  parser.add_argument('--out', required=True,
                      help='the scene folder: poses_bounds.npy goes here (beside images/)')
  parser.add_argument('--images', default=None,
                      help='the image folder to check the names against (default OUT/images)')
  parser.add_argument('--overwrite', action='store_true',
                      help='replace an existing OUT/poses_bounds.npy')
  return parser


def folder_warnings(folder, names):
  """Lines on mismatches between the image files of `folder` and the model's image names (the
  LLFF loader pairs the sorted files of images_{f}/ with the rows one to one)."""
  if not os.path.isdir(folder):
    return [f'{folder} does not exist; put the photos there (the LLFF loader reads images/ at '
            'factor 1 and images_{f}/ downsampled by f)']
  files = sorted(f for f in os.listdir(folder) if f.lower().endswith(llff.IMAGE_EXTENSIONS))
  base = sorted(os.path.basename(n) for n in names)
  out = []
  if any('/' in n or '\\' in n for n in names):
    out.append('COLMAP image names have sub-folders; the LLFF loader reads one flat folder')
  unregistered = sorted(set(files) - set(base))
  missing = sorted(set(base) - set(files))
  if unregistered:
    out.append(f'{folder} holds {len(unregistered)} image(s) COLMAP did not register '
               f'({", ".join(unregistered[:5])}{" ..." if len(unregistered) > 5 else ""}); move '
               'them out: files and poses must match one to one')
  if missing:
    out.append(f'{folder} lacks {len(missing)} registered image(s) ({", ".join(missing[:5])}'
               f'{" ..." if len(missing) > 5 else ""})')
  return out


def summary(model, conversion, path):
  table = conversion.poses_bounds
  h, w, f = table[0, 4], table[0, 9], table[0, 14]
  names = conversion.names
  kind = 'binary' if model.paths[0].endswith('.bin') else 'text'
  return [
      f'read {os.path.dirname(model.paths[0])} ({kind}): {len(model.cameras)} camera(s), '
      f'{len(model.images)} images, {len(model.points)} points',
      f'wrote {path}: {len(names)} rows in name order ({names[0]} .. {names[-1]}), '
      f'{w:g}x{h:g} pixels, focal {f:g}',
      f'  near {table[:, 15].min():.4g} .. {table[:, 15].max():.4g}, far '
      f'{table[:, 16].min():.4g} .. {table[:, 16].max():.4g} (from {conversion.num_depths.min()}'
      f' to {conversion.num_depths.max()} points per image)']


@cli.main
def main(argv=None):
  args = make_parser().parse_args(sys.argv[1:] if argv is None else argv)
  path = os.path.join(args.out, 'poses_bounds.npy')
  if os.path.exists(path) and not args.overwrite:
    cli.fail(f'{path} exists; pass --overwrite to replace it')
  try:
    model = colmap.read_model(args.colmap_dir)
    conversion = colmap_llff.convert(model)
  except colmap.ColmapError as e:
    cli.fail(e)
  os.makedirs(args.out, exist_ok=True)
  np.save(path, conversion.poses_bounds)
  for line in summary(model, conversion, path):
    print(line)
  images = args.images or os.path.join(args.out, 'images')
  for line in conversion.warnings + folder_warnings(images, conversion.names):
    print(f'warning: {line}')
  print(f'next: downsample the photos into images_8/ (mkdir -p {args.out}/images_8 && mogrify '
        f'-path {args.out}/images_8 -resize 12.5% {args.out}/images/*), then train with '
        f"configs/llff_3_freenerf.gin and Config.data_dir = '{args.out}'")


if __name__ == '__main__':
  main()
