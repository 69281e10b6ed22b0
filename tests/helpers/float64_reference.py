"""Independent float64 (and exact rational) references for the tests of the numerical core.

Everything here is written from the mathematics (and from the released behaviour as
docs/release_differences.md describes it), in numpy float64 or with `fractions.Fraction`, and never calls `internal/`.
The tests compare the float32 JAX code against these.
"""
import bisect
from fractions import Fraction

import numpy as np

# pi to 50 digits, for exact rational range reduction.
PI_50 = Fraction('3.14159265358979323846264338327950288419716939937510')


# ---------------------------------------------------------------------------------------------
# Error measures.


def max_abs_err(value, reference):
  return float(np.max(np.abs(np.asarray(value, np.float64) - np.asarray(reference, np.float64))))


def max_rel_err(value, reference, floor=0.0):
  """max |v - r| / max(|r|, floor), elementwise (floor guards reference values near 0)."""
  value = np.asarray(value, np.float64)
  reference = np.asarray(reference, np.float64)
  denom = np.maximum(np.abs(reference), floor)
  err = np.abs(value - reference)
  out = np.where(denom > 0, err / np.where(denom > 0, denom, 1.0), np.where(err > 0, np.inf, 0.0))
  return float(np.max(out)) if out.size else 0.0


# ---------------------------------------------------------------------------------------------
# Angles and encodings.


def exact_reduced_angle(x):
  """x - 2 pi round(x / 2 pi) with x taken as exact, using rational arithmetic; float64."""
  q = Fraction(float(x))
  two_pi = 2 * PI_50
  n = round(q / two_pi)
  return float(q - n * two_pi)


def wrap_to_pi(a):
  """Maps angles (float64) to [-pi, pi)."""
  return np.mod(np.asarray(a, np.float64) + np.pi, 2 * np.pi) - np.pi


def layout_band_ids(num_dims, num_bands, append_identity, layout):
  """Band of every output dim, built from the layout's description (-1 = raw input)."""
  ids = [-1] * num_dims if append_identity else []
  if layout == 'sin_then_cos':
    for _ in ('sin', 'cos'):
      for k in range(num_bands):
        ids += [k] * num_dims
  elif layout == 'by_band':
    for k in range(num_bands):
      ids += [k] * (2 * num_dims)
  else:
    raise ValueError(layout)
  return np.array(ids)


def layout_kinds(num_dims, num_bands, append_identity, layout):
  """'x', 'sin' or 'cos' for every output dim, and the input coordinate it encodes."""
  kinds, coords = [], []
  if append_identity:
    kinds += ['x'] * num_dims
    coords += list(range(num_dims))
  if layout == 'sin_then_cos':
    for kind in ('sin', 'cos'):
      for _ in range(num_bands):
        kinds += [kind] * num_dims
        coords += list(range(num_dims))
  else:
    for _ in range(num_bands):
      for kind in ('sin', 'cos'):
        kinds += [kind] * num_dims
        coords += list(range(num_dims))
  return np.array(kinds), np.array(coords)


def ipe(mean, var, min_deg, max_deg, append_identity=True, layout='sin_then_cos'):
  """E[sin(2^k x)], E[cos(2^k x)] for x ~ N(mean, var), per coordinate, in float64.

  Built dim by dim from the layout description: sin dims exp(-var s^2 / 2) sin(s mean), etc.
  With var = 0 this is the plain positional encoding.
  """
  mean = np.asarray(mean, np.float64)
  var = np.asarray(var, np.float64)
  num_dims = mean.shape[-1]
  num_bands = max_deg - min_deg
  ids = layout_band_ids(num_dims, num_bands, append_identity, layout)
  kinds, coords = layout_kinds(num_dims, num_bands, append_identity, layout)
  out = np.zeros(mean.shape[:-1] + (len(ids),))
  for j, (band, kind, c) in enumerate(zip(ids, kinds, coords)):
    if kind == 'x':
      out[..., j] = mean[..., c]
      continue
    s = 2.0**(min_deg + band)
    damp = np.exp(-0.5 * var[..., c] * s * s)
    angle = mean[..., c] * s  # exact: s is a power of two
    out[..., j] = damp * (np.sin(angle) if kind == 'sin' else np.cos(angle))
  return out


# ---------------------------------------------------------------------------------------------
# Frequency masks, from the paper's rule and the released stepping (internal/core/freq_reg.py's doc).


def paper_mask(step, end_step, ids):
  ids = np.asarray(ids)
  if end_step <= 0 or step >= end_step:
    return np.ones(len(ids))
  num_bands = int(ids.max()) + 1
  mask = np.ones(len(ids))
  for j, k in enumerate(ids):
    if k >= 0:
      mask[j] = min(max(num_bands * step / end_step - k, 0.0), 1.0)
  return np.clip(mask, 1e-8, 1 - 1e-8)


def release_jax_mask(step, end_step, size):
  if step >= end_step:
    return np.ones(size)
  pointer = size / 3 * step / end_step + 1
  pointer = min(pointer, size / 3)
  whole = int(np.floor(pointer))
  mask = np.zeros(size)
  mask[:3 * whole] = 1.0
  mask[3 * whole:3 * whole + 3] = pointer - whole
  return np.clip(mask, 1e-8, 1 - 1e-8)


def fixed_mask(size, ratio):
  mask = np.ones(size)
  mask[int(size * ratio):] = 0.0
  return mask


# ---------------------------------------------------------------------------------------------
# Cone tracing.


def frustum_naive(t0, t1, radius):
  """Moments of a cone segment (density ~ t^2 on [t0, t1]) from the raw integrals, float64."""
  t0 = np.asarray(t0, np.float64)
  t1 = np.asarray(t1, np.float64)
  radius = np.asarray(radius, np.float64)
  c3 = t1**3 - t0**3
  mean = 0.75 * (t1**4 - t0**4) / c3
  second = 0.6 * (t1**5 - t0**5) / c3
  return mean, second - mean**2, radius**2 * 0.25 * second


def frustum_exact(t0, t1, radius):
  """The same moments in exact rational arithmetic (inputs taken as exact); float64 out.

  For t0 == t1 the limit (a point: mean t0, var 0, r_var r^2 t0^2 / 4) is returned.
  """
  a, b, r = Fraction(float(t0)), Fraction(float(t1)), Fraction(float(radius))
  if a == b:
    return float(a), 0.0, float(r * r * a * a / 4)
  c3 = b**3 - a**3
  mean = Fraction(3, 4) * (b**4 - a**4) / c3
  second = Fraction(3, 5) * (b**5 - a**5) / c3
  return float(mean), float(second - mean * mean), float(r * r * second / 4)


def frustum_exact_array(t0, t1, radius):
  t0, t1, radius = np.broadcast_arrays(np.asarray(t0), np.asarray(t1), np.asarray(radius))
  out = [np.zeros(t0.shape) for _ in range(3)]
  for idx in np.ndindex(t0.shape):
    moments = frustum_exact(t0[idx], t1[idx], radius[idx])
    for o, m in zip(out, moments):
      o[idx] = m
  return tuple(out)


def lift(directions, t_mean, t_var, r_var):
  """mean = d t_mean, diag of t_var d d^T + r_var (I - d d^T / |d|^2), float64."""
  d = np.asarray(directions, np.float64)[..., None, :]
  t_mean = np.asarray(t_mean, np.float64)[..., None]
  t_var = np.asarray(t_var, np.float64)[..., None]
  r_var = np.asarray(r_var, np.float64)[..., None]
  d_norm_sq = np.sum(d * d, axis=-1, keepdims=True)
  return d * t_mean, t_var * d * d + r_var * (1 - d * d / d_norm_sq)


# ---------------------------------------------------------------------------------------------
# Sampling.


EPS32 = 2.0**-23  # float32's machine epsilon: the release sampler's weight floor and u gap


def _padded(w, eps):
  """The release's floor: a row summing to less than eps gets eps - sum added to EVERY bin."""
  total = w.sum()
  return w + (eps - total) if total < eps else w


def inverse_cdf(bins, weights, u, eps=EPS32):
  """Inverse-CDF samples of the piecewise-constant pdf (weights over bins) at u, float64.

  Rows whose total weight is below eps are padded as the release does (`_padded`).
  np.interp over (cdf, bins) is the inverse of the piecewise-linear CDF; with flat CDF pieces
  (empty bins) it returns the point at the start of the next non-empty bin.
  """
  bins = np.asarray(bins, np.float64)
  weights = np.asarray(weights, np.float64)
  u = np.asarray(u, np.float64)
  out = np.zeros(u.shape)
  for idx in np.ndindex(weights.shape[:-1]):
    w = _padded(weights[idx], eps)
    cdf = np.concatenate([[0.0], np.cumsum(w) / w.sum()])
    cdf[-1] = 1.0
    out[idx] = np.interp(u[idx], cdf, bins[idx])
  return out


def cdf_at(bins, weights, t, eps=EPS32):
  """The CDF of the same pdf evaluated at points t (per row), float64."""
  bins = np.asarray(bins, np.float64)
  weights = np.asarray(weights, np.float64)
  t = np.asarray(t, np.float64)
  out = np.zeros(t.shape)
  for idx in np.ndindex(weights.shape[:-1]):
    w = _padded(weights[idx], eps)
    cdf = np.concatenate([[0.0], np.cumsum(w) / w.sum()])
    out[idx] = np.interp(t[idx], bins[idx], cdf)
  return out


def blur(weights, padding):
  """Per bin: mean of max(w[i-1], w[i]) and max(w[i], w[i+1]) (edges replicated) + padding."""
  w = np.asarray(weights, np.float64)
  out = np.zeros(w.shape)
  n = w.shape[-1]
  for i in range(n):
    left = w[..., max(i - 1, 0)]
    right = w[..., min(i + 1, n - 1)]
    out[..., i] = 0.5 * (np.maximum(left, w[..., i]) + np.maximum(w[..., i], right)) + padding
  return out


# ---------------------------------------------------------------------------------------------
# Rendering.


def composite_weights(density, t_vals, directions):
  """w_i = T_i (1 - exp(-sigma_i delta_i)), T_i = prod_{j<i} exp(-sigma_j delta_j), by a loop."""
  density = np.asarray(density, np.float64)
  t_vals = np.asarray(t_vals, np.float64)
  norm = np.linalg.norm(np.asarray(directions, np.float64), axis=-1)
  weights = np.zeros(density.shape)
  for idx in np.ndindex(density.shape[:-1]):
    trans = 1.0
    for i in range(density.shape[-1]):
      delta = (t_vals[idx + (i + 1,)] - t_vals[idx + (i,)]) * norm[idx]
      survive = np.exp(-density[idx + (i,)] * delta)
      weights[idx + (i,)] = trans * (1 - survive)
      trans *= survive
  return weights


def _interp_jax_rule(y, cdf, x):
  """Linear interpolation of x over the sorted knots cdf at y, with jnp.interp's rule (the one
  the release relies on): the segment [k - 1, k] with k the first knot above y (clipped to
  [1, n - 1]); on a flat segment the value at its start; y below the first knot gives x[0]."""
  if y < cdf[0]:
    return x[0]
  if y > cdf[-1]:
    return x[-1]
  k = min(max(bisect.bisect_right(list(cdf), y), 1), len(cdf) - 1)
  span = cdf[k] - cdf[k - 1]
  if span == 0:
    return x[k - 1]
  return x[k - 1] + (y - cdf[k - 1]) / span * (x[k] - x[k - 1])


def weighted_percentile(values, weights, p):
  """The release's weighted percentile per ray, float64: the CDF of the weights (cumulative sums,
  not normalized, starting at the first weight) inverted at p / 100 of the total
  (`_interp_jax_rule`); a zero-weight ray's flat CDF gives values[-2]."""
  values, weights = np.asarray(values, np.float64), np.asarray(weights, np.float64)
  out = np.zeros(values.shape[:-1])
  for idx in np.ndindex(out.shape):
    cdf = np.cumsum(weights[idx])
    out[idx] = _interp_jax_rule(p / 100 * cdf[-1], cdf, values[idx])
  return out


def render(rgb, density, t_vals, directions, white_background):
  """Colour, opacity, expected depth (zero-weight ray: near) and median depth, float64."""
  w = composite_weights(density, t_vals, directions)
  t_vals = np.asarray(t_vals, np.float64)
  mids = 0.5 * (t_vals[..., 1:] + t_vals[..., :-1])
  acc = w.sum(-1)
  color = np.sum(w[..., None] * np.asarray(rgb, np.float64), axis=-2)
  if white_background:
    color = color + (1 - acc[..., None])
  near, far = t_vals[..., 0], t_vals[..., -1]
  depth = np.where(acc > 0, np.sum(w * mids, -1) / np.where(acc > 0, acc, 1), near)
  depth = np.clip(depth, near, far)
  median = weighted_percentile(mids, w, 50)
  return {'rgb': color, 'acc': acc, 'distance': depth, 'distance_median': median, 'weights': w}


def composite_grad_density(rgb, density, t_vals, directions, white_background):
  """d(sum of composited colour channels)/d density, analytically, float64.

  With x_i = sigma_i delta_i and C = sum_i T_i (1 - e^{-x_i}) c_i (+ T_{S+1} on white),
  dC/dx_j = T_{j+1} c_j - sum_{i>j} w_i c_i (- T_{S+1} on white), T_{j+1} = T_j e^{-x_j}.
  """
  rgb = np.asarray(rgb, np.float64).sum(-1)  # the gradient of the channel sum
  density = np.asarray(density, np.float64)
  t_vals = np.asarray(t_vals, np.float64)
  norm = np.linalg.norm(np.asarray(directions, np.float64), axis=-1)
  grad = np.zeros(density.shape)
  num = density.shape[-1]
  for idx in np.ndindex(density.shape[:-1]):
    delta = (t_vals[idx][1:] - t_vals[idx][:-1]) * norm[idx]
    x = density[idx] * delta
    trans_after = np.exp(-np.cumsum(x))  # T_{j+1}
    trans_before = np.concatenate([[1.0], trans_after[:-1]])
    w = trans_before * -np.expm1(-x)
    for j in range(num):
      g = trans_after[j] * rgb[idx][j] - np.sum(w[j + 1:] * rgb[idx][j + 1:])
      if white_background:
        g -= 3 * trans_after[-1]
      grad[idx + (j,)] = g * delta[j]
  return grad


# ---------------------------------------------------------------------------------------------
# Losses and schedules.


def occlusion_loss(density, sample_rgb, reg_range, wb_prior=False, wb_range=15):
  density = np.asarray(density, np.float64)
  sample_rgb = np.asarray(sample_rgb, np.float64)
  n, s = density.shape
  mask = np.zeros((n, s))
  mask[:, :reg_range] = 1.0
  if wb_prior:
    mean = sample_rgb.mean(-1)
    for i in range(n):
      for j in range(min(wb_range, s)):
        if mean[i, j] > 0.99 or mean[i, j] < 0.01:
          mask[i, j] = 1.0
  return float((density * mask).sum() / (n * s)), mask


def learning_rate(step, lr_init, lr_final, max_steps, delay_steps=0, delay_mult=1.0):
  step = float(step)
  t = min(max(step / max_steps, 0.0), 1.0)
  rate = np.exp(np.log(lr_init) * (1 - t) + np.log(lr_final) * t)
  if delay_steps > 0:
    rate *= delay_mult + (1 - delay_mult) * np.sin(0.5 * np.pi * min(max(step / delay_steps, 0.0),
                                                                     1.0))
  return float(rate)
