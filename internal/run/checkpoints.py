"""Atomic, verified, resumable checkpoints of the TrainState with orbax.

Orbax writes each checkpoint into a temporary folder and renames it when complete, so a process
killed at any moment leaves the previous checkpoint intact and `latest_step` never sees a partial
one. On top of that:
  - `save` is synchronous: it returns once the checkpoint is committed (so the caller records
    the step only after the commit), refuses a state with non-finite values, and turns a write
    failure (a full disk) into one CheckpointError line.
  - every committed checkpoint gets a manifest of its files' SHA-256 (`MANIFEST`), because
    orbax's compressed arrays carry no checksum (a flipped bit can restore silently as other
    numbers). Checkpoints without a manifest (older runs, or a kill right after the commit) are
    trusted as orbax reads them.
  - `restore_latest` tries the newest checkpoint first and falls back to older ones when one is
    damaged (manifest mismatch, unreadable, non-finite), listing what it skipped in `damaged`;
    a checkpoint of another model shape raises CheckpointMismatchError instead (older ones have
    the same shape). Top-level scalar fields that the state gained after a checkpoint was written
    (bookkeeping counters) keep their fresh values.
"""
import contextlib
import glob
import hashlib
import json
import logging
import os
import shutil

import jax
import numpy as np
import orbax.checkpoint as ocp

from internal.core import errors
from internal.core.errors import CheckpointError
from internal.core.errors import CheckpointMismatchError
from internal.core.errors import ConfigError

MANIFEST = 'freenerf_checksums.json'
DAMAGED_DIR = 'damaged_checkpoints'  # beside checkpoints/: where train.py moves damaged ones


@contextlib.contextmanager
def _quiet_orbax():
  """Silences orbax's absl log lines (its failures are raised, and reported, as one line)."""
  logger = logging.getLogger('absl')
  level = logger.level
  logger.setLevel(logging.CRITICAL)
  try:
    yield
  finally:
    logger.setLevel(level)


def _digest(path):
  sha = hashlib.sha256()
  with open(path, 'rb') as f:
    for block in iter(lambda: f.read(1 << 20), b''):
      sha.update(block)
  return sha.hexdigest()


def file_digests(step_dir):
  """{relative path: sha256} of every file of a checkpoint folder except the manifest."""
  digests = {}
  for root, _, files in os.walk(step_dir):
    for name in files:
      path = os.path.join(root, name)
      rel = os.path.relpath(path, step_dir)
      if not rel.startswith(MANIFEST):
        digests[rel] = _digest(path)
  return digests


def _writes_manifests():
  """Whether this process writes the checksum manifests: process 0 only, so that on several hosts
  sharing one checkpoint folder the manifest is written once, not raced by every host."""
  return jax.process_index() == 0


def write_manifest(step_dir):
  """Writes the checksum manifest of a committed checkpoint folder (temporary file, rename)."""
  path = os.path.join(step_dir, MANIFEST)
  tmp = f'{path}.tmp{os.getpid()}'
  with open(tmp, 'w') as f:
    json.dump({'sha256': file_digests(step_dir)}, f)
  os.replace(tmp, path)


def verify(step_dir):
  """None when the checkpoint folder matches its manifest (or has none), else what is wrong."""
  path = os.path.join(step_dir, MANIFEST)
  if not os.path.isfile(path):
    return None
  try:
    with open(path) as f:
      expected = json.load(f)['sha256']
  except (OSError, ValueError, KeyError, TypeError) as e:
    return f'{MANIFEST} is unreadable ({errors.one_line(e)})'
  for rel, digest in sorted(expected.items()):
    file = os.path.join(step_dir, rel)
    if not os.path.isfile(file):
      return f'{rel} is missing'
    if _digest(file) != digest:
      return f'{rel} does not match its checksum'
  return None


def _key_name(key):
  for attr in ('name', 'key', 'idx'):
    if hasattr(key, attr):
      return str(getattr(key, attr))
  return str(key)


def leaves_by_path(tree):
  """{'params/MLP_0/kernel': leaf} of a pytree (attribute, dict and sequence keys alike)."""
  flat = jax.tree_util.tree_flatten_with_path(tree)[0]
  return {'/'.join(_key_name(k) for k in path): leaf for path, leaf in flat}


def nonfinite_leaf(tree):
  """The path of the first leaf with a NaN or inf (floating leaves only), or None."""
  for path, leaf in leaves_by_path(tree).items():
    value = np.asarray(jax.device_get(leaf))
    if np.issubdtype(value.dtype, np.inexact) and not np.all(np.isfinite(value)):
      return path
  return None


def _describe(leaf):
  return f'{tuple(leaf.shape)} {np.dtype(leaf.dtype).name}'


def structure_differences(saved, template):
  """[(path, saved, template)] of leaves that differ in presence, shape or dtype; a top-level
  scalar the template has and the checkpoint lacks is not a difference (see the module doc)."""
  differences = []
  for path in sorted(set(saved) | set(template), key=lambda p: (not p.startswith('params'), p)):
    if path not in template:
      differences.append((path, _describe(saved[path]), 'absent'))
    elif path not in saved:
      if '/' in path or tuple(template[path].shape) != ():
        differences.append((path, 'absent', _describe(template[path])))
    elif (tuple(saved[path].shape) != tuple(template[path].shape)
          or np.dtype(saved[path].dtype) != np.dtype(template[path].dtype)):
      differences.append((path, _describe(saved[path]), _describe(template[path])))
  return differences


class Checkpointer:
  """Saves and restores TrainStates under `<checkpoint_dir>/checkpoints/<step>`.

  `read_only` (eval.py, render.py): nothing is created or deleted, and a missing checkpoints
  folder is a CheckpointError (a mistyped Config.checkpoint_dir is not made into a run).
  """

  def __init__(self, checkpoint_dir, max_to_keep=3, read_only=False):
    if isinstance(max_to_keep, bool) or not isinstance(max_to_keep, int) or max_to_keep < 1:
      raise ConfigError(f'Config.max_checkpoints = {max_to_keep!r} is not allowed; use an integer '
                        '>= 1 (0 would delete every checkpoint).')
    self.run_dir = os.path.abspath(checkpoint_dir)
    self.directory = os.path.join(self.run_dir, 'checkpoints')
    self.read_only = read_only
    self.damaged = []  # [(step, what is wrong)] skipped by the last restore_latest
    if read_only and not os.path.isdir(self.directory):
      raise CheckpointError(f'{self.directory}: no such folder; check Config.checkpoint_dir (the '
                            'folder train.py wrote) and train first if needed')
    with _quiet_orbax():  # (read_only options log warnings about the options they override)
      options = ocp.CheckpointManagerOptions(
          max_to_keep=max_to_keep, create=not read_only, read_only=read_only,
          enable_async_checkpointing=False, cleanup_tmp_directories=not read_only)
      self._manager = ocp.CheckpointManager(self.directory, options=options,
                                            item_handlers=ocp.StandardCheckpointHandler())

  def step_dir(self, step):
    return os.path.join(self.directory, str(step))

  def steps(self):
    """Steps of the complete checkpoints, ascending."""
    return sorted(self._manager.all_steps())

  def latest_step(self):
    """The newest complete checkpoint's step, or None."""
    return self._manager.latest_step()

  def save(self, state):
    """Writes `state` at its step and returns once it is committed (a no-op when that step is
    already saved). Raises CheckpointError when the state is not finite or the write fails."""
    step = int(jax.device_get(state.step))
    if step in self.steps():
      return
    bad = nonfinite_leaf(state)
    if bad is not None:
      kept = self.latest_step()
      raise CheckpointError(f'refusing to save step {step} to {self.directory}: {bad} is not '
                            f'finite (the run diverged; the newest checkpoint, '
                            f'{"none" if kept is None else f"step {kept}"}, is kept)')
    try:
      with _quiet_orbax():
        self._manager.save(step, args=ocp.args.StandardSave(state))
        self._manager.wait_until_finished()
      if step not in self._manager.all_steps():
        raise CheckpointError(f'{self.step_dir(step)} was not committed')
      if _writes_manifests():
        write_manifest(self.step_dir(step))
    except Exception as e:  # orbax and tensorstore raise many types; one line names it.
      self._remove_partial(step)
      raise self._write_error(step, e) from None

  def _remove_partial(self, step):
    """Deletes what a failed save left: its temporary folder and, if it got that far, the
    unverified step folder (a failed save is not a checkpoint; space matters on a full disk)."""
    for path in glob.glob(os.path.join(self.directory, f'{step}.orbax-checkpoint-tmp*')):
      shutil.rmtree(path, ignore_errors=True)
    if os.path.isdir(self.step_dir(step)) and not os.path.isfile(
        os.path.join(self.step_dir(step), MANIFEST)):
      shutil.rmtree(self.step_dir(step), ignore_errors=True)
    with contextlib.suppress(Exception), _quiet_orbax():
      self._manager.reload()

  def _write_error(self, step, error):
    if isinstance(error, CheckpointError):
      return error
    kept = [s for s in self.steps() if s != step]
    resume = f'step {kept[-1]}' if kept else 'the start'
    if errors.disk_full(error):
      return CheckpointError(f'{self.directory}: no space left on device while writing checkpoint '
                             f'{step}; free some space and run train.py again (it resumes from '
                             f'{resume})')
    return CheckpointError(f'{self.directory}: writing checkpoint {step} failed '
                           f'({errors.one_line(error)[:300]}); it resumes from {resume}')

  def _restore(self, step, template):
    """The checkpoint of `step` in the structure of `template` (see the module doc)."""
    with _quiet_orbax():
      metadata = self._manager.item_metadata(step)
    tree = getattr(metadata, 'tree', metadata)
    if tree is None:
      raise CheckpointError(f'{self.step_dir(step)}: no readable metadata')
    saved, wanted = leaves_by_path(tree), leaves_by_path(template)
    differences = structure_differences(saved, wanted)
    if differences:
      path, was, now = differences[0]
      raise CheckpointMismatchError(
          f'{self.step_dir(step)} holds a state of another shape than the configured model '
          f'({len(differences)} arrays differ; first {path}: saved {was}, configured {now})',
          step=step, differences=differences)
    default = jax.sharding.SingleDeviceSharding(jax.devices()[0])
    target = {path: jax.ShapeDtypeStruct(tuple(leaf.shape), leaf.dtype,
                                         sharding=getattr(wanted.get(path), 'sharding', default))
              for path, leaf in saved.items()}
    flat, treedef = jax.tree_util.tree_flatten_with_path(tree)
    target = jax.tree_util.tree_unflatten(
        treedef, [target['/'.join(_key_name(k) for k in path)] for path, _ in flat])
    with _quiet_orbax():
      restored = leaves_by_path(self._manager.restore(step, args=ocp.args.StandardRestore(target)))
    return jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(template),
                                        [restored.get(path, leaf) for path, leaf in wanted.items()])

  def restore_latest(self, template_state):
    """The newest intact checkpoint restored into the structure of `template_state`, or None
    when there is none at all.

    Damaged checkpoints are skipped (listed in `self.damaged`, newest first). Raises
    CheckpointMismatchError for a checkpoint of another structure, and CheckpointError when
    checkpoints exist but every one is damaged.
    """
    self.damaged = []
    steps = self.steps()
    for step in reversed(steps):
      problem = verify(self.step_dir(step))
      state = None
      if problem is None:
        try:
          state = self._restore(step, template_state)
        except CheckpointMismatchError:
          raise
        except Exception as e:  # orbax and tensorstore raise many types for damaged files.
          problem = f'unreadable ({errors.one_line(e)[:200]})'
      if problem is None:
        bad = nonfinite_leaf(state)
        if bad is not None:
          problem = f'{bad} is not finite'
      if problem is None:
        return state
      self.damaged.append((step, problem))
    if steps:
      raise CheckpointError(f'{self.directory}: every checkpoint is damaged (newest, step '
                            f'{self.damaged[0][0]}: {self.damaged[0][1]}); move the folder away '
                            'to train from scratch')
    return None

  def quarantine(self, step):
    """Moves a damaged checkpoint to <checkpoint_dir>/damaged_checkpoints/<step> (so the next
    saves and their clean-up never mistake it for the newest); returns the new path."""
    if self.read_only:
      raise CheckpointError(f'{self.directory} is opened read-only')
    folder = os.path.join(self.run_dir, DAMAGED_DIR)
    os.makedirs(folder, exist_ok=True)
    target, k = os.path.join(folder, str(step)), 1
    while os.path.exists(target):
      target, k = os.path.join(folder, f'{step}.{k}'), k + 1
    os.replace(self.step_dir(step), target)
    with _quiet_orbax():
      self._manager.reload()
    return target

  def close(self):
    """Waits for pending work and closes the manager; call it (or use `with`) before exiting."""
    with _quiet_orbax():
      self._manager.wait_until_finished()
      self._manager.close()

  def __enter__(self):
    return self

  def __exit__(self, *exc):
    self.close()
