"""Stops training that only skips updates: Config.max_consecutive_skipped_updates in a row.

The train step skips an update whose gradient, new parameters or optimizer state are not finite,
keeps the old state and counts the skips in a row (TrainState.consecutive_skips); degenerate
cameras or a diverging learning rate make every update skip, and a run would otherwise reach
max_steps on its initial parameters and exit 0. The guard is read at the loop's host syncs (stats,
checkpoints).
"""
import jax

from internal.core.errors import TrainingError


class SkipGuard:
  """Reads the consecutive skipped updates at the loop's sync points; raises TrainingError."""

  def __init__(self, limit):
    self.limit = limit

  @staticmethod
  def consecutive(state):
    """Updates skipped in a row up to the state's step (TrainState.consecutive_skips)."""
    return int(jax.device_get(state.consecutive_skips))

  def check(self, state, step, newest_checkpoint=lambda: None, lr_init=None):
    """Raises TrainingError once `limit` updates in a row were skipped (`newest_checkpoint`: a
    callable giving the step it names, asked only then)."""
    run = self.consecutive(state)
    if run >= self.limit:
      newest = newest_checkpoint()
      kept = 'none' if newest is None else f'step {newest}'
      raise TrainingError(
          f'stopped at step {step}: the last {run} updates were all skipped as non-finite '
          f'(Config.max_consecutive_skipped_updates = {self.limit}); the cameras or the learning '
          f'rate (Config.lr_init = {lr_init!r}) are likely broken; newest checkpoint: {kept}')
