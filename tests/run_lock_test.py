"""The run folder lock: one holder, named in the refusal; a killed holder's lock is taken over."""
import json
import os
import signal
import socket
import subprocess
import sys

import pytest

from internal.core import errors
from internal.run import run_lock

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_a_second_holder_is_refused_with_the_first_ones_pid_and_host(tmp_path):
  folder = str(tmp_path / 'run')
  with run_lock.RunLock(folder) as lock:
    record = run_lock.read_record(lock.path)
    assert record['pid'] == os.getpid() and record['host'] == socket.gethostname()
    for attempt in (lambda: run_lock.RunLock(folder).acquire(),
                    lambda: run_lock.check_free(folder)):
      with pytest.raises(errors.RunInUseError) as info:
        attempt()
      message = str(info.value)
      assert f'pid {os.getpid()} on host {socket.gethostname()}' in message and folder in message
      assert '\n' not in message
  assert run_lock.read_record(lock.path) == {}  # released: the record is cleared
  with run_lock.RunLock(folder) as again:
    assert again.stale is None  # a clean release leaves no trace of a killed run


def test_check_free_writes_nothing(tmp_path):
  folder = str(tmp_path / 'run')
  run_lock.check_free(folder)
  assert not os.path.exists(folder)


def test_the_lock_of_a_killed_process_is_taken_over(tmp_path):
  folder = str(tmp_path / 'run')
  holder = subprocess.Popen(
      [sys.executable, '-c', 'import sys, time; from internal.run import run_lock; '
       f'run_lock.RunLock({folder!r}).acquire(); print("held", flush=True); time.sleep(60)'],
      cwd=ROOT, stdout=subprocess.PIPE, text=True)
  assert holder.stdout.readline().strip() == 'held'
  with pytest.raises(errors.RunInUseError, match=f'pid {holder.pid} '):
    run_lock.check_free(folder)
  holder.send_signal(signal.SIGKILL)
  holder.wait(timeout=30)
  holder.stdout.close()
  with run_lock.RunLock(folder) as lock:
    assert lock.stale['pid'] == holder.pid  # its record survived the kill, its flock did not
    assert run_lock.read_record(lock.path)['pid'] == os.getpid()


def test_without_flock_the_record_decides_by_pid(tmp_path, monkeypatch):
  monkeypatch.setattr(run_lock, '_flock', lambda fd: None)  # e.g. a network mount without locks
  folder = tmp_path / 'run'
  folder.mkdir()
  path = folder / run_lock.LOCK_FILE
  dead = subprocess.run([sys.executable, '-c', 'import os; print(os.getpid())'],
                        capture_output=True, text=True).stdout.strip()
  path.write_text(json.dumps({'pid': int(dead), 'host': socket.gethostname()}))
  with run_lock.RunLock(str(folder)) as lock:  # a dead pid on this host: stale
    assert lock.stale['pid'] == int(dead)
  path.write_text(json.dumps({'pid': os.getppid(), 'host': socket.gethostname()}))
  with pytest.raises(errors.RunInUseError, match=f'pid {os.getppid()} '):
    run_lock.RunLock(str(folder)).acquire()  # a live one: in use
  path.write_text(json.dumps({'pid': 1, 'host': 'another-host'}))
  with pytest.raises(errors.RunInUseError, match='another-host'):
    run_lock.check_free(str(folder))  # another host's: trusted until its record is deleted
