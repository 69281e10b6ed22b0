"""Gradient accumulation: the mean of the slices' gradients, leaf by leaf, the update that mean
gives, and less memory."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from internal.config import configs
from internal.core import freq_reg
from internal.core import losses
from internal.core import models
from internal.core import schedules
from internal.run import train_settings
from internal.run import train_utils
from tests.helpers import train_states



def _toy_grad_fn(params, batch):
  """(index, part) -> (grads, stats) of the mean squared error of a linear map on `part`."""
  def loss(p, part):
    pred = part['x'] @ p['w'] + p['b']
    return jnp.mean((pred - part['y'])**2)

  def grad_fn(index, part):
    stats = {'loss': loss(params, part), 'first_ray': part['id'][0], 'index': index * 1.0}
    return jax.grad(loss)(params, part), stats
  return grad_fn


def test_accumulation_is_the_full_batch_mean_leaf_by_leaf():
  """With a mean loss over rays, the mean of the slices' gradients is the full batch's gradient:
  a sum over slices (4 x too large) or a slice twice fails here, leaf by leaf."""
  rng = np.random.default_rng(0)
  params = {'w': jnp.asarray(rng.normal(size=(3, 2)), jnp.float32),
            'b': jnp.asarray(rng.normal(size=(2,)), jnp.float32)}
  batch = {'x': jnp.asarray(rng.normal(size=(16, 3)), jnp.float32),
           'y': jnp.asarray(rng.normal(size=(16, 2)), jnp.float32),
           'id': jnp.arange(16.0)}
  grad_fn = _toy_grad_fn(params, batch)
  full_grads, full_stats = grad_fn(0, batch)
  grads, stats = jax.jit(lambda b: train_utils.accumulate_gradients(grad_fn, b, 4))(batch)
  for name in ('w', 'b'):
    np.testing.assert_allclose(grads[name], full_grads[name], rtol=1e-6, atol=1e-7)
  np.testing.assert_allclose(stats['loss'], full_stats['loss'], rtol=1e-6)
  # Slice j holds rays j, j + 4, ... and is called with index j: means (0+1+2+3) / 4 = 1.5.
  assert float(stats['first_ray']) == 1.5 and float(stats['index']) == 1.5
  one_grads, _ = train_utils.accumulate_gradients(grad_fn, batch, 1)
  np.testing.assert_array_equal(one_grads['w'], full_grads['w'])


def setup(micro, rays=64, samples=8):
  config = configs.load_config([], ['Config.max_steps = 100', 'Config.lr_delay_steps = 0',
                                    f'Config.grad_accum_steps = {micro}'])
  model = models.MipNerfModel(num_samples=samples, mlp=models.MLP(net_depth=2, net_width=32,
                                                                  net_width_condition=16))
  batch = train_states.sphere_batch(seed=2, n=rays)
  state = train_utils.create_train_state(model, config,
                                         jax.tree_util.tree_map(lambda x: x[:4], batch.rays))
  return config, model, batch, state


@pytest.mark.slow
def test_accumulated_gradient_is_the_mean_of_the_slices_gradients():
  """Reference: jax.grad of the same loss on each strided slice with its folded key, averaged;
  the step's updated parameters equal the clipped Adam update of that mean, leaf by leaf."""
  micro = 4
  config, model, batch, state = setup(micro)
  new_state, stats = jax.jit(train_utils.make_train_step(model, config))(state, batch)
  key = jax.random.fold_in(jax.random.key(config.seed + 1), 1)
  settings = train_settings.TrainSettings.from_config(config)
  pm, vm = freq_reg.frequency_masks(1, *models.point_and_view_band_ids(model), settings.masks)

  def slice_loss(params, part, index):
    outs = model.apply({'params': params}, jax.random.fold_in(key, index), part.rays, True,
                       config.white_background, pm, vm)
    mses = [losses.color_loss(o['rgb'], part.rgb, part.rays.lossmult) for o in outs]
    occ = losses.occlusion_loss(outs[-1]['density'], outs[-1]['sample_rgb'],
                                config.occ_reg_range)
    return config.coarse_loss_mult * mses[0] + mses[1] + config.occ_reg_mult * occ
  slice_grad = jax.jit(jax.grad(slice_loss), static_argnums=(2,))
  grads = []
  for index in range(micro):
    part = jax.tree_util.tree_map(lambda x, i=index: x[i::micro], batch)
    grads.append(slice_grad(state.params, part, index))
  mean = jax.tree_util.tree_map(lambda *g: sum(g) / micro, *grads)
  norm = float(jnp.sqrt(sum(jnp.sum(g**2) for g in jax.tree_util.tree_leaves(mean))))
  np.testing.assert_allclose(stats['grad_norm_raw'], norm, rtol=1e-5)
  expected, _ = train_utils.apply_update(state, 1, 1, mean, train_utils.make_optimizer(settings),
                                         settings)
  got_leaves = jax.tree_util.tree_leaves_with_path(new_state.params)
  want_leaves = jax.tree_util.tree_leaves(expected.params)
  assert len(got_leaves) == len(want_leaves) > 4
  lr = float(schedules.learning_rate_at(1, settings.lr))
  for (path, got), want, before in zip(got_leaves, want_leaves,
                                       jax.tree_util.tree_leaves(state.params)):
    # Adam's first step moves each entry by about lr; 1e-4 of that is float32 noise in the mean.
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-4 * lr, err_msg=str(path))
    assert np.any(np.asarray(got) != np.asarray(before)), path


@pytest.mark.slow
def test_accumulation_lowers_peak_memory():
  temps = []
  for micro in (1, 4):
    config, model, batch, state = setup(micro, rays=1024, samples=16)
    compiled = jax.jit(train_utils.make_train_step(model, config)).lower(state, batch).compile()
    temps.append(compiled.memory_analysis().temp_size_in_bytes)
  assert temps[1] < 0.5 * temps[0], temps


def test_a_batch_that_does_not_split_is_a_clear_error():
  batch = {'x': jnp.zeros((64, 3))}
  with pytest.raises(ValueError, match='Config.grad_accum_steps = 3 does not divide the batch of '
                     '64 rays'):
    train_utils.accumulate_gradients(lambda index, part: ({}, {}), batch, 3)
