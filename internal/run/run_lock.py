"""One train.py per run folder: an exclusive lock on `<checkpoint_dir>/train.lock`.

The lock is `fcntl.flock` on the file, which the kernel drops when the holder exits or is killed,
so a lock can never outlive its process on a local disk. The file also records who holds it
(pid, host, start time, command) to name the holder in the error of a second run, and the record
is cleared on a clean release: a record found by a new holder is the trace of a killed run.
Where the file system refuses flock (some network mounts), the record alone decides: a holder on
this host is checked by pid; one on another host is trusted until its record is deleted.
"""
import errno
import fcntl
import json
import os
import socket
import sys
import time

from internal.core.errors import RunInUseError

LOCK_FILE = 'train.lock'


def _alive(pid):
  """True when process `pid` exists on this host."""
  try:
    os.kill(pid, 0)
  except ProcessLookupError:
    return False
  except PermissionError:  # It exists, owned by someone else.
    return True
  return True


def read_record(path):
  """The holder record of a lock file ({} when empty or unreadable)."""
  try:
    with open(path) as f:
      record = json.load(f)
    return record if isinstance(record, dict) else {}
  except (OSError, ValueError):
    return {}


def describe(record):
  """'pid 123 on host h since 2024-01-01 10:00:00' of a holder record."""
  since = record.get('started')
  since = time.strftime('%Y-%m-%d %H:%M:%S', time.localtime(since)) if since else '?'
  return f"pid {record.get('pid', '?')} on host {record.get('host', '?')} since {since}"


def _in_use(path, record):
  return RunInUseError(f'{os.path.dirname(path)} is in use by another train.py '
                       f'({describe(record)}); wait for it to finish or stop it: two runs in one folder would mix their '
                       f'checkpoints (delete {path} only if that process is gone)')


def _flock(fd):
  """True when the exclusive lock was taken, False when another process holds it, None when the
  file system does not support flock."""
  try:
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    return True
  except BlockingIOError:
    return False
  except OSError as e:
    if e.errno in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL):
      return None
    raise


def _record_holds(record):
  """Without flock: does the record name a live holder? (A dead pid on this host does not.)"""
  if not record.get('pid'):
    return False
  if record.get('host') != socket.gethostname():
    return True
  return record['pid'] != os.getpid() and _alive(int(record['pid']))


def check_free(checkpoint_dir):
  """Raises RunInUseError when another process holds the folder's lock; writes nothing."""
  path = os.path.join(checkpoint_dir, LOCK_FILE)
  if not os.path.isfile(path):
    return
  fd = os.open(path, os.O_RDONLY)
  try:
    taken = _flock(fd)
    if taken is False or (taken is None and _record_holds(read_record(path))):
      raise _in_use(path, read_record(path))
  finally:
    os.close(fd)  # Closing drops a lock taken just to test.


class RunLock:
  """The exclusive lock of a run folder, held from `acquire()` to `release()` (or the exit).

  Attributes:
    stale: the record left by a previous holder that did not release the lock (a killed run),
      or None.
  """

  def __init__(self, checkpoint_dir):
    self.path = os.path.join(checkpoint_dir, LOCK_FILE)
    self._fd = None
    self.stale = None

  def acquire(self):
    """Takes the lock (creating the folder); raises RunInUseError naming the holder."""
    os.makedirs(os.path.dirname(self.path), exist_ok=True)
    fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
    taken = _flock(fd)
    previous = read_record(self.path)
    if taken is False or (taken is None and _record_holds(previous)):
      os.close(fd)
      raise _in_use(self.path, previous)
    self.stale = previous if previous.get('pid') else None
    record = {'pid': os.getpid(), 'host': socket.gethostname(), 'started': time.time(),
              'command': ' '.join(sys.argv)}
    os.ftruncate(fd, 0)
    os.pwrite(fd, json.dumps(record).encode(), 0)
    os.fsync(fd)
    self._fd = fd
    return self

  def release(self):
    """Clears the record and drops the lock (the file stays: deleting it would race a new run)."""
    if self._fd is None:
      return
    try:
      os.ftruncate(self._fd, 0)
    except OSError:
      pass  # The kernel still drops the lock on close.
    os.close(self._fd)
    self._fd = None

  def __enter__(self):
    return self.acquire()

  def __exit__(self, *exc):
    self.release()
