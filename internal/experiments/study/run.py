"""Trains and scores the study's grid (internal/experiments/study/plan.py) resumably; writes points.

Every run trains for the same training time (Scale.budget_seconds) with its schedules on the
clock (Config.schedule_clock = 'seconds'): the learning rate, frequency mask and anneals follow
the training time, so every run ends exactly at the budget with every schedule finished,
however fast its steps turn out. The schedules' length in steps (max_steps, which the warm-up
and anneal lengths are measured against) comes from a short pilot run of its speed class
(seconds per step after compilation). A finished run
(OUT/runs/NAME/rows.json) is never trained again and an interrupted one resumes from its last
timed evaluation (training keeps its clock in train_clock.json); nothing a run wrote is deleted.

OUT holds data/ (the generated scenes), runs/, pilots.json (seconds per step of each speed class),
progress.json and points.csv (one row per timed evaluation of every finished run of the grid).
"""
import csv
import dataclasses
import json
import os
import platform
import shutil
import time

import jax
import numpy as np
import tqdm

from internal.data.synthetic import scenes
from internal.data.synthetic import writers
from internal.experiments import run_status
from internal.experiments.study import plan
from internal.run import logging_utils
from internal.run import training

PILOT_INTERVAL = 5  # Steps per timed interval of a pilot run.
COLUMNS = ('run', 'seed', 'parts', 'scene_kind', 'num_views', 'method', 'num_samples',
           'batch_size', 'net_width', 'matmul_dtype', 'reg_end_ratio', 'mask_mode', 'fixed_ratio',
           'occ_reg_mult', 'occ_reg_range', 'density_noise_scope', 'tv_resolution_scaled',
           'tv_anneal_fraction', 'budget_seconds', 'max_steps', 'checkpoint', 'final', 'train_seconds', 'step',
           'compile_seconds', 'ms_per_step', 'psnr', 'ssim', 'lpips', 'object_psnr',
           'object_ssim', 'depth_mae', 'object_depth_median_rel', 'near_weight',
           'floater_fraction', 'render_seconds_per_image')
# Metrics a timed evaluation may lack (LPIPS off, no masks, no true depth): empty cells.
OPTIONAL_METRICS = ('lpips', 'object_psnr', 'object_ssim', 'depth_mae', 'object_depth_median_rel',
                    'near_weight', 'floater_fraction')


def read_json(path, default):
  """The parsed JSON file, or `default` when it does not exist."""
  if not os.path.isfile(path):
    return default
  with open(path) as f:
    return json.load(f)


def write_scenes(data_root, scale):
  """Generates the scene of every kind once (skipped when present); {kind: folder}."""
  folders = {kind: os.path.join(data_root, kind) for kind in plan.SCENE_KINDS}
  for kind, scene_name in plan.SCENE_KINDS.items():
    done = os.path.join(folders[kind], '.complete')
    if os.path.isfile(done):
      continue
    shutil.rmtree(folders[kind], ignore_errors=True)  # A scene whose writing was interrupted.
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


def pilot_seconds_per_step(run, scale, folders, out, cache):
  """Seconds per step (after compilation) of `run`'s speed class, from a pilot run in the scratch
  folder OUT/pilot; cached in `cache` and OUT/pilots.json."""
  key = json.dumps(plan.speed_key(run))
  if key in cache:
    return cache[key]
  run_dir = os.path.join(out, 'pilot')
  shutil.rmtree(run_dir, ignore_errors=True)
  config = plan.run_config(run, scale, folders, run_dir, scale.pilot_steps, [
      f'Config.print_every = {PILOT_INTERVAL}',
      'Config.compute_lpips = False',
      'Config.max_train_seconds = 1e9'])  # A budget makes every step sync, as in the real run.
  training.train(config)
  logged = logging_utils.read_scalars(os.path.join(run_dir, 'train'), 'train/seconds_per_step')
  shutil.rmtree(run_dir, ignore_errors=True)
  # The median interval after the first (which compiles) resists a stall of the machine.
  cache[key] = float(np.median([logged[step] for step in sorted(logged)[1:]]))
  run_status.write_json(os.path.join(out, 'pilots.json'), cache)
  return cache[key]


def _settings_cells(run):
  """The points columns of a run's settings (FreeNeRF-only ones empty or 'none' for others)."""
  k = run.knobs
  freenerf = k.method == 'freenerf'
  return {
      'run': run.name, 'seed': k.seed, 'parts': ';'.join(run.parts), 'scene_kind': run.kind,
      'num_views': run.views, 'method': k.method, 'num_samples': k.num_samples,
      'batch_size': k.batch_size, 'net_width': k.net_width, 'matmul_dtype': k.matmul_dtype,
      'reg_end_ratio': k.reg_end_ratio if freenerf else '',
      'mask_mode': k.mask_mode if freenerf else 'none',
      'fixed_ratio': k.fixed_ratio if freenerf and k.mask_mode == 'fixed' else '',
      'occ_reg_mult': k.occ_reg_mult if freenerf else 0.0,
      'occ_reg_range': k.occ_reg_range if freenerf and k.occ_reg_range is not None else '',
      'density_noise_scope': k.density_noise_scope or '',
      'tv_resolution_scaled': k.tv_resolution_scaled if k.method == 'regnerf' else '',
      'tv_anneal_fraction': k.tv_anneal_fraction if k.tv_anneal_fraction is not None else ''}


def run_rows(run, scale, run_dir, max_steps):
  """One row per timed evaluation of a finished run (from its eval_step_*/metrics.json);
  `max_steps` is the length of its schedules in steps (they follow the clock)."""
  evals = []
  for name in os.listdir(run_dir):
    if name.startswith('eval_step_'):
      with open(os.path.join(run_dir, name, 'metrics.json')) as f:
        evals.append(json.load(f)['mean'])
  evals.sort(key=lambda m: m['step'])
  rows = []
  for index, m in enumerate(evals):
    steps_timed = max(m['step'] - 1, 1)  # The first step compiles; its time is compile_seconds.
    rows.append(dict(
        _settings_cells(run), budget_seconds=scale.budget_seconds, max_steps=max_steps,
        checkpoint=index, final=int(index == len(evals) - 1), train_seconds=m['train_seconds'],
        step=m['step'], compile_seconds=m['compile_seconds'],
        ms_per_step=1000 * m['train_seconds'] / steps_timed, psnr=m['psnr'], ssim=m['ssim'],
        render_seconds_per_image=m['render_seconds'],
        **{key: m.get(key, '') for key in OPTIONAL_METRICS}))
  return rows


def _rows_path(out, run):
  return os.path.join(out, 'runs', run.name, 'rows.json')


def train_run(run, scale, folders, out, pilots):
  """Trains and scores one run unless it has finished (resuming it if interrupted); its rows."""
  done = _rows_path(out, run)
  if os.path.isfile(done):
    return read_json(done, [])
  run_dir = os.path.dirname(done)
  rate = pilot_seconds_per_step(run, scale, folders, out, pilots)
  max_steps = max(2, int(scale.budget_seconds / rate))
  evals = tuple(round(f * scale.budget_seconds, 3) for f in scale.eval_fractions)
  config = plan.run_config(run, scale, folders, run_dir, max_steps, [
      f'Config.max_train_seconds = {scale.budget_seconds}',
      "Config.schedule_clock = 'seconds'",
      f'Config.eval_at_train_seconds = {evals}'])
  training.train(config)
  rows = run_rows(run, scale, run_dir, max_steps)
  run_status.write_json(done, rows)
  return rows


def finished_rows(grid, out):
  """The rows of every finished run of `grid`, in grid order; their parts are the grid's (a run
  may have joined a part after it finished)."""
  rows = []
  for run in grid:
    for row in read_json(_rows_path(out, run), []):
      rows.append(dict(row, parts=';'.join(run.parts)))
  return rows


def write_points(rows, path):
  """points.csv: COLUMNS, one row per timed evaluation (missing cells empty)."""
  with open(path, 'w', newline='') as f:
    writer = csv.DictWriter(f, COLUMNS)
    writer.writeheader()
    writer.writerows(rows)


def machine():
  """The machine line of the progress record: CPU, cores, accelerator platform, JAX version."""
  cpu = platform.processor() or platform.machine()
  try:
    with open('/proc/cpuinfo') as f:
      cpu = next(line.split(':', 1)[1].strip() for line in f if line.startswith('model name'))
  except (OSError, StopIteration):
    pass
  return f'{cpu}, {os.cpu_count()} cores, {jax.devices()[0].platform}, JAX {jax.__version__}'


def study(out, tier='default', report_dir=None, only=None, scale_and_grid=None):
  """Runs (or resumes) the grid's runs of the parts `only` (default: all); writes OUT/points.csv
  from every finished run of the grid, and the report into report_dir when given.

  `scale_and_grid` replaces the tier's (Scale, [Run]) (the GPU tier's shorter grid); the tier
  still picks the report.

  Returns:
    the rows of points.csv (dicts of COLUMNS).
  """
  scale, grid = scale_and_grid or plan.scale_and_grid(tier)
  todo = [run for run in grid if not only or set(run.parts) & set(only)]
  os.makedirs(out, exist_ok=True)
  folders = write_scenes(os.path.join(out, 'data'), scale)
  pilots = read_json(os.path.join(out, 'pilots.json'), {})
  progress_path = os.path.join(out, 'progress.json')
  began = time.time()
  previous = read_json(progress_path, {}).get('elapsed_seconds', 0.0)
  def progress(done, last, current):
    run_status.write_json(progress_path, {
        'runs_done': done, 'runs_total': len(todo), 'last_run': last, 'current_run': current,
        'elapsed_seconds': previous + time.time() - began,
        'invocation_seconds': time.time() - began, 'machine': machine(),
        'scale': dataclasses.asdict(scale), 'tier': tier})

  with tqdm.tqdm(total=len(todo), desc='study', unit='run', dynamic_ncols=True) as bar:
    last = None
    for index, run in enumerate(todo):
      bar.set_postfix_str(run.name)
      progress(index, last, run.name)
      train_run(run, scale, folders, out, pilots)
      bar.update(1)
      last = run.name
      progress(index + 1, last, None)
  rows = finished_rows(grid, out)
  points = os.path.join(out, 'points.csv')
  write_points(rows, points)
  if report_dir:  # matplotlib only when a report is asked for
    if tier == 'long':
      from internal.experiments.study import report_long
      report_long.write_report(points, report_dir)
    else:
      from internal.experiments.study import report_text
      report_text.write_report(points, report_dir)
  return rows


def progress_text(out):
  """One line on how far the study in `out` is (runs done, time so far, time to go)."""
  progress = read_json(os.path.join(out, 'progress.json'), None)
  if progress is None:
    return f'{out}: no study has started there.'
  done, total, elapsed = progress['runs_done'], progress['runs_total'], progress['elapsed_seconds']
  now = f", now training {progress['current_run']}" if progress.get('current_run') else ''
  line = f'{out}: {done}/{total} runs done'
  if progress.get('last_run'):
    line += f" (last: {progress['last_run']})"
  line += f'{now}, {elapsed / 60:.1f} min so far'
  if done and done < total:  # From this invocation's runs: earlier ones may be of other parts.
    spent = progress.get('invocation_seconds', elapsed)
    line += f', about {spent / done * (total - done) / 60:.0f} min to go'
  return line + '.'
