"""Runs that must not be lost or silently ruined: a damaged latest checkpoint, a diverging
learning rate, and evaluating on purpose with --force (tiny runs, in-process). The full disk
during training is in checkpoints_test.py. `scene` and `trained` (4 steps, checkpoints 2 and 4)
are conftest.py's fixtures."""
import json
import os
import shutil

import pytest

import eval as eval_script
import render
import train
from internal.run import checkpoints
from internal.run import train_clock
from tests.helpers.checkpoint_files import array_files, flip_a_bit
from tests.helpers.script_runs import argv, fails

pytestmark = pytest.mark.slow


@pytest.fixture
def damaged(trained, tmp_path):
  """A copy of the run whose newest checkpoint (4) has a flipped bit in an array file."""
  run_dir = str(tmp_path / 'run')
  shutil.copytree(trained, run_dir)
  flip_a_bit(array_files(run_dir, 4)[-1])
  return run_dir


def warnings(err):
  lines = [line for line in err.splitlines() if line.startswith('warning: ')]
  assert 'Traceback' not in err and len(lines) == 1, err
  return lines[0]


def test_train_moves_a_damaged_checkpoint_aside_and_resumes_from_the_intact_one(
    scene, damaged, capsys):
  train.main(argv(scene, damaged, 'Config.max_steps = 6'))
  out, err = capsys.readouterr()
  line = warnings(err)
  assert f"checkpoint {os.path.join(damaged, 'checkpoints', '4')} is damaged" in line
  assert 'does not match its checksum' in line and 'using step 2 instead' in line
  assert os.path.join(damaged, checkpoints.DAMAGED_DIR, '4') in line
  assert 'Resuming from step 2' in out
  assert sorted(os.listdir(os.path.join(damaged, 'checkpoints'))) == ['2', '4', '6']
  assert sorted(train_clock.read_records(damaged)) == [2, 4, 6]


def test_eval_and_render_read_the_newest_intact_checkpoint_and_change_nothing(
    scene, damaged, capsys):
  eval_script.main(argv(scene, damaged))
  assert 'using step 2 instead' in warnings(capsys.readouterr().err)
  with open(os.path.join(damaged, 'metrics.json')) as f:
    assert json.load(f)['mean']['step'] == 2
  meta = os.path.join(damaged, 'checkpoints', '4', '_CHECKPOINT_METADATA')
  os.truncate(meta, os.path.getsize(meta) // 2)  # now truncated metadata too
  render.main(argv(scene, damaged, extra=['--path', 'test', '--factor', '4']))
  assert 'using step 2 instead' in warnings(capsys.readouterr().err)
  assert os.path.isdir(os.path.join(damaged, 'render_step_2', 'test_factor4'))
  assert sorted(os.listdir(os.path.join(damaged, 'checkpoints'))) == ['2', '4']  # read-only


def test_a_diverging_learning_rate_stops_training_without_a_checkpoint(scene, tmp_path, caplog):
  run_dir = str(tmp_path / 'run')
  message = fails(train, argv(scene, run_dir, 'Config.lr_init = 1e30', 'Config.max_steps = 20',
                              'Config.checkpoint_every = 100',
                              'Config.max_consecutive_skipped_updates = 3'))
  assert 'the last 3 updates were all skipped' in message and '1e+30' in message, message
  assert not caplog.records  # NaN losses are logged without a warning line each
  assert 'newest checkpoint: none' in message
  assert not os.listdir(os.path.join(run_dir, 'checkpoints'))
  assert not os.path.exists(os.path.join(run_dir, 'train_clock.json'))


def test_without_the_skip_guard_a_non_finite_state_is_never_saved(scene, tmp_path):
  run_dir = str(tmp_path / 'run')
  message = fails(train, argv(scene, run_dir, 'Config.lr_init = 1e30',
                              'Config.skip_nonfinite_updates = False'))
  assert 'refusing to save step 2' in message and 'is not finite' in message, message
  assert not os.listdir(os.path.join(run_dir, 'checkpoints'))


def test_force_evaluates_a_run_on_other_data(scene, trained, tmp_path):
  run_dir, other = str(tmp_path / 'run'), str(tmp_path / 'other_scene')
  shutil.copytree(trained, run_dir)
  shutil.copytree(scene, other)
  assert 'pass --force' in fails(eval_script, argv(other, run_dir))
  eval_script.main(argv(other, run_dir, extra=['--force']))
  with open(os.path.join(run_dir, 'metrics.json')) as f:
    assert json.load(f)['run_info']['scene'] == 'other_scene'
