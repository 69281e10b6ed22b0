"""Sampling along rays and turning ray intervals into Gaussians (mip-NeRF's cone tracing).

Shapes: `[...]` are ray batch dims, S the number of samples (intervals) per ray, so a ray carries
S + 1 interval edges `t_vals [..., S + 1]`.
"""
import jax
import jax.numpy as jnp
import numpy as np

from internal.core import math_utils

# Guards 0 / 0 only (mu = hw = 0, or a zero direction). It must stay far below any real value: a
# larger clamp corrupts the moments of intervals with t1 < ~1e-5 and the covariance of directions
# with |d| < 1e-5 (docs/release_differences.md, 'Tiny frustums').
_TINY = float(np.finfo(np.float32).tiny)


def conical_frustum_to_gaussian(t0, t1, base_radius):
  """Moments of a conical frustum along t in [t0, t1] of a cone with radius base_radius * t.

  Uses mip-NeRF's stable parameterization in the interval mid-point mu and half-width hw, accurate
  for tiny intervals (docs/release_differences.md, 'Tiny frustums').

  Args:
    t0, t1: [..., S] interval ends (t0 <= t1, both >= 0).
    base_radius: [..., 1] cone radius at t = 1.

  Returns:
    t_mean [..., S], t_var [..., S] (along the ray), r_var [..., S] (perpendicular, per axis).
  """
  mu = (t0 + t1) / 2
  hw = (t1 - t0) / 2
  mu_sq, hw_sq = mu**2, hw**2
  denom = jnp.maximum(3 * mu_sq + hw_sq, _TINY)
  # Written with the bounded ratios hw^2 / denom (in [0, 1]) and (12 mu^2 - hw^2) / denom (in
  # [-1, 4]) so that nothing like denom^2 can underflow for tiny intervals near t = 0.
  ratio = hw_sq / denom
  t_mean = mu + 2 * mu * ratio
  t_var = hw_sq / 3 - (4 / 15) * hw_sq * ratio * ((12 * mu_sq - hw_sq) / denom)
  r_var = base_radius**2 * (mu_sq / 4 + (5 / 12) * hw_sq - (4 / 15) * hw_sq * ratio)
  return t_mean, jnp.maximum(t_var, 0.0), jnp.maximum(r_var, 0.0)


def cylinder_to_gaussian(t0, t1, radius):
  """Moments of a cylinder segment of constant radius along t in [t0, t1] (used with NDC).

  Returns:
    t_mean [..., S], t_var [..., S], r_var [..., S] as in `conical_frustum_to_gaussian`.
  """
  t_mean = (t0 + t1) / 2
  t_var = (t1 - t0)**2 / 12
  r_var = jnp.broadcast_to(radius**2 / 4, t_mean.shape)
  return t_mean, t_var, r_var


def lift_gaussian(directions, t_mean, t_var, r_var):
  """Lifts 1D moments along a ray to a 3D Gaussian with diagonal covariance.

  Args:
    directions: [..., 3] ray directions (any nonzero length; t is measured along them).
    t_mean, t_var, r_var: [..., S].

  Returns:
    mean [..., S, 3] (relative to the origin), cov_diag [..., S, 3].
  """
  d = directions[..., None, :]
  mean = d * t_mean[..., None]
  d_sq = d**2
  d_mag_sq = jnp.maximum(jnp.sum(d_sq, axis=-1, keepdims=True), _TINY)
  # diag(I - d d^T / |d|^2)_i = (sum of the other two d_j^2) / |d|^2, formed without the
  # cancellation of 1 - d_i^2 / |d|^2 (which left ~1e-7 r_var on the axis of an axis-aligned ray).
  x_sq, y_sq, z_sq = d_sq[..., 0], d_sq[..., 1], d_sq[..., 2]
  others_sq = jnp.stack([y_sq + z_sq, x_sq + z_sq, x_sq + y_sq], axis=-1)
  null_outer_diag = others_sq / d_mag_sq
  cov_diag = t_var[..., None] * d_sq + r_var[..., None] * null_outer_diag
  return mean, cov_diag


def cast_rays(t_vals, origins, directions, radii, ray_shape):
  """Gaussians of every interval between consecutive `t_vals`.

  Args:
    t_vals: [..., S + 1] interval edges.
    origins, directions: [..., 3]; radii: [..., 1].
    ray_shape: 'cone' (frustums, mip-NeRF) or 'cylinder' (NDC / LLFF).

  Returns:
    means [..., S, 3] in world space, covs [..., S, 3] diagonal covariances.
  """
  t0, t1 = t_vals[..., :-1], t_vals[..., 1:]
  if ray_shape == 'cone':
    moments = conical_frustum_to_gaussian(t0, t1, radii)
  elif ray_shape == 'cylinder':
    moments = cylinder_to_gaussian(t0, t1, radii)
  else:
    raise ValueError(f"Unknown ray_shape {ray_shape!r}; use 'cone' or 'cylinder'.")
  means, covs = lift_gaussian(directions, *moments)
  return means + origins[..., None, :], covs


def stratified_t_vals(rng, near, far, num_samples, randomized, lindisp=False,
                      single_jitter=False):
  """Interval edges between near and far, jittered within their strata when randomized.

  Args:
    rng: PRNG key (unused unless randomized).
    near, far: [..., 1].
    num_samples: S, the number of intervals.
    randomized: jitter the edges.
    lindisp: space the edges linearly in disparity instead of depth.
    single_jitter: one jitter per ray (all edges shift by the same fraction of their stratum).

  Returns:
    t_vals [..., S + 1], sorted, within [near, far].
  """
  u = jnp.linspace(0.0, 1.0, num_samples + 1)
  if lindisp:
    t_vals = 1.0 / (1.0 / near * (1.0 - u) + 1.0 / far * u)
  else:
    t_vals = near * (1.0 - u) + far * u
  if not randomized:
    return t_vals
  mids = 0.5 * (t_vals[..., 1:] + t_vals[..., :-1])
  upper = jnp.concatenate([mids, t_vals[..., -1:]], axis=-1)
  lower = jnp.concatenate([t_vals[..., :1], mids], axis=-1)
  jitter_shape = t_vals.shape[:-1] + (1,) if single_jitter else t_vals.shape
  t_rand = jax.random.uniform(rng, jitter_shape)
  return lower + (upper - lower) * t_rand


# float32's machine epsilon, 2^-23: the release's sampler uses it both as the weight floor and as
# the gap that keeps u below 1 (docs/release_differences.md, 'Resampling u values').
_EPS32 = float(np.finfo(np.float32).eps)


def sample_pdf(rng, bins, weights, num_samples, randomized, single_jitter=False,
               weight_floor=_EPS32, u_gap=_EPS32):
  """Draws sorted samples from the piecewise-constant density given by `weights` over `bins`.

  Inverse-CDF sampling as the release does it: with randomized, one uniform per stratum of
  [0, 1) (`single_jitter`: the same offset for every stratum of a ray); else evenly spaced
  u in [0, 1 - u_gap].

  Args:
    rng: PRNG key (unused unless randomized).
    bins: [..., B + 1] sorted bin edges.
    weights: [..., B] non-negative weights.
    num_samples: number of samples to draw.
    randomized: stratified random u instead of evenly spaced u.
    single_jitter: one random offset per ray instead of one per sample.
    weight_floor: a row whose weights sum to less gets max(0, floor - sum) added to EVERY bin (so
      an all-zero row samples uniformly); no effect on rows above it.
    u_gap: u stays <= 1 - u_gap, and each stratum's offset < 1 / num_samples - u_gap.

  Returns:
    [..., num_samples] sorted samples within [bins[0], bins[-1]].
  """
  num_bins = weights.shape[-1]
  weights = weights + jnp.maximum(0.0, weight_floor - jnp.sum(weights, axis=-1, keepdims=True))
  pdf = weights / jnp.sum(weights, axis=-1, keepdims=True)
  cdf = jnp.minimum(1.0, jnp.cumsum(pdf[..., :-1], axis=-1))
  zeros = jnp.zeros_like(pdf[..., :1])  # from pdf: with one bin, cdf above is empty
  cdf = jnp.concatenate([zeros, cdf, jnp.ones_like(zeros)], axis=-1)  # [..., B + 1]
  if randomized:
    step = 1.0 / num_samples
    jitter_shape = cdf.shape[:-1] + ((1,) if single_jitter else (num_samples,))
    u = jnp.arange(num_samples) * step + jax.random.uniform(rng, jitter_shape,
                                                            maxval=step - u_gap)
    u = jnp.minimum(u, 1.0 - u_gap)
  else:
    u = jnp.broadcast_to(jnp.linspace(0.0, 1.0 - u_gap, num_samples),
                         cdf.shape[:-1] + (num_samples,))
  # Index of the last cdf edge <= u: the bin that u falls into.
  below = jnp.sum(cdf[..., None, :] <= u[..., :, None], axis=-1) - 1
  below = jnp.clip(below, 0, num_bins - 1)
  take = lambda a, i: jnp.take_along_axis(a, i, axis=-1)
  cdf0, cdf1 = take(cdf, below), take(cdf, below + 1)
  bin0, bin1 = take(bins, below), take(bins, below + 1)
  frac = jnp.clip(math_utils.safe_divide(u - cdf0, cdf1 - cdf0), 0.0, 1.0)
  return bin0 + frac * (bin1 - bin0)


def blur_weights(weights, padding):
  """mip-NeRF's histogram blur: 2-tap max-pool, then 2-tap average, plus a constant padding.

  Args:
    weights: [..., S].
    padding: scalar added to every bin, so no interval gets probability 0.

  Returns:
    [..., S].
  """
  padded = jnp.concatenate([weights[..., :1], weights, weights[..., -1:]], axis=-1)
  maxed = jnp.maximum(padded[..., :-1], padded[..., 1:])
  return 0.5 * (maxed[..., :-1] + maxed[..., 1:]) + padding


def resample_t_vals(rng, t_vals, weights, randomized, padding=0.01, stop_grad=True,
                    single_jitter=False):
  """New interval edges for the next level, drawn from the blurred weights of this level.

  Args:
    rng: PRNG key.
    t_vals: [..., S + 1] this level's edges.
    weights: [..., S] this level's compositing weights.
    randomized: stratified random draws.
    padding: added to the blurred histogram (mip-NeRF: 0.01).
    stop_grad: no gradient flows from the next level into this one through the edges.
    single_jitter: one random offset per ray for the inverse-CDF draws (`sample_pdf`).

  Returns:
    [..., S + 1] new sorted edges.
  """
  blurred = blur_weights(weights, padding)
  new_t_vals = sample_pdf(rng, t_vals, blurred, t_vals.shape[-1], randomized, single_jitter)
  return jax.lax.stop_gradient(new_t_vals) if stop_grad else new_t_vals
