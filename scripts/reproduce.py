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
import dataclasses
import os
import sys
import threading

import internal
from internal.data import data_check
from internal.data import dtu_layout
from internal.experiments import reproduce_plan as plans
from internal.experiments import reproduce_runner as runner
from internal.experiments import slurm
from internal.run import cli

ROOT = internal.PROJECT_ROOT
DATASETS = data_check.DATASETS
PLAN_FILE = plans.PLAN_FILE


def make_parser():
  parser = cli.parser('python -m scripts.reproduce', __doc__)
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


def plan(args):
  """[Run] of the flags, in table order (internal/experiments/reproduce_plan.py)."""
  return plans.plan(args.dataset, args.data_dir, args.out, args.views, args.methods, args.scenes,
                    args.mask_dir, args.no_masks, args.gin_bindings)


def load_plan(args):
  """Fills the plan fields missing on the command line from OUT/reproduce.json."""
  saved = plans.load_plan(args.out)
  if args.dataset is None:
    if saved is None:
      cli.fail(f'{args.out} has no {PLAN_FILE}; pass --dataset, --data_dir (and --views, '
               '--methods, --scenes) as for the run')
    for key in plans.PLAN_FIELDS:
      if key in plans.MACHINE_FIELDS and getattr(args, key) != plans.MACHINE_FIELDS[key]:
        continue
      setattr(args, key, saved.get(key, getattr(args, key)))
  return args


def workers(args):
  """How many runs go at a time on this machine."""
  return len(runner.worker_gpus(args.gpus, args.runs_per_gpu))


def tables_dir(args):
  return args.tables_dir or os.path.join(os.path.abspath(args.out), 'tables')


def check_inputs(args):
  """Exits with one line when the data folder (or DTU's tree or mask folder) is missing; says
  which DTU tree it found."""
  if not os.path.isdir(args.data_dir):
    cli.fail(f'{args.data_dir} is not a folder; pass the dataset root (check it with '
             f'python -m scripts.check_data --dataset {args.dataset} DIR)')
  if args.dataset == 'dtu':  # DatasetError: one line in main
    print(f'DTU layout: {dtu_layout.find_layout(args.data_dir).describe()}')
  mask_dir = plans.mask_dir_of(args.dataset, args.data_dir, args.mask_dir, args.no_masks)
  if mask_dir and not os.path.isdir(mask_dir):
    cli.fail(f'{mask_dir}: mask folder missing; pass --mask_dir DIR, or --no_masks to evaluate '
             'without the object metrics')


def run_here(args, runs, steps):
  """Runs the runs not done on this machine (with --run_name: that one, as a Slurm task), then
  the tables; the exit status."""
  lock = threading.Lock()

  def say(text):
    with lock:
      print(text, flush=True)

  try:
    failed = runner.run_table(runs, steps, os.path.abspath(args.out), tables_dir(args), say,
                              args.gpus, args.runs_per_gpu,
                              runner.compile_cache_env(args.compile_cache), args.run_name)
  except KeyboardInterrupt:
    print(plans.status_text(runs, args.gin_bindings, workers(args)))
    return 130
  print(plans.status_text(runs, args.gin_bindings, workers(args)))
  if failed:
    print(f'error: {len(failed)} run(s) failed: {", ".join(failed)} (see their reproduce.log; a '
          'new start retries them)', file=sys.stderr)
    return 1
  return 0


def reproduce(args):
  """The command on parsed flags; its exit status (typed errors go up to main)."""
  if args.gpus < 0:
    cli.fail('--gpus must be 0 (one run at a time) or a GPU count')
  if args.runs_per_gpu < 1 or (args.runs_per_gpu > 1 and not args.gpus):
    cli.fail('--runs_per_gpu K needs K >= 1 and --gpus N (the runs at a time are N x K)')
  if args.data_dir is None:
    cli.fail('pass --data_dir, the dataset root (docs/data.md)')
  runs = plan(args)
  opts = slurm.options(args, f'reproduce_{args.dataset}')
  out = os.path.abspath(args.out)
  if args.status:
    queue = slurm.queue(out, print)
    print(plans.status_text(runs, args.gin_bindings, slurm.running(queue) or workers(args), queue))
    return 0
  if args.run_name and args.run_name not in [run.name for run in runs]:
    cli.fail(f'{args.run_name} is not a run of the plan in {args.out}/{PLAN_FILE}')
  steps = plans.max_steps_of(runs, args.gin_bindings)
  runs = [dataclasses.replace(run, max_steps=steps[run.config]) for run in runs]
  if args.dry_run and not opts:
    print(runner.dry_run(runs, args.gpus, steps, runner.compile_cache_env(args.compile_cache),
                         args.runs_per_gpu))
    return 0
  check_inputs(args)
  if not args.run_name:  # A Slurm task runs the plan its submission saved.
    plans.save_plan(args.out, {k: getattr(args, k) for k in plans.PLAN_FIELDS})
  if opts:
    runner.submit_table(runs, steps, out, tables_dir(args), opts, print, args.gin_bindings,
                        args.compile_cache, args.tables_dir, args.dry_run)
    return 0
  return run_here(args, runs, steps)


@cli.main
def main(argv=None):
  args = load_plan(make_parser().parse_args(sys.argv[1:] if argv is None else argv))
  return reproduce(args)  # cli.main turns the library's typed errors into one line


if __name__ == '__main__':
  sys.exit(main())
