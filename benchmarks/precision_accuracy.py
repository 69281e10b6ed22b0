"""What bfloat16 matmul operands cost in accuracy (not a test): the demo trained twice.

    python -m benchmarks.precision_accuracy [--steps 500] [--run_dir runs/precision]
                                            [--out FILE.json]

Trains configs/demo.gin with MLP.matmul_dtype = 'float32' and 'bfloat16' for the same number of
steps on the same generated scene, evaluates both, and prints test PSNR, SSIM, depth error and the
training time of each.
"""
import json
import os
import subprocess
import sys
import time

from benchmarks import common
from internal.run import cli

ROOT = common.ROOT


def run(script, bindings):
  """Runs train.py or eval.py on configs/demo.gin with `bindings`; its wall seconds."""
  cmd = [sys.executable, os.path.join(ROOT, script), '--gin_configs',
         os.path.join(ROOT, 'configs', 'demo.gin'), '--gin_bindings'] + bindings
  start = time.time()
  subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True, text=True)
  return time.time() - start


def make_parser():
  parser = cli.parser('python -m benchmarks.precision_accuracy', __doc__)
  parser.add_argument('--steps', type=int, default=500, help='training steps of each run')
  parser.add_argument('--run_dir', default=os.path.join(ROOT, 'runs', 'precision'),
                      help='folder of the two runs (RUN_DIR/float32, RUN_DIR/bfloat16)')
  parser.add_argument('--out', default=None, help='also write the results to this JSON file')
  return parser


@cli.main
def main(argv=None):
  args = make_parser().parse_args(sys.argv[1:] if argv is None else argv)
  results = {}
  for dtype in ('float32', 'bfloat16'):
    run_dir = os.path.join(args.run_dir, dtype)
    bindings = [f"Config.checkpoint_dir = '{run_dir}'", f'Config.max_steps = {args.steps}',
                'Config.visualize_every = 0', f"MLP.matmul_dtype = '{dtype}'"]
    train_s = run('train.py', bindings)
    run('eval.py', bindings)
    with open(os.path.join(run_dir, 'metrics.json')) as f:
      mean = json.load(f)['mean']
    results[dtype] = {'train_seconds': train_s, 'psnr': mean['psnr'], 'ssim': mean['ssim'],
                      'depth_mae': mean.get('depth_mae')}
    print(dtype, json.dumps(results[dtype]), flush=True)
  results['bf16_psnr_cost_db'] = results['float32']['psnr'] - results['bfloat16']['psnr']
  results['bf16_train_speedup'] = (results['float32']['train_seconds'] /
                                   results['bfloat16']['train_seconds'])
  print(json.dumps(results, indent=2))
  common.save_json(results, args.out)


if __name__ == '__main__':
  main()
