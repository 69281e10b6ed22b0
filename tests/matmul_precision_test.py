"""Config.matmul_precision: checked up front, and the train step traced in its context carries it
into every float32 matrix product (the CPU computes full float32 whatever it says)."""
import dataclasses
import re

import jax
import pytest

from internal.config import configs
from internal.core import models
from internal.run import experiment
from internal.run import train_utils
from tests.helpers import train_states


def _dot_precisions(config):
  """The precision attributes of the dot products of the tiny train step traced in the
  experiment's matmul-precision context."""
  model = models.MipNerfModel(num_samples=4, mlp=models.MLP(net_depth=2, net_width=16,
                                                              net_width_condition=8))
  batch = train_states.sphere_batch(n=8)
  state = train_utils.create_train_state(model, config, batch.rays)
  with experiment.matmul_precision(config):
    text = jax.jit(train_utils.make_train_step(model, config)).lower(state, batch).as_text()
  return set(re.findall(r'dot_general.*?precision = \[(\w+), \w+\]', text))


@pytest.mark.slow
@pytest.mark.parametrize('setting, hlo', [('default', 'DEFAULT'), ('highest', 'HIGHEST')])
def test_the_train_step_is_traced_with_the_configs_precision(setting, hlo):
  config = configs.load_config([], ['Config.max_steps = 10', f"Config.matmul_precision = '{setting}'"])
  assert _dot_precisions(config) == {hlo}
  assert jax.config.jax_default_matmul_precision == 'highest'  # conftest's pin is back


def test_an_unknown_precision_is_one_clear_error():
  config = dataclasses.replace(configs.Config(), data_dir='x', checkpoint_dir='y',
                               matmul_precision='tf32')
  with pytest.raises(configs.ConfigError, match=r"Config.matmul_precision = 'tf32'.*'highest'"):
    experiment.validate(config)


def test_the_paper_configs_keep_the_releases_precision():
  """The release ran float32 matmuls at the backend's default (TF32 on its A40s)."""
  config = configs.load_config([f'{configs.CONFIG_DIR}/dtu_3_freenerf.gin'], [])
  assert config.matmul_precision == 'default'
