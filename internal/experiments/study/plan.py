"""What the accuracy-vs-time study runs: the settings a run varies (`Knobs`), the study's size
(`Scale`), the grid of runs and the project gin files and bindings of each run.

Every run trains on a generated scene of its kind (SCENE_KINDS) with the paper config of its kind,
views and method, plus the CPU-scale bindings of `run_bindings`: 2 levels of 32 samples, an MLP of
Scale.mlp_depth x Knobs.net_width, 256 rays per step, a 50-step learning-rate warm-up, RegNeRF's
8 patches of 8 x 8 rays with its anneals shortened with the warm-up.
"""
import dataclasses
import os
from typing import Optional, Tuple

from internal.config import configs

# The scene of each kind and how the study writes it: object on white (Blender layout), object
# on a table (DTU layout, scan 8), forward-facing (LLFF layout, NDC).
SCENE_KINDS = {'blender': 'spheres', 'dtu': 'table', 'llff': 'forward'}
VIEW_COUNTS = (3, 6, 9)
# L_occ's M scaled from the paper's (DTU 10, LLFF / Blender 20 of 128 samples) to 32 samples.
OCC_RANGE_SCALED = {'blender': 5, 'dtu': 3, 'llff': 5}
DTU_TEST_IDS = (1, 15, 29, 45)  # Four of the pixelNeRF split's DTU test views, spread out.
BASELINE_METHODS = ('mipnerf', 'regnerf', 'freenerf')  # Part 'baselines', on the DTU-like scene.
# The study's parts (comparisons), as default_grid names them.
PARTS = ('views', 'samples', 'batch', 'width', 'precision', 'occ', 'mask_order', 'regnerf',
         'regnerf_tv', 'reg_length', 'fixed_ratio', 'occ_range', 'seeds', 'baselines', 'long',
         'long_noise', 'long_occ_range', 'long_knobs', 'long_regnerf_anneal', 'long_fixed_ratio',
         'long_knobs_scaled_m')
TIERS = ('quick', 'default', 'long')
# The width the paper trains each kind at (DTU 1600 / 4, LLFF 4032 / 8, Blender 800 / 2): RegNeRF's
# depth smoothness weights were tuned for its pixel spacing.
PAPER_WIDTH = {'blender': 400, 'dtu': 400, 'llff': 504}
# The schedule lengths a run stretches with its steps (warm-up, RegNeRF's anneals).
SCHEDULE_LENGTHS = ('lr_delay_steps', 'depth_tv_anneal_steps', 'anneal_near_far_steps')
# Their fixed CPU-scale values (RegNeRF's anneals shortened with a 50-step warm-up).
CPU_SCHEDULE_LENGTHS = (50, 50, 25)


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
  density_noise_scope: Optional[str] = None  # None: corrected.gin's 'sample'; 'level': the
  #   release's one draw per level and step (MipNerfModel.density_noise_scope).
  tv_resolution_scaled: bool = True  # RegNeRF: depth smoothness weights times
  #   (width / PAPER_WIDTH)^2, so they weigh the same geometry as at the paper's resolution.
  tv_anneal_fraction: Optional[float] = None  # RegNeRF: the depth smoothness anneal over this
  #   fraction of the run's steps; None: the scale's schedule lengths (SCHEDULE_LENGTHS).
  seed: int = 0


BASE_VIEWS = VIEW_COUNTS[0]  # The view count of the base run and of the one-knob comparisons.


@dataclasses.dataclass(frozen=True)
class Run:
  """One run of the grid: its name (also its folder under OUT/runs), scene kind, views, knobs."""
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
  eval_factor: int = 1  # Test views scored at 1 / eval_factor of the training resolution.
  # SCHEDULE_LENGTHS: None, CPU_SCHEDULE_LENGTHS; a number N, the paper config's lengths as the
  # same fractions of the run's steps as of N steps (N = 1500: the release run at 1500 steps).
  schedule_reference_steps: Optional[int] = None


# Its first evaluation at a quarter of the budget: at 4 ms a step the pilot's rate is noisy and
# runs planned from it end after 0.6-1.0 of the 1.5 s, which must not come before that evaluation.
QUICK_SCALE = Scale(res=32, budget_seconds=1.5, eval_fractions=(0.25, 1.0), pilot_steps=10,
                    num_test_views=2, blender_train_frames=100, mlp_depth=1, compute_lpips=False)
# Quick mode: the default scale's knob values would make tiny runs slow; these keep it tiny.
QUICK_BASE = Knobs(num_samples=4, batch_size=64, net_width=8)
# The long tier: the scale where few-shot training fails (the release's mip-NeRF collapses on the
# DTU-like scene at 200 x 150; 208 x 156 here, a multiple of the DTU layout's factor 4): 8 x 128
# MLP, 48 samples per level, 512 rays per step, the paper's schedule shapes, scored at 6 times on
# half-resolution test views (4 views, 104 x 78 on DTU).
LONG_SCALE = Scale(res=208, budget_seconds=960.0, eval_fractions=tuple(i / 6 for i in range(1, 7)),
                   pilot_steps=15, num_test_views=4, blender_train_frames=100, mlp_depth=8,
                   compute_lpips=False, eval_factor=2, schedule_reference_steps=1500)
LONG_BASE = Knobs(num_samples=48, batch_size=512, net_width=128)
# L_occ's M of the DTU config (10 of 128 samples) scaled to the long tier's 48 samples.
LONG_OCC_RANGE_SCALED = 4
# The paper configs' depth smoothness anneal as a share of their 3-view runs: 512 steps of
# 43945 (DTU), 69768 (LLFF) and 200000 (Blender). The long tier's RegNeRF takes it: over a
# 1500-step run's 512 steps (34 %) its depth smoothness buries the DTU-like scene under an
# opaque sheet (part long_regnerf_anneal; docs/accuracy_vs_time.md).
PAPER_TV_ANNEAL_FRACTION = {'dtu': 0.0117, 'llff': 0.0073, 'blender': 0.0026}
# What one knob of FreeNeRF buys at the long tier in the same 16 min: bfloat16 matrix products,
# twice the width, twice the samples (each against FreeNeRF at LONG_BASE with the same seed), at
# the seeds of the main comparison so a gain is set against FreeNeRF's own seed spread.
LONG_KNOBS = (('matmul_dtype', 'bfloat16'), ('net_width', 256), ('num_samples', 96))
LONG_KNOB_SEEDS = (0, 1)
# Whether a knob's gain adds to that of L_occ's M scaled to 48 samples (one seed): at M = 10
# bfloat16 ends where float32 at the scaled M does (docs/accuracy_vs_time.md).
LONG_KNOBS_AT_SCALED_M = (('matmul_dtype', 'bfloat16'),)


def _label(knobs, base):
  """A short name of what a run changes from `base`."""
  changed = [f'{f.name}={getattr(knobs, f.name)}' for f in dataclasses.fields(Knobs)
             if getattr(knobs, f.name) != getattr(base, f.name)]
  return '_'.join(changed).replace('.', 'p') or 'base'


def _one_knob_comparisons(add, base, kind):
  """The 3-view runs of `kind` that change one knob of `base` (parts samples ... regnerf)."""
  for part, field, values in (('samples', 'num_samples', (32, 64, 128)),
                              ('batch', 'batch_size', (128, 256, 512)),
                              ('width', 'net_width', (32, 64, 128)),
                              ('precision', 'matmul_dtype', ('float32', 'bfloat16')),
                              ('occ', 'occ_reg_mult', (base.occ_reg_mult, 0.0)),
                              ('mask_order', 'mask_mode', ('paper', 'release_jax'))):
    for value in values:
      add(part, kind, BASE_VIEWS, **{field: value})
  add('regnerf', kind, BASE_VIEWS, method='regnerf')
  if kind == 'dtu':  # RegNeRF with the paper's weights unscaled (what the study once ran).
    add('regnerf_tv', kind, BASE_VIEWS, method='regnerf', tv_resolution_scaled=False)


def default_grid(base=Knobs()):
  """The study's runs, cheapest comparisons first so a partial study is already useful.

  - views: mip-NeRF vs FreeNeRF on every kind at 3 / 6 / 9 views (paper claim 2).
  - samples / batch / width / precision: one knob at a time from the base run, 3 views.
  - reg_length: T_reg 10 ... 90 % (claim 3); fixed_ratio: fixed visible fraction (claim 1);
    occ: L_occ off (claim 4); mask_order: release_jax (claim 5); regnerf; seeds (noise).
  - baselines: mip-NeRF, RegNeRF and FreeNeRF on the DTU-like scene at 3 views, with the
    object metrics (runs of the parts above, so they train once).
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
    _one_knob_comparisons(add, base, kind)
  for ratio in (0.1, 0.3, 0.5, 0.7, 0.9):
    add('reg_length', 'dtu', BASE_VIEWS, reg_end_ratio=ratio)
  # The paper's Fig. 2: mip-NeRF without L_occ, a fixed share of the bands visible; the scheduled
  # mask without L_occ (part occ's run) is the reference.
  add('fixed_ratio', 'dtu', BASE_VIEWS, occ_reg_mult=0.0)
  for ratio in (0.1, 0.25, 0.5, 0.75, 1.0):
    add('fixed_ratio', 'dtu', BASE_VIEWS, mask_mode='fixed', fixed_ratio=ratio, occ_reg_mult=0.0)
  for kind in kinds:  # M scaled to the share of the ray it has at 128 samples.
    add('occ_range', kind, BASE_VIEWS, occ_reg_range=OCC_RANGE_SCALED[kind])
  for kind in kinds:
    for method in ('freenerf', 'mipnerf'):
      add('seeds', kind, BASE_VIEWS, method=method)
      add('seeds', kind, BASE_VIEWS, method=method, seed=1)
  for method in BASELINE_METHODS:
    add('baselines', 'dtu', BASE_VIEWS, method=method)
  return list(runs.values())


def quick_grid():
  """Three tiny runs (one per scene kind) plus a knob and a method: the driver's smoke test."""
  base = QUICK_BASE
  return [Run('blender_3v_freenerf', 'blender', 3, base, ('views', 'samples')),
          Run('dtu_3v_mipnerf', 'dtu', 3, dataclasses.replace(base, method='mipnerf'),
              ('views', 'baselines')),
          Run('llff_3v_freenerf', 'llff', 3, base, ('views',)),
          Run('blender_3v_num_samples=8', 'blender', 3,
              dataclasses.replace(base, num_samples=8), ('samples',))]


def long_grid(base=LONG_BASE):
  """The long tier, most telling runs first so a partial tier is already useful. On the DTU-like
  scene: the three methods (seed 0), mip-NeRF with the release's density noise, mip-NeRF and
  FreeNeRF seed 1, FreeNeRF with L_occ's M scaled to 48 samples, RegNeRF seed 1, the scaled M
  seed 1; then what one knob of FreeNeRF buys (LONG_KNOBS, seed 0 then seed 1); RegNeRF with its
  depth smoothness annealed as in a 1500-step run (34 % of it, where every other RegNeRF run takes
  the paper's share, PAPER_TV_ANNEAL_FRACTION); then the paper's Fig. 2 on the DTU-like scene (a
  fixed share of the encoding visible, no L_occ; 100 % is mip-NeRF); then the three methods (two
  seeds) on the forward-facing and object scenes; last, LONG_KNOBS_AT_SCALED_M (appended, so a
  tier trained before it resumes in its own order)."""
  runs = []

  def add(part, kind, paper_tv_anneal=True, **changes):
    if changes.get('method') == 'regnerf' and paper_tv_anneal:
      changes['tv_anneal_fraction'] = PAPER_TV_ANNEAL_FRACTION[kind]
    knobs = dataclasses.replace(base, **changes)
    label = _label(dataclasses.replace(knobs, method=base.method), base)
    runs.append(Run(f'{kind}_{BASE_VIEWS}v_{knobs.method}_{label}', kind,
                    BASE_VIEWS, knobs, (part,)))

  for method in ('mipnerf', 'freenerf', 'regnerf'):
    add('long', 'dtu', method=method)
  add('long_noise', 'dtu', method='mipnerf', density_noise_scope='level')
  add('long', 'dtu', method='mipnerf', seed=1)
  add('long', 'dtu', method='freenerf', seed=1)
  add('long_occ_range', 'dtu', occ_reg_range=LONG_OCC_RANGE_SCALED)
  add('long', 'dtu', method='regnerf', seed=1)
  add('long_occ_range', 'dtu', occ_reg_range=LONG_OCC_RANGE_SCALED, seed=1)
  for seed in LONG_KNOB_SEEDS:
    for field, value in LONG_KNOBS:
      add('long_knobs', 'dtu', seed=seed, **{field: value})
  add('long_regnerf_anneal', 'dtu', method='regnerf', paper_tv_anneal=False)
  for ratio in (0.1, 0.25, 0.5, 0.75):
    add('long_fixed_ratio', 'dtu', mask_mode='fixed', fixed_ratio=ratio, occ_reg_mult=0.0)
  for kind in ('llff', 'blender'):
    for seed in (0, 1):
      for method in ('mipnerf', 'freenerf', 'regnerf'):
        add('long', kind, method=method, seed=seed)
  for field, value in LONG_KNOBS_AT_SCALED_M:
    add('long_knobs_scaled_m', 'dtu', occ_reg_range=LONG_OCC_RANGE_SCALED, **{field: value})
  return runs


def scale_and_grid(tier):
  """(Scale, [Run]) of a study tier: 'quick' (tiny, the driver's smoke test), 'default' or
  'long'."""
  if tier not in TIERS:
    raise ValueError(f'study tier {tier!r} is unknown; use one of {TIERS}')
  return {'quick': (QUICK_SCALE, quick_grid()), 'default': (Scale(), default_grid()),
          'long': (LONG_SCALE, long_grid())}[tier]


def config_files(run):
  """The project's gin files of a run: the paper configs of its kind, views and method."""
  method = run.knobs.method
  if run.kind == 'blender':
    names = ['blender.gin', {'freenerf': 'freenerf.gin', 'mipnerf': 'mipnerf.gin',
                             'regnerf': 'regnerf.gin'}[method]]
  else:
    names = [f'{run.kind}_{run.views}_{method}.gin']
  return [os.path.join(configs.CONFIG_DIR, name) for name in names + ['corrected.gin']]


def _data_bindings(run, scale, data_folder):
  """The bindings that point a run at its generated scene and its test views."""
  if run.kind == 'blender':
    return [f"Config.data_dir = '{data_folder}'", f'Config.num_train_views = {run.views}',
            f'Config.num_test_views = {scale.num_test_views}', 'Config.occ_reg_range = 20']
  if run.kind == 'dtu':
    return [f"Config.data_dir = '{data_folder}/Rectified'", 'Config.dtu_scan = 8',
            f"Config.dtu_mask_dir = '{data_folder}/idrmasks'",  # For the object metrics.
            f'Config.test_ids = {DTU_TEST_IDS[:scale.num_test_views]}']
  return [f"Config.data_dir = '{data_folder}'"]


def _freenerf_bindings(knobs):
  if knobs.method != 'freenerf':
    return []
  bindings = [f'Config.freq_reg_end_ratio = {knobs.reg_end_ratio}',
              f"Config.freq_reg_mode = '{knobs.mask_mode}'",
              f'Config.occ_reg_mult = {knobs.occ_reg_mult}']
  if knobs.mask_mode == 'fixed':
    bindings += [f'Config.freq_reg_fixed_ratio = {knobs.fixed_ratio}']
  if knobs.occ_reg_range is not None:
    bindings += [f'Config.occ_reg_range = {knobs.occ_reg_range}']
  return bindings


def run_bindings(run, scale, data_folder, run_dir):
  """The bindings of a run at the study's scale (applied after its gin files)."""
  k = run.knobs
  bindings = [
      'Config.factor = 1', f'Config.batch_size = {k.batch_size}',
      'Config.render_chunk_size = 2048', 'Config.visualize_every = 0', 'Config.print_every = 25',
      'Config.checkpoint_every = 1000000', 'Config.max_checkpoints = 1',
      f'Config.compute_lpips = {scale.compute_lpips}',
      f'Config.seed = {k.seed}', f"Config.checkpoint_dir = '{run_dir}'",
      f'MipNerfModel.num_samples = {k.num_samples}', f'MLP.net_depth = {scale.mlp_depth}',
      f'MLP.net_width = {k.net_width}', f'MLP.skip_layer = {max(scale.mlp_depth // 2, 1)}',
      f'MLP.net_width_condition = {max(k.net_width // 2, 1)}',
      f"MLP.matmul_dtype = '{k.matmul_dtype}'", f'Config.eval_factor = {scale.eval_factor}',
      # RegNeRF: 8 patches of 8 x 8 rays (the paper's one patch ray per colour ray at 512 rays).
      'Config.patch_batch_size = 8', 'Config.random_pose_pool_size = 2000']
  if k.density_noise_scope is not None:
    bindings += [f"MipNerfModel.density_noise_scope = '{k.density_noise_scope}'"]
  return bindings + _data_bindings(run, scale, data_folder) + _freenerf_bindings(k)


def schedule_bindings(scale, max_steps, config, tv_anneal_fraction=None):
  """The warm-up and RegNeRF anneal lengths (SCHEDULE_LENGTHS) of a run of max_steps: fixed
  CPU-scale ones, or `config`'s (the paper config's) stretched by
  max_steps / Scale.schedule_reference_steps; the depth smoothness anneal over
  `tv_anneal_fraction` of max_steps when given."""
  if scale.schedule_reference_steps is None:
    lengths = dict(zip(SCHEDULE_LENGTHS, CPU_SCHEDULE_LENGTHS))
  else:
    stretch = max_steps / scale.schedule_reference_steps
    lengths = {name: max(1, round(getattr(config, name) * stretch)) if getattr(config, name)
               else 0 for name in SCHEDULE_LENGTHS}
  if tv_anneal_fraction is not None:
    lengths['depth_tv_anneal_steps'] = max(1, round(tv_anneal_fraction * max_steps))
  return [f'Config.{name} = {length}' for name, length in lengths.items()]


def depth_tv_scale(kind, width):
  """(width / PAPER_WIDTH[kind])^2: the squared depth differences of neighbouring pixels of a
  smooth surface grow as the square of the pixel spacing, so RegNeRF's weights times this scale
  weigh the same geometry at `width` as the paper's weights at the paper's resolution."""
  return (width / PAPER_WIDTH[kind]) ** 2


def _tv_bindings(run, scale, config):
  """RegNeRF's depth smoothness weights of `config` scaled to the study's resolution."""
  if run.knobs.method != 'regnerf' or not run.knobs.tv_resolution_scaled:
    return []
  s = depth_tv_scale(run.kind, scale.res)
  bindings = [f'Config.depth_tv_mult = {config.depth_tv_mult * s!r}']
  if config.depth_tv_mult_final is not None:
    bindings += [f'Config.depth_tv_mult_final = {config.depth_tv_mult_final * s!r}']
  return bindings


def speed_key(run):
  """Runs with the same key train at the same speed: regularizer weights do not matter, RegNeRF's
  patches do, and so does the scene kind (measured: the same model steps in ~75 ms on the
  Blender-like scene and ~95 ms on the DTU-like one, as resampling follows the scene)."""
  k = run.knobs
  return (run.kind, k.method == 'regnerf', k.num_samples, k.batch_size, k.net_width,
          k.matmul_dtype)


def run_config(run, scale, folders, run_dir, max_steps, extra=()):
  """The loaded Config of a run of `max_steps` steps: its gin files, its bindings, its schedule
  lengths, RegNeRF's scaled depth smoothness weights, then `extra`."""
  bindings = run_bindings(run, scale, folders[run.kind], run_dir) + [
      f'Config.max_steps = {max_steps}']
  paper = configs.load_config(config_files(run), bindings)
  tv_anneal = run.knobs.tv_anneal_fraction if run.knobs.method == 'regnerf' else None
  bindings += (schedule_bindings(scale, max_steps, paper, tv_anneal)
               + _tv_bindings(run, scale, paper))
  return configs.load_config(config_files(run), bindings + list(extra))
