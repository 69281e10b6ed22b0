"""Writes a procedural scene to disk: `python -m internal.synthetic --out DIR --scene NAME --res N`.

Prints one line per written split.
"""
import argparse
import sys

from internal.synthetic import scenes
from internal.synthetic import writers


def parse_args(argv):
  """Command-line arguments -> argparse.Namespace."""
  parser = argparse.ArgumentParser(prog='python -m internal.synthetic', description=__doc__)
  parser.add_argument('--out', required=True, help='output folder (created if missing)')
  parser.add_argument('--scene', default='spheres', choices=sorted(scenes.SCENES))
  parser.add_argument('--res', type=int, default=64, help='image width and height in pixels')
  parser.add_argument('--format', default='blender', choices=sorted(writers.WRITERS))
  parser.add_argument('--seed', type=int, default=0, help='seed of the random camera poses')
  parser.add_argument('--num-train', type=int, default=100, help='train views (>= 94 for few-shot)')
  parser.add_argument('--num-val', type=int, default=4, help='validation views')
  parser.add_argument('--num-test', type=int, default=25, help='test views (a turntable path)')
  return parser.parse_args(argv)


def main(argv=None):
  args = parse_args(sys.argv[1:] if argv is None else argv)
  summaries = writers.write_scene(
      scenes.get_scene(args.scene), args.out, args.res, fmt=args.format, seed=args.seed,
      num_train=args.num_train, num_val=args.num_val, num_test=args.num_test)
  for summary in summaries:
    print(summary)


if __name__ == '__main__':
  main()
