"""Checks a data folder against the layout the loaders read (docs/data.md) and prints what is
present, what is missing and which of the paper's tables can run, in one screen.

    python -m scripts.check_data --dataset dtu data/dtu            # Rectified/ Calibration/ idrmasks/
    python -m scripts.check_data --dataset dtu data/Rectified/images  # the FreeNeRF release's tree
    python -m scripts.check_data --dataset llff data/nerf_llff_data
    python -m scripts.check_data --dataset blender data/nerf_synthetic

DTU comes in two trees (docs/data.md): RegNeRF's (Rectified/scanN/, Calibration/cal18/,
idrmasks/) and the released FreeNeRF configs' (Rectified/images/scanN/,
Rectified/Calibration/cal18/, Rectified/mask/). Pass its root, Rectified/ or Rectified/images/;
the report's second line says which tree it found.

Exit status 0 when every table can run on every scene checked, 1 otherwise.
"""
import os
import sys

from internal.data import data_check
from internal.run import cli


def make_parser():
  parser = cli.parser('python -m scripts.check_data', __doc__)
  parser.add_argument('data_dir', help='the dataset root (or one LLFF / Blender scene folder)')
  parser.add_argument('--dataset', required=True, choices=data_check.DATASETS,
                      help='which layout to check')
  parser.add_argument('--scenes', nargs='+', default=None,
                      help='scenes to check (default: the paper\'s; DTU: 8 or scan8)')
  parser.add_argument('--mask_dir', default=None,
                      help='DTU: the object mask folder (default: the tree\'s, idrmasks/ or '
                      'Rectified/mask/)')
  parser.add_argument('--factor', type=int, default=None,
                      help='image downsampling factor (default: the paper configs\': DTU 4, '
                      'LLFF 8, Blender 2)')
  return parser


@cli.main
def main(argv=None):
  args = make_parser().parse_args(sys.argv[1:] if argv is None else argv)
  if not os.path.isdir(args.data_dir):
    cli.fail(f'{args.data_dir} is not a folder; pass the dataset root (docs/data.md)')
  report = data_check.check(args.dataset, args.data_dir, args.scenes, args.mask_dir, args.factor)
  print(data_check.format_report(report))
  return 0 if report.complete else 1


if __name__ == '__main__':
  sys.exit(main())
