"""Gradient accumulation: the same update as averaging the slices' gradients, at less memory."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from benchmarks.common import random_batch
from internal import configs
from internal import freq_reg
from internal import losses
from internal import models
from internal import train_utils

pytestmark = pytest.mark.slow


def setup(micro, rays=64, samples=8):
  config = configs.load_config([], ['Config.max_steps = 100', 'Config.lr_delay_steps = 0',
                                    f'Config.grad_accum_steps = {micro}'])
  model = models.MipNerfModel(num_samples=samples, mlp=models.MLP(net_depth=2, net_width=32,
                                                                  net_width_condition=16))
  batch = random_batch(rays, seed=2)
  state = train_utils.create_train_state(model, config,
                                         jax.tree_util.tree_map(lambda x: x[:4], batch.rays))
  return config, model, batch, state


def test_accumulated_gradient_is_the_mean_of_the_slices_gradients():
  """Reference: jax.grad of the same loss on each strided slice with its folded key, averaged."""
  micro = 4
  config, model, batch, state = setup(micro)
  _, stats = jax.jit(train_utils.make_train_step(model, config))(state, batch)
  key = jax.random.fold_in(jax.random.key(config.seed + 1), 1)
  pm, vm = freq_reg.frequency_masks(config, model, 1)

  def slice_loss(params, part, index):
    outs = model.apply({'params': params}, jax.random.fold_in(key, index), part.rays, True,
                       config.white_background, pm, vm)
    mses = [losses.color_loss(o['rgb'], part.rgb, part.rays.lossmult) for o in outs]
    occ = losses.occlusion_loss(outs[-1]['density'], outs[-1]['sample_rgb'],
                                config.occ_reg_range)
    return config.coarse_loss_mult * mses[0] + mses[1] + config.occ_reg_mult * occ
  grads = []
  for index in range(micro):
    part = jax.tree_util.tree_map(lambda x, i=index: x[i::micro], batch)
    grads.append(jax.grad(slice_loss)(state.params, part, index))
  mean = jax.tree_util.tree_map(lambda *g: sum(g) / micro, *grads)
  np.testing.assert_allclose(stats['grad_norm_raw'], float(train_utils._tree_norm(mean)), rtol=1e-5)


def test_accumulation_lowers_peak_memory():
  temps = []
  for micro in (1, 4):
    config, model, batch, state = setup(micro, rays=1024, samples=16)
    compiled = jax.jit(train_utils.make_train_step(model, config)).lower(state, batch).compile()
    temps.append(compiled.memory_analysis().temp_size_in_bytes)
  assert temps[1] < 0.5 * temps[0], temps


def test_a_batch_that_does_not_split_is_a_clear_error():
  config, model, batch, state = setup(3)
  try:
    jax.jit(train_utils.make_train_step(model, config))(state, batch)
  except ValueError as e:
    assert 'Config.grad_accum_steps = 3 does not divide the batch of 64 rays' in str(e)
  else:
    raise AssertionError('expected a ValueError')
