"""Positional encodings: NeRF's (of points) and mip-NeRF's integrated one (of Gaussians).

Two layouts of the frequency features are supported, because FreeNeRF's released codebases differ:
  - 'sin_then_cos' (mip-NeRF / RegNeRF JAX): [sin of all bands (3L), cos of all bands (3L)];
  - 'by_band' (NeRF PyTorch): [sin band 0 (3), cos band 0 (3), sin band 1 (3), ...].
With `append_identity` the raw input (3 dims) is concatenated in front. `band_ids` tells, for every
output dimension, which frequency band it carries (-1 for the raw input), which is what the
frequency-regularization mask needs to know about a layout.
"""
import numpy as np
import jax.numpy as jnp

from internal.core import math_utils

LAYOUTS = ('sin_then_cos', 'by_band')


def _check_layout(layout):
  if layout not in LAYOUTS:
    raise ValueError(f'Unknown encoding layout {layout!r}; use one of {LAYOUTS}.')


def _arrange(sin, cos, num_bands, layout):
  """Arranges [..., L, D] sines and cosines into the layout's [..., 2 L D] order."""
  if layout == 'sin_then_cos':
    flat = lambda v: v.reshape(v.shape[:-2] + (-1,))
    return jnp.concatenate([flat(sin), flat(cos)], axis=-1)
  both = jnp.stack([sin, cos], axis=-2)  # [..., L, 2, D]
  return both.reshape(both.shape[:-3] + (-1,))


def encoded_size(num_input_dims, min_deg, max_deg, append_identity):
  """Number of dims of an encoding: D (if identity) + 2 * D * (max_deg - min_deg)."""
  return num_input_dims * (int(append_identity) + 2 * (max_deg - min_deg))


def band_ids(num_input_dims, min_deg, max_deg, append_identity, layout):
  """Band index (0 = lowest band, -1 = raw input) of every dimension of the encoding; [size] int."""
  _check_layout(layout)
  num_bands = max_deg - min_deg
  per_band = np.repeat(np.arange(num_bands), num_input_dims)  # [L * D] band-major
  if layout == 'sin_then_cos':
    ids = np.concatenate([per_band, per_band])
  else:
    ids = np.repeat(np.arange(num_bands), 2 * num_input_dims)
  if append_identity:
    ids = np.concatenate([np.full(num_input_dims, -1), ids])
  return ids.astype(np.int32)


def pos_enc(x, min_deg, max_deg, append_identity=True, layout='sin_then_cos'):
  """NeRF positional encoding [x, sin(2^k x), cos(2^k x)] for k in [min_deg, max_deg).

  Args:
    x: [..., D] points or directions.
    min_deg, max_deg: the band range; 2^k scales are exact in floating point.
    append_identity: concatenate the raw input in front.
    layout: one of LAYOUTS.

  Returns:
    [..., encoded_size(D, min_deg, max_deg, append_identity)].
  """
  _check_layout(layout)
  scales = 2.0**jnp.arange(min_deg, max_deg, dtype=jnp.float32)  # [L]
  scaled = x[..., None, :] * scales[:, None]  # [..., L, D]
  sin, cos = math_utils.sin_cos(scaled)
  enc = _arrange(sin, cos, max_deg - min_deg, layout)
  return jnp.concatenate([x, enc], axis=-1) if append_identity else enc


def integrated_pos_enc(mean, var, min_deg, max_deg, append_identity=True,
                       layout='sin_then_cos'):
  """mip-NeRF integrated positional encoding of Gaussians with diagonal covariance.

  E[sin(s x)] for x ~ N(mean, var) is exp(-s^2 var / 2) sin(s mean) (and likewise for cos).

  Args:
    mean: [..., D] Gaussian means.
    var: [..., D] diagonal of the covariances (>= 0).
    min_deg, max_deg, append_identity, layout: as in `pos_enc`; the identity part is the mean.

  Returns:
    [..., encoded_size(D, min_deg, max_deg, append_identity)].
  """
  _check_layout(layout)
  scales = 2.0**jnp.arange(min_deg, max_deg, dtype=jnp.float32)  # [L]
  scaled_mean = mean[..., None, :] * scales[:, None]  # [..., L, D]
  scaled_var = var[..., None, :] * (scales**2)[:, None]
  damping = jnp.exp(-0.5 * scaled_var)  # underflows to 0 for huge variances, never NaN
  sin, cos = math_utils.sin_cos(scaled_mean)
  enc = _arrange(damping * sin, damping * cos, max_deg - min_deg, layout)
  return jnp.concatenate([mean, enc], axis=-1) if append_identity else enc
