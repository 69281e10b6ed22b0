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


def depth_median_relative_error(depth, target_depth, valid):
  """Median over valid pixels of |depth - target| / target ([H, W] each; NaN when none is valid).

  Scale-free, so it reads the same on every scene: 0.37 means the typical pixel is 37 % off.
  """
  depth, target_depth = np.asarray(depth, np.float64), np.asarray(target_depth, np.float64)
  valid = np.asarray(valid, bool) & np.isfinite(target_depth) & (target_depth > 0)
  if not valid.any():
    return float('nan')
  return float(np.median(np.abs(depth[valid] - target_depth[valid]) / target_depth[valid]))


def average_error(mse_value, ssim_value, lpips_value):
  """The "Average" error: geometric mean of (MSE, sqrt(1 - SSIM), LPIPS); lower is better.

  1 - SSIM is clipped at 0, so an SSIM that rounds above 1 gives 0 rather than NaN.
  """
  dssim = np.sqrt(max(1.0 - float(ssim_value), 0.0))
  return float(np.cbrt(float(mse_value) * dssim * float(lpips_value)))


def white_background(image, mask):
  """image [H, W, 3] with the pixels where mask [H, W] is False set to white (1.0)."""
  image = np.asarray(image, np.float64)
  return np.where(np.asarray(mask, bool)[..., None], image, 1.0)


def _quality(pred_rgb, target_rgb, lpips_fn, ssim_window, error_mask=None):
  """MSE (over error_mask pixels when given), PSNR, SSIM, LPIPS and Average of one image pair."""
  err = mse(pred_rgb, target_rgb, error_mask)
  metrics = {'mse': err, 'psnr': psnr(pred_rgb, target_rgb, error_mask),
             'ssim': ssim(pred_rgb, target_rgb, window=ssim_window), 'lpips': None, 'average': None}
  if lpips_fn is not None:
    metrics['lpips'] = float(lpips_fn(pred_rgb, target_rgb))
    metrics['average'] = average_error(err, metrics['ssim'], metrics['lpips'])
  return metrics


def image_metrics_for_view(pred_rgb, target_rgb, mask=None, lpips_fn=None, ssim_window='uniform'):
  """Full-image metrics of one view and, when an object mask is given, the object metrics.

  Full-image metrics use every pixel. Object metrics (the DTU protocol): PSNR (and the MSE of the
  Average) over the mask pixels only; SSIM and LPIPS on images whose background (mask False) is
  set to white in both the prediction and the target.

  Args:
    pred_rgb, target_rgb: [H, W, 3] in [0, 1].
    mask: [H, W] bool object mask, or None.
    lpips_fn: `(image, target) -> float` (e.g. internal.core.lpips.make_lpips_fn()), or None to
      leave 'lpips' and 'average' as None.
    ssim_window: 'uniform' or 'gaussian' (see `ssim`).

  Returns:
    {'mse', 'psnr', 'ssim', 'lpips', 'average'} plus the same keys prefixed 'object_' when a mask
    is given.
  """
  metrics = _quality(pred_rgb, target_rgb, lpips_fn, ssim_window)
  if mask is not None:
    mask = np.asarray(mask, bool)
    if mask.shape != np.shape(target_rgb)[:2]:
      raise ValueError(f'object mask shape {mask.shape} does not match the image '
                       f'{np.shape(target_rgb)[:2]}')
    masked = _quality(white_background(pred_rgb, mask), white_background(target_rgb, mask),
                      lpips_fn, ssim_window, error_mask=mask)
    metrics.update({'object_' + k: v for k, v in masked.items()})
  return metrics
