"""Tests of internal/core/encoding.py: PE and IPE against float64 formulas and Monte Carlo, layouts."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from internal.core import encoding
from tests.helpers import float64_reference as ref

_pos_enc = jax.jit(encoding.pos_enc, static_argnums=(1, 2, 3, 4))
_ipe = jax.jit(encoding.integrated_pos_enc, static_argnums=(2, 3, 4, 5))

LAYOUTS = ['sin_then_cos', 'by_band']


@pytest.mark.parametrize('layout', LAYOUTS)
@pytest.mark.parametrize('append_identity', [True, False])
@pytest.mark.parametrize('min_deg,max_deg', [(0, 16), (0, 4), (2, 5)])
def test_pos_enc_matches_float64(layout, append_identity, min_deg, max_deg):
  rng = np.random.default_rng(min_deg * 10 + max_deg)
  x = rng.uniform(-3, 3, (7, 5, 3)).astype(np.float32)
  out = _pos_enc(jnp.asarray(x), min_deg, max_deg, append_identity, layout)
  expected = ref.ipe(x, np.zeros_like(x), min_deg, max_deg, append_identity, layout)
  assert out.shape == expected.shape == (7, 5, encoding.encoded_size(3, min_deg, max_deg,
                                                                     append_identity))
  assert out.dtype == jnp.float32
  np.testing.assert_allclose(np.asarray(out), expected, rtol=0, atol=2e-6)


@pytest.mark.parametrize('layout', LAYOUTS)
@pytest.mark.parametrize('append_identity', [True, False])
def test_integrated_pos_enc_matches_float64(layout, append_identity):
  rng = np.random.default_rng(1)
  mean = rng.uniform(-2, 2, (6, 4, 3)).astype(np.float32)
  var = np.exp(rng.uniform(np.log(1e-8), np.log(1.0), (6, 4, 3))).astype(np.float32)
  out = _ipe(jnp.asarray(mean), jnp.asarray(var), 0, 16, append_identity,
                                    layout)
  expected = ref.ipe(mean, var, 0, 16, append_identity, layout)
  assert out.shape == expected.shape
  np.testing.assert_allclose(np.asarray(out), expected, rtol=0, atol=2e-6)
  # The damping alone, E[sin]^2 + E[cos]^2 = exp(-var s^2), is matched relatively too.
  kinds, coords = ref.layout_kinds(3, 16, append_identity, layout)
  ids = ref.layout_band_ids(3, 16, append_identity, layout)
  out = np.asarray(out, np.float64)
  for k in range(16):
    for c in range(3):
      sin_dim = np.where((ids == k) & (kinds == 'sin') & (coords == c))[0][0]
      cos_dim = np.where((ids == k) & (kinds == 'cos') & (coords == c))[0][0]
      damp2 = out[..., sin_dim]**2 + out[..., cos_dim]**2
      expected_damp2 = np.exp(-var[..., c].astype(np.float64) * 4.0**k)
      big = expected_damp2 > 1e-20
      np.testing.assert_allclose(damp2[big], expected_damp2[big], rtol=2e-5)


def test_ipe_with_zero_variance_is_pos_enc():
  rng = np.random.default_rng(2)
  mean = jnp.asarray(rng.normal(size=(10, 3)).astype(np.float32))
  for layout in LAYOUTS:
    a = _ipe(mean, jnp.zeros_like(mean), 0, 8, True, layout)
    b = _pos_enc(mean, 0, 8, True, layout)
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize('mu,sigma2', [(0.3, 0.01), (-1.2, 0.2), (2.5, 1e-3)])
def test_ipe_expectation_by_monte_carlo(mu, sigma2):
  """E[sin(s x)], E[cos(s x)] for x ~ N(mu, sigma2), estimated from 400k draws (float64)."""
  rng = np.random.default_rng(int(abs(mu) * 100))
  n = 400_000
  mean = np.float32([mu, -mu / 2, mu / 3])
  var = np.float32([sigma2, sigma2 * 2, sigma2 / 2])
  samples = mean.astype(np.float64) + rng.normal(size=(n, 3)) * np.sqrt(var.astype(np.float64))
  out = np.asarray(_ipe(jnp.asarray(mean), jnp.asarray(var), 0, 4, False, 'by_band'), np.float64)
  j = 0
  for k in range(4):
    s = 2.0**k
    for fn in (np.sin, np.cos):
      values = fn(s * samples)  # [n, 3]
      est = values.mean(0)
      stderr = values.std(0) / np.sqrt(n)
      assert np.all(np.abs(out[j:j + 3] - est) <= 5 * stderr + 1e-6), (k, fn.__name__)
      j += 3


def test_layout_orders_explicitly():
  """[x, all sines, all cosines] vs [x, sin b0, cos b0, sin b1, ...], spelled out for L = 2."""
  x = np.float32([[0.1, 0.2, 0.3]])
  x64 = x.astype(np.float64)[0]
  stc = np.asarray(_pos_enc(jnp.asarray(x), 0, 2, True, 'sin_then_cos'))[0]
  bb = np.asarray(_pos_enc(jnp.asarray(x), 0, 2, True, 'by_band'))[0]
  expected_stc = np.concatenate([x64, np.sin(x64), np.sin(2 * x64), np.cos(x64), np.cos(2 * x64)])
  expected_bb = np.concatenate([x64, np.sin(x64), np.cos(x64), np.sin(2 * x64), np.cos(2 * x64)])
  np.testing.assert_allclose(stc, expected_stc, atol=1e-7)
  np.testing.assert_allclose(bb, expected_bb, atol=1e-7)
  no_id = np.asarray(_pos_enc(jnp.asarray(x), 0, 2, False, 'by_band'))[0]
  np.testing.assert_allclose(no_id, expected_bb[3:], atol=1e-7)


@pytest.mark.parametrize('layout', LAYOUTS)
@pytest.mark.parametrize('append_identity', [True, False])
@pytest.mark.parametrize('min_deg,max_deg', [(0, 16), (0, 4), (3, 7)])
def test_band_ids_match_layout(layout, append_identity, min_deg, max_deg):
  ids = encoding.band_ids(3, min_deg, max_deg, append_identity, layout)
  expected = ref.layout_band_ids(3, max_deg - min_deg, append_identity, layout)
  np.testing.assert_array_equal(ids, expected)
  assert len(ids) == encoding.encoded_size(3, min_deg, max_deg, append_identity)
  if (min_deg, max_deg) == (0, 4):
    return  # (0, 16) and (3, 7) check the autodiff part below; (0, 4) adds nothing to it
  # And the ids describe the actual encoding: a sin/cos dim of frequency s satisfies
  # d^2 enc / dx_c^2 = -s^2 enc along its coordinate c (autodiff), so s = 2^(min_deg + band); raw
  # dims have enc' = 1 and enc'' = 0; no dim depends on another coordinate.
  f = lambda x: encoding.pos_enc(x, min_deg, max_deg, append_identity, layout)
  derivs = jax.jit(lambda x: (f(x), jax.jacfwd(f)(x), jax.jacfwd(jax.jacfwd(f))(x)))
  _, coords = ref.layout_kinds(3, max_deg - min_deg, append_identity, layout)
  for x in ([0.37, -0.52, 0.29], [-1.13, 0.8, 2.1]):
    value, first, second = (np.asarray(v, np.float64) for v in derivs(jnp.float32(x)))
    for c in range(3):
      mine = coords == c
      raw = mine & (ids < 0)
      np.testing.assert_allclose(first[raw, c], 1.0)
      np.testing.assert_allclose(second[raw, c, c], 0.0)
      freq = mine & (ids >= 0) & (np.abs(value) > 0.2)
      scale_sq = -second[freq, c, c] / value[freq]
      np.testing.assert_allclose(scale_sq, 4.0**(min_deg + ids[freq]), rtol=1e-6)
      assert not np.any(first[~mine, c]) and not np.any(second[~mine, c, :])


def test_encoded_sizes_of_freenerf():
  assert encoding.encoded_size(3, 0, 16, True) == 99
  assert encoding.encoded_size(3, 0, 4, True) == 27
  assert encoding.encoded_size(3, 0, 16, False) == 96
  assert encoding.encoded_size(3, 0, 10, True) == 63  # NeRF's points (Blender codebase)
  mean = jnp.zeros((2, 3))
  assert _ipe(mean, mean, 0, 16, True, "sin_then_cos").shape == (2, 99)
  assert _pos_enc(mean, 0, 4, True, "sin_then_cos").shape == (2, 27)


def test_unknown_layout_is_rejected():
  with pytest.raises(ValueError, match='interleaved'):
    encoding.pos_enc(jnp.zeros((1, 3)), 0, 2, True, 'interleaved')
  with pytest.raises(ValueError, match='interleaved'):
    encoding.band_ids(3, 0, 2, True, 'interleaved')
  with pytest.raises(ValueError, match='interleaved'):
    encoding.integrated_pos_enc(jnp.zeros((1, 3)), jnp.zeros((1, 3)), 0, 2, True, 'interleaved')
