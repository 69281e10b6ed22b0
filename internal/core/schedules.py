"""Step schedules: mip-NeRF / RegNeRF's log-linear learning rate with a reverse-cosine warm-up,
NeRF's exponential decay, linear and log-linear loss-weight anneals (RegNeRF's depth smoothness),
and RegNeRF's near/far anneal. Every schedule takes the step first; python numbers stay static in
a jitted step, the step may be traced."""
import dataclasses
from typing import Optional

import jax.numpy as jnp

from internal.core import math_utils


def learning_rate(step, lr_init, lr_final, max_steps, lr_delay_steps=0, lr_delay_mult=1.0):
  """Learning rate at `step` (steps count from 1; the release's first update uses step 1).

  lr = delay(step) * exp(lerp(log lr_init, log lr_final, clip(step / max_steps, 0, 1))), where the
  warm-up multiplier eases from lr_delay_mult to 1 along a quarter sine over lr_delay_steps.

  Args:
    step: scalar int or traced array.
    lr_init, lr_final: positive rates at step 0 and max_steps.
    max_steps: total training steps (> 0).
    lr_delay_steps: warm-up length (0 disables it).
    lr_delay_mult: multiplier at step 0 of the warm-up (0.01 in the paper).

  Returns:
    scalar float32.
  """
  step = jnp.asarray(step, jnp.float32)
  progress = jnp.clip(step / max_steps, 0.0, 1.0)
  rate = math_utils.log_lerp(progress, lr_init, lr_final)
  if lr_delay_steps > 0:
    warm = jnp.clip(step / lr_delay_steps, 0.0, 1.0)
    rate = rate * (lr_delay_mult + (1 - lr_delay_mult) * jnp.sin(0.5 * jnp.pi * warm))
  return rate


def exponential_decay(step, lr_init, decay_rate, decay_steps, lr_delay_steps=0,
                      lr_delay_mult=1.0):
  """NeRF's learning rate: lr_init * decay_rate^(step / decay_steps) (no clipping at the end).

  NeRF on Blender: 5e-4 * 0.1^(step / 500000). The optional warm-up is the same as in
  `learning_rate` (0 steps in NeRF).

  Returns:
    scalar float32.
  """
  step = jnp.asarray(step, jnp.float32)
  rate = lr_init * jnp.power(jnp.float32(decay_rate), step / decay_steps)
  if lr_delay_steps > 0:
    warm = jnp.clip(step / lr_delay_steps, 0.0, 1.0)
    rate = rate * (lr_delay_mult + (1 - lr_delay_mult) * jnp.sin(0.5 * jnp.pi * warm))
  return rate


def log_linear_anneal(step, start, end, num_steps):
  """A loss weight that moves log-linearly from `start` (step 0) to `end` (from num_steps on).

  num_steps <= 0 gives `end` at every step. start, end > 0.
  """
  if num_steps <= 0:
    return jnp.asarray(end, jnp.float32)
  progress = jnp.clip(jnp.asarray(step, jnp.float32) / num_steps, 0.0, 1.0)
  return math_utils.log_lerp(progress, start, end)


def linear_anneal(step, start, end, num_steps):
  """A loss weight that moves linearly from `start` (step 0) to `end` (from num_steps on; the
  release's compute_tvnorm_weight), or the constant `start` when `end` is None. Scalar float32."""
  if end is None:
    return jnp.asarray(start, jnp.float32)
  progress = jnp.clip(jnp.asarray(step, jnp.float32) / max(num_steps, 1), 0.0, 1.0)
  return start * (1.0 - progress) + progress * end


def near_far_fraction(step, num_steps, start_fraction):
  """RegNeRF's sample-space annealing (the release's rule): the kept fraction
  f + (1 - f) min(step / N, 1) of every ray's [near, far], f = start_fraction, N = num_steps;
  1 when N is 0. Scalar float32."""
  if num_steps <= 0:
    return jnp.ones((), jnp.float32)
  progress = jnp.minimum(jnp.asarray(step, jnp.float32) / num_steps, 1.0)
  return start_fraction + (1.0 - start_fraction) * progress


# LrSchedule.kind (Config.lr_schedule): learning_rate or exponential_decay.
LR_SCHEDULES = ('log_linear', 'exponential')


@dataclasses.dataclass(frozen=True)
class LrSchedule:
  """A learning-rate schedule as python numbers: `kind` (one of LR_SCHEDULES) and the arguments
  of `learning_rate` ('log_linear') or `exponential_decay` ('exponential')."""
  kind: str
  lr_init: float
  lr_final: float
  max_steps: int
  lr_delay_steps: int = 0
  lr_delay_mult: float = 1.0
  lr_decay_rate: Optional[float] = None
  lr_decay_steps: Optional[int] = None


def learning_rate_at(step, schedule):
  """The learning rate of an LrSchedule at `step` (traced or python); scalar float32."""
  if schedule.kind == 'log_linear':
    return learning_rate(step, schedule.lr_init, schedule.lr_final, schedule.max_steps,
                         schedule.lr_delay_steps, schedule.lr_delay_mult)
  if schedule.kind == 'exponential':
    return exponential_decay(step, schedule.lr_init, schedule.lr_decay_rate,
                             schedule.lr_decay_steps, schedule.lr_delay_steps,
                             schedule.lr_delay_mult)
  raise ValueError(f'Config.lr_schedule = {schedule.kind!r} is unknown; use one of '
                   f'{LR_SCHEDULES}.')
SCHEDULE_CLOCKS = ('steps', 'seconds')  # What the schedules follow (Config.schedule_clock).


def schedule_step(clock, step, train_seconds, max_steps, max_train_seconds):
  """The step every schedule (learning rate, frequency mask, RegNeRF's anneals) reads for the
  update `step`, taken after `train_seconds` of training.

  'steps': `step` itself. 'seconds': the same position of a `max_steps` schedule that the time
  is of the budget, 1 + floor((max_steps - 1) t / max_train_seconds) clipped to [1, max_steps]:
  the first update reads step 1 and an update at or past the budget reads max_steps, however
  many updates the machine manages.

  Args:
    clock: 'steps' or 'seconds'.
    step: int, the update (from 1).
    train_seconds: float training time before the update (None only with 'steps').
    max_steps: int, the schedules' length in steps.
    max_train_seconds: float time budget ('seconds').

  Returns:
    int.
  """
  if clock == 'steps':
    return int(step)
  if clock != 'seconds':
    raise ValueError(f'schedule clock {clock!r} is not one of {SCHEDULE_CLOCKS}')
  fraction = min(max(float(train_seconds) / float(max_train_seconds), 0.0), 1.0)
  return min(max_steps, 1 + int((max_steps - 1) * fraction))
