"""Stops training that only skips updates: Config.max_consecutive_skipped_updates in a row.

The train step skips an update whose gradient (or, with the numerical core's guard, whose new
parameters or optimizer state) is not finite, and keeps the old state; degenerate cameras or a
diverging learning rate make every update skip, and a run would otherwise reach max_steps on its
initial parameters and exit 0. The guard is read at the loop's host syncs (stats, checkpoints).
"""
import jax

from internal.errors import TrainingError


class SkipGuard:
  """Counts consecutive skipped updates at the loop's sync points; raises TrainingError."""

  def __init__(self, limit, step, skipped_updates):
    self.limit = limit
    self._step, self._total, self._run = int(step), int(skipped_updates), 0

  def consecutive(self, state, step):
    """Updates skipped in a row up to `step` (state: the TrainState after that step)."""
    run = getattr(state, 'consecutive_skips', None)
    total = int(jax.device_get(state.skipped_updates))
    if run is not None:  # TrainState.consecutive_skips of the numerical core: exact.
      run = int(jax.device_get(run))
    elif step == self._step:  # Checked already at this step.
      run = self._run
    else:  # Without that field: all updates since the last check skipped, or a lower bound of 0.
      new, steps = total - self._total, step - self._step
      run = self._run + new if new == steps else 0
    self._step, self._total, self._run = step, total, run
    return run

  def check(self, state, step, newest_checkpoint=lambda: None, lr_init=None):
    """Raises TrainingError once `limit` updates in a row were skipped (`newest_checkpoint`: a
    callable giving the step it names, asked only then)."""
    run = self.consecutive(state, step)
    if run >= self.limit:
      newest = newest_checkpoint()
      kept = 'none' if newest is None else f'step {newest}'
      raise TrainingError(
          f'stopped at step {step}: the last {run} updates were all skipped as non-finite '
          f'(Config.max_consecutive_skipped_updates = {self.limit}); the cameras or the learning '
          f'rate (Config.lr_init = {lr_init!r}) are likely broken; newest checkpoint: {kept}')
