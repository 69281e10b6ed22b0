"""Image metrics: PSNR, SSIM (against a from-the-formula reference), depth errors, the Average
error, and the DTU object metrics (masks, white background).

Every expected number below is worked out by hand (the arithmetic is in the comments) or comes
from tests/helpers/reference_ssim.py, which never calls scikit-image or internal/.
"""
import numpy as np
import pytest

from internal.core import image_metrics
from tests.helpers import reference_ssim

C1 = (0.01 * 1.0)**2  # (K1 L)^2 = 1e-4, data range L = 1
C2 = (0.03 * 1.0)**2  # (K2 L)^2 = 9e-4


# ---------------------------------------------------------------------------------------------
# PSNR and MSE.


def test_psnr_of_a_known_mse():
  target = np.full((4, 5, 3), 0.5)
  assert image_metrics.psnr(target + 0.1, target) == pytest.approx(20.0)  # MSE 0.01
  assert image_metrics.psnr(target + 0.01, target) == pytest.approx(40.0)  # MSE 1e-4


def test_psnr_of_a_hand_worked_mse():
  """Errors 0.1, 0.2, 0.3, 0.4 on four pixels (every channel): MSE (0.01 + 0.04 + 0.09 + 0.16) / 4
  = 0.075, PSNR = -10 log10(0.075) = 11.249387366083..."""
  target = np.zeros((2, 2, 3))
  pred = target + np.array([[0.1, 0.2], [0.3, 0.4]])[..., None]
  assert image_metrics.mse(pred, target) == pytest.approx(0.075, rel=1e-12)
  assert image_metrics.psnr(pred, target) == pytest.approx(11.249387366083, rel=1e-11)
  # A perfect prediction reads 100 dB (MSE floored at 1e-10), not inf.
  assert image_metrics.psnr(target, target) == pytest.approx(100.0)


def test_object_psnr_uses_mask_pixels_only():
  """2x2 image, mask on the left column: errors 0.1 there, 0.5 on the right column."""
  target = np.zeros((2, 2, 3))
  pred = target.copy()
  pred[:, 0] = 0.1
  pred[:, 1] = 0.5
  mask = np.array([[True, False], [True, False]])
  assert image_metrics.mse(pred, target, mask) == pytest.approx(0.01)
  assert image_metrics.psnr(pred, target, mask) == pytest.approx(20.0)
  # All pixels: MSE (0.01 + 0.25) / 2 = 0.13, PSNR = -10 log10(0.13) = 8.860566476931...
  assert image_metrics.psnr(pred, target) == pytest.approx(8.860566476931, rel=1e-11)
  assert np.isnan(image_metrics.mse(pred, target, np.zeros((2, 2), bool)))


# ---------------------------------------------------------------------------------------------
# SSIM: hand-worked cases.


def test_ssim_of_constant_images():
  """Zero variance: SSIM = (2 mu_x mu_y + C1) / (mu_x^2 + mu_y^2 + C1) * (0 + C2) / (0 + C2).

  mu_x = 0.5, mu_y = 0.25: (0.25 + 1e-4) / (0.3125 + 1e-4) = 0.2501 / 0.3126 = 0.80006397952655...
  (with data range 2, C1 = 4e-4, it would be 0.2504 / 0.3129 = 0.80025...)."""
  for shape in [(7, 7, 3), (9, 12, 3), (11, 11, 3), (13, 17, 3)]:
    x, y = np.full(shape, 0.5), np.full(shape, 0.25)
    assert image_metrics.ssim(x, y) == pytest.approx(0.80006397952655, abs=1e-13), shape
    if min(shape[:2]) >= 11:
      assert image_metrics.ssim(x, y, window='gaussian') == pytest.approx(
          0.80006397952655, abs=1e-13), shape
    assert image_metrics.ssim(x, x) == 1.0


def test_ssim_of_a_7x7_image_is_one_sample_covariance_window():
  """7x7 is the smallest legal uniform image: the 3 px crop leaves only the centre pixel, whose
  7x7 window is the whole image (no padding involved).

  x: row 0 is 0.7, the other 42 pixels 0. mu_x = 4.9 / 49 = 0.1; squared deviations
  7 * 0.6^2 + 42 * 0.1^2 = 2.52 + 0.42 = 2.94; sample variance 2.94 / 48 = 0.06125
  (the population variance 2.94 / 49 = 0.06 would be wrong).
  """
  x = np.zeros((7, 7, 3))
  x[0] = 0.7
  # y = 0.1 everywhere: mu_y = mu_x so the luminance term is 1, cov 0, var_y 0:
  # SSIM = C2 / (0.06125 + C2) = 9e-4 / 0.06215 = 0.014481094127111...
  # (population covariance: 9e-4 / 0.0609 = 0.014778...).
  assert image_metrics.ssim(x, np.full_like(x, 0.1)) == pytest.approx(0.014481094127111, abs=1e-13)
  # y = 0.5 x + 0.05: mu_y = 0.1, var_y = 0.25 * 0.06125, cov = 0.5 * 0.06125:
  # SSIM = (0.06125 + 9e-4) / (1.25 * 0.06125 + 9e-4) = 0.06215 / 0.0774625 = 0.80232370501855...
  assert image_metrics.ssim(x, 0.5 * x + 0.05) == pytest.approx(0.80232370501855, abs=1e-13)


def test_gaussian_ssim_of_an_11x11_impulse():
  """11x11 is the smallest legal Gaussian image: only the centre window is 'valid'.

  x: 1 at the centre, 0 elsewhere. The 1-D taps are exp(-k^2 / (2 * 1.5^2)) = exp(-k^2 / 4.5),
  k = -5..5: 1, 0.80073740291681, 0.41111229050719, 0.13533528323661, 0.02856550078455,
  0.00386592013947 (k = 0..5), sum S = 1 + 2 * 1.37962620111... = 3.75923279516926. The centre
  weight is w0 = 1 / S^2 = 0.07076223776395, so mu_x = w0 and the population variance is
  w0 - w0^2 = 0.06575494347059.
  y = 0.5 x: mu_y = w0 / 2, var_y = var_x / 4, cov = var_x / 2:
    luminance (w0^2 + C1) / (1.25 w0^2 + C1) = 0.80314509031272
    contrast-structure (var_x + C2) / (1.25 var_x + C2) = 0.80216622974736
    SSIM = 0.64425586903626.
  """
  x = np.zeros((11, 11, 3))
  x[5, 5] = 1.0
  assert image_metrics.ssim(x, 0.5 * x, window='gaussian') == pytest.approx(
      0.64425586903626, abs=1e-12)


# ---------------------------------------------------------------------------------------------
# SSIM against the from-the-formula reference.


def _structured_pairs(h, w, rng):
  """(name, image, target) pairs of [h, w, 3] images in [0, 1]."""
  yy, xx = np.meshgrid(np.linspace(0, 1, h), np.linspace(0, 1, w), indexing='ij')
  ramp = np.stack([xx, yy, 0.5 * (xx + yy)], -1)
  checker = (((np.arange(h)[:, None] + np.arange(w)[None]) % 2)[..., None] * np.ones(3))
  step = np.broadcast_to((np.arange(w) >= w // 2)[None, :, None], (h, w, 3)).astype(float)
  noise = rng.random((h, w, 3))
  near_flat = 0.5 + 1e-3 * rng.standard_normal((h, w, 3))
  binary = (rng.random((h, w, 3)) > 0.5).astype(float)
  return [
      ('noisy', np.clip(noise + 0.08 * rng.standard_normal(noise.shape), 0, 1), noise),
      ('independent', rng.random((h, w, 3)), noise),
      ('ramp_vs_square', ramp**2, ramp),
      ('checker_vs_inverse', 1 - checker, checker),
      ('checker_vs_dim', 0.3 + 0.4 * checker, checker),
      ('step_vs_ramp', step, ramp),
      ('near_flat', near_flat, np.full((h, w, 3), 0.5)),
      ('binary_vs_noise', binary, noise),
      ('identical', noise, noise),
  ]


@pytest.mark.parametrize('shape', [(7, 7), (7, 10), (9, 7), (13, 16), (32, 41)])
def test_uniform_ssim_matches_the_reference(shape):
  rng = np.random.default_rng(shape[0] * 100 + shape[1])
  for name, image, target in _structured_pairs(*shape, rng):
    ours = image_metrics.ssim(image, target)
    ref = reference_ssim.ssim(image, target, window='uniform')
    assert ours == pytest.approx(ref, abs=1e-12), name


@pytest.mark.parametrize('shape', [(11, 11), (11, 15), (14, 11), (24, 33)])
def test_gaussian_ssim_matches_the_reference(shape):
  rng = np.random.default_rng(shape[0] * 100 + shape[1] + 7)
  for name, image, target in _structured_pairs(*shape, rng):
    ours = image_metrics.ssim(image, target, window='gaussian')
    ref = reference_ssim.ssim(image, target, window='gaussian')
    assert ours == pytest.approx(ref, abs=1e-12), name


def test_reference_windows_tell_the_variants_apart():
  """The two windows disagree on every non-identical structured pair by far more than the 1e-12
  tolerance, so matching one is not matching the other by accident."""
  rng = np.random.default_rng(3)
  for name, image, target in _structured_pairs(16, 16, rng)[:-1]:
    uniform = reference_ssim.ssim(image, target, 'uniform')
    gaussian = reference_ssim.ssim(image, target, 'gaussian')
    assert abs(uniform - gaussian) > 1e-6, name
    assert abs(image_metrics.ssim(image, target) - gaussian) > 1e-6, name
    assert abs(image_metrics.ssim(image, target, 'gaussian') - uniform) > 1e-6, name


def test_ssim_rejects_unknown_window_and_small_images():
  x = np.zeros((11, 11, 3))
  with pytest.raises(ValueError, match='Unknown SSIM window'):
    image_metrics.ssim(x, x, window='box')
  with pytest.raises(ValueError):
    image_metrics.ssim(np.zeros((6, 9, 3)), np.zeros((6, 9, 3)))
  with pytest.raises(ValueError):
    image_metrics.ssim(np.zeros((10, 12, 3)), np.zeros((10, 12, 3)), window='gaussian')


# ---------------------------------------------------------------------------------------------
# The Average error.


def test_average_error_closed_form():
  # cbrt(1e-3 * sqrt(1 - 0.91) * 0.3) = cbrt(1e-3 * 0.3 * 0.3) = cbrt(9e-5) = 0.044814047465571...
  assert image_metrics.average_error(1e-3, 0.91, 0.3) == pytest.approx(0.044814047465571,
                                                                       rel=1e-12)
  # cbrt(0.004 * sqrt(1 - 0.75) * 0.5) = cbrt(0.004 * 0.5 * 0.5) = cbrt(0.001) = 0.1
  assert image_metrics.average_error(0.004, 0.75, 0.5) == pytest.approx(0.1, rel=1e-12)
  # cbrt(0.01 * sqrt(1 - 0) * 0.1) = cbrt(0.001) = 0.1
  assert image_metrics.average_error(0.01, 0.0, 0.1) == pytest.approx(0.1, rel=1e-12)
  assert image_metrics.average_error(0.01, 1.0 + 1e-12, 0.1) == 0.0  # SSIM rounding above 1


# ---------------------------------------------------------------------------------------------
# Depth errors.


def test_depth_errors_default_validity_is_finite_and_positive():
  """Valid (finite, > 0) targets at (0, 0), (0, 1), (1, 1): errors 1 - 2 = -1, 2 - 2.5 = -0.5,
  7 - 4 = 3. MAE = (1 + 0.5 + 3) / 3 = 1.5; RMSE = sqrt((1 + 0.25 + 9) / 3) = sqrt(10.25 / 3)
  = 1.848422751068...  The NaN rendered depth sits on an invalid pixel and must not leak in."""
  depth = np.array([[1.0, 2.0, 5.0, 3.0], [np.nan, 7.0, 9.0, 4.0]])
  target = np.array([[2.0, 2.5, 0.0, -1.0], [np.nan, 4.0, np.inf, -np.inf]])
  errors = image_metrics.depth_errors(depth, target)
  assert set(errors) == {'depth_mae', 'depth_rmse'}
  assert errors['depth_mae'] == pytest.approx(1.5, rel=1e-12)
  assert errors['depth_rmse'] == pytest.approx(1.848422751068, rel=1e-11)


def test_depth_errors_with_an_explicit_valid_mask():
  """valid picks (0, 0) and (1, 1): errors -1 and 3, MAE 2, RMSE sqrt((1 + 9) / 2) = sqrt(5)
  = 2.2360679774997..."""
  depth = np.array([[1.0, 2.0], [8.0, 7.0]])
  target = np.array([[2.0, 2.5], [1.0, 4.0]])
  valid = np.array([[True, False], [False, True]])
  errors = image_metrics.depth_errors(depth, target, valid)
  assert errors['depth_mae'] == pytest.approx(2.0, rel=1e-12)
  assert errors['depth_rmse'] == pytest.approx(2.2360679774997, rel=1e-12)
  none = image_metrics.depth_errors(depth, target, np.zeros((2, 2), bool))
  assert np.isnan(none['depth_mae']) and np.isnan(none['depth_rmse'])
  none = image_metrics.depth_errors(depth, np.zeros((2, 2)))  # no target > 0
  assert np.isnan(none['depth_mae']) and np.isnan(none['depth_rmse'])


def test_depth_median_relative_error():
  """Targets > 0 and finite at five pixels; |d - t| / t there:
  |1 - 2| / 2 = 0.5, |5 - 4| / 4 = 0.25, |6 - 5| / 5 = 0.2, |13 - 10| / 10 = 0.3, |6 - 3| / 3 = 1.0;
  sorted 0.2, 0.25, 0.3, 0.5, 1.0: median 0.3. (Dividing by the rendered depth instead would give
  1, 0.2, 0.1667, 0.2308, 0.5: median 0.2308.)"""
  depth = np.array([[1.0, 5.0, 6.0, 13.0], [6.0, 7.0, 9.0, 1.0]])
  target = np.array([[2.0, 4.0, 5.0, 10.0], [3.0, 0.0, np.nan, -2.0]])
  everywhere = np.ones((2, 4), bool)
  assert image_metrics.depth_median_relative_error(depth, target, everywhere) == pytest.approx(
      0.3, rel=1e-12)
  # Without (0, 0): 0.2, 0.25, 0.3, 1.0, an even count: median (0.25 + 0.3) / 2 = 0.275.
  valid = everywhere.copy()
  valid[0, 0] = False
  assert image_metrics.depth_median_relative_error(depth, target, valid) == pytest.approx(
      0.275, rel=1e-12)
  # Only (0, 1), (0, 2), (0, 3): 0.25, 0.2, 0.3 -> 0.25.
  valid = np.array([[False, True, True, True], [False, True, True, True]])
  assert image_metrics.depth_median_relative_error(depth, target, valid) == pytest.approx(
      0.25, rel=1e-12)
  # No valid pixel (the mask picks only targets that are 0, NaN or negative): NaN.
  valid = np.array([[False] * 4, [False, True, True, True]])
  assert np.isnan(image_metrics.depth_median_relative_error(depth, target, valid))
  assert np.isnan(image_metrics.depth_median_relative_error(depth, target, ~everywhere))


# ---------------------------------------------------------------------------------------------
# White background and the DTU object protocol.


def test_white_background_sets_only_unmasked_pixels():
  image = np.full((2, 3, 3), 0.25)
  mask = np.array([[True, False, True], [False, False, True]])
  out = image_metrics.white_background(image, mask)
  np.testing.assert_array_equal(out[mask], 0.25)
  np.testing.assert_array_equal(out[~mask], 1.0)


def _mean_abs_lpips(seen):
  """A stand-in LPIPS: mean |a - b|, recording its inputs."""

  def fn(a, b):
    seen.append((np.array(a), np.array(b)))
    return float(np.mean(np.abs(np.asarray(a) - np.asarray(b))))

  return fn


def test_object_protocol_worked_by_hand():
  """7x7 image; the object mask is rows 1-6 (42 pixels), row 0 (7 pixels) is background.

  target: 0.5 on the object, 0.0 on the background; pred: 0.6 on the object, 0.3 on the
  background. With r the indicator of row 0 (mean 1/7, sample variance
  (7 (6/7)^2 + 42 (1/7)^2) / 48 = 6 / 48 = 0.125), each image is a + b r, so its variance is
  b^2 * 0.125 and the covariance b_x b_y * 0.125; a 7x7 image has one SSIM window (the whole image).

  Full image: pred = 0.6 - 0.3 r, target = 0.5 - 0.5 r.
    MSE = (42 * 0.01 + 7 * 0.09) / 49 = 1.05 / 49 = 0.021428571428571; PSNR = 16.690067809585.
    mu 3.9/7, 3/7; var 0.01125, 0.03125; cov 0.01875.
    SSIM = (23.4/49 + C1) / (24.21/49 + C1) * (0.0375 + C2) / (0.0425 + C2)
         = 0.96654952116259 * 0.88479262672811 = 0.85519588969225.
    LPIPS (mean |a - b|) = (42 * 0.1 + 7 * 0.3) / 49 = 6.3 / 49 = 0.128571428571429.
    Average = cbrt(1.05/49 * sqrt(1 - 0.85519588969225) * 6.3/49) = 0.10158807036086.
  Object: PSNR over the 42 mask pixels: MSE 0.01, PSNR 20. SSIM and LPIPS on white backgrounds:
    pred = 0.6 + 0.4 r, target = 0.5 + 0.5 r (row 0 is 1.0 in both).
    mu 4.6/7, 4/7; var 0.02, 0.03125; cov 0.025.
    SSIM = (36.8/49 + C1) / (37.16/49 + C1) * (0.05 + C2) / (0.05125 + C2)
         = 0.99031344090795 * 0.97603068072867 = 0.96657630186414.
    LPIPS = 42 * 0.1 / 49 = 4.2 / 49 = 0.085714285714286 (the background no longer differs).
    Average = cbrt(0.01 * sqrt(1 - 0.96657630186414) * 4.2/49) = 0.05391299850300
    (from the object MSE 0.01, not the full-image one).
  """
  target = np.full((7, 7, 3), 0.5)
  target[0] = 0.0
  pred = np.full((7, 7, 3), 0.6)
  pred[0] = 0.3
  mask = np.ones((7, 7), bool)
  mask[0] = False
  seen = []
  m = image_metrics.image_metrics_for_view(pred, target, mask, lpips_fn=_mean_abs_lpips(seen))
  expected = {
      'mse': 0.021428571428571, 'psnr': 16.690067809585, 'ssim': 0.85519588969225,
      'lpips': 0.128571428571429, 'average': 0.10158807036086,
      'object_mse': 0.01, 'object_psnr': 20.0, 'object_ssim': 0.96657630186414,
      'object_lpips': 0.085714285714286, 'object_average': 0.05391299850300,
  }
  assert set(m) == set(expected)
  for key, value in expected.items():
    assert m[key] == pytest.approx(value, rel=1e-11, abs=1e-13), key
  # LPIPS saw the raw pair first, then both images with a white (1.0) background.
  (full_a, full_b), (obj_a, obj_b) = seen
  np.testing.assert_array_equal(full_a, pred)
  np.testing.assert_array_equal(full_b, target)
  np.testing.assert_array_equal(obj_a[0], 1.0)
  np.testing.assert_array_equal(obj_b[0], 1.0)
  np.testing.assert_array_equal(obj_a[1:], 0.6)
  np.testing.assert_array_equal(obj_b[1:], 0.5)


@pytest.mark.parametrize('window', ['uniform', 'gaussian'])
def test_object_ssim_matches_the_reference_on_white_backgrounds(window):
  """Random pair and mask: object SSIM is the reference SSIM of both images with the background
  set to 1.0 by hand here, full SSIM the reference SSIM of the raw pair."""
  rng = np.random.default_rng(11)
  target = rng.random((20, 23, 3))
  pred = np.clip(target + 0.1 * rng.standard_normal(target.shape), 0, 1)
  mask = np.zeros((20, 23), bool)
  mask[4:15, 6:19] = True
  m = image_metrics.image_metrics_for_view(pred, target, mask, ssim_window=window)
  white_pred = np.where(mask[..., None], pred, 1.0)
  white_target = np.where(mask[..., None], target, 1.0)
  assert m['ssim'] == pytest.approx(reference_ssim.ssim(pred, target, window), abs=1e-12)
  assert m['object_ssim'] == pytest.approx(
      reference_ssim.ssim(white_pred, white_target, window), abs=1e-12)
  object_mse = np.mean((pred - target)[mask]**2)
  assert m['object_mse'] == pytest.approx(object_mse, rel=1e-12)
  assert m['object_psnr'] == pytest.approx(-10 * np.log10(object_mse), rel=1e-12)
  assert m['object_lpips'] is None and m['object_average'] is None


def test_metrics_for_view_without_mask_or_lpips():
  rng = np.random.default_rng(1)
  target = rng.random((16, 16, 3))
  pred = np.clip(target + 0.05 * rng.standard_normal(target.shape), 0, 1)
  m = image_metrics.image_metrics_for_view(pred, target, ssim_window='gaussian')
  assert set(m) == {'mse', 'psnr', 'ssim', 'lpips', 'average'}
  assert m['lpips'] is None and m['average'] is None
  assert m['ssim'] == pytest.approx(reference_ssim.ssim(pred, target, 'gaussian'), abs=1e-12)


def test_mask_of_the_wrong_shape_raises():
  target = np.zeros((16, 16, 3))
  with pytest.raises(ValueError, match='mask shape'):
    image_metrics.image_metrics_for_view(target, target, np.ones((10, 16), bool))
