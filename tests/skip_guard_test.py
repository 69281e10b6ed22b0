"""The skipped-update guard: exact with TrainState.consecutive_skips, a lower bound without it."""
import types

import numpy as np
import pytest

from internal import errors
from internal import skip_guard


def fake(skipped, consecutive=None):
  state = types.SimpleNamespace(skipped_updates=np.int32(skipped))
  if consecutive is not None:
    state.consecutive_skips = np.int32(consecutive)
  return state


def test_without_the_counter_only_windows_of_all_skips_count():
  guard = skip_guard.SkipGuard(limit=10, step=0, skipped_updates=0)
  assert guard.consecutive(fake(3), 5) == 0  # 3 of 5 skipped: not all in a row (lower bound)
  assert guard.consecutive(fake(8), 10) == 5  # steps 6..10 all skipped
  assert guard.consecutive(fake(8), 10) == 5  # the same step again changes nothing
  assert guard.consecutive(fake(12), 14) == 9
  with pytest.raises(errors.TrainingError) as info:
    guard.check(fake(13), 15, newest_checkpoint=lambda: 4, lr_init=1e39)
  message = str(info.value)
  assert 'stopped at step 15: the last 10 updates' in message and '1e+39' in message
  assert 'Config.max_consecutive_skipped_updates = 10' in message and 'step 4' in message
  assert guard.consecutive(fake(13), 16) == 0  # a good update resets the run


def test_the_state_counter_is_used_when_present():
  guard = skip_guard.SkipGuard(limit=3, step=0, skipped_updates=0)
  assert guard.consecutive(fake(5, consecutive=2), 9) == 2
  with pytest.raises(errors.TrainingError, match='the last 3 updates'):
    guard.check(fake(6, consecutive=3), 10)
