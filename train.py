"""Trains FreeNeRF (or mip-NeRF) on one scene; resumes from the latest checkpoint.

    python train.py --gin_configs configs/demo.gin [--gin_bindings "Config.max_steps = 100"]
"""
import time

import jax
import numpy as np
import tqdm

from internal import checkpoints
from internal import datasets
from internal import experiment
from internal import logging_utils
from internal import render_utils
from internal import train_utils


def log_test_render(logger, render_fn, state, test_views, config, step):
  """Renders test view 0 into TensorBoard."""
  rays = datasets.image_rays(test_views, 0)
  out = render_utils.render_image(render_fn, state.params, step, rays, config.render_chunk_size)
  logger.image(step, 'test/rgb', out['rgb'])
  logger.image(step, 'test/rgb_target', test_views.images[0])
  depth = (out['distance'] - test_views.near) / (test_views.far - test_views.near)
  logger.image(step, 'test/depth', depth)
  logger.image(step, 'test/acc', out['acc'])


def train(config):
  """Runs (or resumes) training to config.max_steps."""
  train_views = experiment.load_views(config, 'train')
  test_views = experiment.load_views(config, 'test') if config.visualize_every else None
  model = experiment.build_model()
  checkpointer = checkpoints.Checkpointer(config.checkpoint_dir, config.max_checkpoints)
  state = experiment.fresh_state(model, config, train_views)
  restored = checkpointer.restore_latest(state)
  state = state if restored is None else restored
  start = int(state.step)
  if start:
    print(f'Resuming from step {start} ({checkpointer.directory}).')
  logging_utils.save_gin_config(config.checkpoint_dir)
  logger = logging_utils.SummaryLogger(config.checkpoint_dir)
  step_fn = train_utils.make_train_step(model, config)
  if not config.debug_disable_jit:
    step_fn = jax.jit(step_fn, donate_argnums=0)
  render_fn = render_utils.make_render_fn(model, config)
  # The batch stream depends on (seed, resume step), so a resumed run is reproducible.
  sampler = datasets.BatchSampler(datasets.RayDataset.from_views(train_views), config.batch_size,
                                  config.batching, seed=[config.seed, start])
  bar = tqdm.tqdm(total=config.max_steps, initial=start, desc='train', dynamic_ncols=True)
  last_time, last_step = time.time(), start
  with datasets.prefetch(sampler, depth=3, put_fn=jax.device_put) as batches:
    for step in range(start + 1, config.max_steps + 1):
      state, stats = step_fn(state, next(batches))
      if step % config.print_every == 0 or step == config.max_steps:
        stats = jax.device_get(stats)  # The only host sync: every print_every steps.
        elapsed = time.time() - last_time
        rays_per_s = (step - last_step) * config.batch_size / max(elapsed, 1e-9)
        stats.update(rays_per_s=rays_per_s, seconds_per_step=elapsed / (step - last_step))
        logger.scalars(step, stats, prefix='train/')
        bar.set_postfix(loss=f"{stats['loss']:.4f}", psnr=f"{stats['psnr_level1']:.2f}",
                        rays_s=f'{rays_per_s:.0f}')
        bar.update(step - last_step)
        last_time, last_step = time.time(), step
      if step % config.checkpoint_every == 0 or step == config.max_steps:
        checkpointer.save(state)
      if config.visualize_every and step % config.visualize_every == 0:
        log_test_render(logger, render_fn, state, test_views, config, step)
  bar.close()
  checkpointer.close()
  logger.close()
  skipped = int(state.skipped_updates)
  if skipped:
    print(f'warning: {skipped} updates were skipped because their gradient was not finite.')
  return state


def main():
  _, config = experiment.parse_flags(__doc__.splitlines()[0])
  train(config)


if __name__ == '__main__':
  main()
