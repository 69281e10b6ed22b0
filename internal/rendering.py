"""Alpha compositing of per-sample colours and densities along rays (volume rendering quadrature).

Shapes: `[...]` ray batch dims, S samples per ray, `t_vals [..., S + 1]` interval edges.
"""
import jax.numpy as jnp

from internal import math_utils


def compute_weights(density, t_vals, directions):
  """Compositing weights w_i = T_i (1 - exp(-sigma_i delta_i)).

  Args:
    density: [..., S] non-negative densities.
    t_vals: [..., S + 1] interval edges along `directions`.
    directions: [..., 3]; intervals are scaled by |d| to world distances.

  Returns:
    weights [..., S] (sum <= 1), alpha [..., S].
  """
  delta = (t_vals[..., 1:] - t_vals[..., :-1]) * jnp.linalg.norm(directions[..., None, :], axis=-1)
  density_delta = density * delta
  alpha = -jnp.expm1(-density_delta)  # 1 - exp(-x) without cancellation for small x
  # Transmittance before each sample; a cumsum in log space stays exact for huge densities.
  optical_depth = jnp.concatenate(
      [jnp.zeros_like(density_delta[..., :1]), jnp.cumsum(density_delta[..., :-1], axis=-1)],
      axis=-1)
  return alpha * jnp.exp(-optical_depth), alpha


def median_depth(weights, t_mids, fallback):
  """Depth at which the normalized accumulated weight first reaches one half.

  Args:
    weights: [..., S]; t_mids: [..., S]; fallback: [...] used for rays with zero weight.

  Returns:
    [...].
  """
  acc = jnp.sum(weights, axis=-1, keepdims=True)
  cdf = jnp.cumsum(math_utils.safe_divide(weights, acc), axis=-1)
  index = jnp.minimum(jnp.sum(cdf < 0.5, axis=-1), weights.shape[-1] - 1)
  depth = jnp.take_along_axis(t_mids, index[..., None], axis=-1)[..., 0]
  return jnp.where(acc[..., 0] > 0, depth, fallback)


def volumetric_rendering(rgb, density, t_vals, directions, white_background, normals=None):
  """Composites samples into pixel colour, opacity and depth.

  Args:
    rgb: [..., S, 3] sample colours.
    density: [..., S] sample densities.
    t_vals: [..., S + 1] interval edges.
    directions: [..., 3] ray directions.
    white_background: composite over white (1 - opacity added to every channel).
    normals: optional [..., S, 3] per-sample unit normals.

  Returns:
    dict with rgb [..., 3], acc [..., ] (opacity), distance [...] (expected depth, clipped to the
    ray's [near, far]; a ray with zero weight gets near, as in the release), distance_median [...],
    weights [..., S], and normals [..., 3] when given (weighted sum, not renormalized).
  """
  weights, _ = compute_weights(density, t_vals, directions)
  t_mids = 0.5 * (t_vals[..., :-1] + t_vals[..., 1:])
  acc = jnp.sum(weights, axis=-1)
  near, far = t_vals[..., 0], t_vals[..., -1]
  distance = math_utils.safe_divide(jnp.sum(weights * t_mids, axis=-1), acc, fallback=near)
  out = {
      'rgb': jnp.sum(weights[..., None] * rgb, axis=-2) + (
          (1 - acc[..., None]) if white_background else 0.0),
      'acc': acc,
      'distance': jnp.clip(distance, near, far),
      'distance_median': median_depth(weights, t_mids, fallback=near),
      'weights': weights,
  }
  if normals is not None:
    out['normals'] = jnp.sum(weights[..., None] * normals, axis=-2)
  return out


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
