"""Tests of internal/run/train_utils.py: the train step learns, clips gradients in the release's order,
survives NaN gradients (or reproduces the release's poisoning), and uses the schedule at step 1."""
import dataclasses

import gin
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from internal.config import configs
from internal.core import models
from internal.geometry.rays import Batch
from internal.run import train_utils
from tests.helpers import float64_reference as ref
from tests.helpers import train_states


def _config(**overrides):
  gin.clear_config()  # no bindings from other tests leak into the defaults
  settings = dict(max_steps=60, lr_init=1e-2, lr_final=1e-3, lr_delay_steps=5, lr_delay_mult=0.01,
                  batch_size=train_states.NUM_RAYS)
  settings.update(overrides)
  return configs.Config(**settings)


def _model(num_levels=2, num_samples=16):
  mlp = models.MLP(net_depth=2, net_width=32, net_depth_condition=1, net_width_condition=16)
  return models.MipNerfModel(num_levels=num_levels, num_samples=num_samples, mlp=mlp)


@pytest.fixture(scope='module')
def setup():
  config = _config()
  model = _model()
  batch = train_states.sphere_batch()
  state = train_states.create_state(model, config, batch)
  step = jax.jit(train_utils.make_train_step(model, config))
  return dict(config=config, model=model, batch=batch, state=state, step=step)


@pytest.mark.slow
def test_fresh_state(setup):
  state = setup['state']
  assert int(state.step) == 0 and int(state.skipped_updates) == 0
  assert all(np.all(np.isfinite(a)) for a in train_states.leaves(state.params))


@pytest.mark.slow
def test_loss_falls_on_a_tiny_problem(setup):
  state, step, batch = setup['state'], setup['step'], setup['batch']
  losses = []
  for _ in range(40):
    state, stats = step(state, batch)
    losses.append(float(stats['loss']))
  assert all(np.isfinite(losses))
  assert np.mean(losses[-5:]) < 0.5 * losses[0], losses
  assert int(state.step) == 40 and int(state.skipped_updates) == 0
  # the logged PSNR is the per-channel one
  mse = float(stats['mse_level1'])
  assert float(stats['psnr_level1']) == pytest.approx(-10 * np.log10(mse), rel=1e-5)


@pytest.mark.slow
def test_first_update_uses_the_schedule_at_step_1(setup):
  config, state, step, batch = setup['config'], setup['state'], setup['step'], setup['batch']
  new_state, stats = step(state, batch)
  assert int(new_state.step) == 1
  lr1 = ref.learning_rate(1, config.lr_init, config.lr_final, config.max_steps,
                          config.lr_delay_steps, config.lr_delay_mult)
  lr0 = ref.learning_rate(0, config.lr_init, config.lr_final, config.max_steps,
                          config.lr_delay_steps, config.lr_delay_mult)
  assert abs(lr1 / lr0 - 1) > 0.5  # the two steps are distinguishable
  assert float(stats['learning_rate']) == pytest.approx(lr1, rel=1e-5)
  # Independently of the logged value: Adam's first step is g / (|g| + eps) per entry, so every
  # parameter with a non-negligible gradient moves by lr(1) (bias-corrected moments).
  flat = lambda params: np.concatenate([a.ravel() for a in train_states.leaves(params)])
  old = flat(state.params).astype(np.float64)
  new = flat(new_state.params).astype(np.float64)
  moved = np.abs(new - old)
  assert moved.max() <= lr1 * (1 + 1e-3)
  # (entries whose gradient is masked to ~1e-8 by the frequency mask move by less)
  clearly_moved = moved > 0.5 * lr1
  assert clearly_moved.sum() > 1000
  near_lr = np.abs(moved[clearly_moved] / lr1 - 1) < 1e-2
  assert near_lr.mean() > 0.9, near_lr.mean()
  # the step counter advances once per call
  newer, _ = step(new_state, batch)
  assert int(newer.step) == 2


@pytest.mark.slow
def test_clipping_stats_of_a_real_step(setup):
  config = setup['config']
  _, stats = setup['step'](setup['state'], setup['batch'])
  assert float(stats['grad_norm_clipped']) <= config.grad_max_norm * (1 + 2e-6)
  assert float(stats['grad_norm']) <= float(stats['grad_norm_raw']) * (1 + 1e-6)
  assert float(stats['grad_abs_max']) <= config.grad_max_val
  assert float(stats['grad_finite']) == 1.0


def test_clip_gradients_spreads_a_nan_and_clips_infinities_as_the_release():
  tree = {'a': jnp.float32([0.05, -0.02, np.nan]), 'b': jnp.float32([1.0, -0.3])}
  clipped, _ = train_utils.clip_gradients(tree, 0.1, 0.1)
  # the norm multiplier is NaN
  assert all(np.all(np.isnan(a)) for a in train_states.leaves(clipped))
  tree = {'a': jnp.float32([np.inf, -np.inf, 0.0])}
  clipped, stats = train_utils.clip_gradients(tree, 0.1, 0.0)
  np.testing.assert_array_equal(clipped['a'], np.float32([0.1, -0.1, 0.0]))


def _random_tree(seed, scale):
  rng = np.random.default_rng(seed)
  f = lambda shape: jnp.asarray(rng.normal(size=shape) * scale, jnp.float32)
  return {'dense': {'kernel': f((20, 10)), 'bias': f((10,))}, 'head': [f((10, 3)), f((3,))]}


def _np_clip(tree, max_val, max_norm, order='value_then_norm'):
  leaves = [np.asarray(a, np.float64) for a in jax.tree_util.tree_leaves(tree)]

  def by_value(ls):
    return [np.clip(a, -max_val, max_val) for a in ls] if max_val > 0 else ls

  def by_norm(ls):  # the release: g * min(1, max_norm / (eps32 + |g|))
    if max_norm <= 0:
      return ls
    norm = np.sqrt(sum(np.sum(a**2) for a in ls))
    return [a * min(1.0, max_norm / (2.0**-23 + norm)) for a in ls]

  if order == 'value_then_norm':
    value = by_value(leaves)
    return by_norm(value), value
  out = by_value(by_norm(leaves))
  return out, None


@pytest.mark.parametrize('seed,scale,max_val,max_norm', [
    (0, 0.2, 0.1, 0.1),  # both clips active
    (1, 0.01, 0.1, 0.1),  # value clip inactive, norm clip active
    (2, 1e-4, 0.1, 0.1),  # neither active
    (3, 0.5, 0.1, 0.0),  # norm clip disabled
    (4, 0.5, 0.0, 0.1),  # value clip disabled
    (5, 3.0, 0.05, 1.0),  # value clip brings the norm under the bound
])
def test_clip_gradients_bounds_and_order(seed, scale, max_val, max_norm):
  tree = _random_tree(seed, scale)
  clipped, stats = jax.jit(lambda t: train_utils.clip_gradients(t, max_val, max_norm))(tree)
  expected, expected_value = _np_clip(tree, max_val, max_norm)
  for got, want in zip(train_states.leaves(clipped), expected):
    np.testing.assert_allclose(got, want, rtol=2e-6, atol=1e-12)
  # the release's statistics: norm and max |g| after the value clip, norm after both
  value_norm = np.sqrt(sum(np.sum(a**2) for a in expected_value))
  assert float(stats['grad_norm']) == pytest.approx(value_norm, rel=2e-6)
  assert float(stats['grad_abs_max']) == pytest.approx(max(np.abs(a).max() for a in expected_value),
                                                       rel=1e-7)
  assert float(stats['grad_norm_clipped']) == pytest.approx(
      np.sqrt(sum(np.sum(a**2) for a in expected)), rel=2e-6)
  if max_val > 0:  # exact bound
    assert float(stats['grad_abs_max']) <= np.float32(max_val)
    assert max(np.abs(a).max() for a in train_states.leaves(clipped)) <= np.float32(max_val)
  if max_norm > 0:
    norm = np.sqrt(sum(np.sum(a.astype(np.float64)**2) for a in train_states.leaves(clipped)))
    # Bounded up to float32 rounding of g * (max_norm / |g|): measured <= 6.7e-7 relative above
    # (over 200 random trees); the same holds for optax.clip_by_global_norm in the release.
    assert norm <= max_norm * (1 + 2e-6)


def test_clip_order_is_value_then_norm():
  """A tree where the order matters: one huge entry and many small ones."""
  tree = {'a': jnp.concatenate([jnp.float32([50.0]), jnp.full((99,), 0.02, jnp.float32)])}
  clipped, _ = train_utils.clip_gradients(tree, 0.1, 0.1)
  value_first, _ = _np_clip(tree, 0.1, 0.1, 'value_then_norm')
  norm_first, _ = _np_clip(tree, 0.1, 0.1, 'norm_then_value')
  got = np.asarray(clipped['a'])
  np.testing.assert_allclose(got, value_first[0], rtol=2e-6)
  assert not np.allclose(got, norm_first[0], rtol=1e-2)


def _nan_batches(batch):
  nan_rgb = batch.rgb.copy()
  nan_rgb[7, 1] = np.nan
  nan_origins = batch.rays.origins.copy()
  nan_origins[3, 0] = np.nan
  return {'nan_target': Batch(rays=batch.rays, rgb=nan_rgb),
          'nan_ray': Batch(rays=dataclasses.replace(batch.rays, origins=nan_origins),
                           rgb=batch.rgb)}


@pytest.mark.slow
@pytest.mark.parametrize('kind', ['nan_target', 'nan_ray'])
def test_nan_gradient_is_skipped(setup, kind):
  state, step = setup['state'], setup['step']
  bad = _nan_batches(setup['batch'])[kind]
  new_state, stats = step(state, bad)
  assert float(stats['grad_finite']) == 0.0
  assert train_states.trees_equal(new_state.params, state.params)
  assert train_states.trees_equal(new_state.opt_state, state.opt_state)
  assert int(new_state.skipped_updates) == int(state.skipped_updates) + 1
  assert int(new_state.step) == int(state.step) + 1  # the schedule still advances
  # a good batch afterwards trains normally and keeps the count
  after, stats = step(new_state, setup['batch'])
  assert float(stats['grad_finite']) == 1.0
  assert int(after.skipped_updates) == 1 and int(after.step) == int(state.step) + 2
  assert not train_states.trees_equal(after.params, state.params)
  assert all(np.all(np.isfinite(a)) for a in train_states.leaves(after.params))


@pytest.mark.slow
def test_an_update_that_overflows_is_skipped(setup):
  """A finite gradient with a learning rate of 1e39 makes the new parameters inf: the guard
  checks the updated state too, and counts consecutive skips."""
  config = dataclasses.replace(setup['config'], lr_init=1e39, lr_final=1e38, lr_delay_steps=0)
  step = jax.jit(train_utils.make_train_step(setup['model'], config))
  state = setup['state']
  first, stats = step(state, setup['batch'])
  assert float(stats['grad_finite']) == 0.0
  assert train_states.trees_equal(first.params, state.params)
  assert train_states.trees_equal(first.opt_state, state.opt_state)
  second, _ = step(first, setup['batch'])
  assert int(second.skipped_updates) == 2 and int(second.consecutive_skips) == 2
  good, _ = setup['step'](second, setup['batch'])  # a sane learning rate resets the run of skips
  assert int(good.consecutive_skips) == 0 and int(good.skipped_updates) == 2
  assert all(np.all(np.isfinite(a)) for a in train_states.leaves(good.params))


@pytest.mark.slow
def test_nan_gradient_poisons_params_without_the_check():
  """skip_nonfinite_updates=False is the release: one NaN makes every parameter NaN."""
  config = _config(skip_nonfinite_updates=False)
  # the smallest graph that still trains (a much faster compile)
  model = models.MipNerfModel(num_levels=1, num_samples=2, use_viewdirs=False, max_deg_point=4,
                              mlp=models.MLP(net_depth=1, net_width=8))
  batch = train_states.sphere_batch(seed=1, n=16)
  state = train_states.create_state(model, config, batch)
  step = jax.jit(train_utils.make_train_step(model, config))
  good, stats = step(state, batch)
  assert float(stats['grad_finite']) == 1.0
  assert all(np.all(np.isfinite(a)) for a in train_states.leaves(good.params))
  bad_batch = _nan_batches(batch)['nan_target']
  poisoned, stats = step(good, bad_batch)
  assert float(stats['grad_finite']) == 0.0
  assert int(poisoned.skipped_updates) == 0
  assert all(np.all(np.isnan(a)) for a in train_states.leaves(poisoned.params))
