"""Image quality metrics computed on the host (numpy / scikit-image)."""
import numpy as np
import skimage.metrics

SSIM_WINDOWS = ('uniform', 'gaussian')


def mse(image, target, mask=None):
  """Mean squared error per channel over all pixels, or over pixels where mask [H, W] is true."""
  diff = (np.asarray(image, np.float64) - np.asarray(target, np.float64))**2
  if mask is not None:
    diff = diff[np.asarray(mask, bool)]
  return float(np.mean(diff)) if diff.size else float('nan')


def psnr(image, target, mask=None):
  """-10 log10(MSE), images in [0, 1]; [H, W, 3] each."""
  return float(-10.0 * np.log10(max(mse(image, target, mask), 1e-10)))


def ssim(image, target, window='uniform'):
  """SSIM of [H, W, 3] images in [0, 1].

  window 'uniform': scikit-image's default 7x7 uniform window (what the release used);
  'gaussian': mip-NeRF's Gaussian window (sigma 1.5, population covariance).
  """
  if window not in SSIM_WINDOWS:
    raise ValueError(f'Unknown SSIM window {window!r}; use one of {SSIM_WINDOWS}.')
  kwargs = {'gaussian_weights': True, 'sigma': 1.5,
            'use_sample_covariance': False} if window == 'gaussian' else {}
  return float(skimage.metrics.structural_similarity(
      np.asarray(image, np.float64), np.asarray(target, np.float64), data_range=1.0,
      channel_axis=-1, **kwargs))


def depth_errors(depth, target_depth, valid=None):
  """Mean absolute and root-mean-square depth errors over valid pixels ([H, W] each)."""
  depth, target_depth = np.asarray(depth, np.float64), np.asarray(target_depth, np.float64)
  valid = np.isfinite(target_depth) & (target_depth > 0) if valid is None else np.asarray(valid, bool)
  if not valid.any():
    return {'depth_mae': float('nan'), 'depth_rmse': float('nan')}
  err = depth[valid] - target_depth[valid]
  return {'depth_mae': float(np.mean(np.abs(err))), 'depth_rmse': float(np.sqrt(np.mean(err**2)))}
