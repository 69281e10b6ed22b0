"""FreeNeRF's frequency regularization: which parts of an encoding are visible at a training step.

A schedule is defined over frequency BANDS and then mapped onto an encoding's layout through the
encoding's `band_ids` (see encoding.py). Modes:
  - 'paper': band k of L is visible by clip(L * t / T - k, 0, 1) (whole bands in order, the front
    band fractional); the raw input is always visible.
  - 'release_jax': the released JAX code's stepping, reproduced exactly: the encoding vector
    (whatever its layout) is revealed in blocks of 3 dims, front pointer p = (D / 3) * t / T + 1
    capped at D / 3, the first floor(p) blocks visible, the next block at p - floor(p). Over
    mip-NeRF's [x, sines, cosines] layout this reveals every sine before any cosine.
  - 'fixed': the lowest `fixed_ratio` of the encoding's dims (enc[int(D * ratio):] = 0) for the
    whole of training (the ablation of Fig. 2 / A.1); the off dims are exactly 0, as in the release.
  - 'release_torch': the released PyTorch (NeRF / DietNeRF) code's stepping, which is the same
    3-dim block rule as 'release_jax' (one function, two names). Over NeRF's 'by_band' layout
    [x, sin b0, cos b0, sin b1, ...] it reveals the bands in order (the sine triple of a band one
    block ahead of its cosine triple); precisely, it equals the 'paper' rule over half-bands
    (sin k and cos k as consecutive bands, 2L of them) ending at T' = 2L / (2L + 1) T
    (tests/freq_reg_test.py checks this at every step).
  - 'windowed_cosine': BARF / Nerfies coarse-to-fine: band k has weight
    (1 - cos(pi * clip(alpha - k, 0, 1))) / 2 with alpha = L * t / T, the same front as 'paper'
    with a cosine ramp in place of the linear one.
While regularizing (t < T) the 'paper', 'release_jax', 'release_torch' and 'windowed_cosine'
masks are clipped to [1e-8, 1 - 1e-8] (the upper clip rounds to 1.0 in float32, as in the
release; the same clip for all of them so that they compare on equal footing); from t >= T on
they are all ones. The raw input (band id -1) is always visible.
Everything is jnp on a traced `step`, so the mask changes every step without recompiling.
`frequency_masks` reads a `MaskSchedule` (numbers; the run layer's train_settings makes it from a
Config) and a model's band layout; the training step and the renderers both take their masks from
it. Every function takes the step first.
"""
import dataclasses
from typing import Optional

import numpy as np
import jax.numpy as jnp

MODES = ('paper', 'release_jax', 'release_torch', 'fixed', 'windowed_cosine')
CLIP_LOW = 1e-8
CLIP_HIGH = 1 - 1e-8


def regularization_end(total_steps, end_steps=None, end_ratio=None):
  """The step T at which the mask is fully open, from a step count or a ratio of training."""
  if (end_steps is None) == (end_ratio is None):
    raise ValueError('Give exactly one of freq_reg_end_steps and freq_reg_end_ratio.')
  if end_steps is not None:
    if end_steps < 0:
      raise ValueError(f'freq_reg_end_steps must be >= 0, got {end_steps}.')
    return int(end_steps)
  if not 0 <= end_ratio <= 1:
    raise ValueError(f'freq_reg_end_ratio must be in [0, 1], got {end_ratio}.')
  # int(), as the release's configs state (docs/release_differences.md, 'T_reg'). The 1e-9 keeps
  # float products like 100 * 0.29 at 29.
  return int(total_steps * end_ratio + 1e-9)


def band_visibility(step, end_step, num_bands):
  """'paper' visibility of each band at `step`, before clipping; [num_bands] in [0, 1]."""
  if end_step <= 0:
    return jnp.ones(num_bands, jnp.float32)
  progress = jnp.asarray(step, jnp.float32) / end_step
  front = num_bands * progress
  return jnp.clip(front - jnp.arange(num_bands, dtype=jnp.float32), 0.0, 1.0)


def windowed_cosine_visibility(step, end_step, num_bands):
  """'windowed_cosine' weight of each band at `step`, before clipping; [num_bands] in [0, 1]."""
  ramp = band_visibility(step, end_step, num_bands)
  return 0.5 * (1.0 - jnp.cos(jnp.pi * ramp))


def _per_band(visibility_fn, step, end_step, band_ids):
  """A band schedule mapped onto an encoding through its band ids (raw input always 1); [D]."""
  size = band_ids.shape[0]
  num_bands = int(band_ids.max()) + 1 if size else 0
  visible = visibility_fn(step, end_step, max(num_bands, 1))
  return jnp.where(band_ids < 0, 1.0, visible[np.maximum(band_ids, 0)])


def _release_jax_mask(step, end_step, size):
  """The released code's 3-dim block stepping over a `size`-dim vector; [size].

  The front pointer p = (size / 3) * t / T + 1 (capped at size / 3) is kept as the exact fraction
  (size t + 3T) / 3T of integers and only the last division is rounded, so every entry is the
  float32 nearest the exact value (docs/release_differences.md, 'Frequency mask pointer').
  """
  end_step = max(int(end_step), 1)
  if size * end_step + 3 * end_step >= 2**31:
    raise ValueError(f'frequency mask: {size} dims x T = {end_step} steps overflow int32 '
                     'arithmetic; use fewer regularization steps.')
  t = jnp.minimum(jnp.asarray(step, jnp.int32), end_step)  # past T the mask is all ones anyway
  numerator = size * t + 3 * end_step
  denominator = 3 * end_step
  capped = numerator >= size * end_step  # p >= size / 3
  whole = jnp.where(capped, size // 3, numerator // denominator)
  remainder = jnp.where(capped, (size % 3) * end_step, numerator % denominator)
  fraction = remainder.astype(jnp.float32) / jnp.float32(denominator)
  block = jnp.arange(size, dtype=jnp.int32) // 3
  return jnp.where(block < whole, 1.0, jnp.where(block == whole, fraction, 0.0))


def _clip_while_active(mask, step, end_step):
  """Clips to [1e-8, 1 - 1e-8] before `end_step`, all ones from then on."""
  active = jnp.asarray(step) < end_step
  clipped = jnp.clip(mask, CLIP_LOW, CLIP_HIGH).astype(jnp.float32)
  return jnp.where(active, clipped, jnp.ones_like(clipped))


def encoding_mask(step, end_step, band_ids, mode='paper', fixed_ratio=None):
  """Visibility mask of an encoding at a training step.

  Args:
    step: scalar (int or traced array), the training step (steps count from 1).
    end_step: python int T, the step from which the mask is all ones (all modes but 'fixed').
    band_ids: [D] int numpy array, band of every encoding dim, -1 for the raw input.
    mode: one of MODES.
    fixed_ratio: for 'fixed', the visible fraction of the D dims.

  Returns:
    [D] float32 mask to multiply the encoding by.
  """
  band_ids = np.asarray(band_ids)
  size = band_ids.shape[0]
  if mode == 'paper':
    return _clip_while_active(_per_band(band_visibility, step, end_step, band_ids), step, end_step)
  if mode == 'windowed_cosine':
    mask = _per_band(windowed_cosine_visibility, step, end_step, band_ids)
    return _clip_while_active(mask, step, end_step)
  if mode in ('release_jax', 'release_torch'):
    return _clip_while_active(_release_jax_mask(step, end_step, size), step, end_step)
  if mode == 'fixed':
    if fixed_ratio is None or not 0 <= fixed_ratio <= 1:
      raise ValueError(f"freq_reg_mode='fixed' needs freq_reg_fixed_ratio in [0, 1], got {fixed_ratio}.")
    return jnp.asarray(np.arange(size) < int(size * fixed_ratio), jnp.float32)
  raise ValueError(f'Unknown freq_reg_mode {mode!r}; use one of {MODES}.')


@dataclasses.dataclass(frozen=True)
class MaskSchedule:
  """The frequency schedule of a run, as python numbers (static in the jitted step).

  Attributes:
    enabled: False for all-ones masks (no frequency regularization).
    mode: one of MODES.
    end_step: python int T (`regularization_end`), the step from which the mask is all ones.
    fixed_ratio: for 'fixed', the visible fraction of the encoding's dims.
  """
  enabled: bool = False
  mode: str = 'paper'
  end_step: int = 0
  fixed_ratio: Optional[float] = None


def frequency_front(step, schedule):
  """Fraction of the frequency schedule done at `step` (1 when off or 'fixed'), for logging."""
  if not schedule.enabled or schedule.mode == 'fixed':
    return jnp.ones((), jnp.float32)
  return jnp.clip(jnp.asarray(step, jnp.float32) / max(schedule.end_step, 1), 0.0, 1.0)


def frequency_masks(step, point_band_ids, view_band_ids, schedule):
  """Point and view-direction masks at training `step` (all ones when the schedule is off).

  Args:
    step: scalar, python int or traced.
    point_band_ids: [D_point] int, the band of every dim of the point encoding (-1 for the raw
      input; a model's `point_band_ids()`).
    view_band_ids: [D_view] int, the same for the view-direction encoding.
    schedule: a MaskSchedule.

  Returns:
    (point_mask [D_point], view_mask [D_view]) float32.
  """
  point_ids, view_ids = np.asarray(point_band_ids), np.asarray(view_band_ids)
  if not schedule.enabled:
    return jnp.ones(point_ids.shape, jnp.float32), jnp.ones(view_ids.shape, jnp.float32)
  make = lambda ids: encoding_mask(step, schedule.end_step, ids, schedule.mode,
                                   schedule.fixed_ratio)
  return make(point_ids), make(view_ids)
