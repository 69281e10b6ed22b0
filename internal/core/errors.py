"""The library's typed errors: each carries one line that names the file or setting and the fix.

Library code raises these; only the scripts (train.py, eval.py, render.py, through
`internal.run.cli`) turn them into an `error: ...` line and an exit status.
"""
import errno


class FreenerfError(Exception):
  """Base of the library's errors; str(error) is the one-line message."""


class ConfigError(FreenerfError, ValueError):
  """A configuration problem: a gin file or binding, or a setting's value."""


class DatasetError(FreenerfError, ValueError):
  """A dataset on disk cannot be loaded as asked; the message names the file and the fix."""


class CheckpointError(FreenerfError):
  """A run folder's checkpoints cannot be read or written as asked."""


class CheckpointMismatchError(CheckpointError):
  """A checkpoint holds a state of another structure or shape than the configured model's.

  Attributes:
    step: the checkpoint's step.
    differences: [(path, saved, configured)] strings of the first differing leaves.
  """

  def __init__(self, message, step=None, differences=()):
    super().__init__(message)
    self.step = step
    self.differences = list(differences)


class RunInUseError(FreenerfError):
  """Another train.py holds the run folder's lock."""


class SlurmError(FreenerfError):
  """Slurm cannot be used as asked: a missing command (sbatch, squeue), a refused submission or
  a bad Slurm setting."""


class TrainingError(FreenerfError):
  """Training cannot go on usefully (e.g. every recent update was skipped)."""


class EvaluationError(FreenerfError):
  """An evaluation produced results that must not be written (e.g. non-finite metrics)."""


class Interrupted(FreenerfError):
  """A SIGTERM / SIGINT stopped a script; `signum` gives its exit status 128 + signum."""

  def __init__(self, message, signum):
    super().__init__(message)
    self.signum = signum


def one_line(error):
  """An exception's text on one line (its type name when it has no text)."""
  text = ' '.join(str(error).split())
  return text or type(error).__name__


DISK_FULL_ERRNOS = (errno.ENOSPC, errno.EDQUOT)


def disk_full(error):
  """True when `error` or an exception it was raised from says the disk (or quota) is full.

  Orbax re-raises tensorstore's failures as ValueError texts ("RESOURCE_EXHAUSTED ... No space
  left on device"), so the chain and the texts are both checked.
  """
  seen = set()
  while error is not None and id(error) not in seen:
    seen.add(id(error))
    if isinstance(error, OSError) and error.errno in DISK_FULL_ERRNOS:
      return True
    text = str(error)
    if 'No space left on device' in text or 'Disk quota exceeded' in text:
      return True
    error = error.__cause__ or error.__context__
  return False
