"""The runner of scripts/reproduce.py: runs the `Run`s of a plan (internal/experiments/
reproduce_plan.py) one after another or on several GPU workers, each as train.py then eval.py
subprocesses with their output in OUT/{run}/reproduce.log, then writes the tables; or submits
them as one Slurm array job.

It leaves its markers in each run folder (internal/experiments/run_status.py) and reports
through a `say(text)` callable, never printing itself.
"""
import functools
import os
import queue
import shlex
import signal
import socket
import subprocess
import sys
import threading
import time

import internal
from internal.core import errors
from internal.experiments import reproduce_plan
from internal.experiments import run_status
from internal.experiments import slurm
from internal.experiments import tables


def worker_gpus(gpus, runs_per_gpu=1):
  """The GPU of each worker: [None] (one worker, the devices as they are) when `gpus` is 0, else
  gpus x runs_per_gpu workers, worker i on GPU i % gpus."""
  return [None] if not gpus else [i % gpus for i in range(gpus * runs_per_gpu)]


def run_env(gpu, extra_env=None, shared=False):
  """The variables a run's subprocesses get on top of this process's environment: its GPU, no
  memory preallocation when it `shared` the GPU with other runs (JAX would otherwise take 75 %
  of it for each process), then `extra_env` (`compile_cache_env`)."""
  env = {} if gpu is None else {'CUDA_VISIBLE_DEVICES': str(gpu)}
  if shared:
    env['XLA_PYTHON_CLIENT_PREALLOCATE'] = 'false'
  env.update(extra_env or {})
  return env


def env_prefix(gpu, extra_env=None, shared=False):
  """`run_env` as a shell prefix (the dry run's and the log's command lines)."""
  return ''.join(f'{k}={shlex.quote(v)} ' for k, v in run_env(gpu, extra_env, shared).items())


def compile_cache_env(compile_cache):
  """What every train.py / eval.py subprocess gets on top of this environment: with a
  `compile_cache` folder, JAX's persistent compilation cache (JAX reads
  JAX_COMPILATION_CACHE_DIR), so the table's hundreds of processes compile each step shape once."""
  if compile_cache is None:
    return {}
  return {'JAX_COMPILATION_CACHE_DIR': os.path.abspath(compile_cache)}


def dry_run(runs, gpus, steps, extra_env=None, runs_per_gpu=1):
  """The command lines of the runs not done, each with its state and its worker's variables."""
  lines, slot, slots = [], 0, worker_gpus(gpus, runs_per_gpu)
  for run in runs:
    state = run_status.read_state(run.run_dir, steps[run.config])
    if state.status == 'done':
      lines.append(f'# {run.name}: done, skipped')
      continue
    gpu = slots[slot % len(slots)]
    slot += 1
    lines.append(f'# {run.name}: {state.status}' + (f' ({state.note})' if state.note else ''))
    for cmd in (run.train_cmd, run.eval_cmd):
      lines.append(env_prefix(gpu, extra_env, runs_per_gpu > 1) + shlex.join(cmd))
  if gpus:
    lines.append(f'# runs go to the next free of {len(slots)} workers on {gpus} GPUs; the '
                 'numbers above are the first round')
  return '\n'.join(lines)


def last_error(log_path):
  """The most telling line of a log: the last 'error:' line, else the last non-empty one."""
  try:
    with open(log_path, errors='replace') as f:
      f.seek(max(os.path.getsize(log_path) - 20000, 0))
      lines = [l.strip() for l in f.read().replace('\r', '\n').splitlines() if l.strip()]
  except OSError:
    return ''
  found = [l for l in lines if l.startswith('error:') or 'Error' in l.split(':', 1)[0]]
  return (found or lines or [''])[-1][:300]


def run_command(cmd, log, env, stop, started=None):
  """Runs cmd with output to `log`; its exit status, or None when `stop` was set meanwhile.
  `started(pid)` is called once the subprocess exists."""
  process = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=internal.PROJECT_ROOT,
                             env=env)
  if started:
    started(process.pid)
  while True:
    try:
      return_code = process.wait(timeout=0.5)
      return None if stop.is_set() else return_code
    except subprocess.TimeoutExpired:
      if stop.is_set():
        process.terminate()
        try:
          process.wait(timeout=30)
        except subprocess.TimeoutExpired:
          process.kill()
          process.wait()
        return None


def execute(run, gpu, stop, say, extra_env=None, shared=False):
  """Trains and evaluates one run (its subprocesses get `run_env(gpu, extra_env, shared)` on top
  of this process's environment); True (done), False (failed) or None (interrupted)."""
  os.makedirs(run.run_dir, exist_ok=True)
  failed_path = os.path.join(run.run_dir, run_status.FAILED)
  running_path = os.path.join(run.run_dir, run_status.RUNNING)
  log_path = os.path.join(run.run_dir, run_status.LOG)
  env = dict(os.environ, PYTHONUNBUFFERED='1', **run_env(gpu, extra_env, shared))
  write = functools.partial(run_status.write_json, indent=None)  # the markers: one line each
  if os.path.exists(failed_path):
    os.remove(failed_path)
  try:
    with open(log_path, 'a') as log:
      for stage, cmd in (('train', run.train_cmd), ('eval', run.eval_cmd)):
        trained = run_status.checkpoint_step(run.run_dir)
        if stage == 'train' and run.max_steps and trained >= run.max_steps:
          log.write(f'# train.py skipped: the checkpoint of step {trained} is the last\n')
          continue
        marker = {'pid': os.getpid(), 'host': socket.gethostname(), 'gpu': gpu, 'stage': stage,
                  'started': time.time()}
        write(running_path, marker)
        log.write(f'$ {env_prefix(gpu, extra_env, shared)}{shlex.join(cmd)}\n')
        log.flush()
        # The subprocess's pid too: it may outlive a runner killed with SIGKILL.
        code = run_command(cmd, log, env, stop,
                           lambda pid: write(running_path, dict(marker, child_pid=pid)))
        if code is None:
          return None
        if code:
          log.flush()
          message = last_error(log_path)
          write(failed_path, {'stage': stage, 'returncode': code, 'message': message})
          say(f'{run.name}: FAILED in {stage} (exit {code}): {message}')
          return False
    write(os.path.join(run.run_dir, run_status.DONE), {'finished': time.time()})
    state = run_status.read_state(run.run_dir)
    psnr = f', test PSNR {state.psnr:.2f}' if state.psnr is not None else ''
    say(f'{run.name}: done{psnr}')
    return True
  finally:
    if os.path.exists(running_path):
      os.remove(running_path)


def run_all(runs, gpus, say, extra_env=None, runs_per_gpu=1):
  """Runs `runs` on the workers of `worker_gpus` (`execute`'s extra_env for every subprocess);
  {name: True / False / None}. Ctrl-C stops them all (the interrupted runs resume on the next
  start)."""
  todo = queue.Queue()
  for run in runs:
    todo.put(run)
  stop, results = threading.Event(), {}

  def worker(gpu, finished):
    try:
      while not stop.is_set():
        try:
          run = todo.get_nowait()
        except queue.Empty:
          return
        if run_status.running_marker(run.run_dir):
          say(f'{run.name}: running in another process, skipped')
          continue
        say(f'{run.name}: started' + (f' on GPU {gpu}' if gpu is not None else ''))
        results[run.name] = execute(run, gpu, stop, say, extra_env, runs_per_gpu > 1)
    finally:
      finished.set()

  slots = worker_gpus(gpus, runs_per_gpu)
  finished = [threading.Event() for _ in slots]
  for gpu, event in zip(slots, finished):
    threading.Thread(target=worker, args=(gpu, event), daemon=True).start()

  def wait():
    # Polls with sleep: a Ctrl-C that interrupts Thread.join can mark a live thread as finished
    # (CPython 3.11), and the main thread must outlive the workers' cleanup.
    while not all(e.is_set() for e in finished):
      time.sleep(0.2)
  try:
    wait()
  except KeyboardInterrupt:
    say('interrupted: stopping the running subprocesses (a new start resumes them)')
    stop.set()
    wait()
    raise
  return results


def write_tables(out, tables_dir, say):
  """The tables of the runs in OUT (internal/experiments/tables.py); its errors are reported, not
  raised."""
  try:
    paths, notes = tables.make_tables(out, tables_dir)
  except errors.FreenerfError as e:
    say(f'tables not written: error: {e}')
    return
  for line in notes + [f'wrote {path}' for path in paths]:
    say(line)


def _raise_interrupt(signum, frame):
  raise KeyboardInterrupt


def run_table(runs, steps, out, tables_dir, say, gpus=0, runs_per_gpu=1, extra_env=None,
              run_name=None):
  """Runs the runs of `runs` not done (with `run_name`: that one, as a Slurm task) on this
  machine, then writes the tables to `tables_dir` (a Slurm task: the one that finds every run
  done); the names of the failed runs. `steps` is `max_steps_of`'s; SIGTERM stops like Ctrl-C
  (KeyboardInterrupt once the subprocesses are terminated, not left running unwatched)."""
  is_done = lambda run: reproduce_plan.is_done(run, steps[run.config])
  todo = []
  for run in runs:
    if run_name and run.name != run_name:
      continue
    if is_done(run):
      say(f'{run.name}: done, skipped')
    else:
      todo.append(run)
  previous = signal.signal(signal.SIGTERM, _raise_interrupt)
  try:
    results = run_all(todo, gpus, say, extra_env, runs_per_gpu)
  finally:
    signal.signal(signal.SIGTERM, previous)
  write = functools.partial(write_tables, out, tables_dir, say)
  if not run_name:
    write()
  elif all(is_done(run) for run in runs):  # The last task of a Slurm table.
    slurm.exclusively(out, write)
  return [name for name, ok in results.items() if ok is False]


def submit_table(runs, steps, out, tables_dir, opts, say, bindings=(), compile_cache=None,
                 tables_flag=None, dry_run=False):
  """One Slurm array job of the runs neither done nor in Slurm's queue (`opts`: slurm.options);
  once every run is done, the tables instead; then the status with Slurm's queue. `tables_flag`
  is the --tables_dir the tasks get; SlurmError when the submission fails."""
  states = [(run.name, run_status.read_state(run.run_dir, steps[run.config])) for run in runs]
  command = slurm.task_command(sys.executable, out, compile_cache, tables_flag)
  lines, names = slurm.submit_runs(out, states, opts, command, internal.PROJECT_ROOT, dry_run)
  say('\n'.join(lines))
  if not names and all(state.status == 'done' for _, state in states):
    write_tables(out, tables_dir, say)
  if not dry_run:
    say(reproduce_plan.status_text(runs, bindings, 1, slurm.queue(out, say)))
