"""Trains mip-NeRF, RegNeRF and FreeNeRF for the same wall time on a generated 3-view DTU scene,
then evaluates each on the DTU test views (not a test; CPU scale).

    python -m scripts.compare_baselines [--seconds 90] [--res 64] [--out runs/compare_baselines]

Each method runs its DTU 3-view config (configs/dtu_3_{mipnerf,regnerf,freenerf}.gin) with the
CPU-scale bindings below. A short pilot run (--pilot_steps) measures the method's seconds per
step; the real run then gets max_steps = seconds / (seconds per step), so its schedules (learning
rate, frequency mask, ...) complete, and Config.max_train_seconds = seconds as a hard stop. The
RegNeRF anneals are shortened with the learning-rate warm-up (RegNeRF: 512-step weight anneal and
256-step sample-space anneal against a 512-step warm-up; here 100 / 50 against 100). Writes
OUT/results.json and prints a table of full-image and object PSNR / SSIM and depth MAE.
"""
import argparse
import json
import os
import shutil

import eval as eval_script
from internal import configs
from internal import logging_utils
from internal import training
from internal.synthetic import scenes
from internal.synthetic import writers

METHODS = ('mipnerf', 'regnerf', 'freenerf')
CPU_SCALE = [
    'Config.factor = 1', 'Config.batch_size = 512', 'Config.lr_delay_steps = 100',
    'Config.render_chunk_size = 4096', 'Config.visualize_every = 0', 'Config.compute_lpips = False',
    'MipNerfModel.num_samples = 32', 'MLP.net_depth = 4', 'MLP.net_width = 64',
    'MLP.skip_layer = 2', 'MLP.net_width_condition = 32',
    # RegNeRF: 8 patches of 8 x 8 = 512 rays per step, as many as the colour batch (as in
    # regnerf.gin at full scale), anneals shortened with the warm-up.
    'Config.patch_batch_size = 8', 'Config.depth_tv_anneal_steps = 100',
    'Config.anneal_near_far_steps = 50', 'Config.random_pose_pool_size = 2000',
]


def method_config(method, data_root, run_dir, steps, seconds=None, print_every=50):
  bindings = CPU_SCALE + [
      f"Config.data_dir = '{data_root}/Rectified'", 'Config.dtu_scan = 8',
      f"Config.dtu_mask_dir = '{data_root}/idrmasks'", f"Config.checkpoint_dir = '{run_dir}'",
      f'Config.max_steps = {steps}', f'Config.print_every = {print_every}',
      f'Config.checkpoint_every = {steps}', f'Config.max_train_seconds = {seconds}']
  path = os.path.join(configs.CONFIG_DIR, f'dtu_3_{method}.gin')
  return configs.load_config([path], bindings)


def seconds_per_step(method, data_root, out, pilot_steps):
  """Seconds per step after compilation, from a pilot run's last logged interval."""
  run_dir = os.path.join(out, f'pilot_{method}')
  shutil.rmtree(run_dir, ignore_errors=True)
  config = method_config(method, data_root, run_dir, pilot_steps, print_every=pilot_steps // 2)
  training.train(config)
  logged = logging_utils.read_scalars(os.path.join(run_dir, 'train'), 'train/seconds_per_step')
  shutil.rmtree(run_dir, ignore_errors=True)
  return logged[max(logged)]


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument('--seconds', type=float, default=90.0, help='training wall time per method')
  parser.add_argument('--res', type=int, default=64, help='image width of the generated scene')
  parser.add_argument('--pilot_steps', type=int, default=40)
  parser.add_argument('--out', default='runs/compare_baselines')
  args = parser.parse_args()
  data_root = os.path.join(args.out, 'data')
  if not os.path.isdir(os.path.join(data_root, 'Rectified')):
    writers.write_scene(scenes.get_scene('table'), data_root, args.res, fmt='dtu', scan=8)
  results = {}
  for method in METHODS:
    rate = seconds_per_step(method, data_root, args.out, args.pilot_steps)
    steps = max(1, int(args.seconds / rate))
    run_dir = os.path.join(args.out, method)
    shutil.rmtree(run_dir, ignore_errors=True)
    print(f'{method}: {rate * 1000:.1f} ms/step -> max_steps {steps} in {args.seconds:g} s')
    config = method_config(method, data_root, run_dir, steps, seconds=args.seconds)
    state = training.train(config)
    summary = eval_script.evaluate(config)
    results[method] = dict(summary, planned_steps=steps, trained_steps=int(state.step),
                           ms_per_step=rate * 1000)
  with open(os.path.join(args.out, 'results.json'), 'w') as f:
    json.dump({'seconds': args.seconds, 'res': args.res, 'bindings': CPU_SCALE,
               'results': results}, f, indent=2)
  keys = ('trained_steps', 'psnr', 'ssim', 'object_psnr', 'object_ssim', 'depth_mae')
  print('| method | ' + ' | '.join(keys) + ' |')
  for method, r in results.items():
    print(f'| {method} | ' + ' | '.join(f'{r.get(k, float("nan")):.4g}' for k in keys) + ' |')


if __name__ == '__main__':
  main()
