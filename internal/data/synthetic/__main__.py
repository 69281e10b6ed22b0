"""Writes a procedural scene to disk:
`python -m internal.data.synthetic --out DIR --scene NAME --res N`.

`--format blender` (default), `dtu` (with `--scene table`) or `llff` (with `--scene forward`).
Prints one line per written split (Blender), scan (DTU) or image folder (LLFF).
"""
import sys

from internal.data import dtu_layout
from internal.data.synthetic import scenes
from internal.data.synthetic import writers
from internal.run import cli

# The scene each format is made for, used when --scene is not given.
DEFAULT_SCENES = {'blender': 'spheres', 'dtu': 'table', 'llff': 'forward'}


def make_parser():
  parser = cli.parser('python -m internal.data.synthetic', __doc__)
  parser.add_argument('--out', required=True, help='output folder (created if missing)')
  parser.add_argument('--scene', default=None, choices=sorted(scenes.SCENES),
                      help='default: spheres (blender), table (dtu), forward (llff)')
  parser.add_argument('--res', type=int, default=64,
                      help='image width in pixels (Blender: also the height; DTU/LLFF: height '
                      '3/4 of it)')
  parser.add_argument('--format', default='blender', choices=sorted(writers.WRITERS),
                      help='the on-disk layout: blender, dtu or llff')
  parser.add_argument('--seed', type=int, default=0, help='seed of the random camera poses')
  parser.add_argument('--num_train', type=int, default=100,
                      help='blender: train views (>= 94 for few-shot)')
  parser.add_argument('--num_val', type=int, default=4, help='blender: validation views')
  parser.add_argument('--num_test', type=int, default=25, help='blender: test views (a path)')
  parser.add_argument('--num_views', type=int, default=None,
                      help='dtu: views of the scan (default 49); llff: views (default 24)')
  parser.add_argument('--scan', type=int, default=8, help='dtu: scan number')
  parser.add_argument('--layout', default='regnerf', choices=sorted(dtu_layout.LAYOUTS),
                      help="dtu: regnerf, RegNeRF's tree (Rectified/, Calibration/, idrmasks/), "
                      "or release, the released FreeNeRF configs' (Rectified/images/, "
                      'Rectified/Calibration/, Rectified/mask/)')
  parser.add_argument('--factors', type=int, nargs='+', default=[8],
                      help='llff: downsampling factors of the images_{f}/ folders')
  return parser


def writer_options(args):
  """The keyword arguments of the chosen format's writer."""
  if args.format == 'blender':
    return dict(num_train=args.num_train, num_val=args.num_val, num_test=args.num_test)
  options = {} if args.num_views is None else dict(num_views=args.num_views)
  if args.format == 'dtu':
    options.update(scan=args.scan, layout=args.layout)
  elif args.format == 'llff':
    options.update(factors=tuple(args.factors))
  return options


@cli.main
def main(argv=None):
  args = make_parser().parse_args(sys.argv[1:] if argv is None else argv)
  scene = scenes.get_scene(args.scene or DEFAULT_SCENES.get(args.format, 'spheres'))
  summaries = writers.write_scene(scene, args.out, args.res, fmt=args.format, seed=args.seed,
                                  **writer_options(args))
  for summary in summaries:
    print(summary)


if __name__ == '__main__':
  main()
