"""Training losses. Each takes arrays and explicit weights and returns a scalar; none reads config."""
import jax
import jax.numpy as jnp


def color_mse(rgb, target, lossmult):
  """Mean squared error per colour channel, weighted per ray.

  Args:
    rgb: [N, 3] rendered colours; target: [N, 3]; lossmult: [N, 1] ray weights.

  Returns:
    scalar: sum(lossmult * (rgb - target)^2) / (3 * sum(lossmult)).
  """
  weights = jnp.broadcast_to(lossmult, rgb.shape)
  return jnp.sum(weights * (rgb - target)**2) / jnp.maximum(jnp.sum(weights), 1e-10)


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


def depth_tv_loss(depth, acc):
  """RegNeRF's depth smoothness on rendered patches, weighted by stop-gradient opacity.

  For every pair (p, q) of horizontally or vertically neighbouring pixels of a patch the term is
  sg(acc_p * acc_q) * (d_p - d_q)^2: the product of the two pixels' accumulated opacities, without
  gradient, so that pairs where either ray sees (almost) nothing, whose expected depth is
  meaningless, count little, and the loss cannot be lowered by changing the opacity. The loss is
  the mean over the P (P - 1) horizontal pairs plus the mean over the P (P - 1) vertical pairs
  (so a depth ramp d = a i + b j at unit opacity costs a^2 + b^2), averaged over patches.

  Args:
    depth: [N, P, P] rendered (expected) depth of N patches of P x P pixels.
    acc: [N, P, P] accumulated opacity of the same rays.

  Returns:
    scalar, unweighted.
  """
  weight = jax.lax.stop_gradient(acc)
  horizontal = weight[:, :, :-1] * weight[:, :, 1:] * (depth[:, :, :-1] - depth[:, :, 1:])**2
  vertical = weight[:, :-1, :] * weight[:, 1:, :] * (depth[:, :-1, :] - depth[:, 1:, :])**2
  return jnp.mean(horizontal) + jnp.mean(vertical)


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
