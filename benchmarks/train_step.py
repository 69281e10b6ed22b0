"""Times the jitted train step of mip-NeRF and FreeNeRF side by side (not a test).

    python -m benchmarks.train_step [--batch 1024] [--samples 64] [--steps 5] [--attribute]
                                    [--out FILE.json]

FreeNeRF here = frequency mask ('paper' mode, mid-schedule) + L_occ; mip-NeRF = all-ones masks and
no L_occ. The two steps are timed alternately in one process so machine noise hits both alike.
"""
import argparse
import json
import platform
import time

import jax
import numpy as np

from internal import configs
from internal import models
from internal import train_utils
from internal.rays import Batch, Rays


def random_batch(num_rays, seed=0):
  """Rays through a unit-scale scene from a sphere of radius 4 (Blender-like), random colours."""
  rng = np.random.default_rng(seed)
  target = rng.normal(size=(num_rays, 3)) * 0.3
  origins = rng.normal(size=(num_rays, 3))
  origins = 4 * origins / np.linalg.norm(origins, axis=-1, keepdims=True)
  directions = target - origins
  directions /= np.linalg.norm(directions, axis=-1, keepdims=True)
  ones = np.ones((num_rays, 1), np.float32)
  rays = Rays(origins=origins.astype(np.float32), directions=directions.astype(np.float32),
              viewdirs=directions.astype(np.float32), radii=ones * 0.002, near=ones * 2.0,
              far=ones * 6.0, lossmult=ones)
  return Batch(rays=rays, rgb=rng.uniform(size=(num_rays, 3)).astype(np.float32))


def build_step(bindings, num_samples, batch):
  config = configs.load_config([], bindings)
  model = models.MipNerfModel(num_samples=num_samples)
  state = train_utils.create_train_state(model, config,
                                         jax.tree_util.tree_map(lambda x: x[:8], batch.rays))
  step = jax.jit(train_utils.make_train_step(model, config), donate_argnums=0)
  return step, state


def time_steps(steps, states, batch, num_steps):
  """Alternates the given steps `num_steps` times each; returns per-step seconds per variant."""
  times = {name: [] for name in steps}
  for _ in range(num_steps):
    for name, step in steps.items():
      start = time.perf_counter()
      states[name], stats = step(states[name], batch)
      jax.block_until_ready(stats['loss'])
      times[name].append(time.perf_counter() - start)
  return times


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument('--batch', type=int, default=1024)
  parser.add_argument('--samples', type=int, default=64)
  parser.add_argument('--steps', type=int, default=5)
  parser.add_argument('--out', default=None)
  parser.add_argument('--attribute', action='store_true',
                      help='also time the frequency mask alone and L_occ alone')
  args = parser.parse_args()
  batch = jax.device_put(random_batch(args.batch))
  common = ['Config.max_steps=1000', 'Config.freq_reg_mode="paper"']
  variants = {
      'mipnerf': common + ['Config.freq_reg=False', 'Config.occ_reg_mult=0.0'],
      'freenerf': common + ['Config.freq_reg=True', 'Config.occ_reg_mult=0.01'],
  }
  if args.attribute:  # Each regularizer alone, to see which one costs what.
    variants.update({'freq_only': common + ['Config.freq_reg=True', 'Config.occ_reg_mult=0.0'],
                     'occ_only': common + ['Config.freq_reg=False', 'Config.occ_reg_mult=0.01']})
  steps, states = {}, {}
  for name, bindings in variants.items():
    steps[name], states[name] = build_step(bindings, args.samples, batch)
  for name in steps:  # Compile and warm up; start mid-schedule so the mask is partly open.
    states[name] = states[name].replace(step=jax.numpy.asarray(400, jax.numpy.int32))
    states[name], stats = steps[name](states[name], batch)
    jax.block_until_ready(stats['loss'])
  times = time_steps(steps, states, batch, args.steps)
  result = {'machine': platform.processor() or platform.machine(), 'devices': str(jax.devices()),
            'jax': jax.__version__, 'batch': args.batch, 'samples_per_level': args.samples,
            'timed_steps': args.steps}
  for name, ts in times.items():
    median = float(np.median(ts))
    result[name] = {'ms_per_step': 1e3 * median, 'rays_per_s': args.batch / median}
    print(f'{name:9s} {1e3 * median:9.1f} ms/step  {args.batch / median:8.1f} rays/s  '
          f'(min {1e3 * min(ts):.1f}, max {1e3 * max(ts):.1f})')
  result['freenerf_over_mipnerf'] = (result['freenerf']['ms_per_step'] /
                                     result['mipnerf']['ms_per_step'])
  print(f"FreeNeRF / mip-NeRF step time: {result['freenerf_over_mipnerf']:.4f}")
  if args.out:
    with open(args.out, 'w') as f:
      json.dump(result, f, indent=2)


if __name__ == '__main__':
  main()
