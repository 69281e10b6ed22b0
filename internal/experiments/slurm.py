"""Slurm for scripts/reproduce.py: the runs not done yet go into one sbatch array job, one task per
run, and each task is the same resumable runner as on one machine (`--run_name NAME`).

OUT/slurm/ holds what the submissions leave:
  reproduce_<n>.sbatch  the n-th submission's script: array task i execs `python -m
                        scripts.reproduce --out OUT --run_name RUNS[i]`, so the SIGTERM Slurm
                        sends the batch shell before the time limit (--signal=B:TERM@...) reaches
                        the runner itself, whose stop is train.py's clean stop (a checkpoint)
  jobs.json             [{"job_id", "script", "runs", "submitted"}] of every submission: which
                        array task is which run, for the queue's view in --status
  <job>_<task>.out      each task's Slurm output (the run's own log is OUT/{run}/reproduce.log)
  tables.lock           held by the task that writes the tables
A run is submitted when it is not done and no task of it is pending or running in Slurm's queue
(`squeue --me`), so a re-run of the command resubmits the failed and interrupted runs only.
Runs resume from their last checkpoint; a task Slurm requeues (preemption) resumes the same way.
OUT must be on a file system the compute nodes share with the submitting host.
"""
import dataclasses
import fcntl
import os
import re
import shlex
import subprocess
import time
from typing import Optional

from internal.core import errors
from internal.experiments import run_status

SLURM_DIR = 'slurm'
JOBS_FILE = 'jobs.json'
SIGNAL_SECONDS = 120  # SIGTERM this long before the time limit (Slurm may send it up to 60 s early)
SQUEUE_FORMAT = '%F|%K|%T|%N|%r'  # array job id | task id | state | node | reason
# squeue states of a task that no longer runs (squeue lists ended jobs for a few minutes).
ENDED = frozenset({'COMPLETED', 'CANCELLED', 'FAILED', 'TIMEOUT', 'PREEMPTED', 'NODE_FAIL',
                   'BOOT_FAIL', 'DEADLINE', 'OUT_OF_MEMORY'})
RUNNING_STATES = ('RUNNING', 'COMPLETING')
NO_SLURM = 'run it on a Slurm login node (tools/slurm_localhost.sh starts a one-node Slurm here)'


@dataclasses.dataclass(frozen=True)
class Options:
  """What each array task asks Slurm for (None: the cluster's default)."""
  job_name: str
  partition: Optional[str] = None
  time: Optional[str] = None  # a Slurm time limit: HH:MM:SS, D-HH:MM:SS, minutes, ...
  account: Optional[str] = None
  gpus_per_task: int = 1
  max_parallel: Optional[int] = None  # array tasks running at once


@dataclasses.dataclass(frozen=True)
class Task:
  """A run's array task in Slurm's queue: '12_3', squeue's state, its node and squeue's reason."""
  job: str
  state: str
  node: str
  reason: str


def add_flags(parser):
  """scripts.reproduce's Slurm flags (read by `options`)."""
  group = parser.add_argument_group('Slurm', 'one sbatch array job, one task per run not done yet')
  group.add_argument('--slurm', action='store_true', help='submit the runs not done yet as one '
                     'sbatch array job (with --dry_run: write its script and print the command)')
  group.add_argument('--partition', help='sbatch --partition of every task')
  group.add_argument('--time', metavar='LIMIT', help="every task's time limit (HH:MM:SS, "
                     'D-HH:MM:SS or minutes); the runner stops cleanly before it and a re-run '
                     'resumes from the checkpoint')
  group.add_argument('--account', help='sbatch --account of every task')
  group.add_argument('--gpus_per_task', type=int, default=None, metavar='N',
                     help='GPUs of every task (sbatch --gpus-per-task; default 1; 0 asks for none)')
  group.add_argument('--max_parallel', type=int, metavar='N',
                     help='array tasks running at once (--array=...%%N)')
  group.add_argument('--run_name', metavar='NAME', help="run only this run of OUT's saved plan "
                     '(what each array task does; tables once every run is done)')


def time_seconds(text):
  """Seconds of a Slurm time limit: 'M', 'M:S', 'H:M:S', 'D-H', 'D-H:M' or 'D-H:M:S'."""
  match = re.fullmatch(r'(?:(\d+)-)?(\d+(?::\d+){0,2})', str(text).strip())
  if not match:
    raise errors.SlurmError(f'--time {text}: not a Slurm time limit; write HH:MM:SS, D-HH:MM:SS '
                            'or minutes')
  parts = [int(p) for p in match.group(2).split(':')]
  if match.group(1) is None:
    units = {1: (60,), 2: (60, 1), 3: (3600, 60, 1)}[len(parts)]
    return sum(p * u for p, u in zip(parts, units))
  return int(match.group(1)) * 86400 + sum(p * u for p, u in zip(parts, (3600, 60, 1)))


def signal_seconds(time_limit):
  """How long before the time limit Slurm is asked for SIGTERM: SIGNAL_SECONDS, or a quarter of
  a limit shorter than four times that."""
  if time_limit is None:
    return SIGNAL_SECONDS
  return max(min(SIGNAL_SECONDS, time_seconds(time_limit) // 4), 1)


def options(args, job_name):
  """The `Options` of the Slurm flags of `add_flags` (None without --slurm); SlurmError on a
  flag without --slurm or a bad value."""
  given = [f'--{k}' for k in ('partition', 'time', 'account', 'gpus_per_task', 'max_parallel')
           if getattr(args, k) is not None]
  if not args.slurm:
    if given:
      raise errors.SlurmError(f'{given[0]} is a Slurm setting: add --slurm')
    return None
  if args.gpus:
    raise errors.SlurmError('--gpus is for one machine; with --slurm every task gets '
                            '--gpus_per_task GPUs')
  if args.run_name:
    raise errors.SlurmError('--run_name is what each array task runs; leave it out with --slurm')
  if args.max_parallel is not None and args.max_parallel < 1:
    raise errors.SlurmError(f'--max_parallel {args.max_parallel}: pass 1 or more')
  gpus = 1 if args.gpus_per_task is None else args.gpus_per_task
  if gpus < 0:
    raise errors.SlurmError(f'--gpus_per_task {gpus}: pass 0 or more')
  if args.time is not None:
    time_seconds(args.time)
  return Options(job_name, args.partition, args.time, args.account, gpus, args.max_parallel)


def array_spec(count, max_parallel=None):
  """sbatch --array of `count` tasks: '0-3', or '0-3%2' with at most 2 running at once."""
  if count < 1:
    raise ValueError(f'an array job needs at least one task, not {count}')
  return f'0-{count - 1}' + (f'%{max_parallel}' if max_parallel else '')


def script_text(names, opts, command, workdir, log_dir):
  """The sbatch script of one submission: array task i runs `command --run_name names[i]` in
  `workdir`, by exec (the runner is the process Slurm's B:TERM signal reaches)."""
  lines = ['#!/bin/bash',
           f'# scripts.reproduce --slurm: {len(names)} run(s); array task i runs RUNS[i]',
           f'#SBATCH --job-name={opts.job_name}',
           f'#SBATCH --array={array_spec(len(names), opts.max_parallel)}',
           f'#SBATCH --output={os.path.join(log_dir, "%A_%a.out")}',
           '#SBATCH --ntasks=1',
           f'#SBATCH --signal=B:TERM@{signal_seconds(opts.time)}']
  for flag in ('partition', 'time', 'account'):
    if getattr(opts, flag):
      lines.append(f'#SBATCH --{flag}={getattr(opts, flag)}')
  if opts.gpus_per_task:
    lines.append(f'#SBATCH --gpus-per-task={opts.gpus_per_task}')
  lines += ['RUNS=(' + ' '.join(shlex.quote(name) for name in names) + ')',
            f'cd {shlex.quote(workdir)}',
            f'exec {shlex.join(command)} --run_name "${{RUNS[$SLURM_ARRAY_TASK_ID]}}"']
  return '\n'.join(lines) + '\n'


def parse_job_id(text):
  """The job id of sbatch's output ('12', '12;cluster' of --parsable, or 'Submitted batch job
  12'); SlurmError if there is none."""
  match = (re.fullmatch(r'(\d+)(;\S+)?', text.strip()) or
           re.search(r'Submitted batch job (\d+)', text))
  if not match:
    raise errors.SlurmError(f'sbatch printed no job id: {" ".join(text.split())[:200]!r}')
  return match.group(1)


def parse_queue(text, jobs):
  """{run name: Task} of squeue's lines (SQUEUE_FORMAT) for the array tasks of `jobs` (the
  records of jobs.json) that have not ended."""
  runs_of = {str(job['job_id']): job['runs'] for job in jobs}
  found = {}
  for line in text.splitlines():
    parts = line.strip().split('|')
    if len(parts) != 5:
      continue
    job, task, state, node, reason = parts
    names = runs_of.get(job)
    if names is None or not task.isdigit() or int(task) >= len(names) or state in ENDED:
      continue
    found[names[int(task)]] = Task(f'{job}_{task}', state, node, reason)
  return found


def to_submit(states, queue):
  """(names to submit, one line for each other run) of [(name, RunState)] in plan order: the runs
  not done, with no task in `queue` (`parse_queue`) and not running in another process here."""
  names, lines = [], []
  for name, state in states:
    if state.status == 'done':
      lines.append(f'{name}: done, skipped')
    elif name in queue:
      task = queue[name]
      lines.append(f'{name}: {task.state.lower()} in Slurm (job {task.job}), skipped')
    elif state.status == 'running':
      lines.append(f'{name}: running in another process, skipped')
    else:
      names.append(name)
  return names, lines


def queued_state(state, task, run_dir):
  """A run's RunState with Slurm's word on it: a run with a running task is 'running' on the
  task's node (with the stage of its runner's marker in run_dir); one whose task waits is
  'waiting'."""
  if task is None or state.status == 'done':
    return state
  where = f'Slurm {task.job}'
  if task.state in RUNNING_STATES:
    marker = run_status.read_json(os.path.join(run_dir, run_status.RUNNING)) or {}
    note = f"{marker.get('stage', '')} on {task.node} ({where})".strip()
    return dataclasses.replace(state, status='running', note=note)
  reason = f': {task.reason}' if task.reason and task.reason != 'None' else ''
  return dataclasses.replace(state, status='waiting', note=f'{task.state.lower()} in {where}'
                             f'{reason}' + (f', resumes from step {state.step}' if state.step
                                            else ''))


def slurm_dir(out):
  return os.path.join(out, SLURM_DIR)


def load_jobs(out):
  """The records of OUT/slurm/jobs.json ([] before the first submission)."""
  return run_status.read_json(os.path.join(slurm_dir(out), JOBS_FILE)) or []


def _run(argv):
  """(exit status, stdout, stderr) of a Slurm command; SlurmError if it is not installed."""
  try:
    done = subprocess.run(argv, capture_output=True, text=True, timeout=120, check=False)
  except FileNotFoundError:
    raise errors.SlurmError(f'{argv[0]} not found: {NO_SLURM}') from None
  except subprocess.TimeoutExpired:
    raise errors.SlurmError(f'{argv[0]} did not answer in 120 s: is slurmctld up? (sinfo)') \
        from None
  return done.returncode, done.stdout, done.stderr


def queue(out, say=None):
  """{run name: Task} of this user's pending and running tasks of OUT's submissions ({} before
  the first, without calling squeue). A failing squeue raises SlurmError, or with `say` is said
  (the run folders alone then tell the status) and gives {}."""
  jobs = load_jobs(out)
  if not jobs:
    return {}
  try:
    code, text, err = _run(['squeue', '--me', '--noheader', '--array', '--format',
                            SQUEUE_FORMAT])
    if code:
      raise errors.SlurmError(f'squeue failed: {" ".join(err.split())[:200]}')
  except errors.SlurmError as e:
    if say is None:
      raise
    say(f"note: {e}; Slurm's queue is not shown")
    return {}
  return parse_queue(text, jobs)


def running(tasks):
  """How many of `queue`'s tasks are running."""
  return sum(task.state in RUNNING_STATES for task in tasks.values())


def write_script(out, text):
  """Writes the next submission's script, OUT/slurm/reproduce_<n>.sbatch; its path."""
  os.makedirs(slurm_dir(out), exist_ok=True)
  path = os.path.join(slurm_dir(out), f'reproduce_{len(load_jobs(out)) + 1}.sbatch')
  run_status.write_text(path, text)
  return path


def submit(out, script, names):
  """Submits `script` with sbatch and records it in jobs.json; the job id."""
  code, text, err = _run(['sbatch', '--parsable', script])
  if code:
    lines = err.strip().splitlines() or ['(no message)']
    raise errors.SlurmError(f'sbatch {script} failed: {lines[-1]}')
  job_id = parse_job_id(text)
  jobs = load_jobs(out) + [{'job_id': job_id, 'script': script, 'runs': list(names),
                            'submitted': time.time()}]
  run_status.write_json(os.path.join(slurm_dir(out), JOBS_FILE), jobs)
  return job_id


def task_command(python, out, compile_cache=None, tables_dir=None):
  """What each array task runs before its `--run_name NAME`: scripts.reproduce on OUT's saved
  plan, with the flags the plan does not hold."""
  command = [python, '-m', 'scripts.reproduce', '--out', os.path.abspath(out)]
  for flag, value in (('--compile_cache', compile_cache), ('--tables_dir', tables_dir)):
    command += [flag, os.path.abspath(value)] if value else []
  return command


def submit_runs(out, states, opts, command, workdir, dry_run=False):
  """(lines to print, names submitted) of one --slurm submission: the runs of `states`
  ([(name, RunState)]) that `to_submit` picks go into one array job's script, which sbatch
  submits (with dry_run: only written; the lines are its path and the sbatch command)."""
  names, lines = to_submit(states, queue(out))
  if not names:
    return lines + ["nothing to submit: every run is done or in Slurm's queue"], names
  path = write_script(out, script_text(names, opts, command, workdir, slurm_dir(out)))
  if dry_run:
    return [f'wrote {path}', f'sbatch {shlex.quote(path)}'], names
  job_id = submit(out, path, names)
  return lines + [f'submitted Slurm job {job_id}: {len(names)} run(s) in {path}'], names


def exclusively(out, fn):
  """fn() while holding OUT/slurm/tables.lock (two tasks that end together write the tables one
  after the other)."""
  os.makedirs(slurm_dir(out), exist_ok=True)
  with open(os.path.join(slurm_dir(out), 'tables.lock'), 'w') as lock:
    try:
      fcntl.flock(lock, fcntl.LOCK_EX)
    except OSError:  # A network mount without flock: the rare simultaneous end goes unguarded.
      pass
    return fn()
