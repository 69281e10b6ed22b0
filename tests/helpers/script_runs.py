"""Shared by the tests that call the scripts (train.py, eval.py, render.py) on a tiny generated
Blender scene: the scene, the command line of a tiny 4-step run on it, and the check that a script
failed with one `error: ...` line."""
import os

import pytest

from internal.data.synthetic import scenes
from internal.data.synthetic import writers

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
DEMO = os.path.join(ROOT, 'configs', 'demo.gin')
TINY = ['Config.synthetic_scene = None', 'Config.num_train_views = None',
        'Config.num_test_views = 2', 'Config.max_steps = 4', 'Config.batch_size = 32',
        'Config.checkpoint_every = 2', 'Config.print_every = 1', 'Config.visualize_every = 0',
        'Config.compute_lpips = False', 'Config.render_chunk_size = 64',
        'MipNerfModel.num_samples = 8', 'MLP.net_depth = 2', 'MLP.net_width = 16',
        'MLP.net_width_condition = 8', 'MLP.skip_layer = 2']


def write_scene(folder):
  """The 'spheres' scene at 16 x 16 pixels in Blender's layout: 4 train, 1 val, 2 test views."""
  writers.write_scene(scenes.get_scene('spheres'), folder, 16, num_train=4, num_val=1, num_test=2)


def argv(data_dir, run_dir, *bindings, gin_configs=(DEMO,), extra=()):
  """A script's arguments for the tiny run (TINY, then `bindings`, which win) of `data_dir` in
  `run_dir`, followed by the flags `extra`."""
  return (['--gin_configs', *gin_configs, '--gin_bindings', f"Config.data_dir = '{data_dir}'",
           f"Config.checkpoint_dir = '{run_dir}'", *TINY, *bindings] + list(extra))


def fails(script, args):
  """The one-line message of a script's failure (asserting status 1 and one line)."""
  with pytest.raises(SystemExit) as info:
    script.main(args)
  message = info.value.code
  assert isinstance(message, str), f'exit status {message!r}, not an error message'
  assert message.startswith('error: ') and '\n' not in message, message
  return message
