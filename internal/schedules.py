"""Learning-rate schedule of mip-NeRF / RegNeRF: log-linear decay with a reverse-cosine warm-up."""
import jax.numpy as jnp

from internal import math_utils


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
