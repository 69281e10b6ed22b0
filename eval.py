"""Evaluates the newest intact checkpoint on the test views: images, metrics.json and metrics.csv.

    python eval.py --gin_configs configs/demo.gin [--force]

Each metrics file also states the result's cost: the checkpoint's training seconds and steps
(train_clock.json) and the render seconds per image. A run trained on other data (its saved
config.gin names another loader or scene) is refused unless --force.
"""
import json
import os

from internal.run import cli
from internal.run import evaluation
from internal.run import experiment

evaluate = evaluation.evaluate


def add_flags(parser):
  """eval.py's own flag."""
  parser.add_argument('--force', action='store_true',
                      help="evaluate even when the run's config.gin names other data")


@cli.main
def main(argv=None):
  """The script: one `error: ...` line and exit status 1 on a bad setting, folder or result."""
  args, config = experiment.parse_flags(__doc__, argv, add_flags, prog='eval.py')
  summary = evaluate(config, force=args.force)
  print(json.dumps(summary, indent=2))
  folder = os.path.join(config.checkpoint_dir, f"eval_step_{summary['step']}")
  print(f"wrote {folder} (renders, metrics.json, metrics.csv); test PSNR {summary['psnr']:.2f}")


if __name__ == '__main__':
  main()
