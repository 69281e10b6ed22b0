"""Tests of internal/config/configs.py: gin files and bindings, and the errors for bad configurations."""
import gin
import jax.numpy as jnp
import numpy as np
import pytest

from internal.config import configs
from internal.core import models


@pytest.fixture(autouse=True)
def _clean_gin():
  gin.clear_config()
  yield
  gin.clear_config()


def test_defaults_without_any_config():
  config = configs.load_config()
  assert config.max_steps == 44000 and config.freq_reg_mode == 'paper'
  assert config.grad_max_val == 0.1 and config.grad_max_norm == 0.1
  assert config.occ_reg_range == 10 and config.occ_reg_mult == 0.01


def test_gin_file_and_bindings_load(tmp_path):
  path = tmp_path / 'tiny.gin'
  path.write_text('\n'.join([
      'Config.max_steps = 123',
      "Config.freq_reg_mode = 'release_jax'",
      'Config.freq_reg_end_ratio = 0.5',
      'Config.train_ids = (25, 22, 28)',
      'MipNerfModel.num_samples = 16',
      'MLP.net_width = 32',
      'MLP.activation = @jax.nn.softplus',
  ]) + '\n')
  config = configs.load_config([str(path)], ['Config.batch_size = 64', 'Config.max_steps = 77'])
  assert config.max_steps == 77  # bindings come after the files
  assert config.freq_reg_mode == 'release_jax'
  assert config.freq_reg_end_ratio == 0.5
  assert tuple(config.train_ids) == (25, 22, 28)
  assert config.batch_size == 64
  model = models.MipNerfModel()
  assert model.num_samples == 16
  mlp = models.MLP()
  assert mlp.net_width == 32
  x = jnp.float32([-2.0, 0.0, 3.0])  # gin wraps the external configurable: compare values
  np.testing.assert_allclose(np.asarray(mlp.activation(x)), np.log1p(np.exp([-2.0, 0.0, 3.0])),
                             rtol=1e-6)


def test_two_files_later_wins(tmp_path):
  a, b = tmp_path / 'a.gin', tmp_path / 'b.gin'
  a.write_text('Config.max_steps = 1\nConfig.seed = 5\n')
  b.write_text('Config.max_steps = 2\n')
  config = configs.load_config([str(a), str(b)])
  assert config.max_steps == 2 and config.seed == 5


def test_loading_again_clears_previous_bindings(tmp_path):
  configs.load_config([], ['Config.max_steps = 9'])
  assert configs.load_config().max_steps == 44000


def test_unknown_configurable_raises_config_error(tmp_path):
  path = tmp_path / 'bad.gin'
  path.write_text('NotAThing.value = 3\n')
  with pytest.raises(configs.ConfigError, match='NotAThing'):
    configs.load_config([str(path)])
  with pytest.raises(configs.ConfigError, match='AlsoNotAThing'):
    configs.load_config([], ['AlsoNotAThing.x = 1'])


def test_misspelled_parameter_raises_config_error(tmp_path):
  path = tmp_path / 'typo.gin'
  path.write_text('Config.max_stepz = 3\n')
  with pytest.raises(configs.ConfigError, match='max_stepz'):
    configs.load_config([str(path)])
  with pytest.raises(configs.ConfigError, match='num_sampels'):
    configs.load_config([], ['MipNerfModel.num_sampels = 3'])


def test_missing_file_raises_config_error_naming_it(tmp_path):
  missing = tmp_path / 'nope' / 'missing.gin'
  with pytest.raises(configs.ConfigError, match='missing.gin'):
    configs.load_config([str(missing)])


def test_syntax_error_raises_config_error(tmp_path):
  path = tmp_path / 'syntax.gin'
  path.write_text('Config.max_steps = = 3\n')
  with pytest.raises(configs.ConfigError):
    configs.load_config([str(path)])


def test_config_error_is_a_value_error():
  assert issubclass(configs.ConfigError, ValueError)
