"""Hard cases stay numerically stable: every case is finite AND close to a float64 reference.

The worst float32 error of every case is collected in RESULTS and printed as a table when the
module finishes (`pytest tests/stability_test.py -q -s` shows it). "rel" is max |f32 - ref| / max(|ref|,
floor), elementwise, with the floor given per case (it keeps reference values that are zero or
far below the quantity's scale from dividing by ~0); "abs" is a plain max |f32 - ref|.
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from internal.core import encoding
from internal.core import freq_reg
from internal.core import losses
from internal.core import ray_sampling
from internal.core import rendering
from internal.core import schedules
from tests.helpers import float64_reference as ref

RESULTS = {}  # (case, measure) -> (worst error, tolerance)


@pytest.fixture(scope='module', autouse=True)
def _print_accuracy_table():
  """Prints the worst error per case after the module's tests (a report, not a test)."""
  yield
  if not RESULTS:
    return
  width = max(len(c) for c, _ in RESULTS)
  lines = [f"{'case':<{width}}  {'measure':<26} {'worst':>10} {'tol':>9}"]
  for (case, measure), (worst, tol) in RESULTS.items():
    lines.append(f'{case:<{width}}  {measure:<26} {worst:10.3g} {tol:9.2g}')
  print('\n' + '\n'.join(lines))


def record(case, measure, value, tol):
  worst = max(RESULTS.get((case, measure), (0.0, tol))[0], float(value))
  RESULTS[(case, measure)] = (worst, tol)
  assert np.isfinite(value) and value <= tol, f'{case}: {measure} {value:.3g} > {tol:.3g}'


def finite(*arrays):
  for a in arrays:
    assert np.all(np.isfinite(np.asarray(a))), 'non-finite values'


_frustum = jax.jit(ray_sampling.conical_frustum_to_gaussian)
_cast = jax.jit(ray_sampling.cast_rays, static_argnums=(4,))
_ipe = jax.jit(encoding.integrated_pos_enc, static_argnums=(2, 3, 4, 5))
_render = jax.jit(rendering.volumetric_rendering, static_argnums=(4,))
_sample_pdf = jax.jit(ray_sampling.sample_pdf, static_argnums=(3, 4))
_resample = jax.jit(ray_sampling.resample_t_vals, static_argnums=(3,))
_stratified = jax.jit(ray_sampling.stratified_t_vals, static_argnums=(3, 4, 5, 6))


def _widths_case(t0, width):
  t0 = np.float32(t0)
  t1 = np.float32(t0 + np.float64(width))
  if t1 == t0:
    t1 = np.nextafter(t0, np.float32(np.inf))
  return t0, t1


@pytest.mark.parametrize('width', [1e-7, 1e3])
def test_interval_widths(width):
  starts = [0.0, 1e-6, 1e-3, 0.5, 1.0, 2.0, 3.7, 10.0]
  pairs = [_widths_case(t0, width) for t0 in starts]
  t0 = np.array([p[0] for p in pairs], np.float32)
  t1 = np.array([p[1] for p in pairs], np.float32)
  radius = np.float32(2e-3)
  got = [np.asarray(v, np.float64) for v in _frustum(t0, t1, radius)]
  finite(*got)
  exact = ref.frustum_exact_array(t0, t1, np.full(t0.shape, radius))
  for g, e, name in zip(got, exact, ('t_mean', 't_var', 'r_var')):
    record(f'frustum width {width:g}: {name}', 'rel', ref.max_rel_err(g, e), 1e-6)
  # the lifted covariance (direction with zero components, non-unit)
  d = np.float32([0.0, -2.0, 1.0])
  means, covs = _cast(np.stack([t0, t1], -1), np.zeros((len(t0), 3), np.float32),
                      np.tile(d, (len(t0), 1)), np.full((len(t0), 1), radius, np.float32), 'cone')
  finite(means, covs)
  mean_ref, cov_ref = ref.lift(np.tile(d, (len(t0), 1)), *(e[:, None] for e in exact))
  record(f'frustum width {width:g}: lifted cov', 'rel', ref.max_rel_err(covs, cov_ref), 1e-6)
  record(f'frustum width {width:g}: lifted mean', 'rel', ref.max_rel_err(means, mean_ref), 1e-6)
  # compositing over such intervals (densities 1 and 1e6)
  for density in (1.0, 1e6):
    t_vals = np.stack([t0, t1], -1)
    rgb = np.full((len(t0), 1, 3), 0.3, np.float32)
    sig = np.full((len(t0), 1), density, np.float32)
    out = _render(rgb, sig, t_vals, np.tile(d, (len(t0), 1)), True)
    expected = ref.render(rgb, sig, t_vals, np.tile(d, (len(t0), 1)), True)
    finite(out['rgb'], out['weights'])
    record(f'frustum width {width:g}: weights', 'rel (floor 1e-6)',
           ref.max_rel_err(out['weights'], expected['weights'], floor=1e-6), 1e-5)


def test_ipe_coordinates_up_to_1e4():
  rng = np.random.default_rng(0)
  mean = (rng.uniform(-1, 1, (4000, 3)) * 1e4).astype(np.float32)
  mean[:3] = [[1e4, -1e4, 9999.5], [0.0, 1e-3, -1e-3], [5000.25, 1234.5, -7777.0]]
  for var_value in (0.0, 1e-12, 1e-8):
    var = np.full_like(mean, var_value)
    got = _ipe(mean, var, 0, 16, True, 'sin_then_cos')
    finite(got)
    expected = ref.ipe(mean, var, 0, 16)
    # scaled arguments reach 1e4 * 2^15 = 3.3e8, where range reduction is good to ~5e-6
    record('IPE coordinates to 1e4', 'abs (values in [-1, 1])',
           ref.max_abs_err(np.asarray(got)[:, 3:], expected[:, 3:]), 1e-5)
    record('IPE coordinates to 1e4: identity part', 'rel',
           ref.max_rel_err(np.asarray(got)[:, :3], expected[:, :3]), 0.0)


def test_ipe_variances_1e_12_to_1e4():
  rng = np.random.default_rng(1)
  var = np.logspace(-12, 4, 600).astype(np.float32)
  var = np.stack([var, var[::-1], np.roll(var, 200)], -1)
  mean = rng.uniform(-2, 2, var.shape).astype(np.float32)
  got = np.asarray(_ipe(mean, var, 0, 16, True, 'sin_then_cos'), np.float64)
  finite(got)
  expected = ref.ipe(mean, var, 0, 16)
  record('IPE variances 1e-12..1e4', 'abs', ref.max_abs_err(got, expected), 2e-6)
  # the damping factor exp(-var 4^k / 2), from E[sin]^2 + E[cos]^2 = exp(-var 4^k)
  kinds, coords = ref.layout_kinds(3, 16, True, 'sin_then_cos')
  ids = ref.layout_band_ids(3, 16, True, 'sin_then_cos')
  worst = 0.0
  worst_small = 0.0
  for k in range(16):
    for c in range(3):
      s = got[:, (ids == k) & (kinds == 'sin') & (coords == c)][:, 0]
      co = got[:, (ids == k) & (kinds == 'cos') & (coords == c)][:, 0]
      damp_sq = s**2 + co**2
      want = np.exp(-var[:, c].astype(np.float64) * 4.0**k)
      normal = want > 1e-30  # float32 squares below ~1e-38 flush; keep a margin
      worst = max(worst, ref.max_rel_err(damp_sq[normal], want[normal]))
      tiny = ~normal
      worst_small = max(worst_small, ref.max_abs_err(damp_sq[tiny], want[tiny]) if tiny.any()
                        else 0.0)
  record('IPE variances: damping^2 where > 1e-30', 'rel', worst, 1e-4)
  record('IPE variances: damping^2 where <= 1e-30', 'abs', worst_small, 1e-30)


def _density_problem():
  rng = np.random.default_rng(2)
  n, s = 6, 10
  t_vals = np.sort(rng.uniform(2.0, 6.0, (n, s + 1)), axis=-1).astype(np.float32)
  density = rng.uniform(0, 2, (n, s)).astype(np.float32)
  density[0] = 0.0  # empty ray
  density[1] = 1e6  # opaque from the first sample
  density[2, 4] = 1e6  # opaque in the middle
  density[3, ::2] = 0.0
  density[3, 1::2] = 1e6
  density[4, -1] = 1e6  # opaque at the end only
  rgb = rng.uniform(0, 1, (n, s, 3)).astype(np.float32)
  directions = rng.normal(size=(n, 3)).astype(np.float32)
  directions[5] = [0.0, 0.0, 3.0]
  return rgb, density, t_vals, directions


@pytest.mark.slow
@pytest.mark.parametrize('white_background', [False, True])
def test_densities_0_and_1e6(white_background):
  rgb, density, t_vals, directions = _density_problem()
  out = _render(rgb, density, t_vals, directions, white_background)
  expected = ref.render(rgb, density, t_vals, directions, white_background)
  finite(*out.values())
  tag = 'white' if white_background else 'black'
  for key in ('rgb', 'acc', 'weights', 'distance', 'distance_median'):
    record(f'densities 0 / 1e6 ({tag}): {key}', 'rel (floor 1e-6)',
           ref.max_rel_err(out[key], expected[key], floor=1e-6), 1e-5)
  loss = lambda r, d: jnp.sum(rendering.volumetric_rendering(r, d, t_vals, directions,
                                                             white_background)['rgb'])
  g_rgb, g_density = jax.jit(jax.grad(loss, argnums=(0, 1)))(rgb, density)
  finite(g_rgb, g_density)
  w = expected['weights']
  record(f'densities 0 / 1e6 ({tag}): d/d rgb', 'rel (floor 1e-6)',
         ref.max_rel_err(g_rgb, np.broadcast_to(w[..., None], rgb.shape), floor=1e-6), 1e-5)
  g_ref = ref.composite_grad_density(rgb, density, t_vals, directions, white_background)
  scale = np.abs(g_ref).max()
  record(f'densities 0 / 1e6 ({tag}): d/d density', 'rel (floor 1e-6 max|g|)',
         ref.max_rel_err(g_density, g_ref, floor=1e-6 * scale), 1e-4)


@pytest.mark.slow
def test_weight_histograms_all_zero_and_single_spike():
  rng = np.random.default_rng(3)
  bins = np.sort(rng.uniform(2, 6, (4, 17)), axis=-1).astype(np.float32)
  zero = np.zeros((4, 16), np.float32)
  spike = np.zeros((4, 16), np.float32)
  spike[np.arange(4), [0, 5, 11, 15]] = [1.0, 0.2, 3.0, 1e-3]
  u = np.broadcast_to(np.linspace(0, 1 - ref.EPS32, 33), (4, 33))
  span = (bins[:, -1:] - bins[:, :1]).astype(np.float64)
  for name, w in (('all-zero', zero), ('single-spike', spike)):
    got = np.asarray(_sample_pdf(jax.random.key(0), bins, w, 33, False), np.float64)
    finite(got)
    expected = ref.inverse_cdf(bins, w, u)
    record(f'sample_pdf {name}', 'abs / (far - near)', np.max(np.abs(got - expected) / span), 2e-6)
    # (no CDF-space check here: inside a narrow spike bin, float32's resolution of t itself is
    # ~ulp(t) / bin width in CDF space, 3.5e-6 for these bins)
    got_r = np.asarray(_sample_pdf(jax.random.key(1), bins, w, 33, True))
    finite(got_r)
    assert np.all(np.diff(got_r, axis=-1) >= 0)
    # the resampling used between levels (blur + padding) on the same histograms
    new = np.asarray(_resample(jax.random.key(2), bins, w, False), np.float64)
    finite(new)
    u17 = np.broadcast_to(np.linspace(0, 1 - ref.EPS32, 17), (4, 17))
    expected = ref.inverse_cdf(bins, ref.blur(w, 0.01), u17)
    # The inverse CDF amplifies float32 rounding of the CDF by 1 / pdf (in the padded 0.01 / total
    # bins next to a 3.0 spike, ~80 x), and in CDF space float32's resolution of t counts
    # ulp(t) x pdf: each view has its own conditioning, so both are reported.
    record(f'resample_t_vals {name}', 'abs / (far - near)', np.max(np.abs(new - expected) / span),
           1e-5)
    record(f'resample_t_vals {name}', 'CDF-space |F(t) - u|',
           np.max(np.abs(ref.cdf_at(bins, ref.blur(w, 0.01), new) - u17)), 5e-6)
  # rendering a ray whose weights are all zero: depth falls back to near, colour to background
  out = _render(np.full((4, 16, 3), 0.5, np.float32), zero, bins, np.ones((4, 3), np.float32),
                True)
  finite(*out.values())
  assert np.array_equal(np.asarray(out['distance']), bins[:, 0])
  assert np.array_equal(np.asarray(out['rgb']), np.ones((4, 3), np.float32))


@pytest.mark.slow
def test_near_equals_far():
  near = np.float32([[2.0], [0.5], [3.5]])
  origins = np.float32([[0.0, 0.0, 0.0], [1.0, -2.0, 0.5], [0.0, 0.0, 0.0]])
  directions = np.float32([[0.0, 0.0, 1.0], [0.3, -1.0, 0.2], [2.0, 0.0, 0.0]])
  radii = np.full((3, 1), 1e-3, np.float32)
  for lindisp in (False, True):
    for randomized in (False, True):
      t_vals = np.asarray(_stratified(jax.random.key(3), near, near, 8, randomized, lindisp,
                                      False))
      finite(t_vals)
      record('near == far: t_vals', 'rel', ref.max_rel_err(t_vals, np.broadcast_to(near, (3, 9))),
             3e-7)
  t_vals = np.broadcast_to(near, (3, 9)).astype(np.float32)
  means, covs = _cast(t_vals, origins, directions, radii, 'cone')
  finite(means, covs)
  moments = ref.frustum_exact_array(t_vals[:, :-1], t_vals[:, 1:],
                                    np.broadcast_to(radii, (3, 8)))
  mean_ref, cov_ref = ref.lift(directions, *moments)
  record('near == far: means', 'rel', ref.max_rel_err(means, mean_ref + origins[:, None]), 1e-6)
  record('near == far: covs', 'rel (floor 1e-12)', ref.max_rel_err(covs, cov_ref, floor=1e-12),
         1e-6)
  density = np.ones((3, 8), np.float32)
  rgb = np.full((3, 8, 3), 0.25, np.float32)
  out = _render(rgb, density, t_vals, directions, True)
  finite(*out.values())
  expected = ref.render(rgb, density, t_vals, directions, True)
  for key in ('rgb', 'acc', 'distance', 'distance_median'):
    record(f'near == far: {key}', 'rel (floor 1e-6)',
           ref.max_rel_err(out[key], expected[key], floor=1e-6), 0.0)
  g = jax.jit(jax.grad(lambda d: jnp.sum(rendering.volumetric_rendering(
      rgb, d, t_vals, directions, True)['rgb'])))(density)
  finite(g)
  assert np.all(np.asarray(g) == 0)
  samples = np.asarray(_sample_pdf(jax.random.key(4), t_vals, density, 5, True))
  finite(samples)
  record('near == far: sample_pdf', 'rel', ref.max_rel_err(samples, np.broadcast_to(near, (3, 5))),
         0.0)


@pytest.mark.slow
def test_ray_directions_zero_components_and_non_unit_length():
  directions = np.float32([[0, 0, 1], [0, 0, -3], [2, 0, 0], [0, 1e-3, 0], [0, 0, 1e-6],
                           [40, 30, 0], [1, 1e-4, 0], [0.5, -0.5, 0.7], [1e3, 0, 1e3]])
  n = len(directions)
  t_vals = np.tile(np.float32([0.5, 0.8, 1.5, 3.0, 3.01]), (n, 1))
  radii = np.full((n, 1), 2e-3, np.float32)
  origins = np.zeros((n, 3), np.float32)
  for shape in ('cone', 'cylinder'):
    means, covs = _cast(t_vals, origins, directions, radii, shape)
    finite(means, covs)
    if shape == 'cone':
      moments = ref.frustum_exact_array(t_vals[:, :-1], t_vals[:, 1:],
                                        np.broadcast_to(radii, (n, 4)))
    else:
      a, b = t_vals[:, :-1].astype(np.float64), t_vals[:, 1:].astype(np.float64)
      moments = ((a + b) / 2, (b - a)**2 / 12, np.broadcast_to(radii.astype(np.float64)**2 / 4,
                                                               a.shape))
    mean_ref, cov_ref = ref.lift(directions, *moments)
    record(f'directions: {shape} means', 'rel', ref.max_rel_err(means, mean_ref), 1e-6)
    # per ray, relative to that ray's largest covariance entry (an axis the ray barely leans on
    # holds r_var (1 - d_i^2 / |d|^2), which float32 rounds when |d_i| << |d|)
    scale = np.abs(cov_ref).max(axis=(-1, -2), keepdims=True)
    record(f'directions: {shape} covs', 'rel (floor 1e-7 x ray max)',
           ref.max_rel_err(covs, cov_ref, floor=1e-7 * scale), 1e-6)
  density = np.full((n, 4), 0.7, np.float32)
  rgb = np.full((n, 4, 3), 0.6, np.float32)
  out = _render(rgb, density, t_vals, directions, False)
  finite(*out.values())
  expected = ref.render(rgb, density, t_vals, directions, False)
  for key in ('weights', 'rgb', 'distance'):
    record(f'directions: {key}', 'rel (floor 1e-6)',
           ref.max_rel_err(out[key], expected[key], floor=1e-6), 1e-5)


MAX_STEPS = 44000
T_REG = 39600  # 0.9 of 44000
LANDMARK_STEPS = [0, 1, 511, 512, T_REG - 1, T_REG, T_REG + 1, MAX_STEPS, MAX_STEPS + 1000]


@pytest.mark.parametrize('mode', ['paper', 'release_jax'])
def test_frequency_masks_at_landmark_steps(mode):
  assert freq_reg.regularization_end(MAX_STEPS, end_ratio=0.9) == T_REG
  for num_bands, size in ((16, 99), (4, 27)):
    ids = ref.layout_band_ids(3, num_bands, True, 'sin_then_cos')
    fn = jax.jit(lambda s: freq_reg.encoding_mask(s, T_REG, ids, mode))
    for step in LANDMARK_STEPS:
      got = np.asarray(fn(jnp.int32(step)), np.float64)
      finite(got)
      want = (ref.paper_mask(step, T_REG, ids) if mode == 'paper'
              else ref.release_jax_mask(step, T_REG, size))
      # 'release_jax' keeps its pointer as an exact integer fraction and rounds once: every entry
      # is the float32 nearest the exact value (within one ulp). 'paper' rounds t / T (relative
      # 6e-8, times L = 16: 9.5e-7) and then L t / T (half an ulp below 16: 4.8e-7).
      rel, abs_ = (2**-23, 2**-24) if mode == 'release_jax' else (1.5e-6, 1.5e-6)
      record(f'freq mask {mode} landmark steps', 'rel', ref.max_rel_err(got, want), rel)
      record(f'freq mask {mode} landmark steps', 'abs', ref.max_abs_err(got, want), abs_)
      if step >= T_REG:
        assert np.all(got == 1.0)
    # the front entry just after a band / block opens: the smallest fractional value
    first = (2476 if mode == 'paper' else 1201) if size == 99 else (
        9901 if mode == 'paper' else 4401)
    got = np.asarray(fn(jnp.int32(first)), np.float64)
    want = (ref.paper_mask(first, T_REG, ids) if mode == 'paper'
            else ref.release_jax_mask(first, T_REG, size))
    front = (want > 1e-8) & (want < 1 - 1e-8)
    assert front.any()
    # 'paper': the entry is front - 1 with front = L t / T just above 1 (absolute error up to
    # 6e-8 from t / T and 1.2e-7 from rounding near 1) on a value of 1e-4 (27 dims): up to 2e-3
    # relative. 'release_jax' stays within one ulp.
    rel, abs_ = (2**-23, 2**-24) if mode == 'release_jax' else (2e-3, 2e-7)
    record(f'freq mask {mode}: front entry right after it opens', 'rel',
           ref.max_rel_err(got[front], want[front]), rel)
    record(f'freq mask {mode}: front entry right after it opens', 'abs',
           ref.max_abs_err(got, want), abs_)


def test_learning_rate_at_landmark_steps():
  kw = dict(lr_init=2e-3, lr_final=2e-5, max_steps=MAX_STEPS, lr_delay_steps=512,
            lr_delay_mult=0.01)
  fn = jax.jit(lambda s: schedules.learning_rate(s, **kw))
  for step in LANDMARK_STEPS:
    got = float(fn(jnp.int32(step)))
    want = ref.learning_rate(step, 2e-3, 2e-5, MAX_STEPS, 512, 0.01)
    assert np.isfinite(got)
    record('learning rate landmark steps', 'rel', abs(got - want) / want, 2e-6)


def test_occlusion_loss_m0_and_all_samples():
  rng = np.random.default_rng(5)
  density = rng.exponential(1.0, (32, 24)).astype(np.float32)
  density[0] = 1e6
  sample_rgb = rng.uniform(0, 1, (32, 24, 3)).astype(np.float32)
  sample_rgb[1, :3] = 1.0
  fn = jax.jit(losses.occlusion_loss, static_argnums=(2, 3, 4))
  for reg_range in (0, 24):
    for wb_prior in (False, True):
      got = float(fn(density, sample_rgb, reg_range, wb_prior, 15))
      want, _ = ref.occlusion_loss(density, sample_rgb, reg_range, wb_prior, 15)
      assert np.isfinite(got)
      if want == 0:
        assert got == 0.0
        record('L_occ M = 0 / M = S', 'rel', 0.0, 1e-5)
      else:
        record('L_occ M = 0 / M = S', 'rel', abs(got - want) / want, 1e-5)
  # M = 0 without the prior is exactly zero; M = S is the mean density
  assert float(fn(density, sample_rgb, 0, False, 15)) == 0.0
  assert float(fn(density, sample_rgb, 24, False, 15)) == pytest.approx(
      float(density.astype(np.float64).mean()), rel=1e-5)
