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
