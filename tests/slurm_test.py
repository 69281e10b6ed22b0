"""scripts.reproduce --slurm on a real single-node Slurm (tools/slurm_localhost.sh): a table of two
runs goes in as one array job and `--status` reads Slurm's queue; one task gets the SIGTERM that
Slurm's --signal=B:TERM sends before a time limit while it trains and stops cleanly; the other
finishes (no tables yet: a run is missing); a re-run of the command submits the stopped run only,
which resumes from the checkpoint written at the stop; the last task writes the tables and a
final re-run submits nothing. Skipped, with the script's reason, where Slurm cannot be started
(not root, no apt-get, a foreign slurm.conf)."""
import os
import re
import shutil
import subprocess
import time

import pytest

from internal.data.synthetic import scenes
from internal.data.synthetic import writers
from internal.experiments import run_status
from internal.experiments import slurm
from scripts import reproduce
from tests.helpers.reproduce_runs import reproduce_main

pytestmark = pytest.mark.slow

SCRIPT = os.path.join(reproduce.ROOT, 'tools', 'slurm_localhost.sh')
STEPS, EVERY = 1000, 100  # ~15 s of training here: time to stop a task between checkpoints
BINDINGS = [f'Config.max_steps = {STEPS}', f'Config.checkpoint_every = {EVERY}',
            'Config.print_every = 100', 'Config.num_test_views = 2', 'Config.factor = 1']
STOPPED, FINISHED = 'spheres_8_freenerf', 'spheres_8_mipnerf'


@pytest.fixture(scope='module')
def cluster():
  if shutil.which('bash') is None:
    pytest.skip('needs bash to start a local Slurm (tools/slurm_localhost.sh)')
  done = subprocess.run(['bash', SCRIPT, 'start'], capture_output=True, text=True, timeout=900,
                        check=False)
  if done.returncode:
    reason = (done.stderr.strip().splitlines() or ['no message'])[-1]
    pytest.skip(f'needs a Slurm: tools/slurm_localhost.sh start failed: {reason}')


def _wait_for(condition, what, out, timeout=600):
  deadline = time.time() + timeout
  while time.time() < deadline:
    value = condition()
    if value:
      return value
    time.sleep(0.5)
  logs = ''
  folder = os.path.join(out, slurm.SLURM_DIR)
  for name in sorted(os.listdir(folder)):
    if name.endswith('.out'):
      with open(os.path.join(folder, name)) as f:
        logs += f'--- {name}\n{f.read()[-2000:]}\n'
  raise AssertionError(f'no {what} after {timeout} s\n{logs}')


def _state(out, name):
  return run_status.read_state(os.path.join(out, name), STEPS)


def _status(capsys, out):
  assert reproduce.main(['--out', out, '--status']) == 0
  return capsys.readouterr().out


def _log(out, name):
  with open(os.path.join(out, name, run_status.LOG)) as f:
    return f.read()


def test_two_run_table_with_a_stopped_task(cluster, tmp_path, capsys):
  data, out = str(tmp_path / 'blender'), str(tmp_path / 'runs')
  writers.write_scene(scenes.get_scene('spheres'), os.path.join(data, 'spheres'), 16,
                      num_train=100, num_val=1, num_test=4)
  flags = ['--dataset', 'blender', '--scenes', 'spheres', '--data_dir', data, '--out', out,
           '--slurm', '--gpus_per_task', '0']
  code, text, err = reproduce_main(capsys, *flags, bindings=BINDINGS)
  assert code == 0, text + err
  job = re.search(r'submitted Slurm job (\d+): 2 run\(s\)', text).group(1)
  try:
    _wait_for(lambda: run_status.checkpoint_step(os.path.join(out, STOPPED)) >= EVERY,
              f'checkpoint {EVERY} of {STOPPED}', out)
    status = _status(capsys, out)
    assert re.search(rf'{STOPPED} +running .* train on \S+ \(Slurm {job}_0\)', status), status
    # What Slurm's --signal=B:TERM@... does before a time limit: SIGTERM to the batch shell.
    subprocess.run(['scancel', '--batch', '--signal=TERM', f'{job}_0'], check=True)
    _wait_for(lambda: STOPPED not in slurm.queue(out), f'end of task {job}_0', out)
    log = _log(out, STOPPED)
    stop = re.search(r'stopped: SIGTERM at step (\d+): checkpoint \1 is saved', log)
    assert stop, log[-3000:]
    step = int(stop.group(1))
    assert EVERY <= step < STEPS and run_status.checkpoint_step(os.path.join(out, STOPPED)) == step
    assert _state(out, STOPPED).status == 'waiting'
    assert not os.path.exists(os.path.join(out, 'tables'))  # a run is missing: no tables yet
    status = _status(capsys, out)
    assert re.search(rf'{STOPPED} +waiting .* interrupted; resumes from its checkpoint', status)

    code, text, err = reproduce_main(capsys, *flags, bindings=BINDINGS)
    assert code == 0, text + err
    assert re.search(rf'{FINISHED}: (done|running in Slurm \(job {job}_1\)), skipped', text), text
    assert re.search(r'submitted Slurm job \d+: 1 run\(s\)', text), text
    assert [record['runs'] for record in slurm.load_jobs(out)] == [[STOPPED, FINISHED], [STOPPED]]
    _wait_for(lambda: not slurm.queue(out), 'empty queue', out)
    assert _state(out, STOPPED).status == 'done' and _state(out, FINISHED).status == 'done'
    log = _log(out, STOPPED)
    assert f'Resuming from step {step} ' in log and log.count('stopped: SIGTERM') == 1
    assert run_status.checkpoint_step(os.path.join(out, STOPPED)) == STEPS
    with open(os.path.join(out, 'tables', 'tables.md')) as f:  # written by the last task
      tables = f.read()
    assert '| freenerf | 8 | ours | 1/1 |' in tables and '| mipnerf | 8 | ours | 1/1 |' in tables
    assert '2 runs: 2 done, 0 running, 0 waiting, 0 failed' in _status(capsys, out)

    code, text, _ = reproduce_main(capsys, *flags, bindings=BINDINGS)
    assert code == 0 and "nothing to submit: every run is done or in Slurm's queue" in text
    assert 'wrote ' + os.path.join(out, 'tables', 'tables.md') in text
    assert len(slurm.load_jobs(out)) == 2
  finally:
    jobs = [record['job_id'] for record in slurm.load_jobs(out)]
    subprocess.run(['scancel'] + jobs, check=False)
