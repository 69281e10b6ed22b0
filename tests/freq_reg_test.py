"""Tests of internal/core/freq_reg.py: every step of small schedules against a float64 reference."""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from internal.config import configs
from internal.core import encoding
from internal.core import freq_reg
from internal.core import models
from internal.run import train_settings
from tests.helpers import float64_reference as ref

T = 30  # a small schedule, checked at every step 0 .. T + 3
STEPS = np.arange(T + 4)


def _ids(num_bands, append_identity=True, layout='sin_then_cos'):
  """Band ids written from the layout description (not taken from encoding.py)."""
  return ref.layout_band_ids(3, num_bands, append_identity, layout)


@functools.lru_cache(maxsize=None)
def _mask_fn(end_step, ids_tuple, mode, fixed_ratio=None):
  """Masks at many steps at once: vmapped over a traced step, jitted once per schedule."""
  ids = np.array(ids_tuple)
  fn = lambda step: freq_reg.encoding_mask(step, end_step, ids, mode, fixed_ratio)
  return jax.jit(jax.vmap(fn))


def masks(steps, end_step, ids, mode, fixed_ratio=None):
  return np.asarray(_mask_fn(end_step, tuple(int(i) for i in ids), mode, fixed_ratio)(
      jnp.asarray(steps, jnp.int32)), np.float64)


@pytest.mark.parametrize('layout', ['sin_then_cos', 'by_band'])
@pytest.mark.parametrize('num_bands', [1, 4, 10, 16])
def test_paper_mode_every_step(num_bands, layout):
  ids = _ids(num_bands, True, layout)
  got = masks(STEPS, T, ids, 'paper')
  for t in STEPS:
    expected = ref.paper_mask(int(t), T, ids)
    np.testing.assert_allclose(got[t], expected, rtol=1e-6, atol=1e-6, err_msg=f'step {t}')
    # "off" entries are exactly the clip value 1e-8 (in float32), never 0.
    off = expected <= 1e-8
    np.testing.assert_array_equal(got[t][off], np.float64(np.float32(1e-8)))
  # The raw input is always visible (1 - 1e-8 rounds to 1.0 in float32).
  assert np.all(got[:, ids < 0] == 1.0)
  # From T on: exactly ones.
  assert np.all(got[T:] == 1.0)


@pytest.mark.parametrize('size,num_bands', [(99, 16), (27, 4), (63, 10)])
def test_release_jax_mode_every_step(size, num_bands):
  ids = _ids(num_bands)
  assert len(ids) == size
  got = masks(STEPS, T, ids, 'release_jax')
  for t in STEPS:
    expected = ref.release_jax_mask(int(t), T, size)
    np.testing.assert_allclose(got[t], expected, rtol=1e-6, atol=2e-6, err_msg=f'step {t}')
  assert np.all(got[T:] == 1.0)
  # At step 0 only the first block (the raw x) is visible; everything else is 1e-8.
  np.testing.assert_array_equal(got[0][:3], 1.0)
  np.testing.assert_array_equal(got[0][3:], np.float64(np.float32(1e-8)))


@pytest.mark.parametrize('end_step', [99, 297, 39600])
def test_release_jax_fully_open_at_32_33_and_8_9(end_step):
  """Point mask (99 dims) fully open from 32/33 of T, view mask (27 dims) from 8/9 of T."""
  for size, num_bands, frac in [(99, 16, 32 / 33), (27, 4, 8 / 9)]:
    first_open = int(round(frac * end_step))
    assert first_open == frac * end_step  # these T make the opening step an integer
    steps = np.arange(first_open - 2, first_open + 3)
    got = masks(steps, end_step, _ids(num_bands), 'release_jax')
    assert not np.all(got[1] == 1.0)  # one step before
    assert np.all(got[2:] == 1.0), size
    # Just before, only the last block is partly hidden.
    assert np.all(got[1][:-3] == 1.0) and np.all(got[1][-3:] < 1.0)


def test_release_jax_reveals_all_sines_before_any_cosine():
  ids = _ids(16, True, 'sin_then_cos')
  kinds, _ = ref.layout_kinds(3, 16, True, 'sin_then_cos')
  sines, cosines = kinds == 'sin', kinds == 'cos'
  got = masks(np.arange(T + 1), T, ids, 'release_jax')
  saw_cosine = False
  for t in range(T + 1):
    if np.any(got[t][cosines] > 1e-8):
      saw_cosine = True
      assert np.all(got[t][sines] == 1.0), t
  assert saw_cosine
  # Halfway along (p = 33 * 15 / 30 + 1 = 17.5) sines are open, cosines still shut.
  assert np.all(got[15][sines] == 1.0) and np.all(got[15][cosines][3:] <= 1e-8)
  # In the by_band layout the same stepping reveals whole bands in order instead.
  ids_bb = _ids(16, True, 'by_band')
  got_bb = masks(np.arange(T), T, ids_bb, 'release_jax')
  kinds_bb, _ = ref.layout_kinds(3, 16, True, 'by_band')
  for k in range(16):
    sin_k = got_bb[:, (ids_bb == k) & (kinds_bb == 'sin')]
    cos_k = got_bb[:, (ids_bb == k) & (kinds_bb == 'cos')]
    # the sine triple of band k opens one block ahead of its cosine triple
    assert np.all(sin_k.min(-1) >= cos_k.max(-1) - 1e-7)


@pytest.mark.parametrize('layout', ['sin_then_cos', 'by_band'])
def test_paper_mode_reveals_sin_and_cos_of_a_band_together(layout):
  ids = _ids(16, True, layout)
  kinds, coords = ref.layout_kinds(3, 16, True, layout)
  got = masks(STEPS, T, ids, 'paper')
  for k in range(16):
    for c in range(3):
      s = got[:, (ids == k) & (kinds == 'sin') & (coords == c)]
      co = got[:, (ids == k) & (kinds == 'cos') & (coords == c)]
      np.testing.assert_array_equal(s, co)
  # Bands open in order: band k is fully open no later than band k + 1 starts.
  band = np.stack([got[:, ids == k][:, 0] for k in range(16)], axis=-1)  # [steps, L]
  for k in range(15):
    started = band[:, k + 1] > 1e-8
    assert np.all(band[started, k] >= 1.0 - 1e-6)


@pytest.mark.parametrize('mode', ['paper', 'release_jax'])
@pytest.mark.parametrize('num_bands,layout', [(16, 'sin_then_cos'), (4, 'sin_then_cos'),
                                              (16, 'by_band')])
def test_masks_are_monotone_in_the_step(mode, num_bands, layout):
  ids = _ids(num_bands, True, layout)
  got = masks(STEPS, T, ids, mode)
  assert np.all(np.diff(got, axis=0) >= 0)
  assert np.all((got > 0) & (got <= 1))


@pytest.mark.parametrize('ratio', [0.0, 0.1, 0.25, 0.5, 0.9, 1.0])
@pytest.mark.parametrize('size,num_bands', [(99, 16), (27, 4)])
def test_fixed_mode_keeps_the_lowest_fraction_at_every_step(ratio, size, num_bands):
  ids = _ids(num_bands)
  got = masks(STEPS, T, ids, 'fixed', ratio)
  expected = ref.fixed_mask(size, ratio)
  for t in STEPS:
    np.testing.assert_array_equal(got[t], expected)  # off dims exactly 0
  assert int(got[0].sum()) == int(size * ratio)


@pytest.mark.slow
def test_masks_do_not_retrace_for_a_new_step():
  traces = []
  ids = _ids(16)

  @jax.jit
  def f(step):
    traces.append(1)
    return freq_reg.encoding_mask(step, T, ids, 'paper')

  a = f(jnp.int32(3))
  b = f(jnp.int32(17))
  assert len(traces) == 1
  assert not np.array_equal(np.asarray(a), np.asarray(b))
  # The traced and the eager Python-int step agree (to float32 rounding of 16 t / T: XLA may
  # reassociate the jitted product, measured 9.5e-7 apart at t = 17).
  np.testing.assert_allclose(np.asarray(b), np.asarray(freq_reg.encoding_mask(17, T, ids, 'paper')),
                             rtol=0, atol=2e-6)


def test_end_step_zero_means_no_regularization():
  for mode in ('paper', 'release_jax'):
    got = masks(np.arange(3), 0, _ids(16), mode)
    assert np.all(got == 1.0)


def test_band_visibility_closed_form():
  for t in (0, 7, 15, 29, 30, 45):
    got = np.asarray(freq_reg.band_visibility(t, T, 16), np.float64)
    expected = np.clip(16 * t / T - np.arange(16), 0, 1)
    np.testing.assert_allclose(got, expected, atol=1e-6)


def test_regularization_end_from_steps_and_ratio():
  assert freq_reg.regularization_end(44000, end_steps=1234) == 1234
  assert freq_reg.regularization_end(44000, end_ratio=0.9) == 39600
  assert freq_reg.regularization_end(88000, end_ratio=0.7) == 61600
  assert freq_reg.regularization_end(132000, end_ratio=0.5) == 66000
  assert freq_reg.regularization_end(101, end_ratio=0.5) == 50  # int(), as the release
  assert freq_reg.regularization_end(100, end_ratio=0.29) == 29
  # the release's T_reg of the DTU / LLFF 3-view and 9-view configs
  assert freq_reg.regularization_end(43945, end_ratio=0.9) == 39550
  assert freq_reg.regularization_end(69768, end_ratio=0.9) == 62791
  assert freq_reg.regularization_end(131836, end_ratio=0.5) == 65918
  assert freq_reg.regularization_end(209303, end_ratio=0.5) == 104651
  assert freq_reg.regularization_end(100, end_ratio=0.0) == 0
  assert freq_reg.regularization_end(100, end_ratio=1.0) == 100
  assert isinstance(freq_reg.regularization_end(100, end_ratio=0.33), int)


@pytest.mark.parametrize('kwargs,match', [
    ({}, 'exactly one'),
    ({'end_steps': 10, 'end_ratio': 0.5}, 'exactly one'),
    ({'end_steps': -1}, 'freq_reg_end_steps'),
    ({'end_ratio': 1.5}, 'freq_reg_end_ratio'),
    ({'end_ratio': -0.1}, 'freq_reg_end_ratio'),
])
def test_regularization_end_errors(kwargs, match):
  with pytest.raises(ValueError, match=match):
    freq_reg.regularization_end(1000, **kwargs)


def test_bad_mode_and_fixed_ratio_errors():
  ids = encoding.band_ids(3, 0, 16, True, 'sin_then_cos')
  with pytest.raises(ValueError, match="Unknown freq_reg_mode 'papr'"):
    freq_reg.encoding_mask(1, T, ids, 'papr')
  with pytest.raises(ValueError, match='freq_reg_fixed_ratio'):
    freq_reg.encoding_mask(1, T, ids, 'fixed')
  with pytest.raises(ValueError, match='freq_reg_fixed_ratio'):
    freq_reg.encoding_mask(1, T, ids, 'fixed', fixed_ratio=1.2)


@pytest.mark.slow
def test_mask_is_float32_of_encoding_size():
  for num_bands, size in ((16, 99), (4, 27)):
    ids = encoding.band_ids(3, 0, num_bands, True, 'sin_then_cos')
    for mode, ratio in (('paper', None), ('release_jax', None), ('fixed', 0.3)):
      m = freq_reg.encoding_mask(5, T, ids, mode, ratio)
      assert m.shape == (size,) and m.dtype == jnp.float32


def _windowed_cosine_closed_form(step, end_step, ids):
  """BARF / Nerfies: (1 - cos(pi * clip(L t / T - k, 0, 1))) / 2, raw input 1, clipped to
  [1e-8, 1 - 1e-8] while t < T, all ones from T on (float64)."""
  ids = np.asarray(ids)
  if step >= end_step:
    return np.ones(len(ids))
  num_bands = int(ids.max()) + 1
  ramp = np.clip(num_bands * step / end_step - np.maximum(ids, 0), 0.0, 1.0)
  mask = np.where(ids < 0, 1.0, 0.5 * (1.0 - np.cos(np.pi * ramp)))
  return np.clip(mask, 1e-8, 1 - 1e-8)


@pytest.mark.parametrize('layout', ['sin_then_cos', 'by_band'])
@pytest.mark.parametrize('num_bands', [1, 4, 10, 16])
def test_windowed_cosine_equals_its_closed_form_every_step(num_bands, layout):
  ids = _ids(num_bands, True, layout)
  got = masks(STEPS, T, ids, 'windowed_cosine')
  for t in STEPS:
    np.testing.assert_allclose(got[t], _windowed_cosine_closed_form(int(t), T, ids), rtol=0,
                               atol=2e-6, err_msg=f'step {t}')
  assert np.all(got[:, ids < 0] == 1.0) and np.all(got[T:] == 1.0)
  # the same front as 'paper': a band is (partly) open exactly when it is in 'paper' mode
  paper = masks(STEPS, T, ids, 'paper')
  np.testing.assert_array_equal(got > 1e-7, paper > 1e-7)
  assert np.all(np.diff(got, axis=0) >= 0)


def test_windowed_cosine_without_identity_and_zero_schedule():
  ids = _ids(4, False, 'by_band')
  got = masks(STEPS, T, ids, 'windowed_cosine')
  for t in STEPS:
    np.testing.assert_allclose(got[t], _windowed_cosine_closed_form(int(t), T, ids), atol=2e-6)
  assert np.all(masks(np.arange(3), 0, ids, 'windowed_cosine') == 1.0)


def _release_torch_mask(pos_enc_length, current_iter, total_reg_iter):
  """The released PyTorch (DietNeRF-based) code's mask, transcribed as that code computes it:
  numpy float64, a pointer over 3-dim blocks that starts one block in, the integer part fully
  visible, the next block at the fractional part, clipped to [1e-8, 1 - 1e-8]; ones from T on."""
  if current_iter >= total_reg_iter:
    return np.ones(pos_enc_length)
  ptr = pos_enc_length / 3 * current_iter / total_reg_iter + 1
  ptr = ptr if ptr < pos_enc_length / 3 else pos_enc_length / 3
  int_ptr = int(ptr)
  freq_mask = np.zeros(pos_enc_length)
  freq_mask[:int_ptr * 3] = 1.0
  freq_mask[int_ptr * 3:int_ptr * 3 + 3] = ptr - int_ptr
  return np.clip(freq_mask, 1e-8, 1 - 1e-8)


@pytest.mark.parametrize('layout', ['sin_then_cos', 'by_band'])
@pytest.mark.parametrize('num_bands,end', [(10, T), (16, 39600)])
def test_release_torch_matches_a_transcription_of_the_pytorch_release(layout, num_bands, end):
  """Every entry is the float32 nearest the float64 transcription (within one float32 ulp; the
  upper clip 1 - 1e-8 rounds to 1.0 in float32), at every step of the short schedule and at the
  paper's landmarks of the long one."""
  ids = _ids(num_bands, True, layout)
  steps = STEPS if end == T else np.array([0, 1, 1201, 2476, 19800, end - 1, end, end + 1])
  got = masks(steps, end, ids, 'release_torch')
  want = np.stack([_release_torch_mask(len(ids), int(t), end) for t in steps])
  np.testing.assert_allclose(got, want.astype(np.float32), rtol=2**-23, atol=0)
  assert np.any((want > 1e-8) & (want < 1 - 1e-8))  # a partly open block is checked


@pytest.mark.parametrize('num_bands', [4, 10, 16])
def test_by_band_release_stepping_is_the_paper_rule_over_half_bands(num_bands):
  """What is identical between the released 3-dim stepping over the by_band layout
  [x, sin b0, cos b0, sin b1, ...] and the 'paper' rule.

  With 2L + 1 blocks the release's block b is visible by clip((2L + 1) t / T + 1 - b, 0, 1). So at
  EVERY step it equals the 'paper' rule applied to half-bands (sin k and cos k as the consecutive
  bands 2k and 2k + 1, the raw input still always visible) with end step T' = 2L / (2L + 1) T
  (from T' to T both are all ones). Against the 'paper' rule over whole bands (same T) the two
  reveal the dims in the same order, each mask always a prefix of the vector (ones, at most one
  partly open band or block, then 1e-8), but the release fully opens every dim earlier (band k
  at t / T = (2k + 2) / (2L + 1) instead of (k + 1) / L), and its front is one 3-dim block
  instead of a 6-dim band (so the cosines of the front band can lag the 'paper' ramp).
  """
  size = 3 + 6 * num_bands
  end = (2 * num_bands + 1) * 3  # T' = 2L * 3 is an integer
  end_half = 2 * num_bands * 3
  steps = np.arange(end + 3)
  ids = _ids(num_bands, True, 'by_band')
  half_band_ids = np.concatenate([[-1] * 3, np.repeat(np.arange(2 * num_bands), 3)])
  release = masks(steps, end, ids, 'release_torch')
  paper_half = masks(steps, end_half, half_band_ids, 'paper')
  # (to float32 rounding of the front pointer, which reaches 2L + 1 = 33: one ulp is 3.8e-6)
  np.testing.assert_allclose(release, paper_half, rtol=0, atol=8e-6)
  np.testing.assert_allclose(release, [ref.release_jax_mask(int(t), end, size) for t in steps],
                             atol=8e-6)
  paper = masks(steps, end, ids, 'paper')
  for got in (release, paper):
    assert np.all(np.diff(got, axis=1) <= 1e-7)  # non-increasing along the vector: a prefix
    partly = (got > 1e-7) & (got < 1 - 1e-7)
    assert np.all(partly.sum(axis=1) <= 6)
  # the same order of reveal: the first step at which each dim is fully open is non-decreasing
  # along the vector for both, and the release opens every dim no later than the paper rule
  first_open = lambda m: np.argmax(m >= 1.0 - 1e-7, axis=0)
  for got in (release, paper):
    assert np.all(np.diff(first_open(got)) >= 0)
  assert np.all(first_open(release) <= first_open(paper))
  band = np.maximum(ids, 0)
  np.testing.assert_array_equal(first_open(paper)[3:],
                                np.ceil((band[3:] + 1) * end / num_bands - 1e-9).astype(int))


def _release_front_exact(steps, end_step, size):
  """(whole blocks, remainder, denominator) of the release's pointer p = size t / 3T + 1 (capped
  at size / 3) in exact int64 arithmetic: p = whole + remainder / denominator."""
  steps = np.asarray(steps, np.int64)
  numerator, denominator = size * steps + 3 * end_step, 3 * end_step
  capped = numerator >= size * end_step
  whole = np.where(capped, size // 3, numerator // denominator)
  remainder = np.where(capped, (size % 3) * end_step, numerator % denominator)
  return whole, remainder, denominator


@pytest.mark.slow
@pytest.mark.parametrize('size,end_step', [(99, 65918), (27, 65918), (99, 39550), (99, 104651)])
def test_release_jax_every_step_of_long_schedules_within_a_float32_ulp(size, end_step):
  """Every step 0 .. T of the paper configs' long schedules against exact integers: each entry is
  within one float32 ulp of the exact value (XLA's float32 division is not always correctly
  rounded; with a float32 pointer the front entry was 6 % off at T = 65918, t = 57928)."""
  steps = np.arange(end_step + 1)
  got = masks(steps, end_step, np.arange(size) // 3, 'release_jax')  # ids unused by release_jax
  whole, remainder, denominator = _release_front_exact(steps, end_step, size)
  block = np.arange(size) // 3
  exact = np.where(block[None] < whole[:, None], 1.0,
                   np.where(block[None] == whole[:, None], (remainder / denominator)[:, None], 0.0))
  exact = np.clip(exact, 1e-8, 1.0)  # the upper clip 1 - 1e-8 is 1.0 in float32
  np.testing.assert_array_less(np.abs(got - exact), np.float64(2.0**-23) * exact + 1e-45)
  if size == 99 and end_step == 65918:  # the case the float32 pointer got wrong
    np.testing.assert_allclose(got[57928, 90:93], 3.0340726e-5, rtol=1e-6)


def _model_config(**overrides):
  """(a small MipNerfModel, a Config of 100 steps with `overrides`)."""
  model = models.MipNerfModel(num_levels=2, num_samples=16, mlp=models.MLP(
      net_depth=2, net_width=32, net_depth_condition=1, net_width_condition=16))
  return model, configs.Config(**{'max_steps': 100, **overrides})


def _masks(config, model, step):
  """The masks of `model` at `step` under the schedule the run layer reads from `config`."""
  return freq_reg.frequency_masks(step, *models.point_and_view_band_ids(model),
                                  train_settings.mask_schedule(config))


def test_frequency_masks_follow_the_config():
  model, config = _model_config(freq_reg_end_ratio=0.5)
  p_ids, v_ids = models.point_and_view_band_ids(model)
  pm, vm = _masks(config, model, 10)
  np.testing.assert_allclose(np.asarray(pm), ref.paper_mask(10, 50, p_ids), atol=1e-6)
  np.testing.assert_allclose(np.asarray(vm), ref.paper_mask(10, 50, v_ids), atol=1e-6)
  model, config = _model_config(freq_reg_mode='release_jax', freq_reg_end_ratio=None,
                                freq_reg_end_steps=30)
  pm, _ = _masks(config, model, 10)
  np.testing.assert_allclose(np.asarray(pm), ref.release_jax_mask(10, 30, 99), atol=1e-6)
  model, config = _model_config(freq_reg=False)
  pm, vm = _masks(config, model, 1)
  assert np.all(np.asarray(pm) == 1) and np.all(np.asarray(vm) == 1)


def test_frequency_front_and_end_follow_the_config():
  _, config = _model_config(freq_reg_end_ratio=0.5)
  schedule = train_settings.mask_schedule(config)
  assert schedule.end_step == 50
  assert float(freq_reg.frequency_front(10, schedule)) == pytest.approx(0.2)
  assert float(freq_reg.frequency_front(80, schedule)) == 1.0
  for off in (dict(freq_reg=False), dict(freq_reg_mode='fixed', freq_reg_fixed_ratio=0.5)):
    _, config = _model_config(**off)
    assert float(freq_reg.frequency_front(10, train_settings.mask_schedule(config))) == 1.0
