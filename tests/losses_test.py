"""Tests of internal/core/losses.py against numpy references."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from internal.core import losses
from tests.helpers import float64_reference as ref

_occ_loss = jax.jit(losses.occlusion_loss, static_argnums=(2, 3, 4))
_occ_mask = jax.jit(losses.occlusion_mask, static_argnums=(1, 2, 3))


def test_color_loss_with_lossmult_sums_the_channels_as_the_release():
  rng = np.random.default_rng(0)
  rgb = rng.uniform(size=(50, 3)).astype(np.float32)
  target = rng.uniform(size=(50, 3)).astype(np.float32)
  lossmult = rng.uniform(0, 2, (50, 1)).astype(np.float32)
  lossmult[:10] = 0.0
  got = float(losses.color_loss(rgb, target, lossmult))
  r, t, m = (a.astype(np.float64) for a in (rgb, target, lossmult))
  expected = np.sum(m * (r - t)**2) / np.sum(m)  # the release: 3 x the per-channel MSE
  assert got == pytest.approx(expected, rel=1e-5)
  mean = float(losses.color_loss(rgb, target, lossmult, 'mean'))
  assert mean == pytest.approx(expected / 3, rel=1e-5)
  assert float(losses.per_channel_mse(got, 'sum_channels')) == pytest.approx(mean, rel=1e-6)
  assert float(losses.per_channel_mse(mean, 'mean')) == mean
  # unit weights: 'mean' is the plain per-channel mean
  ones = np.ones((50, 1), np.float32)
  assert float(losses.color_loss(rgb, target, ones, 'mean')) == pytest.approx(np.mean((r - t)**2),
                                                                              rel=1e-5)
  # rays with zero weight do not matter at all
  target2 = target.copy()
  target2[:10] = 123.0
  assert float(losses.color_loss(rgb, target2, lossmult)) == pytest.approx(got, rel=1e-6)
  with pytest.raises(ValueError, match='sum_channels'):
    losses.color_loss(rgb, target, ones, 'median')


def test_color_loss_all_zero_lossmult_is_finite():
  z = np.zeros((4, 3), np.float32)
  for reduction in losses.COLOR_REDUCTIONS:
    assert float(losses.color_loss(z + 1, z, np.zeros((4, 1), np.float32), reduction)) == 0.0


@pytest.mark.parametrize('mse', [1.0, 0.1, 1e-2, 1e-3, 2.5e-4, 1e-8])
def test_mse_to_psnr(mse):
  assert float(losses.mse_to_psnr(jnp.float32(mse))) == pytest.approx(-10 * np.log10(mse),
                                                                      rel=1e-6, abs=1e-5)


def test_mse_to_psnr_of_zero_is_finite():
  assert float(losses.mse_to_psnr(jnp.float32(0.0))) == pytest.approx(100.0)


def _occ_problem(seed, n=16, s=24):
  rng = np.random.default_rng(seed)
  density = rng.exponential(2.0, (n, s)).astype(np.float32)
  sample_rgb = rng.uniform(0, 1, (n, s, 3)).astype(np.float32)
  # plant background-coloured samples, inside and outside the prior's 15-sample range
  sample_rgb[0, 3] = 0.995
  sample_rgb[1, 12] = 0.002
  sample_rgb[2, 14] = [0.999, 0.995, 0.99]  # mean 0.99467 > 0.99
  sample_rgb[3, 15] = 1.0  # outside the first 15
  sample_rgb[4, 20] = 0.0  # outside
  sample_rgb[5, 7] = [0.9895, 0.9895, 0.9895]  # mean just below 0.99
  sample_rgb[6, 8] = [0.012, 0.009, 0.011]  # mean ~0.01067: not < 0.01
  return density, sample_rgb


@pytest.mark.parametrize('reg_range', [0, 1, 10, 20, 24])
@pytest.mark.parametrize('wb_prior', [False, True])
def test_occlusion_loss_and_mask_match_numpy(reg_range, wb_prior):
  density, sample_rgb = _occ_problem(1)
  expected, expected_mask = ref.occlusion_loss(density, sample_rgb, reg_range, wb_prior, 15)
  got_mask = np.asarray(_occ_mask(sample_rgb, reg_range, wb_prior, 15))
  np.testing.assert_array_equal(got_mask, expected_mask)
  got = float(_occ_loss(density, sample_rgb, reg_range, wb_prior, 15))
  assert got == pytest.approx(expected, rel=1e-5, abs=1e-12)


def test_occlusion_loss_is_mean_over_all_samples():
  """Normalized by N * S (all samples), not by N * M: the release's normalization."""
  density = np.ones((4, 32), np.float32)
  rgb = np.full((4, 32, 3), 0.5, np.float32)
  assert float(_occ_loss(density, rgb, 10, False, 15)) == pytest.approx(10 / 32, rel=1e-6)
  assert float(_occ_loss(density, rgb, 0, False, 15)) == 0.0
  assert float(_occ_loss(density, rgb, 32, False, 15)) == pytest.approx(1.0, rel=1e-6)
  assert float(_occ_loss(density, rgb, 100, False, 15)) == pytest.approx(1.0, rel=1e-6)


def test_occlusion_mask_background_prior_cases():
  _, sample_rgb = _occ_problem(2)
  mask = np.asarray(_occ_mask(sample_rgb, 0, True, 15))
  assert mask[0, 3] == 1 and mask[1, 12] == 1 and mask[2, 14] == 1
  assert mask[3, 15] == 0 and mask[4, 20] == 0  # beyond the first 15 samples
  assert mask[5, 7] == 0 and mask[6, 8] == 0  # just inside the thresholds
  assert np.all(np.asarray(_occ_mask(sample_rgb, 0, False, 15)) == 0)


def test_occlusion_loss_gradient():
  """d L_occ / d density = mask / (N S); no gradient through the colours (mask is constant)."""
  density, sample_rgb = _occ_problem(3)
  g_d, g_c = jax.jit(jax.grad(losses.occlusion_loss, argnums=(0, 1)),
                     static_argnums=(2, 3, 4))(density, sample_rgb, 10, True, 15)
  _, mask = ref.occlusion_loss(density, sample_rgb, 10, True, 15)
  np.testing.assert_allclose(np.asarray(g_d), mask / density.size, rtol=1e-6)
  assert np.all(np.asarray(g_c) == 0)


def _distortion_brute_force(t_vals, weights):
  """The brief's formula as a literal double loop, float64, mean over rays."""
  t, w = np.asarray(t_vals, np.float64), np.asarray(weights, np.float64)
  total = 0.0
  for tr, wr in zip(t.reshape(-1, t.shape[-1]), w.reshape(-1, w.shape[-1])):
    mids = 0.5 * (tr[1:] + tr[:-1])
    inter = sum(wr[i] * wr[j] * abs(mids[i] - mids[j]) for i in range(len(wr))
                for j in range(len(wr)))
    total += inter + sum(wr**2 * np.diff(tr)) / 3
  return total / (t.size // t.shape[-1])


def _random_rays(rng, shape, num_samples):
  t = np.sort(rng.uniform(0, 1, shape + (num_samples + 1,)), axis=-1)
  w = rng.uniform(size=shape + (num_samples,))
  w = w / w.sum(-1, keepdims=True) * rng.uniform(0.2, 1.0, shape + (1,))
  return t.astype(np.float32), w.astype(np.float32)


@pytest.mark.parametrize('shape,num_samples', [((7,), 5), ((3, 4), 16), ((2,), 1)])
def test_distortion_loss_equals_the_double_sum(shape, num_samples):
  t, w = _random_rays(np.random.default_rng(num_samples), shape, num_samples)
  got = float(jax.jit(losses.distortion_loss)(t, w))
  assert got == pytest.approx(_distortion_brute_force(t, w), rel=2e-5)


def test_distortion_loss_is_the_double_integral_of_the_step_function():
  """Monte Carlo of int int w(s) w(u) |s - u| ds du for w(s) = w_i / (t_{i+1} - t_i) on
  interval i: (sum w)^2 E|s - u| with s, u drawn independently from the normalized step density."""
  rng = np.random.default_rng(3)
  t, w = _random_rays(rng, (1,), 6)
  t64, w64 = t[0].astype(np.float64), w[0].astype(np.float64)
  n = 400_000
  draw = lambda: (lambda i: rng.uniform(t64[i], t64[i + 1]))(
      rng.choice(6, size=n, p=w64 / w64.sum()))
  samples = np.abs(draw() - draw())
  estimate = w64.sum()**2 * samples.mean()
  stderr = w64.sum()**2 * samples.std() / np.sqrt(n)
  got = float(losses.distortion_loss(t, w))
  assert abs(got - estimate) < 4 * stderr, (got, estimate, stderr)


@pytest.mark.slow
def test_distortion_loss_special_cases_and_gradient():
  # all weight in one interval of width d: only the intra term, w^2 d / 3
  t = np.float32([[0.0, 0.2, 0.5, 1.0]])
  w = np.float32([[0.0, 0.9, 0.0]])
  assert float(losses.distortion_loss(t, w)) == pytest.approx(0.81 * 0.3 / 3, rel=1e-6)
  # two point-like masses far apart: 2 w1 w2 |m1 - m2|
  t = np.float32([[0.0, 1e-4, 0.9999, 1.0]])
  w = np.float32([[0.5, 0.0, 0.5]])
  assert float(losses.distortion_loss(t, w)) == pytest.approx(2 * 0.25 * 0.99995, rel=1e-4)
  # zero weights: zero loss, finite gradient
  zeros = np.zeros((2, 3), np.float32)
  t = np.float32([[0, 1, 2, 3]] * 2)
  assert float(losses.distortion_loss(t, zeros)) == 0.0
  t, w = _random_rays(np.random.default_rng(5), (4,), 8)
  g_t, g_w = jax.grad(losses.distortion_loss, argnums=(0, 1))(t, w)
  assert np.all(np.isfinite(g_t)) and np.all(np.isfinite(g_w))
