"""Alpha compositing of per-sample colours and densities along rays (volume rendering quadrature).

Shapes: `[...]` ray batch dims, S samples per ray, `t_vals [..., S + 1]` interval edges.
"""
import jax
import jax.numpy as jnp

from internal.core import math_utils


def compute_alpha_weights(density, t_vals, directions):
  """Compositing weights w_i = T_i alpha_i of intervals, from densities.

  alpha_i = 1 - exp(-sigma_i delta_i) is formed as -expm1(-sigma_i delta_i), accurate for thin
  intervals (docs/release_differences.md, 'Alpha of thin intervals');
  T_i = exp(-sum_{j<i} sigma_j delta_j), a cumsum in log space that stays exact for huge densities.

  Args:
    density: [..., S] non-negative densities.
    t_vals: [..., S + 1] interval edges along `directions`.
    directions: [..., 3]; intervals are scaled by |d| to world distances.

  Returns:
    weights [..., S] (sum <= 1), alpha [..., S], transmittance [..., S], delta [..., S].
  """
  delta = (t_vals[..., 1:] - t_vals[..., :-1]) * jnp.linalg.norm(directions[..., None, :], axis=-1)
  density_delta = density * delta
  alpha = -jnp.expm1(-density_delta)
  optical_depth = jnp.concatenate(
      [jnp.zeros_like(density_delta[..., :1]), jnp.cumsum(density_delta[..., :-1], axis=-1)],
      axis=-1)
  transmittance = jnp.exp(-optical_depth)
  return alpha * transmittance, alpha, transmittance, delta


def weighted_percentiles(values, weights, percentiles):
  """Percentiles of sorted `values` under `weights`, interpolated on the weight CDF (the release's
  `weighted_percentile`): p maps to interp(p / 100 * sum(w), cumsum(w), values).

  Below the first sample's weight the result is values[0]. A ray with zero weight has a flat CDF
  of zeros and gets values[-2] for every percentile (what np.interp / jnp.interp do there, so the
  release gives the same).

  Args:
    values: [..., S] sorted positions (interval midpoints).
    weights: [..., S] non-negative weights.
    percentiles: sequence of P numbers in [0, 100].

  Returns:
    [..., P].
  """
  ps = jnp.asarray(percentiles, jnp.float32) / 100.0
  flat_values = values.reshape((-1, values.shape[-1]))
  flat_weights = jnp.broadcast_to(weights, values.shape).reshape(flat_values.shape)

  def one_ray(x, w):
    cdf = jnp.cumsum(w)
    return jnp.interp(ps * cdf[-1], cdf, x)
  return jax.vmap(one_ray)(flat_values, flat_weights).reshape(values.shape[:-1] + (len(ps),))


def composite(weights, rgb, positions, near, far, white_background, normals=None,
              percentiles=()):
  """Pixel colour, opacity and distances from compositing weights.

  Args:
    weights: [..., S] compositing weights.
    rgb: [..., S, 3] sample colours.
    positions: [..., S] sorted sample distances (interval midpoints for mip-NeRF).
    near, far: [...] the ray's bounds (expected distance is clipped to them).
    white_background: composite over white: 1 - opacity is added to every channel, and to every
      component of the normals (as the release does; a background pixel's normal reads (1, 1, 1)).
    normals: optional [..., S, 3] per-sample unit normals.
    percentiles: extra distance percentiles to return as 'distance_percentile_{p}'.

  Returns:
    dict with rgb [..., 3], acc [...] (opacity), distance [...] (expected distance, clipped to
    [near, far]; a ray with zero weight gets near, as in the release), distance_median [...]
    (`weighted_percentiles` at 50), weights [..., S], normals [..., 3] when given (the weighted
    sum, not renormalized), and the requested percentiles.
  """
  acc = jnp.sum(weights, axis=-1)
  background = (1 - acc[..., None]) if white_background else 0.0
  distance = math_utils.safe_divide(jnp.sum(weights * positions, axis=-1), acc, fallback=near)
  ps = (50,) + tuple(p for p in percentiles if p != 50)
  quantiles = weighted_percentiles(positions, weights, ps)
  out = {
      'rgb': jnp.sum(weights[..., None] * rgb, axis=-2) + background,
      'acc': acc,
      'distance': jnp.clip(distance, near, far),
      'distance_median': quantiles[..., 0],
      'weights': weights,
  }
  for i, p in enumerate(ps[1:], start=1):
    out[f'distance_percentile_{p}'] = quantiles[..., i]
  if normals is not None:
    out['normals'] = jnp.sum(weights[..., None] * normals, axis=-2) + background
  return out


def volumetric_rendering(rgb, density, t_vals, directions, white_background, normals=None):
  """`compute_alpha_weights` then `composite` at the interval midpoints, within t_vals' ends.

  Args:
    rgb: [..., S, 3] sample colours; density: [..., S] sample densities.
    t_vals: [..., S + 1] interval edges; directions: [..., 3] ray directions.
    white_background, normals: see `composite`.

  Returns:
    the dict of `composite`.
  """
  weights = compute_alpha_weights(density, t_vals, directions)[0]
  t_mids = 0.5 * (t_vals[..., :-1] + t_vals[..., 1:])
  return composite(weights, rgb, t_mids, t_vals[..., 0], t_vals[..., -1], white_background,
                   normals)


def near_weight(weights, t_vals, near, far, fraction):
  """Weight of the samples whose interval midpoint lies in the near span [near, near + f (far -
  near)): what floaters in front of the cameras add (L_occ penalizes the first M of S coarse
  samples, the span f = M / S).

  Args:
    weights: [..., S]; t_vals: [..., S + 1] interval edges; near, far: [...]; fraction: f in [0, 1].

  Returns:
    [...] summed weight (<= the ray's opacity).
  """
  t_mids = 0.5 * (t_vals[..., :-1] + t_vals[..., 1:])
  edge = near + fraction * (far - near)
  return jnp.sum(jnp.where(t_mids < edge[..., None], weights, 0.0), axis=-1)
