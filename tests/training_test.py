"""Tests of internal/run/training.py: a run's checkpointer, logger and progress bar close however the
run ends (finished, failed mid-run, stopped by a signal), and the loop's small pieces."""
import contextlib
import json
import os
import signal
import subprocess
import sys

import pytest
import tqdm

from internal.config import configs
from internal.core import errors
from internal.core import parallel
from internal.run import checkpoints
from internal.run import logging_utils
from internal.run import stop_signals
from internal.run import training
from tests.helpers import script_runs

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

def tiny_config(scene, run_dir):
  """The tiny run of script_runs on conftest's `scene` (module-scoped), as a Config."""
  return configs.load_config([script_runs.DEMO], [f"Config.data_dir = '{scene}'",
                                                  f"Config.checkpoint_dir = '{run_dir}'",
                                                  *script_runs.TINY])


@pytest.fixture
def closed(monkeypatch):
  """The writers closed so far, by kind: 'checkpointer', 'logger' and 'bar' (the train bar)."""
  names = []

  def record(cls, name, counts=lambda obj: True):
    original = cls.close

    def close(self, *args, **kwargs):
      if counts(self):
        names.append(name)
      return original(self, *args, **kwargs)
    monkeypatch.setattr(cls, 'close', close)
  record(checkpoints.Checkpointer, 'checkpointer')
  record(logging_utils.SummaryLogger, 'logger')
  record(tqdm.tqdm, 'bar', lambda bar: bar.desc == 'train' and not bar.disable)
  return names


def fail_at_step(monkeypatch, failing_step):
  """The jitted train step raises RuntimeError when it is called for `failing_step`."""
  jit = parallel.jit_train_step

  def failing_jit(step_fn, mesh, num_extra_args=0):
    jitted = jit(step_fn, mesh, num_extra_args)

    def step(state, batch, *extra):
      if int(state.step) + 1 == failing_step:
        raise RuntimeError(f'the device failed at step {failing_step}')
      return jitted(state, batch, *extra)
    return step
  monkeypatch.setattr(parallel, 'jit_train_step', failing_jit)


def signal_after_defer(monkeypatch):
  """A SIGTERM arrives as the loop starts (StopSignals.defer): the loop stops after step 1."""
  defer = stop_signals.StopSignals.defer

  def defer_then_signal(self):
    defer(self)
    self.signum = signal.SIGTERM
  monkeypatch.setattr(stop_signals.StopSignals, 'defer', defer_then_signal)


@pytest.mark.slow
def test_a_finished_run_closes_its_writers(scene, tmp_path, closed):
  state = training.train(tiny_config(scene, tmp_path / 'run'))
  assert int(state.step) == 4
  assert sorted(closed) == ['bar', 'checkpointer', 'logger']


@pytest.mark.slow
def test_a_run_that_fails_mid_run_closes_its_writers(scene, tmp_path, closed, monkeypatch):
  fail_at_step(monkeypatch, 3)
  with pytest.raises(RuntimeError, match='failed at step 3') as info:
    training.train(tiny_config(scene, tmp_path / 'run'))
  # `info` holds the failed frames, so nothing was closed by garbage collection.
  assert info.traceback and sorted(closed) == ['bar', 'checkpointer', 'logger']
  assert sorted(os.listdir(tmp_path / 'run' / 'checkpoints')) == ['2']


@pytest.mark.slow
def test_a_stopped_run_checkpoints_and_closes_its_writers(scene, tmp_path, closed, monkeypatch):
  signal_after_defer(monkeypatch)
  with pytest.raises(errors.Interrupted, match='SIGTERM at step 1') as info:
    training.train(tiny_config(scene, tmp_path / 'run'))
  assert info.value.signum == signal.SIGTERM
  assert sorted(closed) == ['bar', 'checkpointer', 'logger']
  assert os.listdir(tmp_path / 'run' / 'checkpoints') == ['1']


def test_closing_keeps_the_error_that_is_propagating():
  def close():
    raise OSError('no space left on device')
  with pytest.raises(RuntimeError, match='the step failed'):
    with contextlib.ExitStack() as stack:
      training.closing(stack, close)
      raise RuntimeError('the step failed')
  with pytest.raises(OSError, match='no space'):  # alone, the close's own failure is raised
    with contextlib.ExitStack() as stack:
      training.closing(stack, close)


@pytest.mark.slow
def test_the_test_renders_are_split_over_every_device():
  """On 4 simulated devices the training's test-render function shards each chunk over all of
  them (it used to compute every chunk on one device while the others waited)."""
  env = dict(os.environ, PYTHONPATH=ROOT, JAX_PLATFORMS='cpu',
             XLA_FLAGS='--xla_force_host_platform_device_count=4')
  result = subprocess.run([sys.executable, '-m', 'tests.helpers.render_sharding_run'], cwd=ROOT,
                          env=env, capture_output=True, text=True, timeout=300)
  assert result.returncode == 0, result.stderr[-3000:]
  assert json.loads(result.stdout.strip().splitlines()[-1]) == {'devices': 4, 'rgb_devices': 4}


def test_timed_evaluations_are_those_still_ahead():
  config = configs.Config(eval_at_train_seconds=(30.0, 10.0, 20.0))
  assert training.timed_evaluations(config, 0.0) == [10.0, 20.0, 30.0]
  assert training.timed_evaluations(config, 20.0) == [30.0]
  assert training.timed_evaluations(configs.Config(), 0.0) == []
