"""Times the jitted train step of mip-NeRF and FreeNeRF side by side (not a test).

    python -m benchmarks.train_step [--batch 1024] [--samples 64] [--steps 5] [--attribute]
                                    [--out FILE.json]

FreeNeRF here = frequency mask ('paper' mode, mid-schedule) + L_occ; mip-NeRF = all-ones masks and
no L_occ. The two steps are timed alternately in one process so machine noise hits both alike.
"""
import platform
import sys
import time

import jax
import numpy as np

from benchmarks import common
from internal.config import configs
from internal.core import models
from internal.run import cli
from internal.run import train_utils


def build_step(bindings, num_samples, batch):
  """(jitted train step, initial state) of the paper model with `bindings`."""
  config = configs.load_config([], bindings)
  model = models.MipNerfModel(num_samples=num_samples)
  state = common.initial_state(model, config, batch.rays)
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


def make_parser():
  parser = cli.parser('python -m benchmarks.train_step', __doc__)
  common.add_step_flags(parser, 'timed steps per variant')
  parser.add_argument('--attribute', action='store_true',
                      help='also time the frequency mask alone and L_occ alone')
  return parser


@cli.main
def main(argv=None):
  args = make_parser().parse_args(sys.argv[1:] if argv is None else argv)
  batch = jax.device_put(common.random_batch(args.batch))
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
  common.save_json(result, args.out)


if __name__ == '__main__':
  main()
