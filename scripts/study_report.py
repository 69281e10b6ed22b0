"""Plots and tables of the accuracy-vs-time study from its points CSV (scripts/study.py writes it).

    python -m scripts.study_report --points runs/study/points.csv --out docs/accuracy_vs_time

The CSV has one row per (run, evaluation checkpoint). Runs are picked by the study part they
belong to (the `parts` column) plus their settings; where a part holds several runs of the same
setting (other seeds, other knobs), the run closest to the base is used. The base is the FreeNeRF
3-view run in the most parts (the study's default knobs when there is none), so quick mode's small
knobs work. A section whose part has no rows is skipped with one line in results.md. Writes
OUT/*.png, OUT/results.md (embeds the PNGs by file name, gives the tables and the generated
sentences) and OUT/headlines.json (the sentences and their numbers); prints the sentences.
"""
import json
import os
import sys

from internal.experiments.study import report_text
from internal.run import cli


def make_parser():
  parser = cli.parser('python -m scripts.study_report', __doc__)
  parser.add_argument('--points', default='runs/study/points.csv', help='the study points CSV')
  parser.add_argument('--out', default='docs/accuracy_vs_time', help='output folder')
  return parser


@cli.main
def main(argv=None):
  """Writes the report; returns its headlines ({name: {'sentence': ..., numbers...}})."""
  args = make_parser().parse_args(sys.argv[1:] if argv is None else argv)
  if not os.path.isfile(args.points):
    cli.fail(f'{args.points} not found; run scripts/study.py first.')
  paths = report_text.write_report(args.points, args.out)
  for path in paths:
    print(f'wrote {path}')
  with open(os.path.join(args.out, 'headlines.json')) as f:
    heads = json.load(f)
  for head in heads.values():
    print(head['sentence'])
  return heads


if __name__ == '__main__':
  main()
