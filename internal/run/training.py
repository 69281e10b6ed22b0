"""The training loop of one run: set-up, steps, stats, timed evaluations, test renders, checkpoints.

`train(config)` runs (or resumes) a run to Config.max_steps or Config.max_train_seconds. Its
pieces, in the order a run meets them:
  - `load_inputs`: everything read before anything is written (settings, devices, data, model);
  - `train`: the run folder's lock, the checkpointer and the restored state, all opened in one
    `contextlib.ExitStack` that also closes the TensorBoard logger and the progress bar, whether
    the run finishes, fails or is stopped by a signal;
  - `start_loop`: the banner, config.gin, the logger, the jitted step, the clock, the evaluator,
    the batch sampler and the progress bar;
  - `run_steps`: the steps themselves; `Loop.after_step` is one step's bookkeeping (stats,
    skip guard, timed evaluation or checkpoint, test render);
  - `finish`: the checkpoint of a stopped run, or the summary of a finished one.
"""
import contextlib
import itertools
import logging
import time
from typing import Any, NamedTuple, Optional

import jax
import numpy as np
import tqdm

from internal.core import errors
from internal.core import parallel
from internal.core import schedules
from internal.data import batching
from internal.data import views as views_lib
from internal.run import banner
from internal.run import checkpoints
from internal.run import evaluation
from internal.run import experiment
from internal.run import logging_utils
from internal.run import render_utils
from internal.run import run_lock
from internal.run import skip_guard
from internal.run import stop_signals
from internal.run import train_clock
from internal.run import train_utils

log = logging.getLogger(__name__)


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


def log_test_render(logger, render_fn, state, test_views, chunk, step, mask_step):
  """Renders test view 0 (with the frequency mask of `mask_step`) into TensorBoard at `step`, in
  chunks of `chunk` rays."""
  rays = views_lib.image_rays(test_views, 0)
  out = render_utils.render_image(render_fn, state.params, mask_step, rays, chunk)
  logger.image(step, 'test/rgb', out['rgb'])
  logger.image(step, 'test/rgb_target', test_views.images[0])
  depth = (out['distance'] - test_views.near) / (test_views.far - test_views.near)
  logger.image(step, 'test/depth', depth)
  logger.image(step, 'test/acc', out['acc'])


class Inputs(NamedTuple):
  """What a run reads before it writes anything."""
  config: Any
  mesh: Any  # the device mesh (parallel.make_mesh)
  local_batch: int  # rays per host and step
  train_views: Any
  test_views: Optional[Any]  # only with test renders or timed evaluations
  model: Any


def load_inputs(config):
  """Checks the settings, the run folder and the devices, then loads the data and builds the
  model, so that each of their errors precedes every write."""
  experiment.validate(config)
  run_lock.check_free(config.checkpoint_dir)  # A second run fails before loading any data.
  mesh = parallel.make_mesh()
  local_batch = experiment.check_devices(config, mesh)
  train_views = experiment.load_views(config, 'train')
  test_views = None
  if config.visualize_every or config.eval_at_train_seconds:
    test_views = experiment.load_views(config, 'test')
  return Inputs(config, mesh, local_batch, train_views, test_views,
                experiment.build_model(config))


def lock_run_folder(stack, checkpoint_dir):
  """Holds the run folder's lock until `stack` closes (process 0 only)."""
  if jax.process_index() != 0:
    return
  lock = stack.enter_context(run_lock.RunLock(checkpoint_dir))
  if lock.stale:
    log.info(f'note: taking over {lock.path} from a run that did not release it '
             f'({run_lock.describe(lock.stale)}; killed?).')


def restored_state(inputs, checkpointer):
  """The newest intact checkpoint (damaged newer ones quarantined), or a fresh TrainState."""
  state = experiment.fresh_state(inputs.model, inputs.config, inputs.train_views)
  restored = experiment.restore_latest(checkpointer, state, inputs.config, quarantine=True)
  return state if restored is None else restored


def resumed_clock(config, checkpointer, start):
  """The train_clock.json record of the resumed step `start` (None for a fresh run or a step
  without a record); says that the run resumes."""
  if not start:
    return None
  resumed = train_clock.record_for(config.checkpoint_dir, start)
  log.info(f'Resuming from step {start} ({checkpointer.directory}).')
  if resumed is None:
    log.info(f'note: no train_clock.json record for step {start}; training time restarts at 0.')
  return resumed


def train(config):
  """Runs (or resumes) training to config.max_steps (or Config.max_train_seconds).

  Every checkpoint gets a train_clock.json record of the training time that produced it (once
  it is committed); the test views are scored at the training times of
  Config.eval_at_train_seconds (and at the end). The run folder is locked while training
  (`internal.run.run_lock`). SIGTERM / SIGINT stop the loop after the current step, write a
  checkpoint and raise errors.Interrupted. Raises the library's typed errors on bad settings or
  data (before anything is written), on a run that only skips updates and on write failures.
  Returns the final TrainState.
  """
  inputs = load_inputs(config)
  with contextlib.ExitStack() as stack:  # Closes the writers however the run ends.
    stack.enter_context(experiment.matmul_precision(config))
    stop = stack.enter_context(stop_signals.StopSignals())
    lock_run_folder(stack, config.checkpoint_dir)
    checkpointer = checkpoints.Checkpointer(config.checkpoint_dir, config.max_checkpoints)
    closing(stack, checkpointer.close)
    state = restored_state(inputs, checkpointer)
    start = int(state.step)
    resumed = resumed_clock(config, checkpointer, start)
    if finished(config, start, resumed):
      return state
    loop, step_fn, sampler, pose_pool = start_loop(inputs, state, checkpointer, resumed, stack)
    step = run_steps(loop, step_fn, sampler, pose_pool, inputs.mesh, stop)
    return finish(loop, step, stop)


def finished(config, start, resumed):
  """Whether a run restored at step `start` (clock record `resumed`) has nothing left to train:
  it reached Config.max_steps, or its time budget when time drives the schedules."""
  if config.schedule_clock == 'seconds':
    spent = (resumed or {}).get('train_seconds', 0.0)
    if spent >= config.max_train_seconds:
      log.info(f'{spent:.1f} s of training already reach Config.max_train_seconds = '
               f'{config.max_train_seconds}; nothing to train.')
      return True
    return False
  if start >= config.max_steps:
    log.info(f'Step {start} already reaches Config.max_steps = {config.max_steps}; nothing to '
             'train.')
    return True
  return False


def open_logger(config, train_views, num_devices, start, stack):
  """Prints the banner, writes config.gin and opens the TensorBoard logger (closed by `stack`)."""
  for line in banner.run_banner(config, train_views, num_devices, start):
    log.info(line)
  logging_utils.save_gin_config(config.checkpoint_dir)
  logger = logging_utils.SummaryLogger(config.checkpoint_dir)
  closing(stack, logger.close)
  return logger


def compiled_step(inputs, state):
  """(state replicated over the mesh, the (jitted) train step, the replicated pose pool of
  RegNeRF's patches or None)."""
  config, mesh = inputs.config, inputs.mesh
  patch_camera, pose_pool = experiment.patch_setup(config, inputs.train_views)
  state = parallel.replicate(state, mesh)
  pose_pool = None if pose_pool is None else parallel.replicate(pose_pool, mesh)
  step_fn = train_utils.make_train_step(inputs.model, config, patch_camera)
  if not config.debug_disable_jit:  # pose pool (and the schedule step when time drives them)
    extra = 2 if config.schedule_clock == 'seconds' else 1
    step_fn = parallel.jit_train_step(step_fn, mesh, num_extra_args=extra)
  return state, step_fn, pose_pool


def evaluation_setup(inputs, clock):
  """(Evaluator or None, render function of the test renders or None, the
  Config.eval_at_train_seconds still ahead)."""
  config = inputs.config
  eval_times = timed_evaluations(config, clock.offset)
  evaluator = (evaluation.Evaluator(config, inputs.model, inputs.mesh, progress=False,
                                    views=inputs.test_views) if eval_times else None)
  render_fn = None
  if config.visualize_every:  # The evaluator's render function when there is one: one compile.
    render_fn = (evaluator.render_fn if evaluator
                 else render_utils.make_render_fn(inputs.model, config, mesh=inputs.mesh))
  return evaluator, render_fn, eval_times


def batch_sampler(inputs, start):
  """The training rays of this host from step `start` + 1 on.

  The batch stream depends on (seed, resume step, host), so a resumed run is reproducible and
  every host draws its own rays of the global batch.
  """
  config = inputs.config
  return batching.BatchSampler(batching.RayDataset.from_views(inputs.train_views),
                               inputs.local_batch, config.batching,
                               seed=[config.seed, start, jax.process_index()],
                               precrop_steps=config.precrop_steps,
                               precrop_fraction=config.precrop_fraction, start_step=start)


def start_loop(inputs, state, checkpointer, resumed, stack):
  """Everything the steps need, the logger and the progress bar registered on `stack`.

  Returns (Loop, train step, BatchSampler, pose pool or None).
  """
  config, start = inputs.config, int(state.step)
  logger = open_logger(config, inputs.train_views, inputs.mesh.size, start, stack)
  state, step_fn, pose_pool = compiled_step(inputs, state)
  clock = train_clock.WallClock(config.max_train_seconds, resumed,
                                sync=bool(config.eval_at_train_seconds),
                                sync_every=config.clock_sync_every)
  evaluator, render_fn, eval_times = evaluation_setup(inputs, clock)
  sampler = batch_sampler(inputs, start)
  total = config.max_steps if config.schedule_clock == 'steps' else None  # time ends the run
  bar = tqdm.tqdm(total=total, initial=start, desc='train', dynamic_ncols=True)
  closing(stack, bar.close)
  loop = Loop(config, state, start, checkpointer, logger, bar, clock, evaluator, render_fn,
              eval_times, inputs.test_views)
  return loop, step_fn, sampler, pose_pool


def run_steps(loop, step_fn, sampler, pose_pool, mesh, stop):
  """Trains from loop.start + 1 until Config.max_steps, the time budget or a stop signal;
  returns the last step taken."""
  config, clock = loop.config, loop.clock
  step = loop.start
  put = lambda batch: parallel.shard_batch(batch, mesh)  # on the prefetch thread
  stop.defer()  # From here a SIGTERM / SIGINT stops the loop after the step in flight.
  by_time = config.schedule_clock == 'seconds'
  steps = itertools.count(loop.start + 1) if by_time else range(loop.start + 1,
                                                                 config.max_steps + 1)
  seconds = clock.offset
  with batching.prefetch(sampler, depth=3, put_fn=put) as batches:
    for step in steps:
      extra = (pose_pool,)
      if by_time:  # the schedules' position at the time this update starts
        extra += (np.int32(schedules.schedule_step('seconds', step, seconds, config.max_steps,
                                                   config.max_train_seconds)),)
      loop.state, stats = step_fn(loop.state, next(batches), *extra)
      seconds = clock.step_done(loop.state, first=step == loop.start + 1)
      out_of_time = clock.expired(seconds)
      if out_of_time:
        log.info(f'Stopping at step {step}: Config.max_train_seconds = {config.max_train_seconds} '
                 'reached.')
      loop.after_step(step, stats, seconds,
                      last=out_of_time or (not by_time and step == config.max_steps))
      if out_of_time or stop.signum:
        break
  return step


def finish(loop, step, stop):
  """The end of the loop at `step`: after a stop signal, checkpoints the step (when not saved
  yet) and raises errors.Interrupted; otherwise warns of skipped updates and returns the state."""
  if stop.signum:
    if loop.saved_step != step:
      jax.block_until_ready(loop.state)
      loop.save_checkpoint(step, loop.clock.train_seconds())
    raise errors.Interrupted(f'{stop_signals.name(stop.signum)} at step {step}: checkpoint '
                             f'{step} is saved in {loop.checkpointer.directory}; run the same '
                             'command to resume', stop.signum)
  skipped = int(loop.state.skipped_updates)
  if skipped:
    log.info(f'warning: {skipped} updates were skipped because they were not finite.')
  return loop.state


class Loop:
  """The state of a running loop and one step's bookkeeping: stats, the skip guard, timed
  evaluations, checkpoints and test renders."""

  def __init__(self, config, state, start, checkpointer, logger, bar, clock, evaluator, render_fn,
               eval_times, test_views):
    self.config, self.state, self.start = config, state, start
    self.checkpointer, self.logger, self.bar, self.clock = checkpointer, logger, bar, clock
    self.evaluator, self.render_fn, self.test_views = evaluator, render_fn, test_views
    self.render_chunk = None  # render_utils.chunk_size, measured at the first test render
    self.eval_times = eval_times  # the Config.eval_at_train_seconds still ahead
    self.guard = skip_guard.SkipGuard(config.max_consecutive_skipped_updates)
    self.last_step, self.last_seconds = start, clock.offset  # of the last stats logged
    self.saved_step = self.last_eval_step = None
    self.projected = False  # whether the projected training time was printed

  def after_step(self, step, stats, seconds, last):
    """Bookkeeping after `step` (`last`: the final step of the run)."""
    config = self.config
    if step % config.print_every == 0 or last:
      seconds = self.log_stats(step, stats, seconds)
    if self.evaluation_due(step, seconds, last):
      self.timed_evaluation(step, seconds)
    elif step % config.checkpoint_every == 0 or last:
      self.save_checkpoint(step, seconds)
      self.saved_step = step
    if config.visualize_every and step % config.visualize_every == 0:
      self.visualize(step)

  def log_stats(self, step, stats, seconds):
    """Logs the step's stats with the speed since the last log; returns the training seconds
    read after the host sync."""
    stats = jax.device_get(stats)  # The only host sync: every print_every steps.
    if not self.clock.sync:  # Read the clock after the sync: the time computed, not dispatched.
      seconds = self.clock.train_seconds()
    self.check_skips(step)
    # Rates from the training clock: evaluations and the compiling step are not in them.
    timed_steps = step - self.last_step - (1 if self.last_step == self.start else 0)
    if timed_steps > 0:
      seconds_per_step = max(seconds - self.last_seconds, 1e-9) / timed_steps
      stats.update(seconds_per_step=seconds_per_step,
                   rays_per_s=self.config.batch_size / seconds_per_step)
      if not self.projected and self.config.schedule_clock == 'steps':  # what the run will take
        tqdm.tqdm.write(banner.projection(seconds_per_step, step, self.config.max_steps))
        self.projected = True
    stats.update(train_seconds=seconds, compile_seconds=self.clock.compile_seconds)
    self.logger.scalars(step, stats, prefix='train/')
    self.bar.set_postfix(loss=f"{stats['loss']:.4f}", psnr=f"{stats['psnr_level1']:.2f}",
                         rays_s=f"{stats.get('rays_per_s', 0.0):.0f}")
    self.bar.update(step - self.last_step)
    self.last_step, self.last_seconds = step, seconds
    return seconds

  def evaluation_due(self, step, seconds, last):
    """Whether `step` is scored: the next Config.eval_at_train_seconds passed, or the last step."""
    if self.evaluator is None or step == self.last_eval_step:
      return False
    return bool((self.eval_times and seconds >= self.eval_times[0]) or last)

  def timed_evaluation(self, step, seconds):
    """Checkpoints and scores `step`, the clock paused, and logs the scores."""
    with self.clock.paused():  # Checkpointing and scoring are not training time.
      self.save_checkpoint(step, seconds)
      summary = self.evaluator(self.state.params, step, self.clock.record(seconds))  # its mask:
      # the schedule position of `seconds` when time drives the schedules (train_clock)
    self.saved_step = step
    self.write_clock(step, seconds)  # The record again, with this evaluation's time.
    self.logger.scalars(step, {k: v for k, v in summary.items() if isinstance(v, float)},
                        prefix='eval/')
    tqdm.tqdm.write(f"step {step}, {seconds:.1f} s of training: test PSNR {summary['psnr']:.2f}")
    self.eval_times = [t for t in self.eval_times if t > seconds]
    self.last_eval_step = step

  def visualize(self, step):
    """Renders test view 0 into TensorBoard, the clock paused."""
    with self.clock.paused():
      begin = time.perf_counter()
      record = self.clock.record(self.clock.train_seconds())
      mask_step = train_clock.schedule_step_of(self.config, step, record)
      if self.render_chunk is None:  # one probe compile per run, not per test render
        self.render_chunk = render_utils.chunk_size(self.config, self.render_fn, self.state.params,
                                                    mask_step,
                                                    views_lib.image_rays(self.test_views, 0))
      log_test_render(self.logger, self.render_fn, self.state, self.test_views, self.render_chunk,
                      step, mask_step)
      self.logger.scalars(step, {'render_seconds': time.perf_counter() - begin}, prefix='test/')

  def check_skips(self, step):
    """Raises TrainingError when the last Config.max_consecutive_skipped_updates were skipped."""
    self.guard.check(self.state, step, self.checkpointer.latest_step, self.config.lr_init)

  def write_clock(self, step, seconds):
    """Records the training time of checkpoint `step` (process 0)."""
    if jax.process_index() == 0:
      train_clock.write_record(self.config.checkpoint_dir, step, self.clock.record(seconds))

  def save_checkpoint(self, step, seconds):
    """Checkpoints `step`, then records its training time."""
    self.check_skips(step)  # Never checkpoint a run that only skips (its state is the old one).
    # save returns once committed (it raises on non-finite values or a failed write), so the
    # clock never records a step without its checkpoint.
    self.checkpointer.save(self.state)
    self.write_clock(step, seconds)
