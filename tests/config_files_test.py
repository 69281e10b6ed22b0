"""Every shipped gin file parses, and the paper settings land where REFERENCE.md says."""
import glob
import os

import pytest

from internal import configs
from internal import experiment

CONFIG_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), 'configs')
GIN_FILES = sorted(glob.glob(os.path.join(CONFIG_DIR, '*.gin')))


@pytest.mark.parametrize('path', GIN_FILES, ids=os.path.basename)
def test_every_gin_file_parses(path):
  config = configs.load_config([path])
  assert config.batch_size > 0 and config.max_steps > 0


@pytest.mark.parametrize('views,steps,ratio', [(3, 43945, 0.9), (6, 87891, 0.7), (9, 131836, 0.5)])
def test_dtu_paper_settings(views, steps, ratio):
  config = configs.load_config([os.path.join(CONFIG_DIR, f'dtu_{views}_freenerf.gin')])
  assert (config.num_train_views, config.max_steps, config.freq_reg_end_ratio) == (
      views, steps, ratio)
  assert config.max_steps == round(500 * views * 300 * 400 / 4096)  # 500 epochs
  assert config.occ_reg_range == 10 and config.occ_wb_prior and config.occ_wb_range == 15
  assert config.freq_reg_mode == 'release_jax' and config.dtu_resize_mode == 'released'
  assert config.lpips_input_range == 'released' and config.factor == 4
  assert experiment.build_model().ray_shape == 'cone'


@pytest.mark.parametrize('views,ratio', [(3, 0.9), (6, 0.7), (9, 0.5)])
def test_llff_paper_settings(views, ratio):
  config = configs.load_config([os.path.join(CONFIG_DIR, f'llff_{views}_freenerf.gin')])
  assert config.max_steps == round(500 * views * 378 * 504 / 4096)
  assert config.freq_reg_end_ratio == ratio and config.occ_reg_range == 20
  assert not config.occ_wb_prior and config.factor == 8
  assert experiment.build_model().ray_shape == 'cylinder'


def test_mipnerf_configs_turn_both_regularizers_off():
  for name in ('dtu_3_mipnerf', 'llff_3_mipnerf', 'blender_8_mipnerf'):
    config = configs.load_config([os.path.join(CONFIG_DIR, f'{name}.gin')])
    assert not config.freq_reg and config.occ_reg_mult == 0.0, name


def test_corrected_include_switches_the_release_behaviours():
  files = [os.path.join(CONFIG_DIR, n) for n in ('dtu_3_freenerf.gin', 'corrected.gin')]
  config = configs.load_config(files)
  assert config.freq_reg_mode == 'paper' and config.dtu_resize_mode == 'area'
  assert config.lpips_input_range == 'standard'
