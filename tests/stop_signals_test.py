"""SIGTERM / SIGINT handling: immediate before the loop, a flag between steps, handlers restored."""
import os
import signal

import pytest

from internal.core import errors
from internal.run import stop_signals


def test_before_defer_a_signal_interrupts_at_once():
  with stop_signals.StopSignals():
    with pytest.raises(errors.Interrupted) as info:
      os.kill(os.getpid(), signal.SIGTERM)  # the handler runs before the next line
  assert info.value.signum == signal.SIGTERM and 'SIGTERM' in str(info.value)


def test_after_defer_signals_only_set_the_flag(caplog):
  previous = signal.getsignal(signal.SIGINT)
  with stop_signals.StopSignals() as stop:
    stop.defer()
    os.kill(os.getpid(), signal.SIGINT)
    os.kill(os.getpid(), signal.SIGTERM)  # a second one while "saving": noted, ignored
    assert stop.signum == signal.SIGINT
  notes = [r.getMessage() for r in caplog.records if r.name == stop_signals.__name__]
  assert len(notes) == 1 and notes[0].startswith('note: SIGTERM again: still writing the ')
  assert caplog.records[0].levelname == 'WARNING'  # On stderr in the commands (cli.log_lines).
  assert signal.getsignal(signal.SIGINT) is previous
