"""Training wall time: measured around the train step, kept per checkpoint beside the checkpoints.

`<checkpoint_dir>/train_clock.json` maps each checkpointed step to the training time that
produced it, so eval.py can state a result's cost and a resumed run keeps counting:

    {"steps": {"250": {"train_seconds": 61.2, "compile_seconds": 7.9, "eval_seconds": 3.1}}}

train_seconds excludes the first (compiling) step of each process and the periodic evaluations;
those are compile_seconds and eval_seconds (summed over resumes). The file is replaced atomically.
"""
import json
import os
import time

import jax

from internal.core import errors
from internal.core.errors import CheckpointError
from internal.core import schedules

CLOCK_FILE = 'train_clock.json'


def read_records(checkpoint_dir):
  """{step: record} of a run, {} when it has no clock file (runs trained before it existed)."""
  path = os.path.join(checkpoint_dir, CLOCK_FILE)
  if not os.path.isfile(path):
    return {}
  try:
    with open(path) as f:
      return {int(step): record for step, record in json.load(f)['steps'].items()}
  except (ValueError, KeyError, TypeError, AttributeError) as e:
    raise CheckpointError(f'{path} is not a train clock file ({e}); delete it to start the '
                          'clock from zero.') from None


def record_for(checkpoint_dir, step):
  """The clock record of `step`, or None."""
  return read_records(checkpoint_dir).get(int(step))


def write_record(checkpoint_dir, step, record):
  """Adds {step: record} to the run's clock file (write to a temporary file, then rename; call it
  only once the step's checkpoint is committed, so every record has its checkpoint)."""
  records = read_records(checkpoint_dir)
  records[int(step)] = dict(record)
  path = os.path.join(checkpoint_dir, CLOCK_FILE)
  tmp = f'{path}.tmp{os.getpid()}'
  try:
    with open(tmp, 'w') as f:
      json.dump({'steps': {str(k): records[k] for k in sorted(records)}}, f, indent=1)
    os.replace(tmp, path)
  except OSError as e:
    if os.path.exists(tmp):
      os.remove(tmp)  # A full disk must not keep half a file.
    full = 'no space left on device' if errors.disk_full(e) else errors.one_line(e)
    raise CheckpointError(f'{path}: cannot record the training time of step {step} ({full}); its '
                          'checkpoint is saved: free some space and run train.py again') from None


class WallClock:
  """Training time of a run: from the end of this process's first (compiling) step, plus what
  the resumed checkpoint had already spent, minus the time spent in `paused()` blocks.

  `sync` (a time budget or timed evaluations): every `sync_every`-th step waits for the device,
  so the time measured there is the time computed, not the time dispatched (between those steps
  the host runs ahead by the steps in flight; waiting at every step would empty a GPU's queue).
  Without it the clock waits only at the host syncs the loop makes anyway (stats, checkpoints).
  """
  now = staticmethod(time.perf_counter)

  def __init__(self, max_seconds=None, resumed=None, sync=False, sync_every=1):
    resumed = resumed or {}
    self.max_seconds = max_seconds
    self.sync = sync or max_seconds is not None
    self.sync_every = sync_every
    self._steps = 0
    self.offset = float(resumed.get('train_seconds', 0.0))
    self.compile_seconds = float(resumed.get('compile_seconds', 0.0))
    self.eval_seconds = float(resumed.get('eval_seconds', 0.0))
    self.created = self.now()
    self.start = None
    self._paused = 0.0

  def step_done(self, state, first):
    """Call after each step (`first`: this process's first, compiling, step); returns the
    training seconds so far (one clock reading per step)."""
    self._steps += 1
    if first or (self.sync and self._steps % self.sync_every == 0):
      jax.block_until_ready(state.step)
    if first:
      self.start = self.now()
      self.compile_seconds += self.start - self.created
      return self.offset
    return self.train_seconds()

  def train_seconds(self):
    """Training time so far (the offset of a resumed run included)."""
    if self.start is None:
      return self.offset
    return self.offset + self.now() - self.start - self._paused

  def expired(self, train_seconds):
    """True once Config.max_train_seconds of training are spent."""
    return self.max_seconds is not None and train_seconds >= self.max_seconds

  def record(self, train_seconds):
    """The clock file record of a step reached after `train_seconds`."""
    return {'train_seconds': train_seconds, 'compile_seconds': self.compile_seconds,
            'eval_seconds': self.eval_seconds}

  def paused(self):
    """Context manager: time inside it (an evaluation) is eval time, not training time."""
    clock = self

    class _Pause:
      def __enter__(self):
        self.begin = clock.now()

      def __exit__(self, *exc):
        spent = clock.now() - self.begin
        clock._paused += spent
        clock.eval_seconds += spent
    return _Pause()


def schedule_step_of(config, step, record):
  """The schedule position checkpoint `step` was trained at (its frequency mask is rendered with
  it): `step`, or under Config.schedule_clock = 'seconds' the position its training time
  reached (`schedules.schedule_step`; the schedules' end when `record` is None)."""
  if config.schedule_clock != 'seconds':
    return step
  if record is None:
    return config.max_steps
  return schedules.schedule_step('seconds', step, record['train_seconds'], config.max_steps,
                                 config.max_train_seconds)
