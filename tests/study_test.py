"""The accuracy-vs-time study (internal/experiments/study, scripts/study.py) in quick mode: trains, scores at
fixed training times, writes points.csv and the report, and skips finished runs when started
again."""
import csv
import dataclasses
import json
import os

import numpy as np
import pytest

from internal.experiments import run_status
from internal.experiments.study import plan
from internal.experiments.study import report_data
from internal.experiments.study import run as study_run
from scripts import study as study_script


@pytest.fixture(scope='module')
def quick_study(tmp_path_factory):
  out = str(tmp_path_factory.mktemp('study'))
  rows = study_run.study(out, 'quick', report_dir=os.path.join(out, 'report'))
  return out, rows


@pytest.mark.slow
def test_every_run_is_scored_at_its_training_times(quick_study):
  out, rows = quick_study
  with open(os.path.join(out, 'points.csv')) as f:
    points = list(csv.DictReader(f))
  assert len(points) == len(rows) == len(plan.quick_grid()) * len(plan.QUICK_SCALE.eval_fractions)
  assert tuple(points[0]) == study_run.COLUMNS
  budget = plan.QUICK_SCALE.budget_seconds
  for run in plan.quick_grid():
    mine = [p for p in points if p['run'] == run.name]
    seconds = [float(p['train_seconds']) for p in mine]
    steps = [int(p['step']) for p in mine]
    assert [int(p['final']) for p in mine] == [0] * (len(mine) - 1) + [1]
    assert seconds == sorted(seconds) and steps == sorted(steps) and steps[0] >= 1
    # Each evaluation happens once the clock passes its time (one step late at most), and
    # training stops at the budget or at max_steps (planned from the pilot to end there).
    for fraction, value in zip(plan.QUICK_SCALE.eval_fractions[:-1], seconds):
      assert value >= fraction * budget
    assert seconds[-1] <= budget + 1.0
    for p in mine:
      for key in ('psnr', 'ssim', 'depth_mae', 'near_weight', 'floater_fraction',
                  'compile_seconds', 'ms_per_step', 'render_seconds_per_image'):
        assert np.isfinite(float(p[key])), (run.name, key, p[key])
      assert 0 <= float(p['near_weight']) <= 1 and 0 <= float(p['floater_fraction']) <= 1
      assert p['scene_kind'] == run.kind and p['method'] == run.knobs.method
  # eval.py's metrics.json carries the cost of the checkpoint it scored.
  run_dir = os.path.join(out, 'runs', 'dtu_3v_mipnerf')
  with open(os.path.join(run_dir, 'metrics.json')) as f:
    mean = json.load(f)['mean']
  assert mean['train_steps'] == mean['step'] and mean['train_seconds'] > 0
  assert mean['render_seconds'] > 0 and mean['compile_seconds'] > 0


@pytest.mark.slow
def test_the_report_is_written(quick_study):
  out, _ = quick_study
  report = os.path.join(out, 'report')
  assert os.path.getsize(os.path.join(report, 'quality_vs_time.png')) > 5000
  results = open(os.path.join(report, 'results.md')).read()
  assert 'num_samples 8 instead of 4' in results  # the quick grid's one knob
  assert '## Baselines' in results and '| dtu | 3 | mip-NeRF |' in results


@pytest.mark.slow
def test_a_finished_study_is_not_trained_again(quick_study, monkeypatch):
  out, rows = quick_study
  def fail(config):
    raise AssertionError(f'{config.checkpoint_dir} trained again')
  monkeypatch.setattr(study_run.training, 'train', fail)
  assert study_run.study(out, 'quick') == rows
  progress = json.load(open(os.path.join(out, 'progress.json')))
  assert progress['runs_done'] == progress['runs_total'] == len(plan.quick_grid())


@pytest.mark.slow
def test_the_baselines_part_reuses_finished_runs_and_keeps_every_row(quick_study, monkeypatch,
                                                                      capsys):
  """--only baselines trains nothing that has finished, prints the baselines table with object
  metrics, and points.csv keeps the runs of the other parts (with the grid's parts)."""
  out, rows = quick_study
  def fail(config):
    raise AssertionError(f'{config.checkpoint_dir} trained again')
  monkeypatch.setattr(study_run.training, 'train', fail)
  rows_json = os.path.join(out, 'runs', 'dtu_3v_mipnerf', 'rows.json')
  with open(rows_json) as f:
    saved = json.load(f)
  with open(rows_json, 'w') as f:  # As written before the run joined part 'baselines'.
    json.dump([dict(r, parts='views') for r in saved], f)
  study_script.main(['--out', out, '--quick', '--only', 'baselines'])
  table = capsys.readouterr().out
  assert '## Baselines' in table and '| dtu | 3 | mip-NeRF |' in table
  with open(os.path.join(out, 'points.csv')) as f:
    points = list(csv.DictReader(f))
  assert len(points) == len(rows)
  mine = [p for p in points if p['run'] == 'dtu_3v_mipnerf']
  assert {p['parts'] for p in mine} == {'views;baselines'}
  assert all(np.isfinite(float(p['object_psnr'])) for p in mine)
  assert all(p['object_psnr'] == '' for p in points if p['scene_kind'] != 'dtu')


def test_the_default_grid_covers_every_part_once_per_setting():
  grid = plan.default_grid()
  names = [run.name for run in grid]
  assert len(names) == len(set(names))
  parts = {part for run in grid for part in run.parts}
  long_parts = {part for run in plan.long_grid() for part in run.parts}
  assert not parts & long_parts and parts | long_parts == set(plan.PARTS)
  base = {run.name: run for run in grid}['dtu_3v_freenerf']
  assert base.knobs == plan.Knobs()
  assert {'views', 'samples', 'seeds', 'baselines'} <= set(base.parts)
  # The baselines are runs of other parts too: they train once.
  baselines = [run for run in grid if 'baselines' in run.parts]
  assert sorted(r.knobs.method for r in baselines) == sorted(plan.BASELINE_METHODS)
  assert all(r.kind == 'dtu' and r.views == 3 and len(r.parts) > 1 for r in baselines)
  views = [run for run in grid if 'views' in run.parts]
  assert sorted({(r.kind, r.views, r.knobs.method) for r in views}) == sorted(
      (k, v, m) for k in plan.SCENE_KINDS for v in plan.VIEW_COUNTS
      for m in ('freenerf', 'mipnerf'))


def test_the_reports_defaults_are_the_drivers_base_run():
  knobs = dataclasses.asdict(plan.Knobs())
  for key, value in report_data.DEFAULTS.items():
    if key != 'num_views':
      assert knobs[key] == value, key
  assert report_data.DEFAULTS['num_views'] == 3


@pytest.mark.slow
def test_every_run_config_parses():
  folders = {kind: f'/data/{kind}' for kind in plan.SCENE_KINDS}
  for run in plan.default_grid():
    config = plan.run_config(run, plan.Scale(), folders, '/tmp/x', 1000)
    assert config.batch_size == run.knobs.batch_size
    assert (config.freq_reg and config.freq_reg_mode == run.knobs.mask_mode) == (
        run.knobs.method == 'freenerf')
    assert config.method_name in (None, 'mipnerf', 'regnerf')


def test_status_names_the_run_in_progress_and_the_time_to_go(tmp_path):
  out = str(tmp_path)
  assert study_run.progress_text(out) == f'{out}: no study has started there.'
  path = os.path.join(out, 'progress.json')
  run_status.write_json(path, {'runs_done': 0, 'runs_total': 6, 'last_run': None,
                               'current_run': 'dtu_3v_mipnerf_base', 'elapsed_seconds': 30.0})
  assert study_run.progress_text(out) == (
      f'{out}: 0/6 runs done, now training dtu_3v_mipnerf_base, 0.5 min so far.')
  run_status.write_json(path, {'runs_done': 2, 'runs_total': 6, 'last_run': 'b',
                               'current_run': 'c', 'elapsed_seconds': 1200.0})
  assert study_run.progress_text(out) == (
      f'{out}: 2/6 runs done (last: b), now training c, 20.0 min so far, about 40 min to go.')
  # A later start (say --only other parts) counts its own runs against its own time.
  run_status.write_json(path, {'runs_done': 1, 'runs_total': 3, 'last_run': 'd',
                               'current_run': 'e', 'elapsed_seconds': 7200.0,
                               'invocation_seconds': 1080.0})
  assert study_run.progress_text(out).endswith('120.0 min so far, about 36 min to go.')
