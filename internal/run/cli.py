"""The one command-line helper of every command (train.py, eval.py, render.py, scripts/,
benchmarks/, tools/): its parser, and how it ends on a failure (one line on stderr, a non-zero
status).

`parser(prog, doc)` is the parser every command starts from (the module's whole docstring in
--help, flags spelled with underscores); `fail(message)` exits with one `error: ...` line.

The library raises typed errors (internal/core/errors.py) with one-line messages; `reported` turns
them (and OS errors such as a full disk) into `error: ...` and exit status 1, and a stop by
SIGTERM / SIGINT into its line and status 128 + signal number.
"""
import argparse
import contextlib
import signal
import sys

from internal.core import errors


def parser(prog, doc):
  """The ArgumentParser of a command: `prog` as the user types it ('train.py', 'python -m
  scripts.NAME'), `doc` (the module's docstring) shown whole in --help."""
  return argparse.ArgumentParser(prog=prog, description=doc,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)


def fail(message):
  """Ends a command with one `error: MESSAGE` line on stderr and exit status 1."""
  raise SystemExit(f'error: {message}')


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
    print(f'stopped: {e}', file=sys.stderr, flush=True)
    raise SystemExit(128 + e.signum) from None
  except KeyboardInterrupt:
    print('stopped: SIGINT (Ctrl-C)', file=sys.stderr, flush=True)
    raise SystemExit(128 + signal.SIGINT) from None
  except errors.FreenerfError as e:
    raise SystemExit(f'error: {e}') from None
  except OSError as e:
    raise SystemExit(_os_error_line(e)) from None
