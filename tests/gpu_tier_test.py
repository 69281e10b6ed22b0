"""The prepared GPU tier (benchmarks/gpu_tier.py): it refuses a machine without a GPU, runs in
commands of at most --budget_s seconds that each go on where the last stopped (step times cached
per group, the study stopped by SIGTERM at the budget and resumed), and its tiny smoke mode writes
step times and the long tier's report of the three methods."""
import json
import os
import signal
import threading
import time
import types

import jax
import pytest

from benchmarks import gpu_tier
from benchmarks import paper_costs
from internal.experiments import run_status
from internal.experiments.study import plan
from internal.experiments.study import run as study_run
from internal.run import training

# Three paper configs whose steps differ (paper_costs.plan: three signatures).
CONFIGS = ['dtu_3_freenerf', 'dtu_3_regnerf', 'llff_3_freenerf']
MEASURE_S = 100.0  # What one faked measurement takes on the faked clock.


def test_it_refuses_a_machine_without_a_gpu(tmp_path, capsys, monkeypatch):
  """The device list is faked, so on a GPU box this test does not start the 10-minute tier."""
  cpu = types.SimpleNamespace(platform='cpu', device_kind='cpu')
  monkeypatch.setattr(jax, 'devices', lambda *args, **kwargs: [cpu])
  assert gpu_tier.main(['--out', str(tmp_path / 'g')]) == 2
  err = capsys.readouterr().err
  assert err.count('\n') == 1 and 'no GPU here' in err and '--allow_cpu' in err
  assert not os.path.exists(tmp_path / 'g')


def test_its_grid_is_the_long_tiers_dtu_methods_at_the_budget():
  scale, grid = gpu_tier.scale_and_grid(10, tiny=False)
  assert scale.budget_seconds == 600 and scale.res == plan.LONG_SCALE.res
  assert [(r.kind, r.knobs.method, r.knobs.seed) for r in grid] == [
      ('dtu', 'mipnerf', 0), ('dtu', 'freenerf', 0), ('dtu', 'regnerf', 0)]
  assert len(scale.eval_fractions) >= 6


@pytest.fixture
def faked(monkeypatch):
  """Measurements that take MEASURE_S on a faked clock (recorded as (config, steps, timeout))
  and a study that only records its calls; the clock is real unless `fake_clock` is called."""
  record = types.SimpleNamespace(children=[], studies=[], now=[1000.0])

  def fake_child(name, steps, extra_bindings=(), timeout=None):
    record.children.append((name, steps, timeout))
    record.now[0] += MEASURE_S
    return {'config': name, 'step_s': 0.25, 'mlp_tflop_per_step': 1.0}

  def fake_clock():
    monkeypatch.setattr(gpu_tier, '_clock', lambda: record.now[0])
  record.fake_clock = fake_clock
  monkeypatch.setattr(paper_costs, '_child', fake_child)
  monkeypatch.setattr(study_run, 'study', lambda out, *args, **kwargs: record.studies.append(out))
  return record


def test_the_configs_have_three_step_signatures():
  assert len({sig for _, _, sig in paper_costs.plan(CONFIGS)}) == 3


def test_step_times_are_cached_per_group_and_measured_within_the_budget(tmp_path, faked, capsys):
  faked.fake_clock()
  out = str(tmp_path / 'g')
  argv = ['--out', out, '--allow_cpu', '--configs', *CONFIGS, '--steps', '1', '--margin_s', '0']
  table = os.path.join(out, 'step_times.json')
  # 250 s cover two measurements; the third would start with 50 s left, less than the 100 s one
  # took: the command stops before it, with the study not started.
  assert gpu_tier.main(argv + ['--budget_s', '250']) == 3
  assert faked.children == [('dtu_3_freenerf', 1, 250), ('dtu_3_regnerf', 1, 150)]
  assert not os.path.exists(table) and faked.studies == []
  assert sorted(os.listdir(os.path.join(out, 'step_times'))) == ['dtu_3_freenerf.json',
                                                                 'dtu_3_regnerf.json']
  err = capsys.readouterr().err
  assert err.count('\n') == 1 and err.startswith('stopped at the budget')
  assert 'step times of 2/3 groups (2 measured now, 0 cached)' in err
  assert 'the study not started' in err and 'run the same command again' in err
  # The cached measurements' 100 s count: 90 s do not start the third.
  faked.children.clear()
  assert gpu_tier.main(argv + ['--budget_s', '90']) == 3
  assert faked.children == []
  assert 'cannot cover measuring llff_3_freenerf' in capsys.readouterr().err
  # The next call measures only the third, writes the table of all three and runs the study.
  assert gpu_tier.main(argv + ['--budget_s', '250']) == 0
  assert faked.children == [('llff_3_freenerf', 1, 250)] and faked.studies == [out]
  with open(table) as f:
    rows = json.load(f)['rows']
  assert [(r['config'], r['step_s']) for r in rows] == [(c, 0.25) for c in CONFIGS]
  assert os.path.isfile(os.path.join(out, 'step_times.md'))
  # A third call measures nothing.
  faked.children.clear()
  assert gpu_tier.main(argv + ['--budget_s', '250']) == 0
  assert faked.children == [] and faked.studies == [out, out]
  # Other timed steps are another measurement: measured again (two fit in the budget).
  argv[argv.index('--steps') + 1] = '2'
  assert gpu_tier.main(argv + ['--budget_s', '250']) == 3
  assert faked.children == [('dtu_3_freenerf', 2, 250), ('dtu_3_regnerf', 2, 150)]
  with open(os.path.join(out, 'step_times', 'dtu_3_freenerf.json')) as f:
    entry = json.load(f)
  assert entry['steps'] == 2 and entry['extra_bindings'] == [] and entry['seconds'] == MEASURE_S


def test_other_extra_bindings_are_measured_again(tmp_path, faked):
  faked.fake_clock()
  out = str(tmp_path / 'g')
  assert gpu_tier.main(['--out', out, '--allow_cpu', '--configs', 'dtu_3_freenerf', '--steps',
                        '1']) == 0
  # --tiny: dtu_3_freenerf at 1 step too, with TINY_BINDINGS.
  assert gpu_tier.main(['--out', out, '--allow_cpu', '--tiny']) == 0
  assert [c[:2] for c in faked.children] == [('dtu_3_freenerf', 1), ('dtu_3_freenerf', 1)]
  with open(os.path.join(out, 'step_times', 'dtu_3_freenerf.json')) as f:
    assert json.load(f)['extra_bindings'] == list(gpu_tier.TINY_BINDINGS)


def test_a_spent_budget_stops_before_measuring_anything(tmp_path, faked, capsys):
  before = signal.getsignal(signal.SIGTERM)
  assert gpu_tier.main(['--out', str(tmp_path / 'g'), '--allow_cpu', '--budget_s', '0']) == 3
  assert faked.children == [] and faked.studies == []
  err = capsys.readouterr().err
  assert err.count('\n') == 1
  assert err.startswith('stopped at the budget (--budget_s 0 less --margin_s 30)')
  assert 'nothing started' in err and 'run the same command again' in err
  assert signal.getsignal(signal.SIGTERM) is before


@pytest.mark.parametrize('external', [False, True])
def test_the_deadlines_sigterm_stops_the_study_cleanly(tmp_path, faked, capsys, monkeypatch,
                                                       external):
  """The study sleeps until a SIGTERM interrupts it: the armed deadline's (1 s after the start)
  or one from outside (a scheduler's), sent by the study itself."""
  interrupted = []

  def sleeping_study(out, *args, **kwargs):
    run_status.write_json(os.path.join(out, 'progress.json'), {
        'runs_done': 1, 'runs_total': 3, 'current_run': 'dtu_freenerf'})
    try:
      if external:
        os.kill(os.getpid(), signal.SIGTERM)
      time.sleep(20)
    except BaseException:
      interrupted.append(True)
      raise
  monkeypatch.setattr(study_run, 'study', sleeping_study)
  before = signal.getsignal(signal.SIGTERM)
  began = time.monotonic()
  budget = ['--budget_s', '600'] if external else ['--budget_s', '2', '--margin_s', '1']
  assert gpu_tier.main(['--out', str(tmp_path / 'g'), '--allow_cpu', '--configs', 'dtu_3_freenerf',
                        *budget]) == 3
  assert interrupted and time.monotonic() - began < 10
  assert signal.getsignal(signal.SIGTERM) is before
  err = capsys.readouterr().err
  assert err.count('\n') == 1 and 'SIGTERM' in err and 'run the same command again' in err
  assert 'step times of 1/1 groups (1 measured now, 0 cached)' in err
  assert 'the study: 1/3 runs done (dtu_freenerf goes on from its last checkpoint)' in err
  assert err.startswith('stopped by a signal' if external else 'stopped at the budget')


@pytest.mark.slow
def test_the_tiny_smoke_check_stops_at_a_sigterm_and_goes_on(tmp_path, monkeypatch, capsys):
  """Call 1 gets a SIGTERM (a real timer, as a scheduler's) 0.5 s into the training loop of its
  first run (after the pilot: a SIGTERM then is the checkpoint-and-stop path): status 3. Call 2
  measures nothing again, resumes that run from its checkpoint and writes the report."""
  out = str(tmp_path / 'g')
  argv = ['--out', out, '--tiny', '--allow_cpu']
  children, timers = [], []
  real_child = paper_costs._child  # pylint: disable=protected-access
  real_run_steps = training.run_steps

  def counted_child(*args, **kwargs):
    children.append(args[0])
    return real_child(*args, **kwargs)

  def run_steps_then_sigterm(loop, *args, **kwargs):
    if not timers and os.path.join(out, 'runs') in loop.config.checkpoint_dir:
      timers.append(threading.Timer(0.5, os.kill, (os.getpid(), signal.SIGTERM)))
      timers[0].daemon = True
      timers[0].start()
    return real_run_steps(loop, *args, **kwargs)
  monkeypatch.setattr(paper_costs, '_child', counted_child)
  monkeypatch.setattr(training, 'run_steps', run_steps_then_sigterm)
  try:
    assert gpu_tier.main(argv) == 3
  finally:
    for timer in timers:
      timer.cancel()
  assert children == ['dtu_3_freenerf'] and os.path.isfile(os.path.join(out, 'step_times.md'))
  assert not os.path.exists(os.path.join(out, 'report', 'results.md'))
  stopped = [line for line in capsys.readouterr().err.splitlines() if line.startswith('stopped')]
  assert len(stopped) == 1, stopped
  assert stopped[0].startswith('stopped by a signal: SIGTERM at step '), stopped
  assert 'step times of 1/1 groups' in stopped[0] and 'the study: 0/3 runs done' in stopped[0]
  monkeypatch.setattr(training, 'run_steps', real_run_steps)
  assert gpu_tier.main(argv) == 0
  assert children == ['dtu_3_freenerf']  # Cached: not measured again.
  assert 'Resuming from step ' in capsys.readouterr().out
  table = open(os.path.join(out, 'step_times.md')).read()
  assert '| dtu_3_freenerf |' in table and 'cpu' in open(os.path.join(out, 'machine.txt')).read()
  report = open(os.path.join(out, 'report', 'results.md')).read()
  for method in ('mip-NeRF', 'FreeNeRF', 'RegNeRF'):
    assert f'| dtu | {method} | 1 |' in report
  assert os.path.isfile(os.path.join(out, 'report', 'long_tier.png'))
