"""Collects per-scene eval results into the paper's tables (Markdown and CSV).

    python -m scripts.make_tables RUNS_DIR [--out DIR] [--paper configs/paper_numbers.json]

A run is a folder holding metrics.json (written by eval.py, with its run_info block) and the run's
config.gin; eval.py's eval_step_N copies have no config.gin and are skipped. Runs are grouped by
dataset, method, number of train views and metric options; a cell averages the per-scene means
over the scenes found, and its "Scenes" column says how many of the expected scenes (DTU's 15
scans, LLFF's 8 scenes) that is. Missing scenes are listed under the table and printed.
Writes DIR/tables.md and DIR/tables.csv (DIR defaults to RUNS_DIR).
"""
import sys

from internal.experiments import tables
from internal.run import cli


def make_parser():
  parser = cli.parser('python -m scripts.make_tables', __doc__)
  parser.add_argument('runs_dir', help='folder holding the per-scene run folders')
  parser.add_argument('--out', help='output folder (default: runs_dir)')
  parser.add_argument('--paper', default=tables.PAPER_FILE, help='published numbers (JSON)')
  return parser


@cli.main
def main(argv=None):
  args = make_parser().parse_args(sys.argv[1:] if argv is None else argv)
  paths, notes = tables.make_tables(args.runs_dir, args.out or args.runs_dir, args.paper)
  for line in notes:
    print(line)
  for path in paths:
    print(f'wrote {path}')


if __name__ == '__main__':
  main()
