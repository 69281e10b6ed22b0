"""Small numerically careful helpers shared by the encoding, sampling and rendering modules."""
import numpy as np
import jax
import jax.numpy as jnp


def _split_constant(value, bits, parts):
  """Splits a float64 constant into `parts` float32 words, all but the last of `bits` bits."""
  words = []
  rest = float(value)
  for _ in range(parts - 1):
    mantissa, exponent = np.frexp(rest)
    word = np.floor(mantissa * 2.0**bits) / 2.0**bits * 2.0**exponent
    words.append(np.float32(word))
    rest -= float(word)
  words.append(np.float32(rest))
  return tuple(words)


# 2*pi as four float32 words; the first three have 8 significant bits so that their products with an
# 8-bit integer are exact in float32 (multi-word Cody-Waite reduction).
_TWO_PI_WORDS = _split_constant(2 * np.pi, bits=8, parts=4)


def _split_8bit(x):
  """Splits float32 `x` into (high, low): high keeps the top 8 significant bits, low = x - high."""
  bits = jax.lax.bitcast_convert_type(x, jnp.uint32)
  high = jax.lax.bitcast_convert_type(bits & jnp.uint32(0xFFFF0000), jnp.float32)
  return high, x - high


def reduce_angle(x):
  """Returns r = x - 2*pi*n with n = round(x / 2pi), computed accurately in float32.

  XLA's sin/cos are only guaranteed accurate near zero on some backends, and `x % (2 pi)` in float32
  loses ~|x| * 1e-7 of absolute accuracy. Here n is split into three 8-bit pieces and 2*pi into four
  words so every product except the smallest is exact. Measured absolute error against float64
  (tests/math_utils_test.py): <= 1e-6 for |x| <= 1e8, <= 2e-6 + 1.6e-14 |x| beyond (2.8e-5 at
  2e9; the float32 input itself is taken as exact). docs/release_differences.md, 'Range reduction
  of sin / cos', compares it with the release's.

  Args:
    x: float32 array of any shape.

  Returns:
    float32 array of the same shape, within [-3 pi, 3 pi] for |x| <= 1e8. Above 2**24 the float32
    n has no unit precision (off by up to ~|x| 2**-24 / 2 pi), so |r| grows (to ~180 at 2e9) and its
    float32 rounding is what limits the accuracy there.
  """
  x = jnp.asarray(x, jnp.float32)
  n = jnp.round(x * np.float32(1 / (2 * np.pi)))
  n_a, rest = _split_8bit(n)
  n_b, n_c = _split_8bit(rest)
  c1, c2, c3, c4 = _TWO_PI_WORDS
  # Subtract partial products from largest to smallest so each partial sum stays exact.
  r = x - n_a * c1
  r = r - n_b * c1 - n_a * c2
  r = r - n_c * c1 - n_b * c2 - n_a * c3
  r = r - n_c * c2 - n_b * c3 - n_a * c4
  r = r - n_c * c3 - n_b * c4
  r = r - n_c * c4
  return r


def sin_cos(x):
  """sin(x), cos(x) after an accurate range reduction; each float32 of the shape of `x`."""
  r = reduce_angle(x)
  return jnp.sin(r), jnp.cos(r)


def log_lerp(t, v0, v1):
  """Interpolates log-linearly from v0 (t = 0) to v1 (t = 1); v0, v1 > 0."""
  if v0 <= 0 or v1 <= 0:
    raise ValueError(f'log_lerp needs positive end points, got {v0} and {v1}.')
  return jnp.exp(jnp.log(v0) * (1 - t) + jnp.log(v1) * t)


def safe_divide(numerator, denominator, fallback=0.0):
  """numerator / denominator where denominator != 0, else `fallback`; gradients stay finite."""
  ok = denominator != 0
  return jnp.where(ok, numerator / jnp.where(ok, denominator, 1.0), fallback)
