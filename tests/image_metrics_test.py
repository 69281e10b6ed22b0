"""Image metrics: PSNR, Average error, and the DTU object metrics (masks, white background)."""
import numpy as np
import pytest

from internal import image_metrics


def test_psnr_of_a_known_mse():
  target = np.full((4, 5, 3), 0.5)
  assert image_metrics.psnr(target + 0.1, target) == pytest.approx(20.0)  # MSE 0.01
  assert image_metrics.psnr(target + 0.01, target) == pytest.approx(40.0)  # MSE 1e-4


def test_average_error_closed_form():
  assert image_metrics.average_error(1e-3, 0.91, 0.3) == pytest.approx(
      (1e-3 * 0.3 * 0.3)**(1 / 3))
  assert image_metrics.average_error(0.01, 0.0, 0.1) == pytest.approx(0.1)  # sqrt(1 - 0) = 1
  assert image_metrics.average_error(0.01, 1.0 + 1e-12, 0.1) == 0.0  # SSIM rounding above 1


def test_object_psnr_uses_mask_pixels_only():
  """2x2 image, mask on the left column: errors 0.1 there, 0.5 on the right column."""
  target = np.zeros((2, 2, 3))
  pred = target.copy()
  pred[:, 0] = 0.1
  pred[:, 1] = 0.5
  mask = np.array([[True, False], [True, False]])
  assert image_metrics.psnr(pred, target, mask) == pytest.approx(20.0)
  assert image_metrics.psnr(pred, target) == pytest.approx(-10 * np.log10((0.01 + 0.25) / 2))


def test_white_background_sets_only_unmasked_pixels():
  image = np.full((2, 3, 3), 0.25)
  mask = np.array([[True, False, True], [False, False, True]])
  out = image_metrics.white_background(image, mask)
  np.testing.assert_array_equal(out[mask], 0.25)
  np.testing.assert_array_equal(out[~mask], 1.0)


def _pair(seed=0, size=32):
  rng = np.random.default_rng(seed)
  target = rng.random((size, size, 3))
  pred = np.clip(target + 0.05 * rng.standard_normal(target.shape), 0, 1)
  mask = np.zeros((size, size), bool)
  mask[8:24, 6:20] = True
  return pred, target, mask


def test_object_ssim_and_lpips_see_white_backgrounds():
  pred, target, mask = _pair()
  seen = []

  def fake_lpips(a, b):
    seen.append((a, b))
    return 0.2

  m = image_metrics.image_metrics_for_view(pred, target, mask, lpips_fn=fake_lpips)
  white_pred = image_metrics.white_background(pred, mask)
  white_target = image_metrics.white_background(target, mask)
  assert m['object_ssim'] == pytest.approx(image_metrics.ssim(white_pred, white_target))
  assert m['ssim'] == pytest.approx(image_metrics.ssim(pred, target))
  assert m['object_ssim'] != pytest.approx(m['ssim'])
  (full_a, full_b), (obj_a, obj_b) = seen  # full image first, then the object pair
  np.testing.assert_array_equal(full_a, pred)
  np.testing.assert_array_equal(obj_a, white_pred)
  np.testing.assert_array_equal(obj_b, white_target)
  assert m['object_psnr'] == pytest.approx(image_metrics.psnr(pred, target, mask))
  assert m['object_mse'] == pytest.approx(np.mean((pred - target)[mask]**2))
  assert m['object_average'] == pytest.approx(
      image_metrics.average_error(m['object_mse'], m['object_ssim'], 0.2))
  assert m['average'] == pytest.approx(image_metrics.average_error(m['mse'], m['ssim'], 0.2))


def test_metrics_for_view_without_mask_or_lpips():
  pred, target, _ = _pair(1)
  m = image_metrics.image_metrics_for_view(pred, target, ssim_window='gaussian')
  assert set(m) == {'mse', 'psnr', 'ssim', 'lpips', 'average'}
  assert m['lpips'] is None and m['average'] is None
  assert m['ssim'] == pytest.approx(image_metrics.ssim(pred, target, window='gaussian'))


def test_mask_of_the_wrong_shape_raises():
  pred, target, mask = _pair()
  with pytest.raises(ValueError, match='mask shape'):
    image_metrics.image_metrics_for_view(pred, target, mask[:10])
