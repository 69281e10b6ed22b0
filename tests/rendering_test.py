"""Tests of internal/core/rendering.py against a float64 loop implementation of the quadrature."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from internal.core import rendering
from tests.helpers import float64_reference as ref

_alpha_weights = jax.jit(rendering.compute_alpha_weights)
_weights = lambda *args: _alpha_weights(*args)[:2]
_render = jax.jit(rendering.volumetric_rendering, static_argnums=(4,))
_percentiles = jax.jit(rendering.weighted_percentiles, static_argnums=(2,))


def _problem(seed, rays=6, samples=12, zero_ray=False):
  rng = np.random.default_rng(seed)
  density = (rng.uniform(0, 3, (rays, samples)) * (rng.uniform(size=(rays, samples)) < 0.7))
  if zero_ray:
    density[0] = 0.0
  t_vals = np.sort(rng.uniform(2.0, 6.0, (rays, samples + 1)), axis=-1)
  directions = rng.normal(size=(rays, 3)) * rng.uniform(0.5, 1.5, (rays, 1))
  rgb = rng.uniform(0, 1, (rays, samples, 3))
  f = lambda a: a.astype(np.float32)
  return f(rgb), f(density), f(t_vals), f(directions)


def test_compute_alpha_weights_matches_loop():
  _, density, t_vals, directions = _problem(0)
  weights, alpha, trans, delta = (np.asarray(v, np.float64)
                                  for v in _alpha_weights(density, t_vals, directions))
  expected = ref.composite_weights(density, t_vals, directions)
  np.testing.assert_allclose(weights, expected, rtol=1e-5, atol=1e-7)
  expected_delta = np.diff(t_vals.astype(np.float64), axis=-1) * np.linalg.norm(
      directions.astype(np.float64), axis=-1, keepdims=True)
  np.testing.assert_allclose(delta, expected_delta, rtol=1e-6)
  np.testing.assert_allclose(alpha, 1 - np.exp(-density * expected_delta), rtol=1e-5, atol=1e-7)
  optical_depth = np.cumsum(density * expected_delta, axis=-1) - density * expected_delta
  np.testing.assert_allclose(trans, np.exp(-optical_depth), rtol=1e-5, atol=1e-7)
  np.testing.assert_allclose(weights, trans * alpha, rtol=1e-6, atol=1e-8)
  assert np.all(weights >= 0) and np.all(weights.sum(-1) <= 1 + 1e-6)


def test_alpha_keeps_relative_accuracy_for_thin_or_faint_intervals():
  """1 - exp(-x) for x down to 1e-9: relative, not just absolute, accuracy (expm1)."""
  x = np.logspace(-9, 1, 41)
  t_vals = np.float32([[0.0, 1.0]] * len(x))
  density = x.astype(np.float32)[:, None]
  _, alpha = _weights(density, t_vals, np.float32([[0.0, 0.0, 1.0]] * len(x)))
  expected = -np.expm1(-density.astype(np.float64))
  np.testing.assert_allclose(np.asarray(alpha), expected, rtol=1e-6)


def test_weights_scale_with_direction_length():
  """Doubling |d| doubles every world-space interval: same as doubling the density."""
  _, density, t_vals, directions = _problem(1)
  a, _ = _weights(density, t_vals, 2 * directions)
  b, _ = _weights(2 * density, t_vals, directions)
  np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize('white_background', [False, True])
def test_volumetric_rendering_composites(white_background):
  rgb, density, t_vals, directions = _problem(2, zero_ray=True)
  out = _render(rgb, density, t_vals, directions, white_background)
  expected = ref.render(rgb, density, t_vals, directions, white_background)
  for key, tol in (('rgb', 1e-5), ('acc', 1e-5), ('weights', 1e-5), ('distance', 1e-5)):
    np.testing.assert_allclose(np.asarray(out[key]), expected[key], rtol=tol, atol=1e-6,
                               err_msg=key)
  np.testing.assert_allclose(np.asarray(out['distance_median']), expected['distance_median'],
                             rtol=2e-6)
  assert 'normals' not in out


def test_white_background_adds_the_transmittance():
  rgb, density, t_vals, directions = _problem(3)
  black = _render(rgb, density, t_vals, directions, False)
  white = _render(rgb, density, t_vals, directions, True)
  acc = np.asarray(black['acc'], np.float64)
  np.testing.assert_allclose(np.asarray(white['rgb']) - np.asarray(black['rgb']),
                             np.broadcast_to((1 - acc)[:, None], (len(acc), 3)), atol=1e-6)
  # an empty ray on white is exactly white, on black exactly black
  empty = _render(rgb, np.zeros_like(density), t_vals, directions, True)
  np.testing.assert_array_equal(np.asarray(empty['rgb']), 1.0)
  empty = _render(rgb, np.zeros_like(density), t_vals, directions, False)
  np.testing.assert_array_equal(np.asarray(empty['rgb']), 0.0)


def test_zero_weight_ray_gets_distance_near():
  rgb, density, t_vals, directions = _problem(4, zero_ray=True)
  out = _render(rgb, density, t_vals, directions, False)
  assert float(out['acc'][0]) == 0.0
  assert float(out['distance'][0]) == float(t_vals[0, 0])
  mids = 0.5 * (t_vals[0, 1:] + t_vals[0, :-1])
  assert float(out['distance_median'][0]) == float(mids[-2])  # the release's flat-CDF value
  assert np.all(np.isfinite(np.asarray(out['distance'])))


def test_opaque_first_sample_depth_and_colour():
  rgb, density, t_vals, directions = _problem(5)
  density = density.copy()
  density[:, 0] = 1e4
  out = _render(rgb, density, t_vals, directions, True)
  mids = 0.5 * (t_vals[:, 0] + t_vals[:, 1])
  np.testing.assert_allclose(np.asarray(out['distance']), mids, rtol=1e-6)
  np.testing.assert_allclose(np.asarray(out['distance_median']), mids, rtol=1e-6)
  np.testing.assert_allclose(np.asarray(out['rgb']), rgb[:, 0], atol=1e-6)
  np.testing.assert_allclose(np.asarray(out['acc']), 1.0, atol=1e-6)


@pytest.mark.slow
def test_weighted_percentiles_interpolate_the_weight_cdf_as_the_release():
  t_mids = np.float32([[1, 2, 3, 4]] * 4)
  weights = np.float32([[0.1, 0.2, 0.3, 0.4],  # cdf .1 .3 .6 1: 0.5 -> 2 + (0.2 / 0.3)
                        [0.25, 0.25, 0.0, 0.5],  # cdf .25 .5 .5 1: 0.5 -> 3 (plateau end)
                        [0.0, 0.0, 0.0, 0.0],  # flat cdf: the second-to-last midpoint
                        [0.0, 0.0, 0.0, 0.2]])  # cdf 0 0 0 .2: 0.1 -> halfway from 3 to 4
  got = np.asarray(_percentiles(t_mids, weights, (50,)))[:, 0]
  np.testing.assert_allclose(got, [2 + 0.2 / 0.3, 3, 3, 3.5], rtol=1e-6)
  # A step median (the first midpoint whose normalized CDF reaches 1/2) gives 3, 2, -, 4.
  rng = np.random.default_rng(6)
  w = rng.uniform(0, 1, (50, 10)).astype(np.float32)
  w[rng.uniform(size=w.shape) < 0.3] = 0.0
  w[0] = 0.0
  mids = np.sort(rng.uniform(0, 5, (50, 10)), axis=-1).astype(np.float32)
  ps = (5, 25, 50, 75, 95)
  got = np.asarray(_percentiles(mids, w, ps), np.float64)
  for i, p in enumerate(ps):
    np.testing.assert_allclose(got[:, i], ref.weighted_percentile(mids, w, p), rtol=2e-6, atol=2e-6)
  assert np.all(np.diff(got, axis=-1) >= -1e-6)
  assert got[0, 2] == mids[0, -2]


@pytest.mark.slow
def test_composite_percentiles_and_normals_on_white_as_the_release():
  rgb, density, t_vals, directions = _problem(10, zero_ray=True)
  weights = rendering.compute_alpha_weights(density, t_vals, directions)[0]
  mids = 0.5 * (t_vals[:, 1:] + t_vals[:, :-1])
  normals = np.random.default_rng(11).normal(size=rgb.shape).astype(np.float32)
  out = rendering.composite(weights, rgb, mids, t_vals[:, 0], t_vals[:, -1], True, normals,
                            percentiles=(5, 95))
  w = ref.composite_weights(density, t_vals, directions)
  for p in (5, 95):
    np.testing.assert_allclose(out[f'distance_percentile_{p}'], ref.weighted_percentile(mids, w, p),
                               rtol=2e-6)
  # The release adds 1 - acc to the normals too when compositing on white.
  expected = np.sum(w[..., None] * normals, -2) + (1 - w.sum(-1))[:, None]
  np.testing.assert_allclose(np.asarray(out['normals']), expected, rtol=1e-5, atol=1e-6)
  np.testing.assert_allclose(np.asarray(out['normals'])[0], 1.0)  # the empty ray


def test_normals_are_the_weighted_sum():
  rgb, density, t_vals, directions = _problem(7)
  normals = np.random.default_rng(8).normal(size=rgb.shape).astype(np.float32)
  out = jax.jit(rendering.volumetric_rendering, static_argnums=(4,))(rgb, density, t_vals,
                                                                    directions, False, normals)
  w = ref.composite_weights(density, t_vals, directions)
  np.testing.assert_allclose(np.asarray(out['normals']), np.sum(w[..., None] * normals, -2),
                             rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize('white_background', [False, True])
def test_gradients_match_finite_differences_of_the_float64_reference(white_background):
  rgb, density, t_vals, directions = _problem(9, rays=3, samples=8)
  loss = lambda r, d: jnp.sum(rendering.volumetric_rendering(r, d, t_vals, directions,
                                                             white_background)['rgb'])
  g_rgb, g_density = (np.asarray(g, np.float64)
                      for g in jax.jit(jax.grad(loss, argnums=(0, 1)))(rgb, density))
  assert np.all(np.isfinite(g_rgb)) and np.all(np.isfinite(g_density))
  # d/d rgb = weights (per channel)
  w = ref.composite_weights(density, t_vals, directions)
  np.testing.assert_allclose(g_rgb, np.broadcast_to(w[..., None], rgb.shape), atol=1e-6)
  # d/d density: central differences of the float64 loop reference, and the analytic form
  f64 = lambda d: ref.render(rgb, d, t_vals, directions, white_background)['rgb'].sum()
  h = 1e-6
  fd = np.zeros(density.shape)
  for idx in np.ndindex(density.shape):
    plus, minus = density.astype(np.float64), density.astype(np.float64)
    plus[idx] += h
    minus[idx] -= h
    fd[idx] = (f64(plus) - f64(minus)) / (2 * h)
  np.testing.assert_allclose(g_density, fd, rtol=1e-4, atol=1e-5)
  analytic = ref.composite_grad_density(rgb, density, t_vals, directions, white_background)
  np.testing.assert_allclose(analytic, fd, rtol=1e-6, atol=1e-8)


@pytest.mark.slow
def test_near_weight_sums_the_samples_whose_midpoint_is_in_the_near_span():
  # Ray 0: edges 0..1 in 4 intervals (midpoints .125 .375 .625 .875); span 0.3 of [0, 1] keeps
  # the first sample only. Ray 1: [2, 6], span 0.5 -> edge 4 keeps midpoints 2.5 and 3.5.
  t_vals = jnp.array([[0.0, 0.25, 0.5, 0.75, 1.0], [2.0, 3.0, 4.0, 5.0, 6.0]])
  weights = jnp.array([[0.1, 0.2, 0.3, 0.4], [0.05, 0.15, 0.5, 0.2]])
  near, far = t_vals[:, 0], t_vals[:, -1]
  got = rendering.near_weight(weights, t_vals, near, far, jnp.array([0.3, 0.5])[:, None][:, 0])
  np.testing.assert_allclose(got, [0.1, 0.2], rtol=1e-6)
  # Span 0: nothing; span 1: the whole opacity.
  np.testing.assert_allclose(rendering.near_weight(weights, t_vals, near, far, 0.0), [0, 0])
  np.testing.assert_allclose(rendering.near_weight(weights, t_vals, near, far, 1.0),
                             weights.sum(-1), rtol=1e-6)
