"""train.py stopped by SIGTERM / SIGINT, and a second train.py on the same folder (real processes).

Two tiny runs train at once; a third process on the first run's folder is refused; then SIGTERM
stops the first and SIGINT the second: each finishes its step, writes a checkpoint and its clock
record, releases the folder and exits with 128 + the signal number and one line. `scene` is
conftest.py's tiny Blender scene.
"""
import os
import re
import signal
import subprocess
import sys
import time

import pytest

from internal.run import logging_utils
from internal.run import run_lock
from internal.run import train_clock
from tests.helpers.script_runs import ROOT, argv

pytestmark = pytest.mark.slow

LONG = ['Config.max_steps = 100000', 'Config.checkpoint_every = 1000000',
        'Config.print_every = 1']


def start(scene, run_dir, *bindings):
  return subprocess.Popen([sys.executable, os.path.join(ROOT, 'train.py')]
                          + argv(scene, run_dir, *LONG, *bindings), cwd=ROOT,
                          env=dict(os.environ, PYTHONUNBUFFERED='1'), stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, text=True)


def wait_for_steps(proc, run_dir, steps=3, timeout=240):
  """Waits until the run logged `steps` steps (so it is past compiling, inside the loop)."""
  log_dir = os.path.join(run_dir, 'train')
  deadline = time.time() + timeout
  while time.time() < deadline:
    assert proc.poll() is None, proc.communicate()
    if os.path.isdir(log_dir) and len(logging_utils.read_scalars(log_dir, 'train/loss')) >= steps:
      return
    time.sleep(0.2)
  raise AssertionError('the run did not start training in time')


def last_line(text):
  return [line for line in re.split(r'[\r\n]', text) if line.strip()][-1]


def check_stopped(proc, run_dir, signum):
  out, err = proc.communicate(timeout=120)
  assert proc.returncode == 128 + signum, err
  assert 'Traceback' not in err
  line = last_line(err)
  name = signal.Signals(signum).name
  match = re.fullmatch(rf'stopped: {name} at step (\d+): checkpoint \1 is saved in (\S+); run '
                       'the same command to resume', line)
  assert match, line
  step = int(match.group(1))
  assert match.group(2) == os.path.join(run_dir, 'checkpoints')
  assert os.listdir(match.group(2)) == [str(step)]  # the only checkpoint: the stop's
  assert sorted(train_clock.read_records(run_dir)) == [step]  # recorded after its commit
  assert run_lock.read_record(os.path.join(run_dir, run_lock.LOCK_FILE)) == {}  # released
  return step


def test_sigterm_sigint_and_a_second_run_on_the_same_folder(scene, tmp_path):
  first, second = str(tmp_path / 'first'), str(tmp_path / 'second')
  a, c = start(scene, first), start(scene, second)
  try:
    wait_for_steps(a, first)
    wait_for_steps(c, second)
    intruder = start(scene, first)
    out, err = intruder.communicate(timeout=120)
    assert intruder.returncode == 1, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith(f'error: {first} is in use by another '
                                                   f'train.py (pid {a.pid} on host'), err
    assert a.poll() is None  # the first run is untouched
    a.send_signal(signal.SIGTERM)
    c.send_signal(signal.SIGINT)
    assert check_stopped(a, first, signal.SIGTERM) >= 3
    assert check_stopped(c, second, signal.SIGINT) >= 3
  finally:
    for proc in (a, c):
      if proc.poll() is None:
        proc.kill()
        proc.communicate()
