"""Tests of scripts/reproduce.py and internal/experiments/{reproduce_plan,reproduce_runner,
run_status}.py without training: the plan and its bindings, dry runs, the status of run folders,
the scheduler on stand-in commands, and the atomic JSON writer."""
import json
import os
import socket
import sys
import threading

import pytest

from internal.experiments import reproduce_plan
from internal.experiments import reproduce_runner
from internal.experiments import run_status
from internal.run import logging_utils
from scripts import reproduce


def args(*extra):
  return reproduce.make_parser().parse_args(['--out', '/o', '--data_dir', '/d'] + list(extra))


def test_dtu_plan_order_names_and_bindings():
  runs = reproduce.plan(args('--dataset', 'dtu', '--views', '3', '6', '--methods', 'freenerf',
                             'mipnerf', '--scenes', '8', 'scan21', '--gin_bindings',
                             'Config.max_steps = 2'))
  assert [r.name for r in runs] == ['scan8_3_freenerf', 'scan21_3_freenerf', 'scan8_3_mipnerf',
                                    'scan21_3_mipnerf', 'scan8_6_freenerf', 'scan21_6_freenerf',
                                    'scan8_6_mipnerf', 'scan21_6_mipnerf']
  run = runs[1]
  assert run.config == os.path.join(reproduce_plan.CONFIG_DIR, 'dtu_3_freenerf.gin')
  assert run.run_dir == '/o/scan21_3_freenerf'
  train = run.train_cmd[run.train_cmd.index('--gin_bindings') + 1:]
  assert train == ('Config.data_dir = "/d/Rectified"', 'Config.dtu_scan = 21',
                   'Config.checkpoint_dir = "/o/scan21_3_freenerf"', 'Config.max_steps = 2')
  evaluate = run.eval_cmd[run.eval_cmd.index('--gin_bindings') + 1:]
  assert evaluate[3] == 'Config.dtu_mask_dir = "/d/idrmasks"'  # masks: eval only
  assert evaluate[-1] == 'Config.max_steps = 2'  # the user's bindings come last
  assert run.train_cmd[1].endswith('train.py') and run.eval_cmd[1].endswith('eval.py')


def test_default_tables_and_scene_folders():
  dtu = reproduce.plan(args('--dataset', 'dtu', '--mask_dir', '/m'))
  assert len(dtu) == 15 * 3 * 3 and dtu[0].name == 'scan8_3_freenerf'
  assert 'Config.dtu_mask_dir = "/m"' in dtu[0].eval_cmd
  llff = reproduce.plan(args('--dataset', 'llff'))
  assert len(llff) == 8 * 3 * 3 and 'Config.data_dir = "/d/fern"' in llff[0].train_cmd
  assert not any('dtu_mask_dir' in b for b in llff[0].eval_cmd)
  blender = reproduce.plan(args('--dataset', 'blender', '--scenes', 'spheres'))
  assert [r.name for r in blender] == ['spheres_8_freenerf', 'spheres_8_mipnerf']
  no_masks = reproduce.plan(args('--dataset', 'dtu', '--scenes', '8', '--no_masks'))
  assert not any('dtu_mask_dir' in b for b in no_masks[0].eval_cmd)


def test_missing_config_and_bad_scan_are_errors(tmp_path):
  with pytest.raises(SystemExit, match=r'error: configs/blender_3_freenerf.gin does not exist; '
                     r'blender has 8_freenerf, 8_freenerf_nerf, 8_mipnerf, 8_nerf'):
    reproduce.main(['--dataset', 'blender', '--views', '3', '--data_dir', str(tmp_path),
                    '--out', str(tmp_path), '--dry_run'])
  with pytest.raises(SystemExit, match='error: DTU scene .x8.: pass a scan number'):
    reproduce.main(['--dataset', 'dtu', '--scenes', 'x8', '--data_dir', str(tmp_path),
                    '--out', str(tmp_path), '--dry_run'])
  os.makedirs(tmp_path / 'Rectified' / 'scan8')  # a DTU tree, without its masks
  with pytest.raises(SystemExit, match='mask folder missing; pass --mask_dir'):
    reproduce.main(['--dataset', 'dtu', '--scenes', '8', '--data_dir', str(tmp_path),
                    '--out', str(tmp_path / 'out')])
  with pytest.raises(SystemExit, match='has no reproduce.json'):
    reproduce.main(['--out', str(tmp_path), '--status'])


def _metrics(run_dir, step, max_steps, psnr):
  os.makedirs(run_dir, exist_ok=True)
  with open(os.path.join(run_dir, 'metrics.json'), 'w') as f:
    json.dump({'run_info': {'step': step, 'max_steps': max_steps}, 'mean': {'psnr': psnr}}, f)


def _log(run_dir, steps):
  logger = logging_utils.SummaryLogger(run_dir)
  for step, (psnr, rate) in steps.items():
    logger.scalars(step, {'psnr_level1': psnr, 'seconds_per_step': rate}, prefix='train/')
  logger.close()


def _marker(run_dir, name, record):
  os.makedirs(run_dir, exist_ok=True)
  with open(os.path.join(run_dir, name), 'w') as f:
    json.dump(record, f)


def test_run_states(tmp_path):
  root = str(tmp_path)
  done = os.path.join(root, 'done')
  _metrics(done, 100, 100, 21.5)
  timed = os.path.join(root, 'timed')  # a timed evaluation mid-run is not the end
  _metrics(timed, 40, 100, 15.0)
  running = os.path.join(root, 'running')
  _log(running, {10: (12.0, 0.5), 20: (14.0, 0.25)})
  _marker(running, run_status.RUNNING, {'pid': os.getpid(), 'host': socket.gethostname(),
                                        'gpu': 1, 'stage': 'train'})
  stale = os.path.join(root, 'stale')
  os.makedirs(os.path.join(stale, 'checkpoints', '30'))
  os.makedirs(os.path.join(stale, 'checkpoints', '40.orbax-checkpoint-tmp-1'))
  _marker(stale, run_status.RUNNING, {'pid': 2 ** 22 + 12345, 'host': socket.gethostname()})
  failed = os.path.join(root, 'failed')
  _marker(failed, run_status.FAILED, {'stage': 'eval', 'returncode': 1, 'message': 'error: x'})

  states = {name: run_status.read_state(os.path.join(root, name), 100)
            for name in ('done', 'timed', 'running', 'stale', 'failed', 'never')}
  assert states['done'].status == 'done' and states['done'].psnr == 21.5
  assert states['timed'].status == 'waiting' and states['timed'].psnr_source == 'test'
  assert states['running'].status == 'running' and states['running'].note == 'train on GPU 1'
  assert (states['running'].step, states['running'].psnr) == (20, 14.0)
  assert states['running'].eta_seconds() == 80 * 0.25
  assert states['stale'].status == 'waiting' and states['stale'].step == 30
  assert 'interrupted' in states['stale'].note
  assert states['failed'].status == 'failed' and states['failed'].note == 'eval exit 1: error: x'
  assert states['never'] == run_status.RunState('waiting', 0, 100, None, None, None)

  rows = [(name, state, 'a' if name != 'failed' else 'b') for name, state in states.items()]
  table = run_status.status_table(rows, workers=2)
  lines = table.splitlines()
  assert lines[0].split() == ['run', 'status', 'step', 'PSNR', 'ETA', 'note']
  running_line = next(l for l in lines if l.startswith('running'))
  assert '20/100' in running_line and '14.00 (train)' in running_line and '20s' in running_line
  never_line = next(l for l in lines if l.startswith('never'))
  assert '~25s' in never_line  # estimated from the running run of the same config
  assert '6 runs: 1 done, 1 running, 3 waiting, 1 failed' in table
  assert 'on 2 GPUs + 1 run(s) of configs without a logged speed yet' in table


def test_dry_run_prints_commands_per_gpu_and_skips_done(tmp_path, capsys):
  out = str(tmp_path / 'out')
  _marker(os.path.join(out, 'scan8_3_freenerf'), run_status.DONE, {})
  code = reproduce.main(['--dataset', 'dtu', '--views', '3', '--methods', 'freenerf',
                         '--scenes', '8', '21', '40', '--data_dir', str(tmp_path), '--out', out,
                         '--gpus', '2', '--dry_run'])
  text = capsys.readouterr().out
  assert code == 0
  assert '# scan8_3_freenerf: done, skipped' in text
  lines = text.splitlines()
  assert lines[2].startswith('CUDA_VISIBLE_DEVICES=0 ') and 'train.py' in lines[2]
  assert lines[3].startswith('CUDA_VISIBLE_DEVICES=0 ') and 'eval.py' in lines[3]
  assert lines[5].startswith('CUDA_VISIBLE_DEVICES=1 ') and 'dtu_scan = 40' in lines[5]
  assert not os.path.exists(os.path.join(out, 'reproduce.json'))  # a dry run writes nothing


def _fake_run(root, name, code):
  """A Run whose 'train' prints its device and whose 'eval' exits with `code`."""
  script = 'import os, sys; print("device", os.environ.get("CUDA_VISIBLE_DEVICES"))'
  return reproduce_plan.Run(name, 'dtu', 'scan8', 3, 'freenerf', 'x.gin',
                            os.path.join(root, name), (sys.executable, '-c', script),
                            (sys.executable, '-c', f'import sys; print("error: bad {name}"); '
                                                   f'sys.exit({code})'))


def test_scheduler_uses_one_gpu_per_run_and_goes_on_after_failures(tmp_path):
  root = str(tmp_path)
  runs = [_fake_run(root, f'r{k}', 1 if k == 1 else 0) for k in range(4)]
  said = []
  results = reproduce_runner.run_all(runs, 2, said.append)
  assert results == {'r0': True, 'r1': False, 'r2': True, 'r3': True}
  devices = set()
  for run in runs:
    with open(os.path.join(run.run_dir, run_status.LOG)) as f:
      log = f.read()
    devices.add(log.split('device ')[1].split()[0])
    assert log.startswith('$ CUDA_VISIBLE_DEVICES=')
    assert not os.path.exists(os.path.join(run.run_dir, run_status.RUNNING))
  assert devices == {'0', '1'}
  assert run_status.read_state(runs[1].run_dir).note == 'eval exit 1: error: bad r1'
  assert any('r1: FAILED in eval (exit 1): error: bad r1' in s for s in said)
  assert os.path.isfile(os.path.join(runs[0].run_dir, run_status.DONE))
  # A retry clears the failure once the run succeeds.
  fixed = _fake_run(root, 'r1', 0)
  assert reproduce_runner.run_all([fixed], 0, said.append) == {'r1': True}
  assert run_status.read_state(fixed.run_dir).status == 'done'


def test_compile_cache_reaches_every_subprocess(tmp_path):
  """--compile_cache DIR: each train.py / eval.py gets JAX_COMPILATION_CACHE_DIR=DIR (absolute)."""
  env = reproduce_runner.compile_cache_env('cache')
  assert env == {'JAX_COMPILATION_CACHE_DIR': os.path.abspath('cache')}
  assert reproduce_runner.compile_cache_env(None) == {}
  script = 'import os; print("cache", os.environ.get("JAX_COMPILATION_CACHE_DIR"))'
  run = reproduce_plan.Run('c', 'dtu', 'scan8', 3, 'freenerf', 'x.gin', str(tmp_path / 'c'),
                           (sys.executable, '-c', script), (sys.executable, '-c', script))
  assert reproduce_runner.run_all([run], 0, lambda text: None, env) == {'c': True}
  with open(os.path.join(run.run_dir, run_status.LOG)) as f:
    log = f.read()
  assert log.count(f'cache {os.path.abspath("cache")}') == 2  # what each subprocess saw
  assert log.count(f'$ JAX_COMPILATION_CACHE_DIR={os.path.abspath("cache")} ') == 2  # as logged
  assert reproduce_runner.env_prefix(1, env) == (
      f'CUDA_VISIBLE_DEVICES=1 JAX_COMPILATION_CACHE_DIR={os.path.abspath("cache")} ')


def test_runs_per_gpu_shares_each_gpu_among_k_runs_at_once(tmp_path):
  """--gpus 2 --runs_per_gpu 2: four runs at once, two per GPU, none preallocating; with one run
  per GPU the variable is left alone."""
  assert reproduce_runner.worker_gpus(0, 1) == [None]
  assert reproduce_runner.worker_gpus(2, 1) == [0, 1]
  assert reproduce_runner.worker_gpus(2, 3) == [0, 1, 0, 1, 0, 1]
  probe = ('import os, sys, time; start = time.time(); time.sleep(1.5); '
           'print("saw", os.environ.get("CUDA_VISIBLE_DEVICES"), '
           'os.environ.get("XLA_PYTHON_CLIENT_PREALLOCATE"), start, time.time())')
  def probe_run(name):
    return reproduce_plan.Run(name, 'dtu', 'scan8', 3, 'freenerf', 'x.gin',
                              str(tmp_path / name), (sys.executable, '-c', probe),
                              (sys.executable, '-c', ''))
  def seen(run):
    with open(os.path.join(run.run_dir, run_status.LOG)) as f:
      log = f.read()
    gpu, preallocate, start, end = log.split('saw ')[1].split()[:4]
    return gpu, preallocate, float(start), float(end), log
  shared = [probe_run(f's{k}') for k in range(4)]
  assert reproduce_runner.run_all(shared, 2, lambda text: None, None, 2) == {
      r.name: True for r in shared}
  facts = [seen(run) for run in shared]
  assert sorted(f[0] for f in facts) == ['0', '0', '1', '1']
  assert all(f[1] == 'false' for f in facts)
  assert all('XLA_PYTHON_CLIENT_PREALLOCATE=false ' in f[4] for f in facts)  # as logged
  assert max(f[2] for f in facts) < min(f[3] for f in facts)  # all four ran at once
  alone = [probe_run(f'a{k}') for k in range(2)]
  assert reproduce_runner.run_all(alone, 2, lambda text: None) == {r.name: True for r in alone}
  assert sorted(seen(run)[:2] for run in alone) == [('0', 'None'), ('1', 'None')]


def test_runs_per_gpu_in_the_dry_run_and_its_bad_values(tmp_path, capsys):
  out = str(tmp_path / 'out')
  common = ['--dataset', 'dtu', '--views', '3', '--methods', 'freenerf', '--scenes', '8', '21',
            '40', '--data_dir', str(tmp_path), '--out', out]
  assert reproduce.main(common + ['--gpus', '1', '--runs_per_gpu', '2', '--dry_run']) == 0
  commands = [l for l in capsys.readouterr().out.splitlines() if 'train.py' in l]
  assert len(commands) == 3
  assert all(l.startswith('CUDA_VISIBLE_DEVICES=0 XLA_PYTHON_CLIENT_PREALLOCATE=false ')
             for l in commands)
  for bad in (['--runs_per_gpu', '2'], ['--gpus', '2', '--runs_per_gpu', '0']):
    with pytest.raises(SystemExit) as e:
      reproduce.main(common + bad + ['--dry_run'])
    assert '--runs_per_gpu' in str(e.value) and '\n' not in str(e.value)


@pytest.mark.slow
def test_stopping_leaves_an_interrupted_run_waiting(tmp_path):
  run = reproduce_plan.Run('slow', 'dtu', 'scan8', 3, 'freenerf', 'x.gin', str(tmp_path / 'slow'),
                           (sys.executable, '-c', 'import time; time.sleep(60)'), ('true',))
  stop = threading.Event()
  threading.Timer(1.0, stop.set).start()
  assert reproduce_runner.execute(run, None, stop, print) is None
  state = run_status.read_state(run.run_dir)
  assert state.status == 'waiting'
  assert not os.path.exists(os.path.join(run.run_dir, run_status.FAILED))


def test_train_is_skipped_once_the_last_checkpoint_exists(tmp_path):
  fail = (sys.executable, '-c', 'import sys; sys.exit(3)')
  ok = (sys.executable, '-c', 'pass')
  run = reproduce_plan.Run('r', 'dtu', 'scan8', 3, 'freenerf', 'x.gin', str(tmp_path / 'r'), fail,
                           ok, max_steps=5)
  os.makedirs(os.path.join(run.run_dir, 'checkpoints', '4'))
  # Step 4 < 5: it trains.
  assert reproduce_runner.execute(run, None, threading.Event(), print) is False
  os.makedirs(os.path.join(run.run_dir, 'checkpoints', '5'))
  assert reproduce_runner.execute(run, None, threading.Event(), print) is True
  with open(os.path.join(run.run_dir, run_status.LOG)) as f:
    assert 'train.py skipped: the checkpoint of step 5 is the last' in f.read()


def test_a_live_subprocess_keeps_a_run_running(tmp_path):
  run_dir = str(tmp_path / 'r')
  dead = 2 ** 22 + 12345
  _marker(run_dir, run_status.RUNNING, {'pid': dead, 'host': socket.gethostname(),
                                        'child_pid': os.getpid(), 'stage': 'train'})
  assert run_status.read_state(run_dir).status == 'running'
  _marker(run_dir, run_status.RUNNING, {'pid': dead, 'host': socket.gethostname(),
                                        'child_pid': dead})
  assert run_status.read_state(run_dir).status == 'waiting'


@pytest.mark.slow
def test_sigterm_stops_the_runner_and_its_train_process(tmp_path):
  """SIGTERM to the runner terminates train.py too and leaves the run waiting (not failed)."""
  import signal
  import subprocess
  import time
  from internal.data.synthetic import scenes, writers
  data, out = str(tmp_path / 'dtu'), str(tmp_path / 'out')
  writers.write_scene(scenes.get_scene('table'), data, 32, fmt='dtu', scan=8)
  runner = subprocess.Popen(
      [sys.executable, '-m', 'scripts.reproduce', '--dataset', 'dtu', '--views', '3',
       '--methods', 'freenerf', '--scenes', '8', '--data_dir', data, '--out', out],
      cwd=reproduce.ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
  marker_path = os.path.join(out, 'scan8_3_freenerf', run_status.RUNNING)
  deadline = time.time() + 60
  marker = None
  while time.time() < deadline and not (marker and marker.get('child_pid')):
    marker = run_status.read_json(marker_path)
    time.sleep(0.2)
  assert marker and marker.get('child_pid'), runner.communicate(timeout=60)[0]
  runner.send_signal(signal.SIGTERM)
  output = runner.communicate(timeout=60)[0]
  assert runner.returncode == 130, output
  assert 'interrupted' in output and 'scan8_3_freenerf  waiting' in output
  assert not run_status.pid_alive(marker['child_pid'])
  assert not os.path.exists(marker_path)
  assert not os.path.exists(os.path.join(out, 'scan8_3_freenerf', run_status.FAILED))


def test_the_json_writer_keeps_the_old_file_when_a_write_fails(tmp_path, monkeypatch):
  """run_status.write_json, the one writer of the runners' JSON files: a value JSON cannot hold
  or a failed write (a full disk) leaves the old file as it was, and no temporary file."""
  path = str(tmp_path / 'state.json')
  run_status.write_json(path, {'step': 1})
  with pytest.raises(TypeError):
    run_status.write_json(path, {'step': 2, 'bad': object()})  # fails after 'step' is encoded
  def full_disk(fd):
    raise OSError(28, 'No space left on device')
  monkeypatch.setattr(run_status.os, 'fsync', full_disk)
  with pytest.raises(OSError):
    run_status.write_json(path, {'step': 3})
  with open(path) as f:
    assert json.load(f) == {'step': 1}
  assert os.listdir(tmp_path) == ['state.json']


def test_a_reader_never_sees_part_of_a_json_file(tmp_path):
  """A reader polling the file while it is rewritten (a status call beside a runner) parses every
  version whole."""
  path = str(tmp_path / 'state.json')
  versions = [{'rows': [k] * 20000} for k in range(2)]
  run_status.write_json(path, versions[0])
  done, seen, broken = threading.Event(), [], []

  def read():
    while not done.is_set():
      with open(path) as f:
        text = f.read()
      try:
        seen.append(json.loads(text)['rows'][-1])
      except ValueError:  # a partial or empty file
        broken.append(len(text))

  reader = threading.Thread(target=read)
  reader.start()
  for k in range(5000):  # until the reader has read the file 100 times
    run_status.write_json(path, versions[k % 2])
    if len(seen) + len(broken) >= 100:
      break
  done.set()
  reader.join()
  assert len(seen) + len(broken) >= 100 and not broken
