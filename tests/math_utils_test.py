"""Tests of internal/core/math_utils.py against float64 / exact rational references."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from internal.core import math_utils
from tests.helpers import float64_reference as ref

_reduce = jax.jit(math_utils.reduce_angle)
_sin_cos = jax.jit(math_utils.sin_cos)

# Measured over 200k uniform samples per magnitude (float32 inputs taken as exact): the error
# stays below 1e-6 up to |x| = 1e8. Beyond 2**24 the float32 n = round(x / 2 pi) is itself off by
# up to ~|x| 2**-24 / 2 pi (n has no unit precision there), so the residual grows to |r| ~ 180 at
# 2e9 and its float32 rounding dominates: measured max 2.8e-5 at 2e9, 1.3e-5 at 1e9, 6.7e-6 at 5e8.
SMALL_MAGNITUDES = [1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8]
LARGE_MAGNITUDES = [3e8, 5e8, 1e9, 2e9]


def _samples(magnitude, n=100_000, seed=0):
  rng = np.random.default_rng(seed + int(np.log10(magnitude) * 10))
  return (rng.uniform(-1, 1, n) * magnitude).astype(np.float32)


def _reduction_error(x):
  r = np.asarray(_reduce(jnp.asarray(x)), np.float64)
  reference = np.mod(x.astype(np.float64), 2 * np.pi)
  # r and the reference may differ by a multiple of 2 pi; compare on the circle.
  return np.abs(ref.wrap_to_pi(r - reference)), r


@pytest.mark.parametrize('magnitude', SMALL_MAGNITUDES)
def test_reduce_angle_matches_float64_mod(magnitude):
  x = _samples(magnitude)
  err, r = _reduction_error(x)
  assert np.all(np.isfinite(r))
  assert err.max() <= 2e-6, f'max abs error {err.max():.3g} at |x| <= {magnitude:g}'
  # n = round(x / 2 pi) is rounded in float32, so it can be off by one near half-integers, and by
  # ~|x| 2**-24 / 2 pi above 2**24 (|r| measured <= 7.2 at 1e8): the documented [-3 pi, 3 pi].
  assert np.abs(r).max() <= 3 * np.pi
  if magnitude <= 1e3:
    assert np.abs(r).max() <= np.pi + 1e-5


@pytest.mark.parametrize('magnitude', LARGE_MAGNITUDES)
def test_reduce_angle_large_magnitudes_bound(magnitude):
  x = _samples(magnitude)
  err, r = _reduction_error(x)
  assert np.all(np.isfinite(r))
  # Measured bound: |error| <= 2e-6 + 1.6e-14 |x| (2.8e-5 at 2e9). The residual is no longer
  # within 3 pi there (measured |r| up to ~181 at 2e9), but bounded by 2 pi (1 + |x| 2**-23 / 2 pi).
  assert np.abs(r).max() <= 2 * np.pi * (1 + magnitude * 2.0**-23 / (2 * np.pi))
  bound = 2e-6 + 1.6e-14 * np.abs(x.astype(np.float64))
  assert np.all(err <= bound), f'max abs error {err.max():.3g} at |x| <= {magnitude:g}'


def test_reduce_angle_against_exact_rational_reduction():
  """The float64 np.mod reference itself is checked by exact rational arithmetic (pi to 50 digits)."""
  rng = np.random.default_rng(7)
  x = np.concatenate([rng.uniform(-1, 1, 40) * m for m in (1e2, 1e5, 1e8, 2e9)]).astype(np.float32)
  x = np.concatenate([x, np.float32([2**24, 2**24 + 2, 2**31 - 128, -(2**30), 0.0, np.pi])])
  r = np.asarray(_reduce(jnp.asarray(x)), np.float64)
  exact = np.array([ref.exact_reduced_angle(v) for v in x])
  np64 = np.mod(x.astype(np.float64), 2 * np.pi)
  assert np.abs(ref.wrap_to_pi(np64 - exact)).max() < 1e-7
  err = np.abs(ref.wrap_to_pi(r - exact))
  bound = 2e-6 + 1.6e-14 * np.abs(x.astype(np.float64))
  assert np.all(err <= bound)


@pytest.mark.parametrize('magnitude', SMALL_MAGNITUDES + LARGE_MAGNITUDES)
def test_sin_cos_match_float64(magnitude):
  x = _samples(magnitude, n=50_000, seed=3)
  s, c = (np.asarray(v, np.float64) for v in _sin_cos(jnp.asarray(x)))
  x64 = x.astype(np.float64)
  bound = 2e-6 + (1.6e-14 * magnitude if magnitude > 1e8 else 0.0)
  assert np.abs(s - np.sin(x64)).max() <= bound
  assert np.abs(c - np.cos(x64)).max() <= bound
  assert np.all(np.abs(s) <= 1) and np.all(np.abs(c) <= 1)


def test_sin_cos_exact_at_small_angles_and_shapes():
  x = np.float32([[0.0, 1e-30, -1e-20], [1e-7, 0.5, -0.25]])
  s, c = _sin_cos(jnp.asarray(x))
  assert s.shape == x.shape and c.shape == x.shape and s.dtype == jnp.float32
  np.testing.assert_allclose(np.asarray(s), np.sin(x.astype(np.float64)), rtol=1e-6, atol=0)
  np.testing.assert_allclose(np.asarray(c), np.cos(x.astype(np.float64)), rtol=1e-6, atol=0)


def test_safe_divide_values_and_fallback():
  num = jnp.float32([1.0, -2.0, 3.0, 0.0])
  den = jnp.float32([2.0, 0.0, -4.0, 0.0])
  out = np.asarray(math_utils.safe_divide(num, den, fallback=7.0))
  np.testing.assert_allclose(out, [0.5, 7.0, -0.75, 7.0], rtol=1e-7)
  assert np.asarray(math_utils.safe_divide(jnp.float32(1.0), jnp.float32(0.0))) == 0.0


@pytest.mark.slow
def test_safe_divide_gradients_finite_at_zero_and_correct_elsewhere():
  def f(n, d):
    return math_utils.safe_divide(n, d, fallback=3.0)
  gn, gd = jax.grad(f, argnums=(0, 1))(jnp.float32(2.0), jnp.float32(0.0))
  assert np.isfinite(gn) and np.isfinite(gd)
  assert float(gn) == 0.0 and float(gd) == 0.0
  # Elsewhere: d/dn = 1/d, d/dd = -n/d^2.
  n, d = 1.5, -0.3
  gn, gd = jax.grad(f, argnums=(0, 1))(jnp.float32(n), jnp.float32(d))
  assert float(gn) == pytest.approx(1 / d, rel=1e-6)
  assert float(gd) == pytest.approx(-n / d**2, rel=1e-6)
  # Vectorized, with a zero in the batch: every gradient entry finite.
  g = jax.grad(lambda d: jnp.sum(math_utils.safe_divide(jnp.ones(3), d)))(jnp.float32([0, 1, 2]))
  assert np.all(np.isfinite(np.asarray(g)))
  np.testing.assert_allclose(np.asarray(g), [0.0, -1.0, -0.25], rtol=1e-6)


@pytest.mark.parametrize('v0,v1', [(2e-3, 2e-5), (1.0, 10.0), (5e-4, 5e-4)])
def test_log_lerp_end_points_and_midpoint(v0, v1):
  assert float(math_utils.log_lerp(0.0, v0, v1)) == pytest.approx(v0, rel=1e-6)
  assert float(math_utils.log_lerp(1.0, v0, v1)) == pytest.approx(v1, rel=1e-6)
  assert float(math_utils.log_lerp(0.5, v0, v1)) == pytest.approx(np.sqrt(v0 * v1), rel=1e-6)
  t = np.linspace(0, 1, 11)
  expected = v0 * (v1 / v0)**t
  np.testing.assert_allclose(np.asarray(math_utils.log_lerp(jnp.asarray(t, jnp.float32), v0, v1)),
                             expected, rtol=2e-6)


@pytest.mark.parametrize('v0,v1', [(0.0, 1.0), (1.0, -1.0)])
def test_log_lerp_rejects_non_positive_end_points(v0, v1):
  with pytest.raises(ValueError, match='positive'):
    math_utils.log_lerp(0.5, v0, v1)
