"""The training clock: what it counts (not compilation, not evaluations), its file, and resumes."""
import json
import os

import numpy as np
import pytest

from internal.core import errors
from internal.run import logging_utils
from internal.run import train_clock
from tests.helpers import tiny_runs


class FakeState:
  step = np.int32(0)


@pytest.fixture
def fake_time(monkeypatch):
  """A clock whose readings the test sets."""
  now = [100.0]
  monkeypatch.setattr(train_clock.WallClock, 'now', staticmethod(lambda: now[0]))
  return now


def test_clock_excludes_the_compiling_step_and_pauses(fake_time):
  clock = train_clock.WallClock(max_seconds=10.0)
  fake_time[0] = 107.0  # The first step (compiling) ends 7 s after the clock was made.
  assert clock.step_done(FakeState(), first=True) == 0.0
  assert clock.compile_seconds == 7.0
  fake_time[0] = 110.0
  assert clock.step_done(FakeState(), first=False) == 3.0
  with clock.paused():
    fake_time[0] = 150.0  # A 40 s evaluation.
  fake_time[0] = 152.0
  seconds = clock.step_done(FakeState(), first=False)
  assert seconds == 5.0 and clock.eval_seconds == 40.0 and not clock.expired(seconds)
  fake_time[0] = 157.0
  seconds = clock.step_done(FakeState(), first=False)
  assert seconds == 10.0 and clock.expired(seconds)
  assert clock.record(seconds) == {'train_seconds': 10.0, 'compile_seconds': 7.0,
                                   'eval_seconds': 40.0}


@pytest.mark.parametrize('max_seconds, sync_every, waits', [
    (10.0, 4, [1, 4, 8]),   # a budget: the first (compiling) step, then every 4th
    (10.0, 1, list(range(1, 10))),
    (None, 4, [1]),          # no budget, no timed evaluation: only the compiling step
])
def test_the_clock_waits_for_the_device_every_n_steps(monkeypatch, max_seconds, sync_every,
                                                      waits):
  waited, count = [], [0]
  monkeypatch.setattr(train_clock.jax, 'block_until_ready', lambda x: waited.append(count[0]))
  clock = train_clock.WallClock(max_seconds, sync_every=sync_every)
  for step in range(1, 10):
    count[0] = step
    clock.step_done(FakeState(), first=step == 1)
  assert waited == waits


def test_a_resumed_clock_continues_from_the_checkpoints_record(fake_time):
  resumed = {'train_seconds': 20.0, 'compile_seconds': 5.0, 'eval_seconds': 2.0}
  clock = train_clock.WallClock(max_seconds=21.0, resumed=resumed)
  assert clock.sync
  fake_time[0] = 104.0
  assert clock.step_done(FakeState(), first=True) == 20.0
  fake_time[0] = 105.5
  seconds = clock.step_done(FakeState(), first=False)
  assert seconds == 21.5 and clock.expired(seconds) and clock.compile_seconds == 9.0
  assert not train_clock.WallClock().expired(1e9)  # no budget, never out of time


def test_records_round_trip_and_replace_the_file_atomically(tmp_path):
  assert train_clock.read_records(str(tmp_path)) == {}
  train_clock.write_record(str(tmp_path), 250, {'train_seconds': 1.5})
  train_clock.write_record(str(tmp_path), 100, {'train_seconds': 0.5})
  train_clock.write_record(str(tmp_path), 250, {'train_seconds': 1.75})
  assert train_clock.read_records(str(tmp_path)) == {100: {'train_seconds': 0.5},
                                                     250: {'train_seconds': 1.75}}
  assert train_clock.record_for(str(tmp_path), 100) == {'train_seconds': 0.5}
  assert train_clock.record_for(str(tmp_path), 7) is None
  assert os.listdir(tmp_path) == [train_clock.CLOCK_FILE]  # no temporary file left behind


def test_a_corrupt_clock_file_names_itself(tmp_path):
  (tmp_path / train_clock.CLOCK_FILE).write_text('{"stepz": 1}')
  with pytest.raises(errors.CheckpointError, match='train_clock.json is not a train clock file'):
    train_clock.read_records(str(tmp_path))


@pytest.mark.slow
def test_training_writes_a_record_per_checkpoint_and_a_resume_keeps_counting(tmp_path):
  from internal.data.synthetic import scenes, writers
  data = str(tmp_path / 'data')
  writers.write_scene(scenes.get_scene('spheres'), data, 16, num_train=100, num_val=1,
                      num_test=2)
  common = [f"Config.data_dir = '{data}'", f"Config.checkpoint_dir = '{tmp_path}/run'",
            'Config.num_train_views = 3', 'Config.checkpoint_every = 3']
  tiny_runs.train_tiny(['blender_8_freenerf'], common + ['Config.max_steps = 3'])
  first = train_clock.read_records(f'{tmp_path}/run')
  assert sorted(first) == [3] and first[3]['compile_seconds'] > 0
  # Logged rates come from the training clock: step 1 (compiling) has none, later intervals are
  # the clock's differences.
  log_dir = f'{tmp_path}/run/train'
  seconds = logging_utils.read_scalars(log_dir, 'train/train_seconds')
  per_step = logging_utils.read_scalars(log_dir, 'train/seconds_per_step')
  assert sorted(per_step) == [2, 3] and 0 <= seconds[1] < seconds[2] < seconds[3]
  assert per_step[3] == pytest.approx(seconds[3] - seconds[2], rel=1e-5)
  assert seconds[3] == pytest.approx(first[3]['train_seconds'], rel=1e-5)
  tiny_runs.train_tiny(['blender_8_freenerf'], common + ['Config.max_steps = 6'])
  records = train_clock.read_records(f'{tmp_path}/run')
  assert sorted(records) == [3, 6]
  assert records[6]['train_seconds'] > records[3]['train_seconds']
  # Two processes compiled: the resumed one adds its compile time to the first one's.
  assert records[6]['compile_seconds'] > records[3]['compile_seconds']
  with open(f'{tmp_path}/run/{train_clock.CLOCK_FILE}') as f:
    assert set(json.load(f)['steps']) == {'3', '6'}
