"""The ablation configs: what each binds, and a short run of the distortion-loss and
windowed-cosine ablations (stacked on FreeNeRF) whose extra terms reach the logs."""
import os

import numpy as np
import pytest

from internal.config import configs
from internal.data.synthetic import scenes
from internal.data.synthetic import writers
from internal.run import experiment
from tests.helpers import tiny_runs


def _load(*names, bindings=()):
  return configs.load_config([os.path.join(configs.CONFIG_DIR, f'{n}.gin') for n in names],
                             list(bindings))


def test_ablations_gin_binds_nothing():
  assert _load('ablations') == configs.Config()
  base = _load('dtu_3_freenerf')
  assert _load('dtu_3_freenerf', 'ablations') == base


def test_fixed_mask_ablation_is_mipnerf_with_a_fixed_mask():
  config = _load('dtu_3_freenerf', 'ablation_fixed_mask')
  assert config.freq_reg and config.freq_reg_mode == 'fixed'
  assert config.freq_reg_fixed_ratio == 0.1 and config.occ_reg_mult == 0.0
  swept = _load('dtu_3_freenerf', 'ablation_fixed_mask',
                bindings=['Config.freq_reg_fixed_ratio = 0.7'])
  assert swept.freq_reg_fixed_ratio == 0.7


@pytest.mark.parametrize('binding,field,value', [
    ('Config.freq_reg_end_ratio = 0.3', 'freq_reg_end_ratio', 0.3),
    ('Config.occ_reg_range = 5', 'occ_reg_range', 5),
    ('Config.occ_reg_mult = 0.0', 'occ_reg_mult', 0.0),
    ("Config.freq_reg_mode = 'paper'", 'freq_reg_mode', 'paper'),
])
def test_sweep_bindings_apply_on_top_of_a_method(binding, field, value):
  assert getattr(_load('dtu_3_freenerf', bindings=[binding]), field) == value


def test_append_identity_ablation_changes_the_encoding():
  _load('dtu_3_freenerf', bindings=['MipNerfModel.append_identity = False'])
  model = experiment.build_model()
  assert len(model.point_band_ids()) == 96 and np.all(model.point_band_ids() >= 0)
  _load('dtu_3_freenerf')
  assert len(experiment.build_model().point_band_ids()) == 99


@pytest.mark.slow
def test_distortion_and_windowed_cosine_ablations_train(tmp_path):
  root = str(tmp_path / 'spheres')
  writers.write_scene(scenes.get_scene('spheres'), root, 16, num_train=100, num_val=1, num_test=2)
  state, config, log = tiny_runs.train_tiny(
      ['blender_8_freenerf', 'ablation_distortion', 'ablation_windowed_cosine'],
      [f"Config.data_dir = '{root}'", f"Config.checkpoint_dir = '{tmp_path}/run'",
       'Config.num_train_views = 3'])
  assert config.distortion_mult == 0.01 and config.freq_reg_mode == 'windowed_cosine'
  assert int(state.step) == 6 and int(state.skipped_updates) == 0
  log.assert_finite(('loss', 'loss_distortion', 'loss_distortion_weighted', 'loss_occ',
                     'point_mask_mean', 'psnr_level1'))
  for step, value in log['loss_distortion'].items():
    assert value > 0
    assert log['loss_distortion_weighted'][step] == pytest.approx(0.01 * value, rel=1e-5)
    assert log['loss'][step] == pytest.approx(
        log['loss_color'][step] + log['loss_occ_weighted'][step] + 0.01 * value, rel=1e-5)
  # T_reg = 0.9 * 6 = 5: the cosine-windowed mask opens gradually, then is all ones
  means = log['point_mask_mean']
  assert means[1] < means[3] < means[4] < 1.0 and means[5] == means[6] == 1.0
