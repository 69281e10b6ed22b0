"""train.py and eval.py run on generated DTU and LLFF scenes (a few steps, tiny model)."""
import json
import os

import pytest

import eval as eval_script
from internal.config import configs
from internal.core import errors
from internal.data.synthetic import scenes
from internal.data.synthetic import writers
from internal.run import training

pytestmark = pytest.mark.slow

TINY = ['Config.max_steps = 6', 'Config.batch_size = 64', 'Config.print_every = 3',
        'Config.checkpoint_every = 6', 'Config.visualize_every = 0', 'Config.compute_lpips = False',
        'Config.render_chunk_size = 512', 'MipNerfModel.num_samples = 8', 'MLP.net_depth = 2',
        'MLP.net_width = 16', 'MLP.net_width_condition = 8']


def run(gin_file, bindings):
  config = configs.load_config([os.path.join(configs.CONFIG_DIR, gin_file)], bindings + TINY)
  state = training.train(config)
  assert int(state.step) == 6
  eval_script.evaluate(config)
  with open(os.path.join(config.checkpoint_dir, 'metrics.json')) as f:
    return json.load(f)


@pytest.mark.parametrize('method', ['freenerf', 'mipnerf'])
def test_dtu_pipeline_with_object_metrics(tmp_path, method):
  root = str(tmp_path / 'dtu')
  writers.write_scene(scenes.get_scene('table'), root, 64, fmt='dtu', scan=8)
  metrics = run(f'dtu_3_{method}.gin', [
      f"Config.data_dir = '{root}/Rectified'", 'Config.dtu_scan = 8',
      f"Config.dtu_mask_dir = '{root}/idrmasks'", f"Config.checkpoint_dir = '{tmp_path}/run'",
      'Config.test_ids = (1, 2)'])
  assert metrics['run_info']['dataset_loader'] == 'dtu'
  assert metrics['options']['dtu_resize_mode'] == 'released'
  assert len(metrics['per_image']) == 2
  assert 'object_psnr' in metrics['mean'] and 'psnr' in metrics['mean']


def test_llff_pipeline(tmp_path):
  root = str(tmp_path / 'llff')
  writers.write_scene(scenes.get_scene('forward'), root, 128, fmt='llff', factors=(8,))
  metrics = run('llff_3_freenerf.gin', [f"Config.data_dir = '{root}'",
                                        f"Config.checkpoint_dir = '{tmp_path}/run'"])
  assert metrics['run_info']['dataset_loader'] == 'llff'
  assert metrics['mean']['num_images'] == 3  # ids 0, 8, 16 of 24 views


def test_pseudo_ground_truth_depth(tmp_path):
  """Scoring a run against its own saved depths gives zero error; a mismatched split is refused."""
  root = str(tmp_path / 'blender')
  writers.write_scene(scenes.get_scene('spheres'), root, 16, num_train=100, num_val=1, num_test=4)
  common = [f"Config.data_dir = '{root}'", f"Config.checkpoint_dir = '{tmp_path}/run'",
            'Config.num_test_views = 2', 'Config.synthetic_scene = None']
  run('blender_8_freenerf.gin', common + ['Config.factor = 1'])
  config = configs.load_config([os.path.join(configs.CONFIG_DIR, 'blender_8_freenerf.gin')],
                               common + TINY + ['Config.factor = 1',
                                                f"Config.pseudo_depth_dir = '{tmp_path}/run'"])
  summary = eval_script.evaluate(config)
  assert summary['pseudo_depth_mae'] == 0.0
  assert summary['depth_mae'] > 0.0
  mismatched = configs.load_config(
      [os.path.join(configs.CONFIG_DIR, 'blender_8_freenerf.gin')],
      common[:2] + TINY + ['Config.factor = 1', 'Config.num_test_views = 3',
                           'Config.synthetic_scene = None',
                           f"Config.pseudo_depth_dir = '{tmp_path}/run'"])
  with pytest.raises(errors.DatasetError, match='other test views'):
    eval_script.evaluate(mismatched)
