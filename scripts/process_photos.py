"""Your own photos in one command: COLMAP (through pycolmap) -> an LLFF scene folder, checked.

    python -m scripts.process_photos DIR        # DIR/images/ holds the photos

Needs the optional pycolmap: pip install -r requirements-colmap.txt -c constraints.txt
Stages, one line each: the photos checked; SIFT features with one shared camera; matching
(--matcher auto: exhaustive up to 100 photos, sequential in name order beyond); incremental
mapping; undistortion to a PINHOLE camera; DIR/images_4/ and images_8/ of the undistorted images;
DIR/poses_bounds.npy. Photos COLMAP could not register are moved to DIR/unregistered/ and listed.
COLMAP's workspace is DIR/colmap/. Then scripts.check_data runs on DIR and the train command is
printed (docs/data.md, "Your own photos").
"""
import sys

from internal.data import data_check
from internal.data import photos
from internal.run import cli


def make_parser():
  parser = cli.parser('python -m scripts.process_photos', __doc__)
  parser.add_argument('scene_dir', help='the scene folder; its images/ holds the photos')
  parser.add_argument('--matcher', default='auto', choices=photos.MATCHERS,
                      help=f'auto: exhaustive up to {photos.EXHAUSTIVE_MAX} photos, else '
                      'sequential (photos named in capture order)')
  parser.add_argument('--camera_model', default='SIMPLE_RADIAL', choices=photos.CAMERA_MODELS,
                      help='the COLMAP camera model fitted before undistortion (OPENCV for '
                      'strong lens distortion)')
  parser.add_argument('--factors', type=int, nargs='+', default=list(photos.DEFAULT_FACTORS),
                      help='downsampling factors of the images_{f}/ folders (each >= 2)')
  parser.add_argument('--overwrite', action='store_true',
                      help='redo the outputs of an earlier run (colmap/, poses_bounds.npy, '
                      'images_{f}/)')
  parser.add_argument('--verbose', action='store_true', help="show COLMAP's own log on stderr")
  return parser


@cli.main
def main(argv=None):
  args = make_parser().parse_args(sys.argv[1:] if argv is None else argv)
  result = photos.process(args.scene_dir, args.matcher, args.camera_model, args.factors,
                          args.overwrite, verbose=args.verbose)
  factor = data_check.PAPER_FACTORS['llff']
  report = data_check.check('llff', args.scene_dir,
                            factor=factor if factor in args.factors else max(args.factors))
  for line in result.warnings:
    print(f'warning: {line}')
  print(data_check.format_report(report))
  print(f'next: {photos.train_command(args.scene_dir)}')


if __name__ == '__main__':
  main()
