"""Config.schedule_clock = 'seconds': the schedules follow the training time, against exact
integer references, inside the train step, and through a whole run on a fake clock."""
import fractions
import os

import jax
import numpy as np
import pytest

from internal.config import configs
from internal.core import errors
from internal.core import freq_reg
from internal.core import schedules
from internal.data.synthetic import scenes
from internal.data.synthetic import writers
from internal.geometry.rays import Batch, Rays
from internal.run import experiment
from internal.run import train_clock
from internal.run import train_settings
from internal.run import train_utils
from tests.helpers import tiny_runs


def _reference(seconds, max_steps, budget):
  """1 + floor((max_steps - 1) t / T) in exact rationals, clipped to [1, max_steps]."""
  fraction = min(max(fractions.Fraction(seconds) / fractions.Fraction(budget), 0), 1)
  return min(max_steps, 1 + int((max_steps - 1) * fraction))


@pytest.mark.parametrize('max_steps,budget', [(1, 10.0), (2, 1.0), (1500, 50.0), (43945, 3600.0)])
def test_schedule_step_matches_exact_arithmetic_from_first_to_last_update(max_steps, budget):
  times = np.concatenate([[0.0, 1e-9, budget * (1 - 1e-12), budget, budget * 7],
                          np.linspace(0, budget, 997)])
  got = [schedules.schedule_step('seconds', 1, t, max_steps, budget) for t in times]
  assert got == [_reference(t, max_steps, budget) for t in times]
  assert got[0] == 1 and got[3] == got[4] == max_steps  # the first update, the budget, past it
  assert np.all(np.diff(got[5:]) >= 0)


def test_steps_clock_is_the_update_itself_and_unknown_clocks_fail():
  assert schedules.schedule_step('steps', 17, None, 100, None) == 17
  with pytest.raises(ValueError, match='schedule clock'):
    schedules.schedule_step('hours', 1, 0.0, 100, 1.0)


def test_seconds_clock_needs_a_budget():
  config = configs.Config(data_dir='d', schedule_clock='seconds')
  with pytest.raises(errors.ConfigError, match='max_train_seconds'):
    experiment.validate(config, require_checkpoint_dir=False, require_data=False)


def test_checkpoint_mask_step_follows_its_training_time():
  config = configs.Config(schedule_clock='seconds', max_steps=1001, max_train_seconds=10.0)
  assert train_clock.schedule_step_of(config, 5, {'train_seconds': 5.0}) == 501
  assert train_clock.schedule_step_of(config, 5, None) == 1001  # unknown time: the end
  steps = configs.Config(max_steps=1001)
  assert train_clock.schedule_step_of(steps, 5, {'train_seconds': 5.0}) == 5


@pytest.mark.slow
def test_the_step_reads_its_schedules_at_the_given_position():
  config = configs.load_config([os.path.join(configs.CONFIG_DIR, 'blender_8_freenerf.gin')],
                               tiny_runs.TINY + ['Config.max_steps = 1000',
                                                 "Config.data_dir = 'unused'"])
  model = experiment.build_model(config)
  rng = np.random.default_rng(0)
  origins = np.tile(np.float32([[0, 0, 4]]), (32, 1))
  directions = rng.normal(size=(32, 3)).astype(np.float32) * 0.1 + np.float32([0, 0, -1])
  directions /= np.linalg.norm(directions, axis=-1, keepdims=True)
  ones = np.ones((32, 1), np.float32)
  rays = Rays(origins=origins, directions=directions, viewdirs=directions, radii=ones * 1e-3,
              near=ones * 2, far=ones * 6, lossmult=ones)
  batch = Batch(rays=rays, rgb=rng.uniform(size=(32, 3)).astype(np.float32))
  state = train_utils.create_train_state(model, config, jax.tree_util.tree_map(lambda a: a[:4],
                                                                               rays))
  step = jax.jit(train_utils.make_train_step(model, config))
  by_step_state, by_step = step(state, batch)
  by_time_state, by_time = step(state, batch, None, np.int32(800))
  assert int(by_step_state.step) == int(by_time_state.step) == 1  # one update either way
  assert int(by_step['schedule_step']) == 1 and int(by_time['schedule_step']) == 800
  settings = train_settings.TrainSettings.from_config(config)
  assert float(by_time['learning_rate']) == pytest.approx(
      float(schedules.learning_rate_at(800, settings.lr)))
  assert float(by_time['freq_reg_front']) == pytest.approx(
      float(freq_reg.frequency_front(800, settings.masks)))
  assert float(by_time['point_mask_mean']) > float(by_step['point_mask_mean'])  # more visible


class FakeClock:
  """time.perf_counter for the train clock: every reading advances 0.25 s."""

  def __init__(self):
    self.t = 0.0

  def __call__(self):
    self.t += 0.25
    return self.t


@pytest.mark.slow
def test_a_run_on_the_clock_ends_at_the_budget_with_every_schedule_finished(tmp_path,
                                                                            monkeypatch):
  root = str(tmp_path / 'spheres')
  writers.write_scene(scenes.get_scene('spheres'), root, 16, num_train=100, num_val=1, num_test=2)
  monkeypatch.setattr(train_clock.WallClock, 'now', staticmethod(FakeClock()))
  state, config, log = tiny_runs.train_tiny(
      ['blender_8_freenerf'],
      [f"Config.data_dir = '{root}'", f"Config.checkpoint_dir = '{tmp_path}/run'",
       'Config.num_train_views = 3', "Config.schedule_clock = 'seconds'",
       'Config.max_train_seconds = 3.0', 'Config.max_steps = 400', 'Config.checkpoint_every = 4'])
  positions = log['schedule_step']
  rates = log['learning_rate']
  final = int(state.step)
  # The budget, not max_steps, ends the run; 400 schedule steps pass in about a dozen updates.
  assert 4 <= final < 40
  assert positions[1] == 1  # the first update reads the start of every schedule
  assert list(positions.values()) == sorted(positions.values())
  assert positions[final] > 0.8 * 400  # the last update reads (close to) the schedules' end
  for step in (1, final):  # the learning rate of the position, not of the update's own step
    lr = schedules.learning_rate_at(positions[step],
                                    train_settings.TrainSettings.from_config(config).lr)
    assert rates[step] == pytest.approx(float(lr))
  record = train_clock.record_for(config.checkpoint_dir, final)
  assert record['train_seconds'] >= 3.0
  # A second call has nothing left to train: the budget is spent.
  again = tiny_runs.train_tiny(
      ['blender_8_freenerf'],
      [f"Config.data_dir = '{root}'", f"Config.checkpoint_dir = '{tmp_path}/run'",
       'Config.num_train_views = 3', "Config.schedule_clock = 'seconds'",
       'Config.max_train_seconds = 3.0', 'Config.max_steps = 400',
       'Config.checkpoint_every = 4'])[0]
  assert int(again.step) == final
