"""Trains FreeNeRF (or mip-NeRF) on one scene; resumes from the newest intact checkpoint.

    python train.py --gin_configs configs/demo.gin [--gin_bindings "Config.max_steps = 100"]

Exit status 1 with one `error: ...` line for a bad setting, file or folder (checked before
anything is written), a run folder in use, a run that only skips updates or a failed write;
128 + the signal number after SIGTERM / SIGINT, with a checkpoint of the step it stopped at.
"""
import contextlib
import sys
import time

import jax
import tqdm

from internal import banner
from internal import batching
from internal import checkpoints
from internal import cli
from internal import config_docs
from internal import errors
from internal import evaluation
from internal import experiment
from internal import logging_utils
from internal import parallel
from internal import render_utils
from internal import run_lock
from internal import skip_guard
from internal import stop_signals
from internal import train_clock
from internal import train_utils
from internal import views as views_lib


def log_test_render(logger, render_fn, state, test_views, config, step):
  """Renders test view 0 into TensorBoard."""
  rays = views_lib.image_rays(test_views, 0)
  out = render_utils.render_image(render_fn, state.params, step, rays, config.render_chunk_size)
  logger.image(step, 'test/rgb', out['rgb'])
  logger.image(step, 'test/rgb_target', test_views.images[0])
  depth = (out['distance'] - test_views.near) / (test_views.far - test_views.near)
  logger.image(step, 'test/depth', depth)
  logger.image(step, 'test/acc', out['acc'])


def timed_evaluations(config, start_seconds):
  """The Config.eval_at_train_seconds still ahead of a run at `start_seconds`, ascending."""
  return sorted(t for t in (config.eval_at_train_seconds or ()) if t > start_seconds)


def closing(stack, close):
  """Registers `close` on `stack`; while another error propagates, a failure of `close` (a full
  disk again) must not replace it."""
  def exit_fn(exc_type, exc, traceback):
    try:
      close()
    except Exception:  # pylint: disable=broad-except
      if exc is None:
        raise
    return False
  stack.push(exit_fn)


def check_devices(config, mesh):
  """Raises ConfigError unless the batch (and its micro-batches) and the render chunk split over
  the devices and hosts; run before anything is written."""
  try:
    local_batch = parallel.local_batch_size(config.batch_size, mesh)
    if config.visualize_every or config.eval_at_train_seconds:
      parallel.check_divisible(config.render_chunk_size, mesh, 'Config.render_chunk_size')
  except ValueError as e:
    raise errors.ConfigError(str(e)) from None
  if local_batch % config.grad_accum_steps:
    raise errors.ConfigError(f'Config.grad_accum_steps = {config.grad_accum_steps} does not divide '
                             f'the {local_batch} rays per host; use a divisor.')
  return local_batch


def train(config):
  """Runs (or resumes) training to config.max_steps (or Config.max_train_seconds).

  Every checkpoint gets a train_clock.json record of the training time that produced it (once
  it is committed); the test views are scored at the training times of
  Config.eval_at_train_seconds (and at the end). The run folder is locked while training
  (`internal.run_lock`). SIGTERM / SIGINT stop the loop after the current step, write a
  checkpoint and raise errors.Interrupted. Raises the library's typed errors on bad settings or
  data (before anything is written), on a run that only skips updates and on write failures.
  """
  experiment.validate(config)
  run_lock.check_free(config.checkpoint_dir)  # A second run fails before loading any data.
  mesh = parallel.make_mesh()
  local_batch = check_devices(config, mesh)
  train_views = experiment.load_views(config, 'train')
  test_views = None  # Loaded up front (when used), so its errors also precede every write.
  if config.visualize_every or config.eval_at_train_seconds:
    test_views = experiment.load_views(config, 'test')
  model = experiment.build_model(config)
  lock = run_lock.RunLock(config.checkpoint_dir) if jax.process_index() == 0 else None
  with contextlib.ExitStack() as stack:
    stop = stack.enter_context(stop_signals.StopSignals())
    if lock is not None:
      stack.enter_context(lock)
      if lock.stale:
        print(f'note: taking over {lock.path} from a run that did not release it '
              f'({run_lock.describe(lock.stale)}; killed?).')
    checkpointer = checkpoints.Checkpointer(config.checkpoint_dir, config.max_checkpoints)
    closing(stack, checkpointer.close)
    state = experiment.fresh_state(model, config, train_views)
    restored = experiment.restore_latest(checkpointer, state, config, quarantine=True)
    state = state if restored is None else restored
    return _train_loop(config, model, mesh, local_batch, train_views, test_views, state,
                       checkpointer, stop, stack)


def _train_loop(config, model, mesh, local_batch, train_views, test_views, state, checkpointer,
                stop, stack):
  """The loop of `train` from the restored (or fresh) `state`; writers close through `stack`."""
  start = int(state.step)
  resumed = train_clock.record_for(config.checkpoint_dir, start) if start else None
  if start:
    print(f'Resuming from step {start} ({checkpointer.directory}).')
    if resumed is None:
      print(f'note: no train_clock.json record for step {start}; training time restarts at 0.')
  if start >= config.max_steps:
    print(f'Step {start} already reaches Config.max_steps = {config.max_steps}; nothing to train.')
    return state
  for line in banner.run_banner(config, train_views, mesh.size, start):
    print(line)
  logging_utils.save_gin_config(config.checkpoint_dir)
  logger = logging_utils.SummaryLogger(config.checkpoint_dir)
  closing(stack, logger.close)
  patch_camera, pose_pool = experiment.patch_setup(config, train_views)
  state = parallel.replicate(state, mesh)
  pose_pool = None if pose_pool is None else parallel.replicate(pose_pool, mesh)
  step_fn = train_utils.make_train_step(model, config, patch_camera)
  if not config.debug_disable_jit:
    step_fn = parallel.jit_train_step(step_fn, mesh, num_extra_args=1)
  clock = train_clock.WallClock(config.max_train_seconds, resumed,
                                sync=bool(config.eval_at_train_seconds))
  eval_times = timed_evaluations(config, clock.offset)
  evaluator = (evaluation.Evaluator(config, model, mesh, progress=False, views=test_views)
               if eval_times else None)
  last_eval_step = None
  render_fn = None
  if config.visualize_every:  # The evaluator's render function when there is one: one compile.
    render_fn = evaluator.render_fn if evaluator else render_utils.make_render_fn(model, config)
  guard = skip_guard.SkipGuard(config.max_consecutive_skipped_updates)

  def check_skips(step):
    guard.check(state, step, checkpointer.latest_step, config.lr_init)

  def write_clock(step, seconds):
    if jax.process_index() == 0:
      train_clock.write_record(config.checkpoint_dir, step, clock.record(seconds))

  def save_checkpoint(step, seconds):
    check_skips(step)  # Never checkpoint a run that only skips (its state is the old one).
    checkpointer.save(state)  # Returns once committed (raises on non-finite or a failed write),
    write_clock(step, seconds)  # so the clock never records a step without its checkpoint.
  # The batch stream depends on (seed, resume step, host), so a resumed run is reproducible and
  # every host draws its own rays of the global batch.
  sampler = batching.BatchSampler(batching.RayDataset.from_views(train_views), local_batch,
                                  config.batching, seed=[config.seed, start, jax.process_index()],
                                  precrop_steps=config.precrop_steps,
                                  precrop_fraction=config.precrop_fraction, start_step=start)
  bar = tqdm.tqdm(total=config.max_steps, initial=start, desc='train', dynamic_ncols=True)
  closing(stack, bar.close)
  last_step, last_seconds = start, clock.offset
  step, seconds, saved_step, projected = start, clock.offset, None, False
  put = lambda batch: parallel.shard_batch(batch, mesh)  # on the prefetch thread
  stop.defer()  # From here a SIGTERM / SIGINT stops the loop after the step in flight.
  with batching.prefetch(sampler, depth=3, put_fn=put) as batches:
    for step in range(start + 1, config.max_steps + 1):
      state, stats = step_fn(state, next(batches), pose_pool)
      seconds = clock.step_done(state, first=step == start + 1)
      out_of_time = clock.expired(seconds)
      last = step == config.max_steps or out_of_time
      if out_of_time:
        print(f'Stopping at step {step}: Config.max_train_seconds = {config.max_train_seconds} '
              'reached.')
      if step % config.print_every == 0 or last:
        stats = jax.device_get(stats)  # The only host sync: every print_every steps.
        if not clock.sync:  # Read the clock after the sync: the time computed, not dispatched.
          seconds = clock.train_seconds()
        check_skips(step)
        # Rates from the training clock: evaluations and the compiling step are not in them.
        timed_steps = step - last_step - (1 if last_step == start else 0)
        if timed_steps > 0:
          seconds_per_step = max(seconds - last_seconds, 1e-9) / timed_steps
          stats.update(seconds_per_step=seconds_per_step,
                       rays_per_s=config.batch_size / seconds_per_step)
          if not projected:  # the first timed interval: say what the run will take
            tqdm.tqdm.write(banner.projection(seconds_per_step, step, config.max_steps))
            projected = True
        stats.update(train_seconds=seconds, compile_seconds=clock.compile_seconds)
        logger.scalars(step, stats, prefix='train/')
        bar.set_postfix(loss=f"{stats['loss']:.4f}", psnr=f"{stats['psnr_level1']:.2f}",
                        rays_s=f"{stats.get('rays_per_s', 0.0):.0f}")
        bar.update(step - last_step)
        last_step, last_seconds = step, seconds
      timed_eval = evaluator is not None and step != last_eval_step and (
          (eval_times and seconds >= eval_times[0]) or last)
      if timed_eval:
        with clock.paused():  # Checkpointing and scoring are not training time.
          save_checkpoint(step, seconds)
          summary = evaluator(state.params, step, clock.record(seconds))
        saved_step = step
        write_clock(step, seconds)  # The record again, with this evaluation's time.
        logger.scalars(step, {k: v for k, v in summary.items() if isinstance(v, float)},
                       prefix='eval/')
        tqdm.tqdm.write(f"step {step}, {seconds:.1f} s of training: test PSNR "
                        f"{summary['psnr']:.2f}")
        eval_times = [t for t in eval_times if t > seconds]
        last_eval_step = step
      elif step % config.checkpoint_every == 0 or last:
        save_checkpoint(step, seconds)
        saved_step = step
      if config.visualize_every and step % config.visualize_every == 0:
        with clock.paused():
          begin = time.perf_counter()
          log_test_render(logger, render_fn, state, test_views, config, step)
          logger.scalars(step, {'render_seconds': time.perf_counter() - begin}, prefix='test/')
      if out_of_time or stop.signum:
        break
  if stop.signum:
    if saved_step != step:
      jax.block_until_ready(state)
      save_checkpoint(step, clock.train_seconds())
    raise errors.Interrupted(f'{stop_signals.name(stop.signum)} at step {step}: checkpoint '
                             f'{step} is saved in {checkpointer.directory}; run the same command '
                             'to resume', stop.signum)
  skipped = int(state.skipped_updates)
  if skipped:
    print(f'warning: {skipped} updates were skipped because they were not finite.')
  return state


def add_flags(parser):
  """Multi-host start-up (jax.distributed); the JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES and
  JAX_PROCESS_ID environment variables work too. One host needs none of them."""
  parser.add_argument('--coordinator_address', help='host:port of process 0')
  parser.add_argument('--num_processes', type=int, help='number of hosts')
  parser.add_argument('--process_id', type=int, help="this host's index")
  parser.add_argument('--list_configs', action='store_true',
                      help='print the paper configs (file, dataset, views, method, steps) and exit')


def main(argv=None):
  """The script: one `error: ...` line and exit status 1 on bad settings, data or writes;
  128 + the signal number after a SIGTERM / SIGINT (with its checkpoint written)."""
  if '--list_configs' in (sys.argv[1:] if argv is None else argv):  # needs no Config
    print(config_docs.list_text())
    return
  with cli.reported():
    args, config = experiment.parse_flags(__doc__.splitlines()[0], argv, extra_flags=add_flags)
    parallel.initialize_distributed(args.coordinator_address, args.num_processes,
                                    args.process_id)
    train(config)


if __name__ == '__main__':
  main()
