"""What accuracy costs in time: trains a grid of settings on generated few-shot scenes, scores the
test views at fixed training times, and writes points.csv, PNG plots and a Markdown report.

    python -m scripts.study [--out runs/study] [--quick] [--background] [--status]

Resumable: a finished run is skipped, an interrupted one resumes from its last timed evaluation
(train.py keeps the training clock in train_clock.json). `--background` detaches the study and
logs to OUT/study.log; `--status` prints how far it is. Every run trains for the same training
time (Scale.budget_seconds): its max_steps comes from a short pilot run of its speed class
(seconds per step after compilation, STEP_MARGIN below the budget), so its schedules (learning
rate, frequency mask, ...) end near the budget, and Config.max_train_seconds stops it at the
budget if it runs much slower. Run it alone on the machine: the time axis is wall time.
"""
import argparse
import csv
import dataclasses
import json
import os
import platform
import shutil
import subprocess
import sys
import time
from typing import Optional, Tuple

import jax
import numpy as np
import tqdm

from internal import configs
from internal import logging_utils
from internal import training
from internal.synthetic import scenes
from internal.synthetic import writers

# The scene of each kind and how the study writes it: object on white (Blender layout), object
# on a table (DTU layout, scan 8), forward-facing (LLFF layout, NDC).
SCENE_KINDS = {'blender': 'spheres', 'dtu': 'table', 'llff': 'forward'}
VIEW_COUNTS = (3, 6, 9)
# L_occ's M scaled from the paper's (DTU 10, LLFF / Blender 20 of 128 samples) to 32 samples.
OCC_RANGE_SCALED = {'blender': 5, 'dtu': 3, 'llff': 5}
DTU_TEST_IDS = (1, 15, 29, 45)  # Four of the pixelNeRF split's DTU test views, spread out.


@dataclasses.dataclass(frozen=True)
class Knobs:
  """The settings a run varies; the defaults are the base run of every comparison."""
  method: str = 'freenerf'  # 'freenerf', 'mipnerf' or 'regnerf'.
  num_samples: int = 32  # Samples per level.
  batch_size: int = 256  # Rays per step.
  net_width: int = 64  # MLP width (condition layer: half).
  matmul_dtype: str = 'float32'  # MLP matrix-product operands: 'float32' or 'bfloat16'.
  reg_end_ratio: float = 0.9  # FreeNeRF T_reg as a fraction of training.
  mask_mode: str = 'paper'  # FreeNeRF mask: 'paper', 'release_jax' or 'fixed'.
  fixed_ratio: Optional[float] = None  # Visible fraction of mask mode 'fixed'.
  occ_reg_mult: float = 0.01  # FreeNeRF L_occ weight (0: off).
  occ_reg_range: Optional[int] = None  # L_occ's M; None: the paper config's (10 DTU, 20 others,
  #   chosen for 128 samples: at 32 samples it spans 4x the share of each ray).
  seed: int = 0


@dataclasses.dataclass(frozen=True)
class Run:
  name: str
  kind: str  # A SCENE_KINDS key.
  views: int
  knobs: Knobs
  parts: Tuple[str, ...]  # The study parts (comparisons) this run belongs to.


@dataclasses.dataclass(frozen=True)
class Scale:
  """How big the study is: scene size, training time per run, evaluation times."""
  res: int = 48  # Image width of the generated scenes (DTU/LLFF height: 3/4 of it).
  budget_seconds: float = 50.0  # Training time of every run (compilation and scoring excluded).
  eval_fractions: Tuple[float, ...] = (0.25, 0.5, 1.0)  # Scored at these budget fractions.
  pilot_steps: int = 30  # Steps of a speed class's pilot run.
  num_test_views: int = 4  # Blender and DTU test views (LLFF: every 8th of 24).
  blender_train_frames: int = 100
  mlp_depth: int = 4
  compute_lpips: bool = True


# Its first evaluation at a quarter of the budget: at 4 ms a step the pilot's rate is noisy and
# runs planned from it end after 0.6-1.0 of the 1.5 s, which must not come before that evaluation.
QUICK_SCALE = Scale(res=32, budget_seconds=1.5, eval_fractions=(0.25, 1.0), pilot_steps=10,
                    num_test_views=2, blender_train_frames=100, mlp_depth=1, compute_lpips=False)
# Quick mode: the default scale's knob values would make tiny runs slow; these keep it tiny.
QUICK_BASE = Knobs(num_samples=4, batch_size=64, net_width=8)


def _label(knobs, base):
  """A short name of what a run changes from `base`."""
  changed = [f'{f.name}={getattr(knobs, f.name)}' for f in dataclasses.fields(Knobs)
             if getattr(knobs, f.name) != getattr(base, f.name)]
  return '_'.join(changed).replace('.', 'p') or 'base'


def default_grid(base=Knobs()):
  """The study's runs, cheapest comparisons first so a partial study is already useful.

  - views: mip-NeRF vs FreeNeRF on every kind at 3 / 6 / 9 views (paper claim 2).
  - samples / batch / width / precision: one knob at a time from the base run, 3 views.
  - reg_length: T_reg 10 ... 90 % (claim 3); fixed_ratio: fixed visible fraction (claim 1);
    occ: L_occ off (claim 4); mask_order: release_jax (claim 5); regnerf; seeds (noise).
  """
  runs = {}

  def add(part, kind, views, **changes):
    knobs = dataclasses.replace(base, **changes)
    name = f'{kind}_{views}v_{_label(knobs, base)}'
    if knobs.method == 'freenerf' and name.endswith('_base'):
      name = f'{kind}_{views}v_freenerf'
    previous = runs.get(name)
    parts = (previous.parts if previous else ()) + (part,)
    runs[name] = Run(name, kind, views, knobs, parts)

  kinds = tuple(SCENE_KINDS)
  for views in VIEW_COUNTS:
    for kind in kinds:
      add('views', kind, views)
      add('views', kind, views, method='mipnerf')
  for kind in kinds:
    for part, field, values in (('samples', 'num_samples', (32, 64, 128)),
                                ('batch', 'batch_size', (128, 256, 512)),
                                ('width', 'net_width', (32, 64, 128)),
                                ('precision', 'matmul_dtype', ('float32', 'bfloat16')),
                                ('occ', 'occ_reg_mult', (base.occ_reg_mult, 0.0)),
                                ('mask_order', 'mask_mode', ('paper', 'release_jax'))):
      for value in values:
        add(part, kind, 3, **{field: value})
    add('regnerf', kind, 3, method='regnerf')
  for ratio in (0.1, 0.3, 0.5, 0.7, 0.9):
    add('reg_length', 'dtu', 3, reg_end_ratio=ratio)
  for ratio in (0.1, 0.25, 0.5, 0.75, 1.0):
    add('fixed_ratio', 'dtu', 3, mask_mode='fixed', fixed_ratio=ratio)
  for kind in kinds:  # M scaled to the share of the ray it has at 128 samples (added later).
    add('occ_range', kind, 3, occ_reg_range=OCC_RANGE_SCALED[kind])
  for kind in kinds:
    for method in ('freenerf', 'mipnerf'):
      add('seeds', kind, 3, method=method)
      add('seeds', kind, 3, method=method, seed=1)
  return list(runs.values())


def quick_grid():
  """Three tiny runs (one per scene kind) plus a knob and a method: the driver's smoke test."""
  base = QUICK_BASE
  return [Run('blender_3v_freenerf', 'blender', 3, base, ('views', 'samples')),
          Run('dtu_3v_mipnerf', 'dtu', 3, dataclasses.replace(base, method='mipnerf'), ('views',)),
          Run('llff_3v_freenerf', 'llff', 3, base, ('views',)),
          Run('blender_3v_num_samples=8', 'blender', 3,
              dataclasses.replace(base, num_samples=8), ('samples',))]


def write_scenes(data_root, scale):
  """Generates the scene of every kind once (skipped when present); {kind: folder}."""
  folders = {kind: os.path.join(data_root, kind) for kind in SCENE_KINDS}
  for kind, scene_name in SCENE_KINDS.items():
    done = os.path.join(folders[kind], '.complete')
    if os.path.isfile(done):
      continue
    shutil.rmtree(folders[kind], ignore_errors=True)
    scene = scenes.get_scene(scene_name)
    if kind == 'blender':
      writers.write_scene(scene, folders[kind], scale.res, fmt='blender',
                          num_train=scale.blender_train_frames, num_val=1,
                          num_test=scale.num_test_views)
    elif kind == 'dtu':
      writers.write_scene(scene, folders[kind], scale.res, fmt='dtu', scan=8)
    else:
      writers.write_scene(scene, folders[kind], scale.res, fmt='llff', factors=(1,))
    open(done, 'w').close()
  return folders


def config_files(run):
  """The project's gin files of a run: the paper configs of its kind, views and method."""
  method = run.knobs.method
  if run.kind == 'blender':
    names = ['blender.gin', {'freenerf': 'freenerf.gin', 'mipnerf': 'mipnerf.gin',
                             'regnerf': 'regnerf.gin'}[method]]
  else:
    names = [f'{run.kind}_{run.views}_{method}.gin']
  return [os.path.join(configs.CONFIG_DIR, name) for name in names + ['corrected.gin']]


def run_bindings(run, scale, data_folder, run_dir):
  """The bindings of a run at the study's scale (applied after its gin files)."""
  k = run.knobs
  bindings = [
      'Config.factor = 1', f'Config.batch_size = {k.batch_size}', 'Config.lr_delay_steps = 50',
      'Config.render_chunk_size = 2048', 'Config.visualize_every = 0', 'Config.print_every = 25',
      'Config.checkpoint_every = 1000000', 'Config.max_checkpoints = 1',
      f'Config.compute_lpips = {scale.compute_lpips}',
      f'Config.seed = {k.seed}', f"Config.checkpoint_dir = '{run_dir}'",
      f'MipNerfModel.num_samples = {k.num_samples}', f'MLP.net_depth = {scale.mlp_depth}',
      f'MLP.net_width = {k.net_width}', f'MLP.skip_layer = {max(scale.mlp_depth // 2, 1)}',
      f'MLP.net_width_condition = {max(k.net_width // 2, 1)}',
      f"MLP.matmul_dtype = '{k.matmul_dtype}'",
      # RegNeRF at this scale (as scripts/compare_baselines.py): 8 patches of 8 x 8 rays, its
      # anneals shortened with the warm-up.
      'Config.patch_batch_size = 8', 'Config.depth_tv_anneal_steps = 50',
      'Config.anneal_near_far_steps = 25', 'Config.random_pose_pool_size = 2000']
  if run.kind == 'blender':
    bindings += [f"Config.data_dir = '{data_folder}'", f'Config.num_train_views = {run.views}',
                 f'Config.num_test_views = {scale.num_test_views}', 'Config.occ_reg_range = 20']
  elif run.kind == 'dtu':
    bindings += [f"Config.data_dir = '{data_folder}/Rectified'", 'Config.dtu_scan = 8',
                 f'Config.test_ids = {DTU_TEST_IDS[:scale.num_test_views]}']
  else:
    bindings += [f"Config.data_dir = '{data_folder}'"]
  if k.method == 'freenerf':
    bindings += [f'Config.freq_reg_end_ratio = {k.reg_end_ratio}',
                 f"Config.freq_reg_mode = '{k.mask_mode}'", f'Config.occ_reg_mult = {k.occ_reg_mult}']
    if k.mask_mode == 'fixed':
      bindings += [f'Config.freq_reg_fixed_ratio = {k.fixed_ratio}']
    if k.occ_reg_range is not None:
      bindings += [f'Config.occ_reg_range = {k.occ_reg_range}']
  return bindings


def speed_key(run):
  """Runs with the same key train at the same speed: regularizer weights do not matter, RegNeRF's
  patches do, and so does the scene kind (measured: the same model steps in ~75 ms on the
  Blender-like scene and ~95 ms on the DTU-like one, as resampling follows the scene)."""
  k = run.knobs
  return (run.kind, k.method == 'regnerf', k.num_samples, k.batch_size, k.net_width,
          k.matmul_dtype)


def run_config(run, scale, folders, run_dir, extra=()):
  return configs.load_config(config_files(run),
                             run_bindings(run, scale, folders[run.kind], run_dir) + list(extra))


PILOT_INTERVAL = 5  # Steps per timed interval of a pilot run.
# Planned steps = budget / pilot rate x this: a run a little slower than its pilot still ends its
# schedules (at a slightly shorter training time) rather than being cut off before they end.
STEP_MARGIN = 0.95


def pilot_seconds_per_step(run, scale, folders, out, cache):
  """Seconds per step (after compilation) of `run`'s speed class, from a pilot run; cached in
  OUT/pilots.json."""
  key = json.dumps(speed_key(run))
  if key in cache:
    return cache[key]
  run_dir = os.path.join(out, 'pilot')
  shutil.rmtree(run_dir, ignore_errors=True)
  steps = scale.pilot_steps
  config = run_config(run, scale, folders, run_dir, [
      f'Config.max_steps = {steps}', f'Config.print_every = {PILOT_INTERVAL}',
      'Config.compute_lpips = False',
      'Config.max_train_seconds = 1e9'])  # A budget makes every step sync, as in the real run.
  training.train(config)
  logged = logging_utils.read_scalars(os.path.join(run_dir, 'train'), 'train/seconds_per_step')
  shutil.rmtree(run_dir, ignore_errors=True)
  # The median interval after the first (which compiles) resists a stall of the machine.
  cache[key] = float(np.median([logged[step] for step in sorted(logged)[1:]]))
  _write_json(os.path.join(out, 'pilots.json'), cache)
  return cache[key]


def _write_json(path, data):
  tmp = path + '.tmp'
  with open(tmp, 'w') as f:
    json.dump(data, f, indent=1)
  os.replace(tmp, path)


def _read_json(path, default):
  if not os.path.isfile(path):
    return default
  with open(path) as f:
    return json.load(f)


COLUMNS = ('run', 'seed', 'parts', 'scene_kind', 'num_views', 'method', 'num_samples',
           'batch_size', 'net_width', 'matmul_dtype', 'reg_end_ratio', 'mask_mode', 'fixed_ratio',
           'occ_reg_mult', 'occ_reg_range', 'budget_seconds', 'max_steps', 'checkpoint', 'final', 'train_seconds', 'step',
           'compile_seconds', 'ms_per_step', 'psnr', 'ssim', 'lpips', 'depth_mae', 'near_weight',
           'floater_fraction', 'render_seconds_per_image')


def run_rows(run, scale, run_dir, max_steps):
  """One row per timed evaluation of a finished run (from its eval_step_*/metrics.json); the
  planned `max_steps` tells whether its schedules ended (final step == max_steps)."""
  k = run.knobs
  freenerf = k.method == 'freenerf'
  evals = []
  for name in os.listdir(run_dir):
    if name.startswith('eval_step_'):
      with open(os.path.join(run_dir, name, 'metrics.json')) as f:
        evals.append(json.load(f)['mean'])
  evals.sort(key=lambda m: m['step'])
  rows = []
  for index, m in enumerate(evals):
    steps_timed = max(m['step'] - 1, 1)  # The first step compiles; its time is compile_seconds.
    rows.append({
        'run': run.name, 'seed': k.seed, 'parts': ';'.join(run.parts), 'scene_kind': run.kind,
        'num_views': run.views, 'method': k.method, 'num_samples': k.num_samples,
        'batch_size': k.batch_size, 'net_width': k.net_width, 'matmul_dtype': k.matmul_dtype,
        'reg_end_ratio': k.reg_end_ratio if freenerf else '',
        'mask_mode': k.mask_mode if freenerf else 'none',
        'fixed_ratio': k.fixed_ratio if freenerf and k.mask_mode == 'fixed' else '',
        'occ_reg_mult': k.occ_reg_mult if freenerf else 0.0,
        'occ_reg_range': k.occ_reg_range if freenerf and k.occ_reg_range is not None else '',
        'budget_seconds': scale.budget_seconds, 'max_steps': max_steps, 'checkpoint': index,
        'final': int(index == len(evals) - 1), 'train_seconds': m['train_seconds'],
        'step': m['step'], 'compile_seconds': m['compile_seconds'],
        'ms_per_step': 1000 * m['train_seconds'] / steps_timed, 'psnr': m['psnr'],
        'ssim': m['ssim'], 'lpips': m.get('lpips', ''), 'depth_mae': m.get('depth_mae', ''),
        'near_weight': m.get('near_weight', ''), 'floater_fraction': m.get('floater_fraction', ''),
        'render_seconds_per_image': m['render_seconds']})
  return rows


def train_run(run, scale, folders, out, pilots):
  """Trains and scores one run (resuming it if interrupted); returns its rows."""
  run_dir = os.path.join(out, 'runs', run.name)
  done = os.path.join(run_dir, 'rows.json')
  if os.path.isfile(done):
    return _read_json(done, [])
  rate = pilot_seconds_per_step(run, scale, folders, out, pilots)
  max_steps = max(2, int(STEP_MARGIN * scale.budget_seconds / rate))
  evals = tuple(round(f * scale.budget_seconds, 3) for f in scale.eval_fractions)
  config = run_config(run, scale, folders, run_dir, [
      f'Config.max_steps = {max_steps}', f'Config.max_train_seconds = {scale.budget_seconds}',
      f'Config.eval_at_train_seconds = {evals}'])
  training.train(config)
  rows = run_rows(run, scale, run_dir, max_steps)
  _write_json(done, rows)
  return rows


def write_points(rows, path):
  with open(path, 'w', newline='') as f:
    writer = csv.DictWriter(f, COLUMNS)
    writer.writeheader()
    writer.writerows(rows)


def machine():
  """The machine line of the report."""
  cpu = platform.processor() or platform.machine()
  try:
    with open('/proc/cpuinfo') as f:
      cpu = next(line.split(':', 1)[1].strip() for line in f if line.startswith('model name'))
  except (OSError, StopIteration):
    pass
  return (f'{cpu}, {os.cpu_count()} cores, {jax.devices()[0].platform}, JAX {jax.__version__}')


def study(out, quick=False, report_dir=None, only=None):
  """Runs (or resumes) the grid; writes OUT/points.csv and the report; returns the rows."""
  scale, grid = (QUICK_SCALE, quick_grid()) if quick else (Scale(), default_grid())
  if only:
    grid = [run for run in grid if set(run.parts) & set(only)]
  os.makedirs(out, exist_ok=True)
  folders = write_scenes(os.path.join(out, 'data'), scale)
  pilots = _read_json(os.path.join(out, 'pilots.json'), {})
  progress_path = os.path.join(out, 'progress.json')
  began = time.time()
  previous = _read_json(progress_path, {}).get('elapsed_seconds', 0.0)
  rows = []
  with tqdm.tqdm(total=len(grid), desc='study', unit='run', dynamic_ncols=True) as bar:
    for index, run in enumerate(grid):
      bar.set_postfix_str(run.name)
      rows += train_run(run, scale, folders, out, pilots)
      bar.update(1)
      _write_json(progress_path, {
          'runs_done': index + 1, 'runs_total': len(grid), 'last_run': run.name,
          'elapsed_seconds': previous + time.time() - began, 'machine': machine(),
          'scale': dataclasses.asdict(scale), 'quick': quick})
  write_points(rows, os.path.join(out, 'points.csv'))
  if report_dir:
    from scripts import study_report  # matplotlib only when a report is asked for
    study_report.write_report(os.path.join(out, 'points.csv'), report_dir)
  return rows


def print_status(out):
  progress = _read_json(os.path.join(out, 'progress.json'), None)
  if progress is None:
    print(f'{out}: no study has started there.')
    return
  done, total, elapsed = progress['runs_done'], progress['runs_total'], progress['elapsed_seconds']
  eta = elapsed / done * (total - done)
  print(f"{out}: {done}/{total} runs done (last: {progress['last_run']}), "
        f'{elapsed / 60:.1f} min so far, about {eta / 60:.0f} min to go.')


def main(argv=None):
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument('--out', default='runs/study', help='runs, scenes and points.csv')
  parser.add_argument('--report_dir', default=None,
                      help='plots and results.md (default: OUT/report)')
  parser.add_argument('--quick', action='store_true', help='a tiny grid on tiny scenes')
  parser.add_argument('--only', nargs='+', default=None, help='only runs of these study parts')
  parser.add_argument('--background', action='store_true', help='detach; log to OUT/study.log')
  parser.add_argument('--status', action='store_true', help='print progress and exit')
  args = parser.parse_args(argv)
  if args.status:
    return print_status(args.out)
  if args.background:
    os.makedirs(args.out, exist_ok=True)
    log = os.path.join(args.out, 'study.log')
    command = [sys.executable, '-m', 'scripts.study'] + [
        a for a in (argv if argv is not None else sys.argv[1:]) if a != '--background']
    with open(log, 'a') as f:
      process = subprocess.Popen(command, stdout=f, stderr=subprocess.STDOUT,
                                 start_new_session=True)
    print(f'Study running in the background (pid {process.pid}); log: {log}; progress: '
          f'python -m scripts.study --out {args.out} --status')
    return None
  study(args.out, args.quick, args.report_dir or os.path.join(args.out, 'report'), args.only)
  return None


if __name__ == '__main__':
  main()
