"""scripts/reproduce.py end to end on a generated DTU layout: one scan trains and evaluates, a
missing scan fails without stopping it, the tables are written, a second start skips the run."""
import json
import os

import pytest

from internal.data.synthetic import scenes
from internal.data.synthetic import writers
from tests.helpers.reproduce_runs import reproduce_main

pytestmark = pytest.mark.slow


def test_dtu_table_on_a_generated_scan(tmp_path, capsys):
  data, out = str(tmp_path / 'dtu'), str(tmp_path / 'runs')
  writers.write_scene(scenes.get_scene('table'), data, 32, fmt='dtu', scan=8)
  flags = ['--dataset', 'dtu', '--views', '3', '--methods', 'freenerf', '--data_dir', data,
           '--out', out]
  code, text, err = reproduce_main(capsys, *flags, '--scenes', '8', '21',
                                   bindings=['Config.factor = 2', 'Config.test_ids = (1, 2)'])
  assert code == 1 and 'scan21_3_freenerf' in err
  assert 'scan21_3_freenerf: FAILED in train (exit 1): error:' in text
  assert 'scan21: scan folder missing' in text
  with open(os.path.join(out, 'scan8_3_freenerf', 'metrics.json')) as f:
    metrics = json.load(f)
  assert metrics['run_info']['scene'] == 8 and metrics['run_info']['step'] == 2
  assert 'object_psnr' in metrics['mean']  # eval.py got the mask folder
  with open(os.path.join(out, 'scan8_3_freenerf', 'config.gin')) as f:
    assert 'idrmasks' not in f.read()  # only eval.py gets the masks
  with open(os.path.join(out, 'tables', 'tables.md')) as f:
    tables = f.read()
  assert '## DTU' in tables and '| freenerf | 3 | ours | 1/15 |' in tables
  status = text[text.index('run '):]
  assert 'scan8_3_freenerf   done' in status and '2/2' in status
  assert '1 done, 0 running, 0 waiting, 1 failed' in status
  # A second start skips the finished run (no training: only the skip line and the tables).
  code, text, _ = reproduce_main(capsys, *flags, '--scenes', '8',
                                 bindings=['Config.factor = 2', 'Config.test_ids = (1, 2)'])
  assert code == 0 and 'scan8_3_freenerf: done, skipped' in text and 'started' not in text
