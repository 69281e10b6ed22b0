r"""One command per paper table: trains and evaluates every scene of a table, then writes the
tables.

    python -m scripts.reproduce --dataset dtu --views 3 6 9 --methods freenerf mipnerf regnerf \
        --data_dir data/dtu --out runs/dtu [--gpus 4 [--runs_per_gpu 2]]
    python -m scripts.reproduce --out runs/dtu --status      # done / running / waiting / failed
    python -m scripts.reproduce ... --dry_run                 # print the commands only
    python -m scripts.reproduce ... --slurm [--partition P] [--time HH:MM:SS] [--account A] \
        [--gpus_per_task 1] [--max_parallel N]          # one sbatch array job (internal/experiments/slurm.py)

Every (scene, views, method) is one run: `train.py` then `eval.py` with
configs/{dataset}_{views}_{method}.gin, the data bindings of the scene, Config.checkpoint_dir =
OUT/{scene}_{views}_{method} and then --gin_bindings (applied to every run, last, so they win).
Runs go one after another, or one per GPU with --gpus N (CUDA_VISIBLE_DEVICES=i for each
subprocess), or K per GPU with --runs_per_gpu K (N x K at a time, worker i on GPU i % N, each
process with XLA_PYTHON_CLIENT_PREALLOCATE=false so that none takes most of the GPU's memory
for itself); --compile_cache DIR hands every subprocess JAX's persistent compilation cache. A
second start skips finished runs (eval.py's metrics.json of the last step, or the runner's
reproduce.done) and resumes interrupted ones (train.py restarts from its last
checkpoint); failed runs are retried. A failed run is reported and the others go on. At the end
the tables of scripts/make_tables.py go to OUT/tables/tables.{md,csv}; the exit status is 1 if a
run failed. With --slurm each run not done yet is one task of a Slurm array job (the same runner,
`--run_name NAME`); --status adds Slurm's queue; the task that finishes the last run writes the
tables, and so does a re-run of the command once every run is done (it then submits nothing).
Each run's output goes to OUT/{run}/reproduce.log. Data layout per dataset (docs/data.md; check a
folder with python -m scripts.check_data):
  dtu      DATA is the ROOT of RegNeRF's tree or of the released FreeNeRF configs' (or its
           Rectified/ or Rectified/images/ folder; the run says which tree it found):
           Config.data_dir = ROOT/Rectified or ROOT/Rectified/images, Config.dtu_scan = N;
           eval.py also gets Config.dtu_mask_dir = ROOT/idrmasks or ROOT/Rectified/mask (or
           --mask_dir): training does not read masks
  llff     Config.data_dir = DATA/{scene}          (nerf_llff_data)
  blender  Config.data_dir = DATA/{scene}          (nerf_synthetic; 8 views only)
"""
import argparse
import dataclasses
import functools
import glob
import json
import os
import queue
import shlex
import signal
import socket
import subprocess
import sys
import threading
import time
from typing import Optional, Tuple

from internal.core import errors
from internal.data import data_check
from internal.data import dtu_layout
from internal.experiments import run_status
from internal.experiments import slurm
from internal.experiments import tables

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG_DIR = os.path.join(ROOT, 'configs')
DATASETS = data_check.DATASETS
PLAN_FILE = 'reproduce.json'


@dataclasses.dataclass(frozen=True)
class Run:
  """One (scene, views, method) of a table.

  Its gin file, its folder (Config.checkpoint_dir) and the argv of its train.py and eval.py.
  """
  name: str
  dataset: str
  scene: str
  views: int
  method: str
  config: str
  run_dir: str
  train_cmd: Tuple[str, ...]
  eval_cmd: Tuple[str, ...]
  max_steps: Optional[int] = None  # Config.max_steps with the bindings: train.py is skipped once
  #   a checkpoint of this step exists (it would only load the data and stop)


def make_parser():
  parser = argparse.ArgumentParser(prog='python -m scripts.reproduce', description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument('--dataset', choices=DATASETS,
                      help='the table: dtu, llff or blender (--status reads it from OUT)')
  parser.add_argument('--views', nargs='+', type=int, default=None,
                      help='train view counts (default: DTU/LLFF 3 6 9, Blender 8)')
  parser.add_argument('--methods', nargs='+', default=None,
                      help='methods, i.e. the {method} of configs/{dataset}_{views}_{method}.gin '
                      '(default: freenerf mipnerf regnerf; Blender freenerf mipnerf)')
  parser.add_argument('--scenes', nargs='+', default=None,
                      help="scenes (default: the paper's; DTU scans as 8 or scan8; any folder "
                      'name under --data_dir for LLFF / Blender)')
  parser.add_argument('--data_dir', help='the dataset root (DTU: holds Rectified/, Calibration/, '
                      'idrmasks/; LLFF / Blender: holds the scene folders)')
  parser.add_argument('--mask_dir', default=None,
                      help='DTU: the object mask folder (default DATA_DIR/idrmasks)')
  parser.add_argument('--no_masks', action='store_true',
                      help='DTU: evaluate without object masks (no object metrics)')
  parser.add_argument('--out', required=True, help='folder of the run folders and the tables')
  parser.add_argument('--tables_dir', default=None, help='where the tables go (default OUT/tables)')
  parser.add_argument('--gpus', type=int, default=0,
                      help='runs at a time, one per GPU (CUDA_VISIBLE_DEVICES=0..N-1); 0: one '
                      'at a time with the devices as they are')
  parser.add_argument('--runs_per_gpu', type=int, default=1,
                      help='runs sharing each of the --gpus at a time (small scenes leave a '
                      "GPU idle); their processes allocate GPU memory as they need it")
  parser.add_argument('--compile_cache', default=None, metavar='DIR',
                      help="JAX's persistent compilation cache for every run (opt-in; the runs "
                      'of a table share a few step shapes, so each compiles once)')
  parser.add_argument('--gin_bindings', nargs='+', action='extend', default=[],
                      help='extra bindings for every run, applied last, e.g. "Config.max_steps = '
                      '1000"')
  parser.add_argument('--status', action='store_true',
                      help='print the table of runs (status, step, PSNR, ETA) and exit')
  parser.add_argument('--dry_run', action='store_true',
                      help='print the command lines of the runs still to do and exit')
  slurm.add_flags(parser)
  return parser


def scene_name(dataset, scene):
  """DTU scans as 'scanN' (from 8 or 'scan8'); other scene names unchanged."""
  if dataset == 'dtu':
    text = str(scene)
    number = text[4:] if text.startswith('scan') else text
    if not number.isdigit():
      raise ValueError(f'DTU scene {scene!r}: pass a scan number such as 8 or scan8')
    return f'scan{int(number)}'
  return str(scene)


def available_configs(dataset):
  """The {views}_{method} names of configs/{dataset}_*_*.gin."""
  names = []
  for path in sorted(glob.glob(os.path.join(CONFIG_DIR, f'{dataset}_*_*.gin'))):
    rest = os.path.basename(path)[len(dataset) + 1:-4]
    if rest.split('_', 1)[0].isdigit():
      names.append(rest)
  return names


def config_path(dataset, views, method):
  """configs/{dataset}_{views}_{method}.gin; ValueError naming the available ones if absent."""
  path = os.path.join(CONFIG_DIR, f'{dataset}_{views}_{method}.gin')
  if not os.path.isfile(path):
    raise ValueError(f'{os.path.relpath(path, ROOT)} does not exist; {dataset} has '
                     f'{", ".join(available_configs(dataset))} ({{views}}_{{method}})')
  return path


def _quote(text):
  """A gin (Python) string literal in double quotes, so shell quoting stays readable."""
  return json.dumps(text)


def data_bindings(dataset, data_dir, scene):
  """The bindings that point a run at its scene (see the module doc)."""
  if dataset == 'dtu':  # RegNeRF's tree where none is there yet: check_inputs stops a real run.
    return [f"Config.data_dir = {_quote(dtu_layout.find_layout(data_dir, 'regnerf').data_dir)}",
            f'Config.dtu_scan = {int(scene[4:])}']
  return [f'Config.data_dir = {_quote(os.path.join(data_dir, scene))}']


def make_run(dataset, scene, views, method, data_dir, out, mask_dir=None, extra=()):
  """The `Run` of one (scene, views, method); mask_dir (DTU) goes to eval.py only."""
  config = config_path(dataset, views, method)
  name = f'{scene}_{views}_{method}'
  run_dir = os.path.join(out, name)
  common = data_bindings(dataset, data_dir, scene) + [
      f'Config.checkpoint_dir = {_quote(run_dir)}']
  masks = [f'Config.dtu_mask_dir = {_quote(mask_dir)}'] if mask_dir else []
  def command(script, bindings):
    return (sys.executable, os.path.join(ROOT, script), '--gin_configs', config,
            '--gin_bindings', *bindings)
  return Run(name, dataset, scene, views, method, config, run_dir,
             command('train.py', common + list(extra)),
             command('eval.py', common + masks + list(extra)))


def defaults(args):
  """Fills in views, methods and scenes of the dataset's table."""
  views = args.views or list(data_check.PAPER_VIEWS[args.dataset])
  methods = args.methods or (['freenerf', 'mipnerf'] if args.dataset == 'blender' else
                             ['freenerf', 'mipnerf', 'regnerf'])
  scenes = [scene_name(args.dataset, s) for s in
            (args.scenes or data_check.PAPER_SCENES[args.dataset])]
  return views, methods, scenes


def mask_dir_of(args):
  """DTU: the mask folder eval.py gets, --mask_dir or the tree's (None with --no_masks or for
  other datasets)."""
  if args.dataset != 'dtu' or args.no_masks:
    return None
  return os.path.abspath(args.mask_dir or dtu_layout.find_layout(args.data_dir, 'regnerf').mask_dir)


def plan(args):
  """[Run] in table order: views, then method, then scene (whole cells finish first)."""
  views, methods, scenes = defaults(args)
  data_dir, out = os.path.abspath(args.data_dir), os.path.abspath(args.out)
  return [make_run(args.dataset, scene, v, method, data_dir, out, mask_dir_of(args),
                   args.gin_bindings)
          for v in views for method in methods for scene in scenes]


# The plan beside the runs, so `--status --out OUT` needs no other flag.
PLAN_FIELDS = ('dataset', 'views', 'methods', 'scenes', 'data_dir', 'mask_dir', 'no_masks',
               'gin_bindings', 'gpus', 'runs_per_gpu')
# Saved plan fields that a value on the command line overrides (the others come from the file).
MACHINE_FIELDS = {'gpus': 0, 'runs_per_gpu': 1}


def save_plan(args):
  os.makedirs(args.out, exist_ok=True)
  record = {k: getattr(args, k) for k in PLAN_FIELDS}
  record['data_dir'] = os.path.abspath(record['data_dir'])
  path = os.path.join(args.out, PLAN_FILE)
  with open(path + '.tmp', 'w') as f:
    json.dump(record, f, indent=1)
  os.replace(path + '.tmp', path)


def load_plan(args):
  """Fills the plan fields missing on the command line from OUT/reproduce.json."""
  saved = run_status.read_json(os.path.join(args.out, PLAN_FILE))
  if args.dataset is None:
    if saved is None:
      sys.exit(f'error: {args.out} has no {PLAN_FILE}; pass --dataset, --data_dir (and --views, '
               '--methods, --scenes) as for the run')
    for key in PLAN_FIELDS:
      if key in MACHINE_FIELDS and getattr(args, key) != MACHINE_FIELDS[key]:
        continue
      setattr(args, key, saved.get(key, getattr(args, key)))
  return args


def max_steps_of(runs, bindings):
  """{config path: Config.max_steps} with the extra bindings applied (parses each file once)."""
  from internal.config import configs  # parses gin files; only --status needs it
  steps = {}
  for run in runs:
    if run.config not in steps:
      try:
        steps[run.config] = configs.load_config([run.config], bindings).max_steps
      except configs.ConfigError as e:
        sys.exit(f'error: {e}')
  return steps


def status_text(runs, bindings, workers, queue=None):
  """The status table; `queue` ({name: slurm.Task}) says which runs Slurm runs or holds."""
  steps = max_steps_of(runs, bindings)
  rows = [(run.name, slurm.queued_state(run_status.read_state(run.run_dir, steps[run.config]),
                                        (queue or {}).get(run.name), run.run_dir), run.config)
          for run in runs]
  return run_status.status_table(rows, workers)


def is_done(run, max_steps=None):
  return run_status.read_state(run.run_dir, max_steps).status == 'done'


def worker_gpus(gpus, runs_per_gpu=1):
  """The GPU of each worker: [None] (one worker, the devices as they are) when `gpus` is 0, else
  gpus x runs_per_gpu workers, worker i on GPU i % gpus."""
  return [None] if not gpus else [i % gpus for i in range(gpus * runs_per_gpu)]


def run_env(gpu, extra_env=None, shared=False):
  """The variables a run's subprocesses get on top of this process's environment: its GPU, no
  memory preallocation when it `shared` the GPU with other runs (JAX would otherwise take 75 %
  of it for each process), then `extra_env` (`child_env`)."""
  env = {} if gpu is None else {'CUDA_VISIBLE_DEVICES': str(gpu)}
  if shared:
    env['XLA_PYTHON_CLIENT_PREALLOCATE'] = 'false'
  env.update(extra_env or {})
  return env


def env_prefix(gpu, extra_env=None, shared=False):
  """`run_env` as a shell prefix (the dry run's and the log's command lines)."""
  return ''.join(f'{k}={shlex.quote(v)} ' for k, v in run_env(gpu, extra_env, shared).items())


def dry_run(runs, gpus, steps, extra_env=None, runs_per_gpu=1):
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
  errors = [l for l in lines if l.startswith('error:') or 'Error' in l.split(':', 1)[0]]
  return (errors or lines or [''])[-1][:300]


def _write_json(path, record):
  with open(path + '.tmp', 'w') as f:
    json.dump(record, f)
  os.replace(path + '.tmp', path)


def run_command(cmd, log, env, stop, started=None):
  """Runs cmd with output to `log`; its exit status, or None when `stop` was set meanwhile.
  `started(pid)` is called once the subprocess exists."""
  process = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=ROOT, env=env)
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
        _write_json(running_path, marker)
        log.write(f'$ {env_prefix(gpu, extra_env, shared)}{shlex.join(cmd)}\n')
        log.flush()
        # The subprocess's pid too: it may outlive a runner killed with SIGKILL.
        code = run_command(cmd, log, env, stop,
                           lambda pid: _write_json(running_path, dict(marker, child_pid=pid)))
        if code is None:
          return None
        if code:
          log.flush()
          message = last_error(log_path)
          _write_json(failed_path, {'stage': stage, 'returncode': code, 'message': message})
          say(f'{run.name}: FAILED in {stage} (exit {code}): {message}')
          return False
    _write_json(os.path.join(run.run_dir, run_status.DONE), {'finished': time.time()})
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


def child_env(args):
  """What every train.py / eval.py subprocess gets on top of this environment: with
  --compile_cache, JAX's persistent compilation cache (JAX reads JAX_COMPILATION_CACHE_DIR), so
  the table's hundreds of processes compile each step shape once."""
  if args.compile_cache is None:
    return {}
  return {'JAX_COMPILATION_CACHE_DIR': os.path.abspath(args.compile_cache)}


def write_tables(out, tables_dir, say):
  """The tables of the runs in OUT (internal/experiments/tables.py); its errors are reported, not raised."""
  try:
    paths, notes = tables.make_tables(out, tables_dir)
  except errors.FreenerfError as e:
    say(f'tables not written: error: {e}')
    return
  for line in notes + [f'wrote {path}' for path in paths]:
    say(line)


def submit_to_slurm(args, runs, steps, opts):
  """--slurm: one array job of the runs neither done nor in Slurm's queue; once every run is
  done, the tables instead."""
  out = os.path.abspath(args.out)
  states = [(run.name, run_status.read_state(run.run_dir, steps[run.config])) for run in runs]
  command = slurm.task_command(sys.executable, out, args.compile_cache, args.tables_dir)
  try:
    lines, names = slurm.submit_runs(out, states, opts, command, ROOT, args.dry_run)
  except errors.SlurmError as e:
    sys.exit(f'error: {e}')
  print('\n'.join(lines))
  if not names and all(state.status == 'done' for _, state in states):
    write_tables(out, args.tables_dir or os.path.join(out, 'tables'), print)
  if not args.dry_run:
    print(status_text(runs, args.gin_bindings, 1, slurm.queue(out, print)))
  return 0


def workers(args):
  """How many runs go at a time on this machine."""
  return len(worker_gpus(args.gpus, args.runs_per_gpu))


def _raise_interrupt(signum, frame):
  raise KeyboardInterrupt


def check_inputs(args):
  """Exits with one line when the data folder (or DTU's tree or mask folder) is missing; says
  which DTU tree it found."""
  if args.data_dir is None:
    sys.exit('error: pass --data_dir, the dataset root (docs/data.md)')
  if not os.path.isdir(args.data_dir):
    sys.exit(f'error: {args.data_dir} is not a folder; pass the dataset root (check it with '
             f'python -m scripts.check_data --dataset {args.dataset} DIR)')
  if args.dataset == 'dtu':
    try:
      print(f'DTU layout: {dtu_layout.find_layout(args.data_dir).describe()}')
    except errors.DatasetError as e:
      sys.exit(f'error: {e}')
  mask_dir = mask_dir_of(args)
  if mask_dir and not os.path.isdir(mask_dir):
    sys.exit(f'error: {mask_dir}: mask folder missing; pass --mask_dir DIR, or --no_masks to '
             'evaluate without the object metrics')


def run_here(args, runs, steps):
  """Runs the runs not done on this machine (with --run_name: that one, as a Slurm task), then
  the tables; the exit status."""
  lock = threading.Lock()

  def say(text):
    with lock:
      print(text, flush=True)

  todo = []
  for run in runs:
    if args.run_name and run.name != args.run_name:
      continue
    if is_done(run, steps[run.config]):
      say(f'{run.name}: done, skipped')
    else:
      todo.append(run)
  # SIGTERM stops like Ctrl-C: the subprocesses are terminated, not left running unwatched.
  previous = signal.signal(signal.SIGTERM, _raise_interrupt)
  try:
    results = run_all(todo, args.gpus, say, child_env(args), args.runs_per_gpu)
  except KeyboardInterrupt:
    print(status_text(runs, args.gin_bindings, workers(args)))
    return 130
  finally:
    signal.signal(signal.SIGTERM, previous)
  out = os.path.abspath(args.out)
  write = functools.partial(write_tables, out, args.tables_dir or os.path.join(out, 'tables'), say)
  if not args.run_name:
    write()
  elif all(is_done(run, steps[run.config]) for run in runs):  # The last task of a Slurm table.
    slurm.exclusively(out, write)
  print(status_text(runs, args.gin_bindings, workers(args)))
  failed = [name for name, ok in results.items() if ok is False]
  if failed:
    print(f'error: {len(failed)} run(s) failed: {", ".join(failed)} (see their reproduce.log; a '
          'new start retries them)', file=sys.stderr)
    return 1
  return 0


def main(argv=None):
  args = load_plan(make_parser().parse_args(sys.argv[1:] if argv is None else argv))
  if args.gpus < 0:
    sys.exit('error: --gpus must be 0 (one run at a time) or a GPU count')
  if args.runs_per_gpu < 1 or (args.runs_per_gpu > 1 and not args.gpus):
    sys.exit('error: --runs_per_gpu K needs K >= 1 and --gpus N (the runs at a time are N x K)')
  if args.data_dir is None:
    sys.exit('error: pass --data_dir, the dataset root (docs/data.md)')
  try:
    runs = plan(args)
    opts = slurm.options(args, f'reproduce_{args.dataset}')
  except (ValueError, errors.SlurmError) as e:
    sys.exit(f'error: {e}')
  if args.status:
    queue = slurm.queue(os.path.abspath(args.out), print)
    print(status_text(runs, args.gin_bindings, slurm.running(queue) or workers(args), queue))
    return 0
  if args.run_name and args.run_name not in [run.name for run in runs]:
    sys.exit(f'error: {args.run_name} is not a run of the plan in {args.out}/{PLAN_FILE}')
  steps = max_steps_of(runs, args.gin_bindings)
  runs = [dataclasses.replace(run, max_steps=steps[run.config]) for run in runs]
  if args.dry_run and not opts:
    print(dry_run(runs, args.gpus, steps, child_env(args), args.runs_per_gpu))
    return 0
  check_inputs(args)
  if not args.run_name:  # A Slurm task runs the plan its submission saved.
    save_plan(args)
  if opts:
    return submit_to_slurm(args, runs, steps, opts)
  return run_here(args, runs, steps)


if __name__ == '__main__':
  sys.exit(main())
