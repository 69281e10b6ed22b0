"""The one command-line helper of every command (train.py, eval.py, render.py, scripts/,
benchmarks/, tools/, `python -m internal.data.synthetic`): its parser, its output and how it ends
on a failure (one line on stderr, a non-zero status).

`parser(prog, doc)` is the parser every command starts from (a `Parser`: the module's whole
docstring in --help; flags are spelled with underscores); `fail(message)` exits with one
`error: ...` line.

The library raises typed errors (internal/core/errors.py) with one-line messages; `reported` turns
them (and OS errors such as a full disk) into `error: ...` and exit status 1, and a stop by
SIGTERM / SIGINT into its line and status 128 + signal number.

The library logs through `logging.getLogger(__name__)` and shows nothing by itself (a library user
chooses, e.g. with logging.basicConfig). `log_lines` shows its records as the command's output
lines: INFO bare on stdout, WARNING and above bare on stderr. `@main` gives a command's
`main(argv=None)` both `log_lines` and `reported`.
"""
import argparse
import contextlib
import functools
import logging
import signal
import sys

from internal.core import errors

LIBRARY_LOGGER = 'internal'


class Parser(argparse.ArgumentParser):
  """The ArgumentParser class of every command (`parser` builds it; tests check the class)."""


def parser(prog, doc):
  """The ArgumentParser of a command: `prog` as the user types it ('train.py', 'python -m
  scripts.NAME'), `doc` (the module's docstring) shown whole in --help."""
  return Parser(prog=prog, description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)


def fail(message):
  """Ends a command with one `error: MESSAGE` line on stderr and exit status 1."""
  raise SystemExit(f'error: {message}')


def _stopped(line):
  sys.stderr.write(line + '\n')
  sys.stderr.flush()


def _os_error_line(error):
  where = f' writing {error.filename}' if getattr(error, 'filename', None) else ''
  if errors.disk_full(error):
    return f'error: no space left on device{where}; free some space and run the command again'
  return f'error: {errors.one_line(error)}'


@contextlib.contextmanager
def reported():
  """Runs a script's body; its typed errors exit with their one line (SystemExit)."""
  try:
    yield
  except errors.Interrupted as e:
    _stopped(f'stopped: {e}')
    raise SystemExit(128 + e.signum) from None
  except KeyboardInterrupt:
    _stopped('stopped: SIGINT (Ctrl-C)')
    raise SystemExit(128 + signal.SIGINT) from None
  except errors.FreenerfError as e:
    raise SystemExit(f'error: {e}') from None
  except OSError as e:
    raise SystemExit(_os_error_line(e)) from None


class _Lines(logging.Handler):
  """Writes each record's bare message as one line to sys.stdout or sys.stderr, looked up at each
  record (so the streams a test captures get it), for levels in [level, below)."""

  def __init__(self, stream, level, below=None):
    super().__init__(level)
    self.stream_name = stream
    self.below = below

  def emit(self, record):
    if self.below is not None and record.levelno >= self.below:
      return
    try:
      stream = getattr(sys, self.stream_name)
      stream.write(self.format(record) + '\n')
      stream.flush()
    except Exception:  # pylint: disable=broad-except
      self.handleError(record)


@contextlib.contextmanager
def log_lines():
  """While it runs, the library's records (logger `internal`) are the command's output lines: INFO
  as bare messages on stdout, WARNING and above as bare messages on stderr, and no other handler
  sees them (absl's root handler would print them a second time).

  Nested uses (a command calling another's main) install the handlers once; leaving restores the
  logger as it was, so several mains in one process print each line once and the library is quiet
  again after a command returns.
  """
  logger = logging.getLogger(LIBRARY_LOGGER)
  if any(isinstance(h, _Lines) for h in logger.handlers):
    yield
    return
  handlers = [_Lines('stdout', logging.INFO, below=logging.WARNING),
              _Lines('stderr', logging.WARNING)]
  saved = logger.level, logger.propagate
  logger.setLevel(logging.INFO)
  logger.propagate = False
  for handler in handlers:
    logger.addHandler(handler)
  try:
    yield
  finally:
    for handler in handlers:
      logger.removeHandler(handler)
    logger.setLevel(saved[0])
    logger.propagate = saved[1]


def main(body):
  """Decorates a command's `main(argv=None)`: the body runs inside `log_lines()` and `reported()`
  and its return value (the exit status for `sys.exit(main())`) is returned."""
  @functools.wraps(body)
  def run(*args, **kwargs):
    with log_lines(), reported():
      return body(*args, **kwargs)
  return run
