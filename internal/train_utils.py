"""The training state and the jitted train step: losses, gradient clipping, Adam, NaN safety."""
from typing import Any, Callable, Dict

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import optax

from internal import freq_reg
from internal import losses
from internal import schedules


@flax.struct.dataclass
class TrainState:
  """Everything a checkpoint holds; a pytree that orbax saves and restores.

  Attributes:
    step: int32 scalar, updates applied so far (the next update is step + 1; steps count from 1).
    params: model parameters.
    opt_state: Adam's moments and count.
    skipped_updates: int32 scalar, updates dropped because the gradient was not finite.
  """
  step: jnp.ndarray
  params: Any
  opt_state: Any
  skipped_updates: jnp.ndarray


def make_optimizer(config):
  """Adam without a learning rate (it is applied per step from the schedule)."""
  return optax.scale_by_adam(b1=config.adam_beta1, b2=config.adam_beta2, eps=config.adam_eps)


def frequency_reg_end(config):
  """T_reg in steps, from the config's step count or ratio."""
  return freq_reg.regularization_end(config.max_steps, config.freq_reg_end_steps,
                                     config.freq_reg_end_ratio)


def frequency_front(config, step):
  """Fraction of the frequency schedule done at `step` (1 when freq_reg is off), for logging."""
  if not config.freq_reg or config.freq_reg_mode == 'fixed':
    return jnp.ones((), jnp.float32)
  return jnp.clip(jnp.asarray(step, jnp.float32) / max(frequency_reg_end(config), 1), 0.0, 1.0)


def frequency_masks(config, model, step):
  """Point and view-direction masks at training `step` (all ones when freq_reg is off).

  Args:
    config: a Config.
    model: the MipNerfModel (for its encodings' band layout).
    step: scalar, python int or traced.

  Returns:
    (point_mask [D_point], view_mask [D_view]) float32.
  """
  point_ids, view_ids = np.asarray(model.point_band_ids()), np.asarray(model.view_band_ids())
  if not config.freq_reg:
    return jnp.ones(point_ids.shape, jnp.float32), jnp.ones(view_ids.shape, jnp.float32)
  end = frequency_reg_end(config)
  make = lambda ids: freq_reg.encoding_mask(step, end, ids, config.freq_reg_mode,
                                            config.freq_reg_fixed_ratio)
  return make(point_ids), make(view_ids)


def init_params(model, config, rng, example_rays):
  """Initializes model parameters from a few example rays."""
  point_mask, view_mask = frequency_masks(config, model, 1)
  variables = model.init(rng, rng, example_rays, randomized=False,
                         white_background=config.white_background,
                         point_mask=point_mask, view_mask=view_mask)
  return variables['params']


def create_train_state(model, config, example_rays):
  """A fresh TrainState (step 0) seeded by config.seed."""
  params = init_params(model, config, jax.random.key(config.seed), example_rays)
  return TrainState(step=jnp.zeros((), jnp.int32), params=params,
                    opt_state=make_optimizer(config).init(params),
                    skipped_updates=jnp.zeros((), jnp.int32))


def _tree_norm(tree):
  return optax.tree.norm(tree)


def _tree_all_finite(tree):
  leaves = jax.tree_util.tree_leaves(tree)
  return jnp.all(jnp.stack([jnp.all(jnp.isfinite(leaf)) for leaf in leaves]))


def _compute_losses(outputs, batch, config):
  """Weighted total loss and its parts, from the per-level outputs of the model."""
  mses = [losses.color_mse(out['rgb'], batch.rgb, batch.rays.lossmult) for out in outputs]
  color = config.coarse_loss_mult * sum(mses[:-1]) + mses[-1]
  last = outputs[-1]
  occ = losses.occlusion_loss(last['density'], last['sample_rgb'], config.occ_reg_range,
                              config.occ_wb_prior, config.occ_wb_range)
  total = color + config.occ_reg_mult * occ
  stats = {'loss': total, 'loss_color': color, 'loss_occ': occ,
           'loss_occ_weighted': config.occ_reg_mult * occ}
  for level, mse in enumerate(mses):
    stats[f'mse_level{level}'] = mse
    stats[f'psnr_level{level}'] = losses.mse_to_psnr(mse)
  return total, stats


def _clip_gradients(grads, config):
  """Clip by value, then by global norm (the release's order); returns clipped grads and norms."""
  clipped = grads
  if config.grad_max_val > 0:
    clipped, _ = optax.clip(config.grad_max_val).update(clipped, optax.EmptyState())
  value_clipped = clipped
  if config.grad_max_norm > 0:
    clipped, _ = optax.clip_by_global_norm(config.grad_max_norm).update(clipped,
                                                                         optax.EmptyState())
  return clipped, value_clipped


def make_train_step(model, config) -> Callable:
  """Builds the pure train step `(state, batch) -> (state, stats)`; jit it once.

  The step's PRNG key is fold_in(key(seed), step), so resuming from a checkpoint repeats the exact
  random stream of an uninterrupted run.
  """
  optimizer = make_optimizer(config)
  base_key = jax.random.key(config.seed + 1)

  def train_step(state: TrainState, batch) -> (TrainState, Dict[str, jnp.ndarray]):
    step = state.step + 1
    key = jax.random.fold_in(base_key, step)
    point_mask, view_mask = frequency_masks(config, model, step)

    def loss_fn(params):
      outputs = model.apply({'params': params}, key, batch.rays, randomized=True,
                            white_background=config.white_background,
                            point_mask=point_mask, view_mask=view_mask)
      return _compute_losses(outputs, batch, config)

    grads, stats = jax.grad(loss_fn, has_aux=True)(state.params)
    finite = _tree_all_finite(grads)
    clipped, value_clipped = _clip_gradients(grads, config)
    direction, opt_state = optimizer.update(clipped, state.opt_state, state.params)
    lr = schedules.learning_rate(step, config.lr_init, config.lr_final, config.max_steps,
                                 config.lr_delay_steps, config.lr_delay_mult)
    params = optax.apply_updates(state.params, jax.tree_util.tree_map(lambda d: -lr * d, direction))
    skip = jnp.logical_and(config.skip_nonfinite_updates, jnp.logical_not(finite))
    keep_old = lambda new, old: jax.tree_util.tree_map(lambda n, o: jnp.where(skip, o, n), new, old)
    new_state = TrainState(step=step, params=keep_old(params, state.params),
                           opt_state=keep_old(opt_state, state.opt_state),
                           skipped_updates=state.skipped_updates + skip.astype(jnp.int32))
    stats.update(grad_norm=_tree_norm(grads), grad_norm_value_clipped=_tree_norm(value_clipped),
                 grad_norm_clipped=_tree_norm(clipped), grad_finite=finite.astype(jnp.float32),
                 learning_rate=lr, point_mask_mean=jnp.mean(point_mask),
                 freq_reg_front=frequency_front(config, step),
                 skipped_updates=new_state.skipped_updates)
    return new_state, stats

  return train_step
