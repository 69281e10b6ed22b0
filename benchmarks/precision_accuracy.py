"""What bfloat16 matmul operands cost in accuracy (not a test): the demo trained twice.

    python -m benchmarks.precision_accuracy [--steps 500] [--out FILE.json]

Trains configs/demo.gin with MLP.matmul_dtype = 'float32' and 'bfloat16' for the same number of
steps on the same generated scene, evaluates both, and prints test PSNR, SSIM, depth error and the
training time of each.
"""
import argparse
import json
import os
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def run(script, bindings):
  cmd = [sys.executable, os.path.join(ROOT, script), '--gin_configs',
         os.path.join(ROOT, 'configs', 'demo.gin'), '--gin_bindings'] + bindings
  start = time.time()
  subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True, text=True)
  return time.time() - start


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument('--steps', type=int, default=500)
  parser.add_argument('--run-dir', default=os.path.join(ROOT, 'runs', 'precision'))
  parser.add_argument('--out', default=None)
  args = parser.parse_args()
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
  if args.out:
    with open(args.out, 'w') as f:
      json.dump(results, f, indent=2)


if __name__ == '__main__':
  main()
