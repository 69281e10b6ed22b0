"""The training state and the jitted train step: losses, gradient clipping, Adam, NaN safety.

Everything that depends on the step (frequency masks, learning rate, loss weights, the annealed
near/far of the rays, the random patches) is computed inside the step from `state.step`, so the
step compiles once.

Only the two entry points, `create_train_state` and `make_train_step`, take a Config; they turn
it into a `train_settings.TrainSettings` (numbers) at once, and every piece of the step takes that
object or one of its parts. Argument order: the model, the state, the step and the arrays first,
the settings (the object, a part or its numbers) last, optional arguments after them; the
schedules of core take the step first too.
"""
from typing import Any, Callable, Dict

import flax.struct
import jax
import jax.numpy as jnp
import optax

from internal.core import freq_reg
from internal.core import losses
from internal.core import models
from internal.core import schedules
from internal.geometry import random_poses
from internal.run.train_settings import TrainSettings


@flax.struct.dataclass
class TrainState:
  """Everything a checkpoint holds; a pytree that orbax saves and restores.

  Attributes:
    step: int32 scalar, updates applied so far (the next update is step + 1; steps count from 1).
    params: model parameters.
    opt_state: Adam's moments and count.
    skipped_updates: int32 scalar, updates dropped because the gradient or the updated state was
      not finite.
    consecutive_skips: int32 scalar, updates dropped in a row (0 after an applied update); the
      training loop stops a run that only skips.
  """
  step: jnp.ndarray
  params: Any
  opt_state: Any
  skipped_updates: jnp.ndarray
  consecutive_skips: jnp.ndarray


def make_optimizer(settings):
  """Adam of a TrainSettings, without a learning rate (it is applied per step from the
  schedule)."""
  return optax.scale_by_adam(b1=settings.adam_beta1, b2=settings.adam_beta2,
                             eps=settings.adam_eps)


def init_params(model, rng, example_rays, settings):
  """Initializes model parameters from a few example rays."""
  point_mask, view_mask = freq_reg.frequency_masks(1, *models.point_and_view_band_ids(model),
                                                   settings.masks)
  variables = model.init(rng, rng, example_rays, randomized=False,
                         white_background=settings.white_background,
                         point_mask=point_mask, view_mask=view_mask)
  return variables['params']


def create_train_state(model, config, example_rays):
  """A fresh TrainState (step 0) seeded by config.seed."""
  settings = TrainSettings.from_config(config)
  params = init_params(model, jax.random.key(settings.seed), example_rays, settings)
  return TrainState(step=jnp.zeros((), jnp.int32), params=params,
                    opt_state=make_optimizer(settings).init(params),
                    skipped_updates=jnp.zeros((), jnp.int32),
                    consecutive_skips=jnp.zeros((), jnp.int32))


def tree_all_finite(tree):
  """True (a bool scalar) when every leaf of `tree` is finite."""
  leaves = jax.tree_util.tree_leaves(tree)
  return jnp.all(jnp.stack([jnp.all(jnp.isfinite(leaf)) for leaf in leaves]))


def _tree_norm(tree):
  return jnp.sqrt(sum(jnp.sum(leaf**2) for leaf in jax.tree_util.tree_leaves(tree)))


def clip_gradients(grads, max_val, max_norm):
  """The release's clipping: every entry to [-max_val, max_val], THEN the whole tree scaled by
  min(1, max_norm / (eps + |g|)) with float32's eps (0 disables either).

  A NaN entry survives the value clip and makes the norm multiplier NaN, so it spreads to every
  parameter, as in the release (the train step's guard decides what to do with that:
  docs/release_differences.md, 'NaN handling'); +-inf entries are caught by the value clip.

  Args:
    grads: a pytree of gradients.
    max_val, max_norm: python floats.

  Returns:
    (clipped grads, stats) with the release's statistics: 'grad_norm' (after the value clip),
    'grad_abs_max' (after the value clip) and 'grad_norm_clipped'.
  """
  if max_val > 0:
    grads = jax.tree_util.tree_map(lambda g: jnp.clip(g, -max_val, max_val), grads)
  norm = _tree_norm(grads)
  abs_max = jnp.max(jnp.stack([jnp.max(jnp.abs(g)) for g in jax.tree_util.tree_leaves(grads)]))
  if max_norm > 0:
    scale = jnp.minimum(1.0, max_norm / (jnp.finfo(jnp.float32).eps + norm))
    grads = jax.tree_util.tree_map(lambda g: scale * g, grads)
  return grads, {'grad_norm': norm, 'grad_abs_max': abs_max,
                 'grad_norm_clipped': _tree_norm(grads)}


def anneal_rays(rays, fraction, mid=0.5):
  """Rays with [near, far] shrunk by `fraction` towards the point near + mid (far - near)
  (RegNeRF: mid 0.5 for DTU, 1.0, the far end, for LLFF); unchanged at fraction 1."""
  centre = rays.near + mid * (rays.far - rays.near)
  full = fraction >= 1.0
  return rays.replace(near=jnp.where(full, rays.near, centre + fraction * (rays.near - centre)),
                      far=jnp.where(full, rays.far, centre + fraction * (rays.far - centre)))


def _compute_losses(outputs, batch, weights):
  """Weighted total loss and its parts, from the per-level outputs of the model and the
  train_settings.LossWeights."""
  reduction = weights.color_reduction
  per_level = [losses.color_loss(out['rgb'], batch.rgb, batch.rays.lossmult, reduction)
               for out in outputs]
  level_weights = losses.level_weights(len(per_level), weights.coarse_mult)
  color = sum(w * loss for w, loss in zip(level_weights, per_level))
  last = outputs[-1]
  occ = losses.occlusion_loss(last['density'], last['sample_rgb'], weights.occ_range,
                              weights.occ_wb_prior, weights.occ_wb_range)
  total = color + weights.occ_mult * occ
  stats = {'loss_color': color, 'loss_occ': occ, 'loss_occ_weighted': weights.occ_mult * occ}
  if weights.distortion_mult > 0:
    near, far = batch.rays.near, batch.rays.far
    s_vals = (last['t_vals'] - near) / jnp.maximum(far - near, 1e-10)
    distortion = losses.distortion_loss(s_vals, last['weights'])
    total = total + weights.distortion_mult * distortion
    stats.update(loss_distortion=distortion,
                 loss_distortion_weighted=weights.distortion_mult * distortion)
  stats['loss'] = total
  for level, loss in enumerate(per_level):
    mse = losses.per_channel_mse(loss, reduction)  # PSNR per channel whatever the loss scale
    stats[f'mse_level{level}'] = mse
    stats[f'psnr_level{level}'] = losses.mse_to_psnr(mse)
  return total, stats


def _depth_tv(patch_outputs, num_patches, tv_mult, coarse_mult, depth_tv):
  """RegNeRF's depth smoothness of the patch renders: the mean of `losses.depth_tv_map` per level,
  weighted as the release does: tv_mult (the annealed weight) for the last level, only
  `coarse_mult` (LossWeights.coarse_mult) for the others; `depth_tv` a train_settings.DepthTv.
  Returns (weighted total, last level's unweighted loss)."""
  p = depth_tv.patch_size
  per_level = []
  for out in patch_outputs:
    depth = out['distance'].reshape(num_patches, p, p)
    weighting = None
    if depth_tv.acc_weight is not None:
      acc = jax.lax.stop_gradient(out['acc'].reshape(num_patches, p, p))
      weighting = acc[:, :-1, :-1] * depth_tv.acc_weight
    per_level.append(jnp.mean(losses.depth_tv_map(depth, weighting, depth_tv.kind)))
  total = tv_mult * per_level[-1] + coarse_mult * sum(per_level[:-1])
  return total, per_level[-1]


def accumulate_gradients(grad_fn, batch, micro):
  """Mean gradients and stats of `grad_fn(index, part)` over `micro` equal slices of `batch`.

  The slices are computed one after another (jax.lax.scan), so peak memory is that of one slice.
  With equal ray weights (lossmult) the mean of the slices' mean losses is the batch's mean loss,
  so the update is the full batch's. Slice j takes rays j, j + micro, ...: every slice spans
  every device's share of a sharded batch.

  Args:
    grad_fn: (index, batch slice) -> (grads, stats).
    batch: a pytree with rays along axis 0.
    micro: number of slices (1: one call on the whole batch).

  Returns:
    (grads, stats), each the mean over the slices.
  """
  if micro == 1:
    return grad_fn(0, batch)
  num_rays = jax.tree_util.tree_leaves(batch)[0].shape[0]
  if num_rays % micro:
    raise ValueError(f'Config.grad_accum_steps = {micro} does not divide the batch of '
                     f'{num_rays} rays per host; pick a divisor.')
  slices = jax.tree_util.tree_map(
      lambda x: x.reshape((x.shape[0] // micro, micro) + x.shape[1:]).swapaxes(0, 1), batch)

  def body(total, inputs):
    index, part = inputs
    return jax.tree_util.tree_map(lambda a, b: a + b / micro, total, grad_fn(index, part)), None
  first = jax.tree_util.tree_map(lambda x: x[0], slices)
  zeros = jax.tree_util.tree_map(lambda x: jnp.zeros(x.shape, x.dtype),
                                 jax.eval_shape(grad_fn, 0, first))
  return jax.lax.scan(body, zeros, (jnp.arange(micro), slices))[0]


def guarded_update(state, step, grads, optimizer, lr, skip_nonfinite):
  """Applies one Adam step, or keeps the old state when `skip_nonfinite` and the gradient or the
  updated parameters / optimizer state are not finite (a learning rate that overflows writes inf
  parameters from a finite gradient). Returns (new TrainState, finite flag)."""
  direction, opt_state = optimizer.update(grads, state.opt_state, state.params)
  params = optax.apply_updates(state.params, jax.tree_util.tree_map(lambda d: -lr * d, direction))
  finite = tree_all_finite(grads) & tree_all_finite(params) & tree_all_finite(opt_state)
  skip = jnp.logical_and(skip_nonfinite, jnp.logical_not(finite))
  keep_old = lambda new, old: jax.tree_util.tree_map(lambda n, o: jnp.where(skip, o, n), new, old)
  skipped = skip.astype(jnp.int32)
  return TrainState(step=step, params=keep_old(params, state.params),
                    opt_state=keep_old(opt_state, state.opt_state),
                    skipped_updates=state.skipped_updates + skipped,
                    consecutive_skips=(state.consecutive_skips + 1) * skipped), finite


def _patch_rays(key, patch_camera, pose_pool, depth_tv):
  """RegNeRF's random patches of one step: DepthTv.patch_batch_size patches of
  DepthTv.patch_size^2 pixels seen from poses of `pose_pool` [M, 4, 4], as flat rays [N, ...]."""
  if pose_pool is None:
    raise ValueError('Config.depth_tv_mult > 0: pass the train step a pose_pool '
                     '(random_poses.pose_pool) as its third argument.')
  patches = random_poses.sample_patches(key, patch_camera, pose_pool, depth_tv.patch_batch_size,
                                        depth_tv.patch_size)[0]
  return jax.tree_util.tree_map(lambda x: x.reshape((-1, x.shape[-1])), patches)


def make_loss_fn(model, key, batch, masks, settings, patch_rays=None, tv_mult=None):
  """The loss of one micro-batch as a function of the parameters: `params -> (loss, stats)`.

  Args:
    model: the model.
    key: the PRNG key of the model's random sampling.
    batch: a Batch (rays already annealed).
    masks: (point_mask [D_point], view_mask [D_view]).
    settings: the TrainSettings.
    patch_rays: None, or RegNeRF's patch rays [P * S^2, ...]; they are rendered in the same
      forward pass, after the batch's rays, and scored by the depth smoothness loss.
    tv_mult: the depth smoothness weight of this step (with `patch_rays`).
  """
  point_mask, view_mask = masks
  num_rays = batch.rgb.shape[0]
  rays = batch.rays
  if patch_rays is not None:
    rays = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b]), rays, patch_rays)

  def loss_fn(params):
    outputs = model.apply({'params': params}, key, rays, randomized=True,
                          white_background=settings.white_background,
                          point_mask=point_mask, view_mask=view_mask)
    if patch_rays is None:
      return _compute_losses(outputs, batch, settings.losses)
    split = lambda part: [jax.tree_util.tree_map(part, out) for out in outputs]
    total, stats = _compute_losses(split(lambda x: x[:num_rays]), batch, settings.losses)
    tv_total, tv = _depth_tv(split(lambda x: x[num_rays:]), settings.depth_tv.patch_batch_size,
                             tv_mult, settings.losses.coarse_mult, settings.depth_tv)
    total = total + tv_total
    stats.update(loss=total, loss_depth_tv=tv, loss_depth_tv_weighted=tv_total,
                 depth_tv_mult=tv_mult)
    return total, stats
  return loss_fn


def _psnr_of_mean_mse(stats):
  """Accumulated stats with the PSNR of the mean MSE, not the mean of the slices' PSNRs."""
  for name in [k for k in stats if k.startswith('mse_level')]:
    stats['psnr_level' + name[len('mse_level'):]] = losses.mse_to_psnr(stats[name])
  return stats


def apply_update(state, step, schedule_step, grads, optimizer, settings):
  """Clips `grads` (`clip_gradients`) and applies the guarded Adam step (`guarded_update`) as
  update `step` at the learning rate of `schedule_step` (TrainSettings `settings`). Returns (new
  TrainState, stats of the gradient and the update)."""
  raw_norm = _tree_norm(grads)
  clipped, stats = clip_gradients(grads, settings.grad_max_val, settings.grad_max_norm)
  lr = schedules.learning_rate_at(schedule_step, settings.lr)
  new_state, finite = guarded_update(state, step, clipped, optimizer, lr,
                                     settings.skip_nonfinite_updates)
  stats.update(grad_norm_raw=raw_norm, grad_finite=finite.astype(jnp.float32), learning_rate=lr)
  return new_state, stats


def make_train_step(model, config, patch_camera=None) -> Callable:
  """Builds the pure train step `(state, batch, pose_pool=None, schedule_step=None) -> (state,
  stats)`; jit it once. `schedule_step` (an int32 scalar, Config.schedule_clock = 'seconds') is
  the position every schedule reads; None reads the update's own step.

  The step's PRNG key is fold_in(key(seed), step), so resuming from a checkpoint repeats the exact
  random stream of an uninterrupted run.

  With Config.depth_tv_mult > 0 (RegNeRF) the step also renders Config.patch_batch_size patches
  of Config.patch_size^2 pixels from random poses: `pose_pool` [M, 4, 4] (drawn once on the host,
  `random_poses.pose_pool`) is an argument, and the poses and patch corners are picked inside the
  step with a key folded from the step's key; `patch_camera` (a `camera.CameraModel`) is the
  training views' camera model the patch rays share. Batch and patch rays both get the annealed
  near/far of `schedules.near_far_fraction`.
  """
  settings = TrainSettings.from_config(config)
  optimizer = make_optimizer(settings)
  base_key = jax.random.key(settings.seed + 1)
  use_patches = settings.depth_tv.mult > 0
  if use_patches and patch_camera is None:
    raise ValueError('Config.depth_tv_mult > 0 needs random patches: pass make_train_step a '
                     'patch_camera (views.camera_model(train_views)).')
  anneal = lambda rays, fraction: anneal_rays(rays, fraction, settings.near_far_mid)
  band_ids = models.point_and_view_band_ids(model)

  def micro_grads(params, step, key, batch, pose_pool, masks, fraction):
    """Gradients and stats of the loss on `batch` (one micro-batch) at `step`."""
    batch = batch.replace(rays=anneal(batch.rays, fraction))
    patch_rays = tv_mult = None
    if use_patches:
      patches = _patch_rays(jax.random.fold_in(key, 1), patch_camera, pose_pool,
                            settings.depth_tv)
      patch_rays, tv_mult = anneal(patches, fraction), settings.depth_tv.weight(step)
    loss_fn = make_loss_fn(model, key, batch, masks, settings, patch_rays, tv_mult)
    return jax.grad(loss_fn, has_aux=True)(params)

  def train_step(state: TrainState, batch, pose_pool=None,
                 schedule_step=None) -> (TrainState, Dict[str, jnp.ndarray]):
    step = state.step + 1
    # The schedules' position: the step itself, or (Config.schedule_clock = 'seconds') the one
    # the host computed from the training time (`schedules.schedule_step`).
    at = step if schedule_step is None else jnp.asarray(schedule_step, jnp.int32)
    key = jax.random.fold_in(base_key, step)
    masks = freq_reg.frequency_masks(at, *band_ids, settings.masks)
    fraction = schedules.near_far_fraction(at, settings.near_far_steps, settings.near_far_start)
    grad_fn = lambda index, part: micro_grads(state.params, at, jax.random.fold_in(key, index),
                                              part, pose_pool, masks, fraction)
    grads, stats = accumulate_gradients(grad_fn, batch, settings.grad_accum_steps)
    if settings.grad_accum_steps > 1:
      stats = _psnr_of_mean_mse(stats)
    new_state, update_stats = apply_update(state, step, at, grads, optimizer, settings)
    stats.update(update_stats)
    stats.update(point_mask_mean=jnp.mean(masks[0]), schedule_step=at,
                 freq_reg_front=freq_reg.frequency_front(at, settings.masks),
                 near_far_fraction=fraction,
                 skipped_updates=new_state.skipped_updates,
                 consecutive_skips=new_state.consecutive_skips)
    return new_state, stats

  return train_step
