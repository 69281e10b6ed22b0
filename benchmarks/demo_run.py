"""The README's first command, timed (not a test): the demo trained, evaluated and rendered.

    python -m benchmarks.demo_run [--out benchmarks/results/demo.json]

Runs `train.py`, `eval.py` and `render.py` on configs/demo.gin one after another, each in its own
process as the README's command does, with a fresh scene and run folder (so the scene's
generation is timed too), and writes the wall seconds of each, their sum, the test PSNR and the
number of test views. tests/docs_numbers_test.py checks the README's first command against it.
Run it on a quiet machine: nothing else heavy beside it.
"""
import glob
import json
import os
import subprocess
import sys
import tempfile
import time

from benchmarks import common
from benchmarks import suite
from internal.run import cli

SCRIPTS = ('train.py', 'eval.py', 'render.py')


def make_parser():
  parser = cli.parser('python -m benchmarks.demo_run', __doc__)
  parser.add_argument('--out', default=os.path.join(common.ROOT, 'benchmarks', 'results',
                                                    'demo.json'), help='the JSON file to write')
  return parser


def run_demo(folder):
  """{script: wall seconds} of the three commands on a fresh scene and run in `folder`."""
  bindings = [f"Config.data_dir = '{os.path.join(folder, 'scene')}'",
              f"Config.checkpoint_dir = '{os.path.join(folder, 'run')}'"]
  seconds = {}
  for script in SCRIPTS:
    command = [sys.executable, os.path.join(common.ROOT, script), '--gin_configs',
               os.path.join(common.ROOT, 'configs', 'demo.gin'), '--gin_bindings', *bindings]
    start = time.perf_counter()
    subprocess.run(command, cwd=common.ROOT, check=True, capture_output=True)
    seconds[script] = time.perf_counter() - start
    print(f'{script}: {seconds[script]:.0f} s', flush=True)
  return seconds


@cli.main
def main(argv=None):
  args = make_parser().parse_args(argv)
  with tempfile.TemporaryDirectory(prefix='demo_run_') as folder:
    seconds = run_demo(folder)
    [metrics_path] = glob.glob(os.path.join(folder, 'run', 'eval_step_*', 'metrics.json'))
    with open(metrics_path) as f:
      metrics = json.load(f)
  result = {'machine': suite.machine_info(), 'seconds': seconds,
            'total_seconds': sum(seconds.values()), 'test_psnr': metrics['mean']['psnr'],
            'test_views': len(metrics['per_image'])}
  common.save_json(result, args.out)
  print(f"total {result['total_seconds']:.0f} s, test PSNR {result['test_psnr']:.2f} dB on "
        f"{result['test_views']} views; wrote {args.out}")
  return 0


if __name__ == '__main__':
  sys.exit(main())
