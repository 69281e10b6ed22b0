"""internal/experiments/tables.py and scripts/make_tables.py: golden Markdown from real eval outputs, DTU scene
bookkeeping."""
import csv
import json
import os
import shutil

import pytest

from internal.experiments import tables
from scripts import make_tables

FIXTURES = os.path.join(os.path.dirname(os.path.abspath(__file__)), 'fixtures', 'tables')


def test_tables_from_real_eval_runs_match_the_golden_file(tmp_path, capsys):
  """Five tiny train.py + eval.py runs (regenerate.sh); the 6-view cell lacks one scene."""
  runs = tmp_path / 'runs'
  shutil.copytree(os.path.join(FIXTURES, 'runs'), runs)
  # An eval_step_N copy (no config.gin beside it) is not a second run.
  shutil.copytree(runs / 'spheres_freenerf_3', runs / 'spheres_freenerf_3' / 'eval_step_40')
  os.remove(runs / 'spheres_freenerf_3' / 'eval_step_40' / 'config.gin')
  make_tables.main([str(runs), '--out', str(tmp_path / 'out')])
  with open(os.path.join(FIXTURES, 'expected_tables.md')) as f:
    expected = f.read()
  assert (tmp_path / 'out' / 'tables.md').read_text() == expected
  assert 'blender freenerf 6 views: 1/2 scenes; missing shiny' in capsys.readouterr().out
  with open(tmp_path / 'out' / 'tables.csv') as f:
    rows = list(csv.DictReader(f))
  assert [(r['method'], r['views'], r['scenes_found']) for r in rows] == [
      ('freenerf', '3', '2'), ('freenerf', '6', '1'), ('mipnerf', '3', '2')]
  assert {r['lpips_input_range'] for r in rows} == {'standard'}


def write_run(root, name, scene, views, method='freenerf', psnr=20.0, step=100,
              input_range='released', **extra):
  """An eval-format run folder (metrics.json with run_info, config.gin) for DTU."""
  folder = root / name
  folder.mkdir(parents=True)
  mean = dict(psnr=psnr, ssim=0.8, lpips=0.3, average=0.1, object_psnr=psnr + 1, object_ssim=0.9,
              object_lpips=0.2, object_average=0.05, **extra)
  metrics = {'run_info': {'dataset_loader': 'dtu', 'method': method, 'num_train_views': views,
                          'scene': scene, 'step': step},
             'options': {'lpips_input_range': input_range, 'ssim_window': 'uniform',
                         'dtu_resize_mode': 'area'},
             'mean': mean, 'per_image': []}
  (folder / 'metrics.json').write_text(json.dumps(metrics))
  (folder / 'config.gin').write_text("Config.dataset_loader = 'dtu'\n")


def test_dtu_cells_count_scans_and_list_the_missing_ones(tmp_path, capsys):
  runs = tmp_path / 'runs'
  write_run(runs, 'a', 'scan8', 3, psnr=20.0)
  write_run(runs, 'b', '21', 3, psnr=22.0)  # a bare scan number counts as scan21
  write_run(runs, 'old', 'scan8', 3, psnr=5.0, step=50)  # superseded by the later step
  (runs / 'no_info').mkdir()
  (runs / 'no_info' / 'metrics.json').write_text(json.dumps({'mean': {}, 'per_image': []}))
  (runs / 'no_info' / 'config.gin').write_text('')
  make_tables.main([str(runs), '--out', str(tmp_path / 'out')])
  out = capsys.readouterr().out
  assert 'skipped' in out and 'no_info' in out
  assert 'duplicate run' in out
  assert 'dtu freenerf 3 views: 2/15 scenes; missing scan30 scan31' in out
  assert 'dtu mipnerf 9 views: 0/15 scenes' in out  # paper rows make every cell appear
  text = (tmp_path / 'out' / 'tables.md').read_text()
  assert 'lpips_input_range = released' in text and 'dtu_resize_mode = area' in text
  assert '| freenerf | 3 | ours | 2/15 | 22.00 | 0.900 | 0.200 | 0.050 | 21.00 |' in text
  paper_row = '| freenerf | 3 | paper | – | 19.92 | – | 0.182 | 0.098 | – | – | 0.318 | 0.146 |'
  assert paper_row in text
  assert '| mipnerf | 3 | paper | – | – | 131.97 |' not in text  # depth: MAE, RMSE, paper
  assert '| mipnerf | 3 | paper | – | – | – | 131.97 |' in text
  assert '- freenerf, 3 views: scan21' not in text
  assert '- freenerf, 3 views: scan30, scan31, scan34' in text


def test_mixed_options_are_never_averaged_together(tmp_path):
  runs = tmp_path / 'runs'
  write_run(runs, 'a', 'scan8', 3, psnr=20.0, input_range='released')
  write_run(runs, 'b', 'scan8', 3, psnr=30.0, input_range='standard')
  cells = tables.build_cells(tables.find_runs(str(runs)), tables.load_paper_numbers())
  found = sorted((c.options[0], c.values['psnr']) for c in cells if c.scenes)
  assert found == [('released', 20.0), ('standard', 30.0)]
  text = tables.markdown(cells, tables.load_paper_numbers())
  assert '| freenerf | 3 | ours (lpips_input_range = released, ssim_window = uniform' in text


def test_a_folder_without_runs_exits_with_a_message(tmp_path):
  with pytest.raises(SystemExit, match='no run folders'):
    make_tables.main([str(tmp_path)])
