"""The banner train.py prints and its projected training time."""
import types

import numpy as np

from internal.config import configs
from internal.run import banner


def test_banner_names_data_views_method_schedule_devices_and_output():
  config = configs.Config(dataset_loader='dtu', data_dir='/data/dtu/Rectified', dtu_scan=8,
                          num_train_views=3, max_steps=1500, batch_size=512,
                          checkpoint_dir='runs/x', method_name=None, freq_reg=True)
  views = types.SimpleNamespace(ids=np.array([25, 22, 28]), w=200, h=150)
  lines = banner.run_banner(config, views, 4, 0)
  text = '\n'.join(lines)
  assert 'dataset dtu, scene 8 (/data/dtu/Rectified)' in text
  assert 'train views: 3 (ids 25, 22, 28), 200 x 150 pixels' in text
  assert 'method freenerf: 1500 steps, batch 512 rays on 4 device(s)' in text
  assert lines[-1] == 'output: runs/x'
  assert 'resuming at step 700' in '\n'.join(banner.run_banner(config, views, 1, 700))


def test_projection_counts_the_steps_left():
  assert banner.projection(0.5, 100, 7300) == (
      '0.500 s per step measured: about 1h 00m of training for the 7200 steps left '
      '(evaluations not included)')
  assert 'about 45s' in banner.projection(1.5, 0, 30)
  assert 'about 2m 05s' in banner.projection(1.0, 5, 130)
  assert 'for the 0 steps left' in banner.projection(1.0, 50, 40)
