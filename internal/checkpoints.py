"""Atomic, resumable checkpoints of the TrainState with orbax.

Orbax writes each checkpoint into a temporary folder and renames it when complete, so a process
killed at any moment leaves the previous checkpoint intact and `latest_step` never sees a partial one.
"""
import os

import jax
import orbax.checkpoint as ocp


class Checkpointer:
  """Saves and restores TrainStates under `<checkpoint_dir>/checkpoints/<step>`."""

  def __init__(self, checkpoint_dir, max_to_keep=3):
    options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True)
    self.directory = os.path.join(os.path.abspath(checkpoint_dir), 'checkpoints')
    self._manager = ocp.CheckpointManager(self.directory, options=options)

  def latest_step(self):
    """The newest complete checkpoint's step, or None."""
    return self._manager.latest_step()

  def save(self, state):
    """Starts an asynchronous save of `state` at its step (device->host copy happens now)."""
    step = int(jax.device_get(state.step))
    if self._manager.latest_step() != step:
      self._manager.save(step, args=ocp.args.StandardSave(state))

  def restore_latest(self, template_state):
    """The newest checkpoint restored into the structure of `template_state`, or None."""
    step = self._manager.latest_step()
    if step is None:
      return None
    abstract = jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, template_state)
    return self._manager.restore(step, args=ocp.args.StandardRestore(abstract))

  def close(self):
    """Waits for pending saves; a process must call this (or use `with`) before exiting."""
    self._manager.wait_until_finished()
    self._manager.close()

  def __enter__(self):
    return self

  def __exit__(self, *exc):
    self.close()
