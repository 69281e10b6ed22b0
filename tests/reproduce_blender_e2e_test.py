"""scripts/reproduce.py end to end on a generated Blender scene: the 8-view table's FreeNeRF run,
the status of a run interrupted after training, and its resumption straight to eval.py (train.py
is skipped when the last step's checkpoint exists)."""
import os
import shutil

import pytest

from internal.data.synthetic import scenes
from internal.data.synthetic import writers
from internal.experiments import run_status
from tests.helpers.reproduce_runs import reproduce_main

pytestmark = pytest.mark.slow

BINDINGS = ['Config.num_test_views = 2', 'Config.factor = 1']


def test_blender_run_and_resume_after_an_interruption(tmp_path, capsys):
  data, out = str(tmp_path / 'blender'), str(tmp_path / 'runs')
  writers.write_scene(scenes.get_scene('spheres'), os.path.join(data, 'spheres'), 16,
                      num_train=100, num_val=1, num_test=4)
  flags = ['--dataset', 'blender', '--methods', 'freenerf', '--scenes', 'spheres', '--data_dir',
           data, '--out', out]
  code, text, err = reproduce_main(capsys, *flags, bindings=BINDINGS)
  assert code == 0, text + err
  run_dir = os.path.join(out, 'spheres_8_freenerf')
  assert 'spheres_8_freenerf: done, test PSNR' in text
  # As if interrupted between train.py and eval.py: the checkpoint is there, the results not.
  for name in ('metrics.json', 'metrics.csv', run_status.DONE):
    os.remove(os.path.join(run_dir, name))
  shutil.rmtree(os.path.join(run_dir, 'eval_step_2'))
  code, text, _ = reproduce_main(capsys, *flags, '--status', bindings=BINDINGS)
  assert 'spheres_8_freenerf  waiting' in text and '2/2' in text
  assert 'interrupted; resumes from its checkpoint' in text
  code, text, err = reproduce_main(capsys, *flags, bindings=BINDINGS)
  assert code == 0, text + err
  with open(os.path.join(run_dir, run_status.LOG)) as f:
    log = f.read()
  assert log.count('train.py --gin_configs') == 1 and log.count('eval.py --gin_configs') == 2
  assert '# train.py skipped: the checkpoint of step 2 is the last' in log
  assert os.path.isfile(os.path.join(run_dir, 'metrics.json'))
  with open(os.path.join(out, 'tables', 'tables.md')) as f:
    assert '## Blender' in f.read()
