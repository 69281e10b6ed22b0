"""The training state and the jitted train step: losses, gradient clipping, Adam, NaN safety.

Everything that depends on the step (frequency masks, learning rate, loss weights, the annealed
near/far of the rays, the random patches) is computed inside the step from `state.step`, so the
step compiles once.
"""
from typing import Any, Callable, Dict

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import optax

from internal import freq_reg
from internal import losses
from internal import random_poses
from internal import schedules

LR_SCHEDULES = ('log_linear', 'exponential')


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


def learning_rate(config, step):
  """The learning rate of Config.lr_schedule at `step` (traced or python)."""
  if config.lr_schedule == 'log_linear':
    return schedules.learning_rate(step, config.lr_init, config.lr_final, config.max_steps,
                                   config.lr_delay_steps, config.lr_delay_mult)
  if config.lr_schedule == 'exponential':
    return schedules.exponential_decay(step, config.lr_init, config.lr_decay_rate,
                                       config.lr_decay_steps, config.lr_delay_steps,
                                       config.lr_delay_mult)
  raise ValueError(f'Config.lr_schedule = {config.lr_schedule!r} is unknown; use one of '
                   f'{LR_SCHEDULES}.')


def near_far_fraction(config, step):
  """RegNeRF's sample-space annealing: the kept fraction eta = min(max(step / N, f), 1) of every
  ray's [near, far] (about its middle); 1 when Config.anneal_near_far_steps is 0."""
  if config.anneal_near_far_steps <= 0:
    return jnp.ones((), jnp.float32)
  progress = jnp.asarray(step, jnp.float32) / config.anneal_near_far_steps
  return jnp.clip(jnp.maximum(progress, config.anneal_near_far_fraction), 0.0, 1.0)


def anneal_rays(rays, fraction):
  """Rays with near/far shrunk to `fraction` of [near, far] about its middle (exact at 1)."""
  mid = 0.5 * (rays.near + rays.far)
  half = 0.5 * (rays.far - rays.near) * fraction
  full = fraction >= 1.0
  return rays.replace(near=jnp.where(full, rays.near, mid - half),
                      far=jnp.where(full, rays.far, mid + half))


def depth_tv_weight(config, step):
  """Weight of the depth smoothness loss at `step`: log-linear from depth_tv_mult to
  depth_tv_mult_final over depth_tv_anneal_steps, or the constant depth_tv_mult."""
  if config.depth_tv_mult_final is None:
    return jnp.asarray(config.depth_tv_mult, jnp.float32)
  return schedules.log_linear_anneal(step, config.depth_tv_mult, config.depth_tv_mult_final,
                                     config.depth_tv_anneal_steps)


def level_weights(num_levels, config):
  """Loss weight of each level: coarse_loss_mult for all but the last, 1 for the last."""
  return [config.coarse_loss_mult] * (num_levels - 1) + [1.0]


def _compute_losses(outputs, batch, config):
  """Weighted total loss and its parts, from the per-level outputs of the model."""
  mses = [losses.color_mse(out['rgb'], batch.rgb, batch.rays.lossmult) for out in outputs]
  color = sum(w * mse for w, mse in zip(level_weights(len(mses), config), mses))
  last = outputs[-1]
  occ = losses.occlusion_loss(last['density'], last['sample_rgb'], config.occ_reg_range,
                              config.occ_wb_prior, config.occ_wb_range)
  total = color + config.occ_reg_mult * occ
  stats = {'loss_color': color, 'loss_occ': occ, 'loss_occ_weighted': config.occ_reg_mult * occ}
  if config.distortion_mult > 0:
    near, far = batch.rays.near, batch.rays.far
    s_vals = (last['t_vals'] - near) / jnp.maximum(far - near, 1e-10)
    distortion = losses.distortion_loss(s_vals, last['weights'])
    total = total + config.distortion_mult * distortion
    stats.update(loss_distortion=distortion,
                 loss_distortion_weighted=config.distortion_mult * distortion)
  stats['loss'] = total
  for level, mse in enumerate(mses):
    stats[f'mse_level{level}'] = mse
    stats[f'psnr_level{level}'] = losses.mse_to_psnr(mse)
  return total, stats


def _depth_tv(patch_outputs, num_patches, config):
  """The depth smoothness loss of every level's patch renders, with the levels' weights."""
  p = config.patch_size
  per_level = [losses.depth_tv_loss(out['distance'].reshape(num_patches, p, p),
                                    out['acc'].reshape(num_patches, p, p))
               for out in patch_outputs]
  return sum(w * tv for w, tv in zip(level_weights(len(per_level), config), per_level))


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


def make_train_step(model, config, patch_camera=None) -> Callable:
  """Builds the pure train step `(state, batch, pose_pool=None) -> (state, stats)`; jit it once.

  The step's PRNG key is fold_in(key(seed), step), so resuming from a checkpoint repeats the exact
  random stream of an uninterrupted run.

  With Config.depth_tv_mult > 0 (RegNeRF) the step also renders Config.patch_batch_size patches
  of Config.patch_size^2 pixels from random poses: `pose_pool` [M, 4, 4] (drawn once on the host,
  `random_poses.pose_pool`) is an argument, and the poses and patch corners are picked inside the
  step with a key folded from the step's key; `patch_camera` (a `random_poses.PatchCamera`) is the
  training views' camera model the patch rays share. Batch and patch rays both get the annealed
  near/far of `near_far_fraction`.
  """
  optimizer = make_optimizer(config)
  base_key = jax.random.key(config.seed + 1)
  use_patches = config.depth_tv_mult > 0
  if use_patches and patch_camera is None:
    raise ValueError('Config.depth_tv_mult > 0 needs random patches: pass make_train_step a '
                     'patch_camera (random_poses.PatchCamera.from_views(train_views)).')

  def apply(params, key, rays, point_mask, view_mask):
    return model.apply({'params': params}, key, rays, randomized=True,
                       white_background=config.white_background,
                       point_mask=point_mask, view_mask=view_mask)

  def micro_grads(state, step, key, batch, pose_pool, masks, fraction):
    """Gradients and stats of the loss on `batch` (one micro-batch) at `step`."""
    point_mask, view_mask = masks
    batch = batch.replace(rays=anneal_rays(batch.rays, fraction))
    rays = batch.rays
    if use_patches:
      if pose_pool is None:
        raise ValueError('Config.depth_tv_mult > 0: pass the train step a pose_pool '
                         '(random_poses.pose_pool) as its third argument.')
      patches = random_poses.sample_patches(jax.random.fold_in(key, 1), patch_camera, pose_pool,
                                            config.patch_batch_size, config.patch_size)[0]
      patches = jax.tree_util.tree_map(lambda x: x.reshape((-1, x.shape[-1])), patches)
      # The patch rays are rendered in the same forward pass, after the batch's rays.
      rays = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b]), rays,
                                    anneal_rays(patches, fraction))
      tv_mult = depth_tv_weight(config, step)
    num_rays = batch.rgb.shape[0]

    def loss_fn(params):
      outputs = apply(params, key, rays, point_mask, view_mask)
      if not use_patches:
        return _compute_losses(outputs, batch, config)
      split = lambda part: [jax.tree_util.tree_map(part, out) for out in outputs]
      total, stats = _compute_losses(split(lambda x: x[:num_rays]), batch, config)
      tv = _depth_tv(split(lambda x: x[num_rays:]), config.patch_batch_size, config)
      total = total + tv_mult * tv
      stats.update(loss=total, loss_depth_tv=tv, loss_depth_tv_weighted=tv_mult * tv,
                   depth_tv_mult=tv_mult)
      return total, stats

    grads, stats = jax.grad(loss_fn, has_aux=True)(state.params)
    return grads, stats

  def train_step(state: TrainState, batch, pose_pool=None) -> (TrainState, Dict[str, jnp.ndarray]):
    step = state.step + 1
    key = jax.random.fold_in(base_key, step)
    masks = frequency_masks(config, model, step)
    fraction = near_far_fraction(config, step)
    micro = config.grad_accum_steps
    if micro == 1:
      grads, stats = micro_grads(state, step, jax.random.fold_in(key, 0), batch, pose_pool, masks,
                                 fraction)
    else:
      # Gradient accumulation: the batch's rays in `micro` equal slices, one after another, so
      # peak memory is that of one slice. With equal ray weights (lossmult) the mean of the slices'
      # mean losses is the batch's mean loss, so the update is the full batch's.
      if batch.rgb.shape[0] % micro:
        raise ValueError(f'Config.grad_accum_steps = {micro} does not divide the batch of '
                         f'{batch.rgb.shape[0]} rays per host; pick a divisor.')
      # Slice j takes rays j, j + micro, ...: every slice spans every device's share.
      slices = jax.tree_util.tree_map(
          lambda x: x.reshape((x.shape[0] // micro, micro) + x.shape[1:]).swapaxes(0, 1), batch)

      def body(total, inputs):
        index, part = inputs
        g, st = micro_grads(state, step, jax.random.fold_in(key, index), part, pose_pool, masks,
                            fraction)
        return jax.tree_util.tree_map(lambda a, b: a + b / micro, total, (g, st)), None
      zeros = jax.eval_shape(micro_grads, state, step, key,
                             jax.tree_util.tree_map(lambda x: x[0], slices), pose_pool, masks,
                             fraction)
      zeros = jax.tree_util.tree_map(lambda x: jnp.zeros(x.shape, x.dtype), zeros)
      (grads, stats), _ = jax.lax.scan(body, zeros, (jnp.arange(micro), slices))
      for name in [k for k in stats if k.startswith('mse_level')]:
        stats['psnr_level' + name[len('mse_level'):]] = losses.mse_to_psnr(stats[name])
    point_mask = masks[0]
    finite = _tree_all_finite(grads)
    clipped, value_clipped = _clip_gradients(grads, config)
    direction, opt_state = optimizer.update(clipped, state.opt_state, state.params)
    lr = learning_rate(config, step)
    params = optax.apply_updates(state.params, jax.tree_util.tree_map(lambda d: -lr * d, direction))
    skip = jnp.logical_and(config.skip_nonfinite_updates, jnp.logical_not(finite))
    keep_old = lambda new, old: jax.tree_util.tree_map(lambda n, o: jnp.where(skip, o, n), new, old)
    new_state = TrainState(step=step, params=keep_old(params, state.params),
                           opt_state=keep_old(opt_state, state.opt_state),
                           skipped_updates=state.skipped_updates + skip.astype(jnp.int32))
    stats.update(grad_norm=_tree_norm(grads), grad_norm_value_clipped=_tree_norm(value_clipped),
                 grad_norm_clipped=_tree_norm(clipped), grad_finite=finite.astype(jnp.float32),
                 learning_rate=lr, point_mask_mean=jnp.mean(point_mask),
                 freq_reg_front=frequency_front(config, step), near_far_fraction=fraction,
                 skipped_updates=new_state.skipped_updates)
    return new_state, stats

  return train_step
