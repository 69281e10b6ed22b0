"""Tests of internal/core/ray_sampling.py: cone tracing vs Monte Carlo and closed forms, sampling."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from internal.core import ray_sampling
from tests.helpers import float64_reference as ref

_frustum = jax.jit(ray_sampling.conical_frustum_to_gaussian)
_cylinder = jax.jit(ray_sampling.cylinder_to_gaussian)
_lift = jax.jit(ray_sampling.lift_gaussian)
_cast = jax.jit(ray_sampling.cast_rays, static_argnums=(4,))
_stratified = jax.jit(ray_sampling.stratified_t_vals, static_argnums=(3, 4, 5, 6))
_sample_pdf = jax.jit(ray_sampling.sample_pdf, static_argnums=(3, 4, 5))
_blur = jax.jit(ray_sampling.blur_weights)
EPS = ref.EPS32  # sample_pdf's default u gap (and weight floor), as the release


def _uniform_points_in_cone(rng, t0, t1, radius, direction, n):
  """Points uniform by volume in {o + t d + q : t in [t0, t1], q perp d, |q| <= radius t}.

  Rejection sampling from the bounding box in the ray frame (no derived density along t).
  Returns t [m] and world offsets [m, 3] (relative to the origin).
  """
  d = np.asarray(direction, np.float64)
  d_len = np.linalg.norm(d)
  e3 = d / d_len
  helper = np.eye(3)[np.argmin(np.abs(e3))]
  e1 = np.cross(e3, helper)
  e1 /= np.linalg.norm(e1)
  e2 = np.cross(e3, e1)
  rmax = radius * t1
  # Uniform in world volume: world length along the ray is d_len * t, so t is uniform too.
  t = rng.uniform(t0, t1, n)
  a = rng.uniform(-rmax, rmax, n)
  b = rng.uniform(-rmax, rmax, n)
  keep = a * a + b * b <= (radius * t)**2
  t, a, b = t[keep], a[keep], b[keep]
  points = t[:, None] * d + a[:, None] * e1 + b[:, None] * e2
  return t, points


@pytest.mark.parametrize('t0,t1,radius', [(1.0, 2.0, 0.1), (0.5, 4.0, 0.05), (2.0, 2.1, 0.3),
                                          (0.0, 1.0, 1.0)])
def test_conical_frustum_moments_by_monte_carlo(t0, t1, radius):
  rng = np.random.default_rng(int(t1 * 100))
  t, points = _uniform_points_in_cone(rng, t0, t1, radius, [0.0, 0.0, 1.0], 2_000_000)
  n = len(t)
  assert n > 300_000
  t_mean, t_var, r_var = (float(v) for v in _frustum(jnp.float32(t0), jnp.float32(t1),
                                                     jnp.float32(radius)))
  # mean along the ray
  assert abs(t_mean - t.mean()) <= 5 * t.std() / np.sqrt(n)
  # variance along the ray
  dev2 = (t - t.mean())**2
  assert abs(t_var - dev2.mean()) <= 5 * dev2.std() / np.sqrt(n) + 1e-7 * t_var
  # perpendicular variance, per axis (x and y)
  for axis in (0, 1):
    x2 = points[:, axis]**2
    assert abs(r_var - x2.mean()) <= 5 * x2.std() / np.sqrt(n)


def test_conical_frustum_matches_naive_closed_form():
  rng = np.random.default_rng(0)
  t0 = rng.uniform(0.2, 5.0, 500).astype(np.float32)
  t1 = (t0 + rng.uniform(0.01, 2.0, 500)).astype(np.float32)
  radius = rng.uniform(1e-3, 0.1, 500).astype(np.float32)
  got = [np.asarray(v, np.float64) for v in _frustum(jnp.asarray(t0), jnp.asarray(t1),
                                                     jnp.asarray(radius))]
  naive = ref.frustum_naive(t0, t1, radius)  # float64 is plenty for these widths
  exact = ref.frustum_exact_array(t0, t1, radius)
  for n_, e_ in zip(naive, exact):
    np.testing.assert_allclose(n_, e_, rtol=1e-7)  # (the naive t_var loses ~5e-9 in float64)
  for g, e, name in zip(got, naive, ('t_mean', 't_var', 'r_var')):
    np.testing.assert_allclose(g, e, rtol=2e-5, err_msg=name)


def test_cylinder_closed_form():
  rng = np.random.default_rng(1)
  t0 = rng.uniform(0.0, 0.9, (4, 8)).astype(np.float32)
  t1 = (t0 + rng.uniform(0.0, 0.1, (4, 8))).astype(np.float32)
  radius = rng.uniform(1e-4, 1e-2, (4, 1)).astype(np.float32)
  t_mean, t_var, r_var = (np.asarray(v, np.float64) for v in _cylinder(t0, t1, radius))
  t0_, t1_, r_ = (v.astype(np.float64) for v in (t0, t1, radius))
  np.testing.assert_allclose(t_mean, (t0_ + t1_) / 2, rtol=1e-7)
  np.testing.assert_allclose(t_var, (t1_ - t0_)**2 / 12, rtol=1e-6)
  assert r_var.shape == t_mean.shape
  np.testing.assert_allclose(r_var, np.broadcast_to(r_**2 / 4, t_mean.shape), rtol=1e-6)
  # Monte Carlo of a cylinder: t uniform on [t0, t1], offset uniform in a disk of the radius.
  rng = np.random.default_rng(2)
  n = 400_000
  t = rng.uniform(1.0, 1.5, n)
  rho = 0.01 * np.sqrt(rng.uniform(size=n))
  x = rho * np.cos(rng.uniform(0, 2 * np.pi, n))
  m, v, rv = (float(a) for a in _cylinder(jnp.float32(1.0), jnp.float32(1.5), jnp.float32(0.01)))
  assert abs(m - t.mean()) < 5 * t.std() / np.sqrt(n)
  assert abs(v - t.var()) < 5 * ((t - t.mean())**2).std() / np.sqrt(n)
  assert abs(rv - (x**2).mean()) < 5 * (x**2).std() / np.sqrt(n)


@pytest.mark.parametrize('direction', [[0.0, 0.0, 1.0], [0.3, -1.2, 2.0], [0.0, 2.5, 0.0],
                                       [1e-3, 0.0, -2e-3], [40.0, 30.0, 0.0]])
def test_lift_gaussian_closed_form_for_non_unit_directions(direction):
  d = np.float32(direction)
  t_mean = np.float32([[1.0, 2.5, 4.0]])
  t_var = np.float32([[0.01, 0.2, 1e-4]])
  r_var = np.float32([[1e-4, 3e-3, 0.05]])
  mean, cov = _lift(jnp.asarray(d[None]), t_mean, t_var, r_var)
  assert mean.shape == (1, 3, 3) and cov.shape == (1, 3, 3)
  d64 = d.astype(np.float64)
  full = (t_var[0, :, None, None] * np.outer(d64, d64)
          + r_var[0, :, None, None] * (np.eye(3) - np.outer(d64, d64) / (d64 @ d64)))
  np.testing.assert_allclose(np.asarray(mean[0]), t_mean[0, :, None] * d64, rtol=1e-6)
  np.testing.assert_allclose(np.asarray(cov[0]), np.diagonal(full, axis1=-2, axis2=-1),
                             rtol=1e-5, atol=1e-12 * np.abs(full).max())


@pytest.mark.slow
def test_cast_rays_cone_by_monte_carlo_for_a_non_unit_direction():
  """World-space moments of points uniform in the cone segment around a non-unit direction."""
  origin = np.float32([0.5, -1.0, 2.0])
  direction = np.float32([0.6, -1.1, 0.7])  # |d| ~ 1.43
  radius = np.float32(0.08)
  t_vals = np.float32([1.0, 1.6, 3.0])
  means, covs = _cast(jnp.asarray(t_vals)[None], jnp.asarray(origin)[None],
                      jnp.asarray(direction)[None], jnp.asarray([[radius]]), 'cone')
  rng = np.random.default_rng(3)
  for i in range(2):
    _, points = _uniform_points_in_cone(rng, float(t_vals[i]), float(t_vals[i + 1]),
                                        float(radius), direction, 1_500_000)
    points = points + origin
    n = len(points)
    mc_mean = points.mean(0)
    dev2 = (points - mc_mean)**2
    np.testing.assert_array_less(np.abs(np.asarray(means[0, i]) - mc_mean),
                                 5 * points.std(0) / np.sqrt(n) + 1e-6)
    np.testing.assert_array_less(np.abs(np.asarray(covs[0, i]) - dev2.mean(0)),
                                 5 * dev2.std(0) / np.sqrt(n) + 1e-7)


@pytest.mark.parametrize('ray_shape', ['cone', 'cylinder'])
def test_cast_rays_matches_lifted_closed_form(ray_shape):
  rng = np.random.default_rng(4)
  origins = rng.normal(size=(5, 3)).astype(np.float32)
  directions = (rng.normal(size=(5, 3)) * rng.uniform(0.5, 2.0, (5, 1))).astype(np.float32)
  directions[0] = [0.0, 0.0, -1.5]  # zero components
  radii = rng.uniform(1e-3, 1e-2, (5, 1)).astype(np.float32)
  t_vals = np.sort(rng.uniform(0.5, 5.0, (5, 9)), axis=-1).astype(np.float32)
  means, covs = _cast(t_vals, origins, directions, radii, ray_shape)
  t0, t1 = t_vals[:, :-1], t_vals[:, 1:]
  if ray_shape == 'cone':
    moments = ref.frustum_exact_array(t0, t1, np.broadcast_to(radii, t0.shape))
  else:
    t0_, t1_, r_ = (v.astype(np.float64) for v in (t0, t1, radii))
    moments = ((t0_ + t1_) / 2, (t1_ - t0_)**2 / 12, np.broadcast_to(r_**2 / 4, t0.shape))
  mean_ref, cov_ref = ref.lift(directions, *moments)
  np.testing.assert_allclose(np.asarray(means), mean_ref + origins[:, None].astype(np.float64),
                             rtol=1e-6, atol=1e-6)
  np.testing.assert_allclose(np.asarray(covs), cov_ref, rtol=1e-4, atol=1e-12)
  with pytest.raises(ValueError, match='ray_shape'):
    ray_sampling.cast_rays(t_vals, origins, directions, radii, 'sphere')


def _strata(near, far, num, lindisp):
  """Deterministic edges and each edge's jitter stratum [lower, upper], float64."""
  u = np.linspace(0, 1, num + 1)
  near, far = np.float64(near), np.float64(far)
  edges = 1 / ((1 - u) / near + u / far) if lindisp else near + (far - near) * u
  mids = 0.5 * (edges[..., 1:] + edges[..., :-1])
  lower = np.concatenate([edges[..., :1], mids], -1)
  upper = np.concatenate([mids, edges[..., -1:]], -1)
  return edges, lower, upper


@pytest.mark.parametrize('lindisp', [False, True])
def test_stratified_t_vals_deterministic(lindisp):
  near = np.float32([[2.0], [0.5]])
  far = np.float32([[6.0], [3.5]])
  got = np.asarray(_stratified(jax.random.key(0), near, far, 16, False, lindisp, False))
  assert got.shape == (2, 17)
  for r in range(2):
    edges, _, _ = _strata(near[r, 0], far[r, 0], 16, lindisp)
    np.testing.assert_allclose(got[r], edges, rtol=2e-6)
    assert np.all(np.diff(got[r]) > 0)
    assert got[r, 0] >= near[r, 0] and got[r, -1] <= far[r, 0]


@pytest.mark.parametrize('lindisp', [False, True])
@pytest.mark.parametrize('single_jitter', [False, True])
def test_stratified_t_vals_randomized_strata(lindisp, single_jitter):
  rng = np.random.default_rng(5)
  near = rng.uniform(0.1, 2.0, (300, 1)).astype(np.float32)
  far = (near + rng.uniform(0.5, 4.0, (300, 1))).astype(np.float32)
  got = np.asarray(_stratified(jax.random.key(1), near, far, 12, True, lindisp, single_jitter),
                   np.float64)
  assert got.shape == (300, 13)
  assert np.all(np.diff(got, axis=-1) >= 0)
  assert np.all(got >= near) and np.all(got <= far)
  fracs = []
  for r in range(300):
    _, lower, upper = _strata(near[r, 0], far[r, 0], 12, lindisp)
    tol = 1e-6 * far[r, 0]
    assert np.all(got[r] >= lower - tol) and np.all(got[r] <= upper + tol), r
    fracs.append((got[r] - lower) / (upper - lower))
  fracs = np.array(fracs)  # [300, 13] position of each edge within its stratum
  if single_jitter:
    np.testing.assert_allclose(fracs, np.broadcast_to(fracs[:, :1], fracs.shape), atol=1e-4)
  else:
    assert np.std(fracs[:, 3] - fracs[:, 4]) > 0.2  # independent jitters
  # the jitter is uniform on [0, 1): mean 1/2, variance 1/12 (fixed seed; 0.03 is ~2 standard
  # errors of 300 independent draws with a single jitter per ray, 6.5 of 3900 without)
  assert abs(fracs.mean() - 0.5) < 0.03
  assert abs(fracs.var() - 1 / 12) < 0.01


@pytest.mark.slow
def test_stratified_t_vals_near_equals_far():
  near = np.float32([[2.0], [0.5]])
  for lindisp in (False, True):
    for randomized in (False, True):
      got = np.asarray(_stratified(jax.random.key(2), near, near, 8, randomized, lindisp, False))
      np.testing.assert_allclose(got, np.broadcast_to(near, (2, 9)), rtol=2e-7)


def _edges_and_weights(rng, rows, bins):
  edges = np.sort(rng.uniform(0.0, 4.0, (rows, bins + 1)), axis=-1).astype(np.float32)
  edges[:, 0], edges[:, -1] = 0.5, 4.5
  return np.sort(edges, axis=-1)


def test_sample_pdf_matches_brute_force_inverse_cdf_random_weights():
  rng = np.random.default_rng(6)
  bins = _edges_and_weights(rng, 20, 32)
  weights = rng.uniform(0.05, 1.0, (20, 32)).astype(np.float32)
  weights[rng.uniform(size=weights.shape) < 0.15] = 0.0  # some empty bins
  weights[3] *= 1e-3  # a small (but > eps) total
  got = np.asarray(_sample_pdf(jax.random.key(0), bins, weights, 64, False), np.float64)
  u = np.broadcast_to(np.linspace(0.0, 1.0 - EPS, 64), (20, 64))
  expected = ref.inverse_cdf(bins, weights, u)
  assert np.all(np.diff(got, axis=-1) >= 0)
  # The last u, 1 - 2^-23, lies within the float32 rounding of the CDF's sum: where the last bins
  # are empty, the float32 CDF reaches 1 only at the end and that sample falls into them (so does
  # the release's, with the same u); the float64 reference stops at the last non-empty bin.
  np.testing.assert_allclose(got[:, :-1], expected[:, :-1], rtol=0, atol=3e-5)
  assert np.all(got[:, -1] >= expected[:, -1] - 3e-5) and np.all(got[:, -1] <= bins[:, -1])
  # No sample falls inside an empty bin (they may sit on its edges).
  for r in range(20):
    idx = np.clip(np.searchsorted(bins[r], got[r, :-1], side='right') - 1, 0, 31)
    inside = (got[r, :-1] > bins[r][idx] + 1e-6) & (got[r, :-1] < bins[r][idx + 1] - 1e-6)
    assert not np.any(inside & (weights[r][idx] == 0)), r


@pytest.mark.slow
def test_sample_pdf_all_zero_histograms_sample_uniformly():
  rng = np.random.default_rng(7)
  bins = _edges_and_weights(rng, 4, 16)
  weights = np.zeros((4, 16), np.float32)
  got = np.asarray(_sample_pdf(jax.random.key(0), bins, weights, 33, False), np.float64)
  assert np.all(np.isfinite(got))
  u = np.broadcast_to(np.linspace(0.0, 1.0 - EPS, 33), (4, 33))
  np.testing.assert_allclose(got, ref.inverse_cdf(bins, weights, u), atol=2e-5)
  # uniform over the bins (not over t): sample i lands in bin floor(u_i * B) (or on its edge:
  # u = 4 (1 - 2^-23) / 32 is a float32 tie with the CDF edge 2 / 16)
  idx = np.minimum(np.floor(u[0] * 16 + 1e-9), 15).astype(int)
  assert np.all(got[0] >= bins[0][idx] - 1e-6) and np.all(got[0] <= bins[0][idx + 1] + 1e-6)
  # randomized too
  got_r = np.asarray(_sample_pdf(jax.random.key(1), bins, weights, 33, True))
  assert np.all(np.isfinite(got_r)) and np.all(np.diff(got_r, axis=-1) >= 0)
  assert np.all(got_r >= bins[:, :1]) and np.all(got_r <= bins[:, -1:])


@pytest.mark.parametrize('spike_bin,mass', [(0, 1.0), (7, 0.3), (15, 2.0)])
def test_sample_pdf_single_spike_samples_fall_in_the_spike_bin(spike_bin, mass):
  rng = np.random.default_rng(8)
  bins = _edges_and_weights(rng, 3, 16)
  weights = np.zeros((3, 16), np.float32)
  weights[:, spike_bin] = mass
  lo, hi = bins[:, spike_bin:spike_bin + 1], bins[:, spike_bin + 1:spike_bin + 2]
  for randomized in (False, True):
    got = np.asarray(_sample_pdf(jax.random.key(3), bins, weights, 40, randomized))
    assert np.all(got >= lo) and np.all(got <= hi)
    assert np.all(np.diff(got, axis=-1) >= 0)
  got = np.asarray(_sample_pdf(jax.random.key(3), bins, weights, 40, False), np.float64)
  u = np.broadcast_to(np.linspace(0.0, 1.0 - EPS, 40), (3, 40))
  np.testing.assert_allclose(got, ref.inverse_cdf(bins, weights, u), atol=2e-6)
  np.testing.assert_allclose(got, lo + u * (hi - lo), atol=2e-6)


def test_sample_pdf_randomized_strata_and_histogram():
  rng = np.random.default_rng(9)
  num_rays, num_bins, num_samples = 2000, 16, 32
  bins = np.tile(np.sort(rng.uniform(1.0, 5.0, num_bins + 1)).astype(np.float32), (num_rays, 1))
  weights = np.tile(rng.uniform(0.0, 1.0, num_bins).astype(np.float32), (num_rays, 1))
  weights[:, 5] = 0.0
  got = np.asarray(_sample_pdf(jax.random.key(4), bins, weights, num_samples, True), np.float64)
  assert np.all(np.diff(got, axis=-1) >= 0)
  # Stratified: the CDF of sample i lies in [i / n, (i + 1) / n).
  cdf = ref.cdf_at(bins, weights, got)
  i = np.arange(num_samples)
  assert np.all(cdf >= i / num_samples - 1e-5) and np.all(cdf <= (i + 1) / num_samples + 1e-5)
  # Histogram of all samples against the pdf (chi-square with B - 1 dof; 50 is p < 1e-5).
  counts = np.histogram(got.ravel(), bins=bins[0].astype(np.float64))[0]
  p = weights[0].astype(np.float64) / weights[0].sum()
  expected = p * got.size
  nonzero = expected > 0
  chi2 = np.sum((counts[nonzero] - expected[nonzero])**2 / expected[nonzero])
  assert chi2 < 50, chi2
  assert counts[5] == 0
  # Within a bin the samples are uniform.
  k = int(np.argmax(p))
  in_k = got[(got >= bins[0, k]) & (got < bins[0, k + 1])]
  frac = (in_k - bins[0, k]) / (bins[0, k + 1] - bins[0, k])
  assert abs(frac.mean() - 0.5) < 5 * np.sqrt(1 / 12 / len(frac))


def test_blur_weights_closed_form():
  rng = np.random.default_rng(10)
  w = rng.uniform(0, 1, (6, 9)).astype(np.float32)
  w[0] = 0.0
  w[1] = np.eye(9)[4]
  for padding in (0.0, 0.01):
    got = np.asarray(_blur(w, padding))
    np.testing.assert_allclose(got, ref.blur(w, padding), rtol=1e-6, atol=1e-7)
  # a spike spreads to its neighbours at half height
  np.testing.assert_allclose(np.asarray(_blur(w, 0.0))[1], [0, 0, 0, .5, 1, .5, 0, 0, 0])


@pytest.mark.slow
def test_resample_t_vals_sorted_within_range_and_stop_gradient():
  rng = np.random.default_rng(11)
  t_vals = jnp.asarray(np.sort(rng.uniform(2, 6, (8, 17)), axis=-1).astype(np.float32))
  weights = jnp.asarray(rng.uniform(0, 1, (8, 16)).astype(np.float32))
  key = jax.random.key(5)
  resample = jax.jit(ray_sampling.resample_t_vals, static_argnums=(3, 4, 5))
  new = np.asarray(resample(key, t_vals, weights, True, 0.01, True))
  assert new.shape == (8, 17)
  assert np.all(np.diff(new, axis=-1) >= 0)
  assert np.all(new >= np.asarray(t_vals[:, :1])) and np.all(new <= np.asarray(t_vals[:, -1:]))
  f = lambda w, stop: jnp.sum(ray_sampling.resample_t_vals(key, t_vals, w, True, 0.01, stop)**2)
  grad = jax.jit(jax.grad(f), static_argnums=1)
  g_stop = np.asarray(grad(weights, True))
  assert np.all(g_stop == 0.0)
  g_flow = np.asarray(grad(weights, False))
  assert np.all(np.isfinite(g_flow)) and np.any(g_flow != 0.0)
  # deterministic resampling = inverse CDF of the blurred, padded histogram
  det = np.asarray(resample(key, t_vals, weights, False, 0.01, True), np.float64)
  u = np.broadcast_to(np.linspace(0.0, 1.0 - EPS, 17), (8, 17))
  np.testing.assert_allclose(det, ref.inverse_cdf(t_vals, ref.blur(weights, 0.01), u), atol=3e-5)


def _identity_histogram(rows):
  """One bin [0, 1] of weight 1 per row: sample_pdf then returns its u values unchanged."""
  return np.tile(np.array([[0.0, 1.0]], np.float32), (rows, 1)), np.ones((rows, 1), np.float32)


@pytest.mark.slow
def test_sample_pdf_u_values_are_the_releases():
  """The u grid ends at 1 - 2^-23 and each stratum's offset is uniform(key, maxval = 1/n - 2^-23),
  exactly the release's mapping (a shared 1e-5 once moved both by up to 1e-5)."""
  bins, weights = _identity_histogram(3)
  n = 16
  got = np.asarray(_sample_pdf(jax.random.key(0), bins, weights, n, False), np.float64)
  np.testing.assert_allclose(got, np.broadcast_to(np.linspace(0.0, 1.0 - EPS, n), (3, n)),
                             rtol=0, atol=1e-7)
  assert got[0, -1] == np.float32(1.0 - EPS)
  key = jax.random.key(5)
  got = np.asarray(_sample_pdf(key, bins, weights, n, True), np.float64)
  offsets = np.asarray(jax.random.uniform(key, (3, n), maxval=1.0 / n - EPS), np.float64)
  expected = np.minimum(np.arange(n) / n + offsets, 1.0 - EPS)
  np.testing.assert_allclose(got, expected, rtol=0, atol=1e-7)


def test_sample_pdf_single_jitter_shifts_every_stratum_of_a_ray_alike():
  bins, weights = _identity_histogram(50)
  n = 8
  got = np.asarray(_sample_pdf(jax.random.key(2), bins, weights, n, True, True), np.float64)
  offsets = got - np.arange(n) / n
  np.testing.assert_allclose(offsets, offsets[:, :1].repeat(n, axis=1), atol=1e-6)
  assert np.all(offsets >= 0) and np.all(offsets < 1.0 / n)
  assert np.std(offsets[:, 0]) > 0.01  # one draw per ray, not one for all rays


def test_sample_pdf_weight_floor_pads_every_bin_as_the_release():
  """A row summing to s < 2^-23 gets 2^-23 - s added to each bin (s = 1e-7: bin 0 keeps 68 % of
  the mass; a floor of 1e-5 spread over the bins made the row uniform)."""
  bins = np.linspace(0.0, 4.0, 5, dtype=np.float32)[None]
  weights = np.array([[1e-7, 0.0, 0.0, 0.0]], np.float32)
  u = np.linspace(0.0, 1.0 - EPS, 9)
  got = np.asarray(_sample_pdf(jax.random.key(0), bins, weights, 9, False), np.float64)
  np.testing.assert_allclose(got[0], ref.inverse_cdf(bins, weights, u[None])[0], atol=1e-5)
  assert np.sum(got[0] < 1.0) == 6  # u = 0 .. 0.625 fall into bin 0 (CDF 0.68 at its end)
