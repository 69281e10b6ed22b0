"""Training losses.

Each takes arrays and explicit weights and returns a scalar; none reads config.
"""
import jax
import jax.numpy as jnp


COLOR_REDUCTIONS = ('sum_channels', 'mean')


def color_loss(rgb, target, lossmult, reduction='sum_channels'):
  """The data term: squared colour error weighted per ray.

  Args:
    rgb: [N, 3] rendered colours; target: [N, 3]; lossmult: [N, 1] ray weights.
    reduction: 'sum_channels' (the released JAX code: sum over rays and channels of
      lossmult (rgb - target)^2 over sum(lossmult), 3x the per-channel MSE; every other loss
      weight and the gradient clips of the paper configs are tuned against this scale) or 'mean'
      (the per-channel MSE, as the PyTorch NeRF code for Blender).

  Returns:
    scalar.
  """
  if reduction not in COLOR_REDUCTIONS:
    raise ValueError(f'color loss reduction {reduction!r}; use one of {COLOR_REDUCTIONS}.')
  total = jnp.sum(lossmult * jnp.sum((rgb - target)**2, axis=-1, keepdims=True))
  ray_weight = jnp.maximum(jnp.sum(jnp.broadcast_to(lossmult, rgb.shape[:-1] + (1,))), 1e-10)
  loss = total / ray_weight
  return loss if reduction == 'sum_channels' else loss / rgb.shape[-1]


def level_weights(num_levels, coarse_mult):
  """Loss weight of each level: `coarse_mult` for all but the last, 1 for the last."""
  return [coarse_mult] * (num_levels - 1) + [1.0]


def per_channel_mse(loss, reduction, num_channels=3):
  """The per-channel MSE that a `color_loss` value with `reduction` stands for (for PSNR)."""
  return loss / num_channels if reduction == 'sum_channels' else loss


def mse_to_psnr(mse):
  """PSNR in dB of a per-channel MSE for images in [0, 1] (max value 1)."""
  return -10.0 * jnp.log10(jnp.maximum(mse, 1e-10))


def occlusion_mask(sample_rgb, reg_range, wb_prior=False, wb_range=15, white_threshold=0.99,
                   black_threshold=0.01):
  """Which samples L_occ penalizes; [N, S] in {0, 1}, no gradient.

  The first `reg_range` samples of every ray; with the background prior (DTU), also samples among
  the first `wb_range` whose mean colour is > white_threshold or < black_threshold.

  Args:
    sample_rgb: [N, S, 3] per-sample colours of the level the loss is computed on.
    reg_range: M, the number of samples nearest the camera that are penalized (0 disables).
    wb_prior, wb_range, white_threshold, black_threshold: the black/white background prior.
  """
  num_samples = sample_rgb.shape[-2]
  index = jnp.arange(num_samples)
  mask = jnp.broadcast_to(index < reg_range, sample_rgb.shape[:-1]).astype(jnp.float32)
  if wb_prior:
    mean_rgb = jnp.mean(jax.lax.stop_gradient(sample_rgb), axis=-1)
    extreme = (mean_rgb > white_threshold) | (mean_rgb < black_threshold)
    mask = jnp.maximum(mask, (extreme & (index < wb_range)).astype(jnp.float32))
  return mask


def occlusion_loss(density, sample_rgb, reg_range, wb_prior=False, wb_range=15):
  """FreeNeRF's L_occ: mean of density * mask over ALL samples (as the release normalizes).

  Args:
    density: [N, S] densities of the second (fine) level.
    sample_rgb: [N, S, 3] their colours (used only by the background prior).
    reg_range, wb_prior, wb_range: see `occlusion_mask`.

  Returns:
    scalar, unweighted (the caller multiplies by its weight, 0.01 in the paper).
  """
  mask = occlusion_mask(sample_rgb, reg_range, wb_prior, wb_range)
  return jnp.mean(density * mask)


TV_KINDS = ('l2', 'l1')


def depth_tv_map(depth, weighting=None, kind='l2'):
  """RegNeRF's depth smoothness per pixel of rendered patches (the release's compute_tv_norm).

  For the top-left (P - 1) x (P - 1) pixels of each patch, the difference to the right and to
  the lower neighbour: (d00 - d01)^2 + (d00 - d10)^2 ('l2') or their absolute values ('l1'),
  times `weighting` when given (RegNeRF: the stop-gradient opacity of pixel 00). The loss is the
  mean of this map.

  Args:
    depth: [N, P, P] rendered depth of N patches.
    weighting: optional [N, P - 1, P - 1].
    kind: 'l2' or 'l1'.

  Returns:
    [N, P - 1, P - 1].
  """
  if kind not in TV_KINDS:
    raise ValueError(f'depth TV kind {kind!r}; use one of {TV_KINDS}.')
  d00, d01, d10 = depth[:, :-1, :-1], depth[:, :-1, 1:], depth[:, 1:, :-1]
  norm = jnp.square if kind == 'l2' else jnp.abs
  tv = norm(d00 - d01) + norm(d00 - d10)
  return tv if weighting is None else tv * weighting


def distortion_loss(t_vals, weights):
  """mip-NeRF 360's distortion loss of a step function of weights over intervals, per ray, mean.

  L = sum_ij w_i w_j |m_i - m_j| + 1/3 sum_i w_i^2 (t_{i+1} - t_i), with interval mid-points m_i.
  This is exactly the double integral of w(s) w(u) |s - u| for the piecewise-constant density
  w(s) = w_i / (t_{i+1} - t_i) on interval i. The double sum is evaluated in O(S) with running sums
  (2 sum_i w_i (m_i W_<i - (w m)_<i), valid for sorted t_vals). Pass t_vals normalized to [0, 1]
  (s-space) to make the loss independent of the scene's scale, or raw distances.

  Args:
    t_vals: [..., S + 1] sorted interval edges.
    weights: [..., S] compositing weights.

  Returns:
    scalar: the mean over rays.
  """
  mids = 0.5 * (t_vals[..., 1:] + t_vals[..., :-1])
  widths = t_vals[..., 1:] - t_vals[..., :-1]
  weight_before = jnp.cumsum(weights, axis=-1) - weights
  moment_before = jnp.cumsum(weights * mids, axis=-1) - weights * mids
  inter = 2.0 * jnp.sum(weights * (mids * weight_before - moment_before), axis=-1)
  intra = jnp.sum(weights**2 * widths, axis=-1) / 3.0
  return jnp.mean(inter + intra)
