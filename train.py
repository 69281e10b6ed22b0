"""Trains FreeNeRF (or mip-NeRF) on one scene; resumes from the latest checkpoint.

    python train.py --gin_configs configs/demo.gin [--gin_bindings "Config.max_steps = 100"]
"""
import sys
import time

import jax
import tqdm

from internal import checkpoints
from internal import datasets
from internal import experiment
from internal import logging_utils
from internal import parallel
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


class WallClock:
  """Config.max_train_seconds: training time counted from the end of the first (compiling) step.

  While a budget is set, every step waits for the device (block_until_ready), so the time
  measured is the time computed, not the time dispatched.
  """
  now = staticmethod(time.perf_counter)

  def __init__(self, max_seconds):
    self.max_seconds = max_seconds
    self.start = None

  def expired(self, state, first):
    """True once the budget is spent after `state`'s step (`first`: the step that compiled)."""
    if self.max_seconds is None:
      return False
    jax.block_until_ready(state.step)
    if first or self.start is None:
      self.start = self.now()
      return False
    return self.now() - self.start >= self.max_seconds


def train(config):
  """Runs (or resumes) training to config.max_steps (or Config.max_train_seconds)."""
  train_views = experiment.load_views(config, 'train')
  test_views = experiment.load_views(config, 'test') if config.visualize_every else None
  model = experiment.build_model(config)
  checkpointer = checkpoints.Checkpointer(config.checkpoint_dir, config.max_checkpoints)
  state = experiment.fresh_state(model, config, train_views)
  restored = checkpointer.restore_latest(state)
  state = state if restored is None else restored
  start = int(state.step)
  if start:
    print(f'Resuming from step {start} ({checkpointer.directory}).')
  logging_utils.save_gin_config(config.checkpoint_dir)
  logger = logging_utils.SummaryLogger(config.checkpoint_dir)
  mesh = parallel.make_mesh()
  try:
    local_batch = parallel.local_batch_size(config.batch_size, mesh)
  except ValueError as e:
    sys.exit(f'error: {e}')
  patch_camera, pose_pool = experiment.patch_setup(config, train_views)
  state = parallel.replicate(state, mesh)
  pose_pool = None if pose_pool is None else parallel.replicate(pose_pool, mesh)
  step_fn = train_utils.make_train_step(model, config, patch_camera)
  if not config.debug_disable_jit:
    step_fn = parallel.jit_train_step(step_fn, mesh, num_extra_args=1)
  render_fn = render_utils.make_render_fn(model, config)
  # The batch stream depends on (seed, resume step, host), so a resumed run is reproducible and
  # every host draws its own rays of the global batch.
  sampler = datasets.BatchSampler(datasets.RayDataset.from_views(train_views), local_batch,
                                  config.batching, seed=[config.seed, start, jax.process_index()],
                                  precrop_steps=config.precrop_steps,
                                  precrop_fraction=config.precrop_fraction, start_step=start)
  bar = tqdm.tqdm(total=config.max_steps, initial=start, desc='train', dynamic_ncols=True)
  last_time, last_step = time.time(), start
  clock = WallClock(config.max_train_seconds)
  put = lambda batch: parallel.shard_batch(batch, mesh)  # on the prefetch thread
  with datasets.prefetch(sampler, depth=3, put_fn=put) as batches:
    for step in range(start + 1, config.max_steps + 1):
      state, stats = step_fn(state, next(batches), pose_pool)
      out_of_time = clock.expired(state, first=step == start + 1)
      if out_of_time:
        print(f'Stopping at step {step}: Config.max_train_seconds = {config.max_train_seconds} '
              'reached.')
      if step % config.print_every == 0 or step == config.max_steps or out_of_time:
        stats = jax.device_get(stats)  # The only host sync: every print_every steps.
        elapsed = time.time() - last_time
        rays_per_s = (step - last_step) * config.batch_size / max(elapsed, 1e-9)
        stats.update(rays_per_s=rays_per_s, seconds_per_step=elapsed / (step - last_step))
        logger.scalars(step, stats, prefix='train/')
        bar.set_postfix(loss=f"{stats['loss']:.4f}", psnr=f"{stats['psnr_level1']:.2f}",
                        rays_s=f'{rays_per_s:.0f}')
        bar.update(step - last_step)
        last_time, last_step = time.time(), step
      if step % config.checkpoint_every == 0 or step == config.max_steps or out_of_time:
        checkpointer.save(state)
      if config.visualize_every and step % config.visualize_every == 0:
        log_test_render(logger, render_fn, state, test_views, config, step)
      if out_of_time:
        break
  bar.close()
  checkpointer.close()
  logger.close()
  skipped = int(state.skipped_updates)
  if skipped:
    print(f'warning: {skipped} updates were skipped because their gradient was not finite.')
  return state


def add_flags(parser):
  """Multi-host start-up (jax.distributed); the JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES and
  JAX_PROCESS_ID environment variables work too. One host needs none of them."""
  parser.add_argument('--coordinator_address', help='host:port of process 0')
  parser.add_argument('--num_processes', type=int, help='number of hosts')
  parser.add_argument('--process_id', type=int, help="this host's index")


def main():
  args, config = experiment.parse_flags(__doc__.splitlines()[0], extra_flags=add_flags)
  parallel.initialize_distributed(args.coordinator_address, args.num_processes, args.process_id)
  train(config)


if __name__ == '__main__':
  main()
