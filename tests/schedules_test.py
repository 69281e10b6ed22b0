"""Tests of internal/core/schedules.py against a float64 formula."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from internal.core import schedules
from tests.helpers import float64_reference as ref

PAPER = dict(lr_init=2e-3, lr_final=2e-5, max_steps=44000, lr_delay_steps=512, lr_delay_mult=0.01)


def _lr(step, **kw):
  return float(schedules.learning_rate(step, **kw))


def _lr64(step, kw):
  return ref.learning_rate(step, kw['lr_init'], kw['lr_final'], kw['max_steps'],
                           kw.get('lr_delay_steps', 0), kw.get('lr_delay_mult', 1.0))


@pytest.mark.parametrize('step', [0, 1, 2, 100, 256, 511, 512, 513, 1000, 22000, 39600, 43999,
                                  44000, 44001, 100000])
def test_learning_rate_matches_float64(step):
  assert _lr(step, **PAPER) == pytest.approx(_lr64(step, PAPER), rel=2e-6)


def test_learning_rate_landmarks_by_hand():
  # step 0: delay multiplier 0.01 on lr_init
  assert _lr(0, **PAPER) == pytest.approx(2e-3 * 0.01, rel=1e-6)
  # the release's first update uses step 1: 0.01 + 0.99 sin(pi / 1024) on exp-lerp at 1/44000
  first = (0.01 + 0.99 * np.sin(np.pi / 2 / 512)) * 2e-3 * (1e-2)**(1 / 44000)
  assert _lr(1, **PAPER) == pytest.approx(first, rel=1e-6)
  # warm-up over at step 512: the plain log-linear decay
  assert _lr(512, **PAPER) == pytest.approx(2e-3 * (1e-2)**(512 / 44000), rel=1e-6)
  # halfway: the geometric mean
  assert _lr(22000, **PAPER) == pytest.approx(np.sqrt(2e-3 * 2e-5), rel=1e-6)
  # end and beyond: lr_final
  assert _lr(44000, **PAPER) == pytest.approx(2e-5, rel=1e-6)
  assert _lr(10**6, **PAPER) == pytest.approx(2e-5, rel=1e-6)


def test_learning_rate_without_warm_up():
  kw = dict(lr_init=5e-4, lr_final=5e-5, max_steps=1000)
  for step in (0, 1, 500, 1000, 2000):
    assert _lr(step, **kw) == pytest.approx(_lr64(step, kw), rel=2e-6)
  assert _lr(0, **kw) == pytest.approx(5e-4, rel=1e-6)


def test_learning_rate_traced_step_and_monotone_pieces():
  fn = jax.jit(jax.vmap(lambda s: schedules.learning_rate(s, **PAPER)))
  steps = np.arange(0, 44001, 50)
  got = np.asarray(fn(jnp.asarray(steps)), np.float64)
  expected = np.array([_lr64(s, PAPER) for s in steps])
  np.testing.assert_allclose(got, expected, rtol=2e-6)
  warm = steps <= 512
  assert np.all(np.diff(got[warm]) > 0)
  assert np.all(np.diff(got[steps >= 550]) < 0)
