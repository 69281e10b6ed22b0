"""SIGTERM and SIGINT during training: stop between steps, checkpoint, exit with a status.

Schedulers send SIGTERM some time before they kill a job, and Ctrl-C sends SIGINT. While
`StopSignals` is installed, a signal before `defer()` (set-up: loading data, compiling) raises
`errors.Interrupted` at once, as nothing is worth saving yet; after `defer()` it only sets
`signum`, which the train loop checks between steps, so the step in flight finishes and the
checkpoint written after it is never abandoned halfway. Further signals are ignored until the
checkpoint is written (SIGKILL still ends the process; the previous checkpoint stays intact).
"""
import logging
import signal
import threading

from internal.core.errors import Interrupted

SIGNALS = (signal.SIGTERM, signal.SIGINT)
log = logging.getLogger(__name__)


def name(signum):
  return signal.Signals(signum).name


class StopSignals:
  """Context manager installing the handlers (main thread only; elsewhere it does nothing)."""

  def __init__(self):
    self.signum = None
    self._deferred = False
    self._previous = {}

  def defer(self):
    """From now on a signal only sets `signum` (the loop stops at the next step boundary)."""
    self._deferred = True

  def _handle(self, signum, frame):
    if not self._deferred:
      raise Interrupted(f'{name(signum)} before the first training step; nothing new to save',
                        signum)
    if self.signum is None:
      self.signum = signum
    else:
      log.warning(f'note: {name(signum)} again: still writing the checkpoint (SIGKILL aborts it; '
                  'the previous checkpoint stays intact)')

  def __enter__(self):
    if threading.current_thread() is threading.main_thread():
      for signum in SIGNALS:
        self._previous[signum] = signal.signal(signum, self._handle)
    return self

  def __exit__(self, *exc):
    for signum, handler in self._previous.items():
      signal.signal(signum, handler)
    self._previous = {}
