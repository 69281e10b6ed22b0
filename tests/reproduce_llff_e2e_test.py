"""scripts/reproduce.py end to end on a generated LLFF scene under its own name, on "GPU" 0 of
--gpus 1 (CUDA_VISIBLE_DEVICES reaches train.py and eval.py), then --status from the saved plan.
(Two runs at once are tested with stand-in commands in reproduce_test.py.)"""
import os

import pytest

from internal.data.synthetic import scenes
from internal.data.synthetic import writers
from scripts import reproduce
from tests.helpers.reproduce_runs import reproduce_main

pytestmark = pytest.mark.slow


def test_llff_run_with_a_gpu_slot_and_status(tmp_path, capsys):
  data, out = str(tmp_path / 'llff'), str(tmp_path / 'runs')
  writers.write_scene(scenes.get_scene('forward'), os.path.join(data, 'forward'), 64, fmt='llff',
                      num_views=16, factors=(4,))
  code, text, err = reproduce_main(capsys, '--dataset', 'llff', '--views', '3', '--methods',
                                   'mipnerf', '--scenes', 'forward', '--data_dir', data, '--out',
                                   out, '--gpus', '1', bindings=['Config.factor = 4'])
  assert code == 0, text + err
  assert 'forward_3_mipnerf: started on GPU 0' in text
  assert 'forward_3_mipnerf: done, test PSNR' in text
  with open(os.path.join(out, 'forward_3_mipnerf', 'reproduce.log')) as f:
    commands = [line for line in f if line.startswith('$ ')]
  assert [c.split()[1] for c in commands] == ['CUDA_VISIBLE_DEVICES=0'] * 2
  with open(os.path.join(out, 'tables', 'tables.md')) as f:
    tables = f.read()
  assert '## LLFF' in tables and '| mipnerf | 3 | ours | 1/8 |' in tables
  assert reproduce.main(['--out', out, '--status']) == 0
  status = capsys.readouterr().out
  assert '1 runs: 1 done, 0 running, 0 waiting, 0 failed' in status
  assert 'forward_3_mipnerf  done' in status and '(test)' in status
