"""Checkpoints: verified commits, fallback past damaged ones, refusals (non-finite, full disk)."""
import errno
import glob
import os
import shutil
import subprocess

import flax
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

import train
from internal.core import errors
from internal.run import checkpoints
from internal.run import train_clock
from internal.run import train_utils
from tests.helpers import script_runs
from tests.helpers.checkpoint_files import array_files, flip_a_bit


def state(step, width=4, scale=1.0):
  params = {'MLP_0': {'Dense_0': {'kernel': jnp.full((3, width), step * scale),
                                  'bias': jnp.arange(width, dtype=jnp.float32) + step}}}
  return train_utils.TrainState(step=jnp.asarray(step, jnp.int32), params=params,
                                opt_state=optax.scale_by_adam().init(params),
                                skipped_updates=jnp.zeros((), jnp.int32),
                                consecutive_skips=jnp.zeros((), jnp.int32))


@pytest.fixture
def run(tmp_path):
  """A run folder with checkpoints 5 and 10."""
  run_dir = str(tmp_path / 'run')
  with checkpoints.Checkpointer(run_dir) as c:
    c.save(state(5))
    c.save(state(10))
  return run_dir


def test_save_commits_with_a_manifest_and_restores(run):
  c = checkpoints.Checkpointer(run)
  assert c.steps() == [5, 10]
  assert os.path.isfile(os.path.join(c.step_dir(10), checkpoints.MANIFEST))
  assert checkpoints.verify(c.step_dir(10)) is None
  restored = c.restore_latest(state(0))
  assert int(restored.step) == 10 and c.damaged == []
  np.testing.assert_array_equal(restored.params['MLP_0']['Dense_0']['bias'], np.arange(4) + 10)
  c.save(state(10))  # the same step again: a no-op
  c.close()


def test_only_process_0_writes_the_manifest(tmp_path, monkeypatch):
  """On several hosts every process saves its shards, but one writes the checksums (a simulated
  process index: orbax itself still sees process 0 of 1)."""
  monkeypatch.setattr(checkpoints.jax, 'process_index', lambda: 1)
  assert not checkpoints._writes_manifests()  # pylint: disable=protected-access
  monkeypatch.undo()
  monkeypatch.setattr(checkpoints, '_writes_manifests', lambda: False)
  with checkpoints.Checkpointer(str(tmp_path / 'other_host')) as c:
    c.save(state(3))
    assert c.steps() == [3]
    assert not os.path.exists(os.path.join(c.step_dir(3), checkpoints.MANIFEST))
  monkeypatch.setattr(checkpoints, '_writes_manifests', lambda: True)
  with checkpoints.Checkpointer(str(tmp_path / 'process_0')) as c:
    c.save(state(3))
    assert checkpoints.verify(c.step_dir(3)) is None
    assert os.path.isfile(os.path.join(c.step_dir(3), checkpoints.MANIFEST))


@pytest.mark.parametrize('damage', ['bit_flip', 'truncated_array', 'truncated_metadata',
                                    'deleted_file'])
def test_a_damaged_latest_checkpoint_falls_back_to_the_newest_intact(run, damage):
  step_dir = os.path.join(run, 'checkpoints', '10')
  if damage == 'bit_flip':  # Restores silently as other numbers without the manifest.
    flip_a_bit(array_files(run, 10)[-1])
  elif damage == 'truncated_array':
    path = array_files(run, 10)[-1]
    os.truncate(path, os.path.getsize(path) // 2)
  elif damage == 'truncated_metadata':
    path = os.path.join(step_dir, 'default', '_METADATA')
    os.truncate(path, os.path.getsize(path) // 2)
  else:
    os.remove(os.path.join(step_dir, 'default', 'manifest.ocdbt'))
  c = checkpoints.Checkpointer(run)
  restored = c.restore_latest(state(0))
  assert int(restored.step) == 5
  assert [s for s, _ in c.damaged] == [10] and 'default/' in c.damaged[0][1]
  moved = c.quarantine(10)
  assert moved == os.path.join(run, checkpoints.DAMAGED_DIR, '10') and os.path.isdir(moved)
  assert c.steps() == [5]
  c.save(state(7))  # Saving goes on after the quarantine.
  assert c.steps() == [5, 7]
  c.close()


def test_a_checkpoint_without_manifest_that_orbax_cannot_read_is_skipped(run):
  os.remove(os.path.join(run, 'checkpoints', '10', checkpoints.MANIFEST))  # An older run's.
  path = os.path.join(run, 'checkpoints', '10', 'default', '_METADATA')
  os.truncate(path, os.path.getsize(path) // 2)
  c = checkpoints.Checkpointer(run, read_only=True)
  assert int(c.restore_latest(state(0)).step) == 5
  assert c.damaged[0][0] == 10 and 'unreadable' in c.damaged[0][1]


def test_every_checkpoint_damaged_is_an_error_not_a_fresh_start(run):
  for step in (5, 10):
    flip_a_bit(array_files(run, step)[-1])
  c = checkpoints.Checkpointer(run)
  with pytest.raises(errors.CheckpointError, match='every checkpoint is damaged'):
    c.restore_latest(state(0))
  assert c.steps() == [5, 10]  # Nothing was moved or deleted.


def test_a_non_finite_state_is_never_saved(tmp_path):
  c = checkpoints.Checkpointer(str(tmp_path / 'run'))
  c.save(state(2))
  bad = state(4, scale=np.inf)  # kernel 4 * inf
  with pytest.raises(errors.CheckpointError) as info:
    c.save(bad)
  message = str(info.value)
  assert 'refusing to save step 4' in message and 'params/MLP_0/Dense_0/kernel' in message
  assert 'step 2' in message and '\n' not in message
  assert c.steps() == [2] and sorted(os.listdir(c.directory)) == ['2']
  c.close()


def test_another_shape_is_a_mismatch_not_damage(run):
  c = checkpoints.Checkpointer(run, read_only=True)
  with pytest.raises(errors.CheckpointMismatchError) as info:
    c.restore_latest(state(0, width=8))
  assert info.value.step == 10 and c.damaged == []
  assert info.value.differences[0] == ('params/MLP_0/Dense_0/bias', '(4,) float32',
                                       '(8,) float32')


@flax.struct.dataclass
class OldState:
  """A TrainState as written before it gained the consecutive_skips counter."""
  step: jnp.ndarray
  params: dict
  opt_state: tuple
  skipped_updates: jnp.ndarray


def test_a_counter_added_later_keeps_its_fresh_value(tmp_path):
  run = str(tmp_path / 'old_run')
  written = state(10)
  with checkpoints.Checkpointer(run) as c:
    c.save(OldState(written.step, written.params, written.opt_state, written.skipped_updates))
  restored = checkpoints.Checkpointer(run, read_only=True).restore_latest(state(0))
  assert isinstance(restored, train_utils.TrainState)
  assert int(restored.step) == 10 and int(restored.consecutive_skips) == 0


def test_read_only_never_creates_a_folder(tmp_path):
  missing = str(tmp_path / 'typo')
  with pytest.raises(errors.CheckpointError, match='no such folder'):
    checkpoints.Checkpointer(missing, read_only=True)
  assert not os.path.exists(missing)


@pytest.mark.parametrize('keep', [0, -1, 2.5])
def test_max_checkpoints_below_one_is_refused(tmp_path, keep):
  with pytest.raises(errors.ConfigError, match=f'Config.max_checkpoints = {keep}'):
    checkpoints.Checkpointer(str(tmp_path / 'run'), keep)
  assert not os.path.exists(tmp_path / 'run')


def test_a_failed_write_leaves_no_partial_checkpoint(run, monkeypatch):
  c = checkpoints.Checkpointer(run)
  real_save = c._manager.save

  def full_disk(step, args):
    real_save(step, args=args)  # Writes the files, then the disk is full at the commit.
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
  monkeypatch.setattr(c._manager, 'save', full_disk)
  with pytest.raises(errors.CheckpointError) as info:
    c.save(state(15))
  assert 'no space left on device while writing checkpoint 15' in str(info.value)
  assert 'resumes from step 10' in str(info.value)
  assert sorted(os.listdir(c.directory)) == ['10', '5'] and c.steps() == [5, 10]


def _mount_tmpfs(folder, size):
  os.makedirs(folder)
  try:
    result = subprocess.run(['mount', '-t', 'tmpfs', '-o', f'size={size}', 'tmpfs', folder],
                            capture_output=True, timeout=20)
  except (OSError, subprocess.SubprocessError):
    return False
  return result.returncode == 0


MOUNT_SKIP = ('needs permission to mount a tmpfs (`mount -t tmpfs`, as root) to fill a small '
              'disk; not permitted here')


def test_a_really_full_disk_is_one_line(tmp_path):
  """On a small tmpfs (needs permission to mount; skipped otherwise) filled after a checkpoint."""
  folder = str(tmp_path / 'small')
  if not _mount_tmpfs(folder, '1m'):
    pytest.skip(MOUNT_SKIP)
  try:
    c = checkpoints.Checkpointer(os.path.join(folder, 'run'))
    c.save(state(5))
    with open(os.path.join(folder, 'filler'), 'wb', buffering=0) as f:
      with pytest.raises(OSError):
        while True:
          f.write(b'\0' * 65536)
    with pytest.raises(errors.CheckpointError) as info:
      c.save(state(10))
    message = str(info.value)
    assert 'no space left on device while writing checkpoint 10' in message, message
    assert '\n' not in message and c.steps() == [5]
    assert not glob.glob(os.path.join(c.directory, '10*'))  # the partial write was removed
    os.remove(os.path.join(folder, 'filler'))
    c.save(state(10))  # Space is back: saving works again.
    assert c.steps() == [5, 10]
    c.close()
  finally:
    subprocess.run(['umount', '-l', folder], capture_output=True, timeout=20)


@pytest.mark.slow
def test_a_full_disk_during_training_is_one_line_and_the_clock_only_records_commits(
    scene, tmp_path, monkeypatch):
  """train.py on a small tmpfs that fills up after checkpoint 2 (skipped where mounting is not
  permitted); `scene` is conftest.py's tiny Blender scene."""
  folder = str(tmp_path / 'small')
  if not _mount_tmpfs(folder, '8m'):
    pytest.skip(MOUNT_SKIP)
  try:
    real_write = train_clock.write_record

    def write_then_fill_the_disk(checkpoint_dir, step, record):
      real_write(checkpoint_dir, step, record)
      if step == 2:  # The disk fills up after checkpoint 2 and its clock record.
        with open(os.path.join(folder, 'filler'), 'wb', buffering=0) as f:
          with pytest.raises(OSError):
            while True:
              f.write(b'\0' * 65536)
    monkeypatch.setattr(train_clock, 'write_record', write_then_fill_the_disk)
    run_dir = os.path.join(folder, 'run')
    message = script_runs.fails(train, script_runs.argv(
        scene, run_dir, 'Config.max_steps = 6', 'Config.print_every = 100'))
    assert 'no space left on device while writing checkpoint 4' in message, message
    assert 'resumes from step 2' in message
    assert sorted(train_clock.read_records(run_dir)) == [2]
    assert os.listdir(os.path.join(run_dir, 'checkpoints')) == ['2']
  finally:
    subprocess.run(['umount', '-l', folder], capture_output=True, timeout=20)
