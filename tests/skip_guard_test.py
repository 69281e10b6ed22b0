"""The skipped-update guard reads TrainState.consecutive_skips at the loop's sync points."""
import types

import numpy as np
import pytest

from internal.core import errors
from internal.run import skip_guard


def fake(consecutive):
  return types.SimpleNamespace(skipped_updates=np.int32(99),
                               consecutive_skips=np.int32(consecutive))


def test_the_guard_stops_at_the_limit_and_names_the_setting_and_checkpoint():
  guard = skip_guard.SkipGuard(limit=3)
  assert guard.consecutive(fake(2)) == 2
  guard.check(fake(2), 9)  # below the limit: nothing happens
  with pytest.raises(errors.TrainingError) as info:
    guard.check(fake(3), 10, newest_checkpoint=lambda: 4, lr_init=1e39)
  message = str(info.value)
  assert 'stopped at step 10: the last 3 updates' in message and '1e+39' in message
  assert 'Config.max_consecutive_skipped_updates = 3' in message and 'step 4' in message
  with pytest.raises(errors.TrainingError, match='newest checkpoint: none'):
    guard.check(fake(7), 11)
