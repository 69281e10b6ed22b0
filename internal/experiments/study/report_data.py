"""The study's points as data: typed rows, one record per run, the runs each comparison shows and
the numbers behind the report's sentences (no plotting, no Markdown).

Runs are picked by the study part they belong to (the `parts` column) plus their settings; where a
part holds several runs of the same setting (other seeds, other knobs), the run closest to the
base is used. The base is the FreeNeRF 3-view run in the most parts (DEFAULTS when there is none),
so quick mode's small knobs work.
"""
import collections
import csv
import dataclasses
import math

import numpy as np

from internal.experiments.study import plan

# The base run's settings: the study's default knobs at the base view count (fixed_ratio is
# only a setting of mask mode 'fixed').
DEFAULTS = {'method': plan.Knobs.method, 'num_views': plan.BASE_VIEWS}
DEFAULTS.update((f.name, f.default) for f in dataclasses.fields(plan.Knobs)
                if f.name not in DEFAULTS and f.name not in ('fixed_ratio', 'tv_resolution_scaled'))
# Settings that only FreeNeRF has (mip-NeRF / RegNeRF rows leave them empty or 'none').
FREENERF_ONLY = ('reg_end_ratio', 'mask_mode', 'fixed_ratio', 'occ_reg_mult', 'occ_reg_range')
INT_COLUMNS = ('seed', 'num_views', 'num_samples', 'batch_size', 'net_width', 'checkpoint',
               'final', 'step', 'occ_reg_range')
FLOAT_COLUMNS = ('reg_end_ratio', 'fixed_ratio', 'occ_reg_mult', 'tv_anneal_fraction',
                 'budget_seconds',
                 'train_seconds', 'compile_seconds', 'ms_per_step', 'psnr', 'ssim', 'lpips',
                 'object_psnr', 'object_ssim', 'depth_mae', 'object_depth_median_rel',
                 'near_weight', 'floater_fraction', 'render_seconds_per_image')
TEXT_COLUMNS = ('run', 'scene_kind', 'method', 'matmul_dtype', 'mask_mode',
                'density_noise_scope')
REQUIRED = ('run', 'parts', 'scene_kind', 'num_views', 'method', 'checkpoint', 'train_seconds',
            'psnr')
SCENE_ORDER = ('blender', 'dtu', 'llff')
METHOD_ORDER = ('mipnerf', 'regnerf', 'freenerf')
METHOD_NAMES = {'mipnerf': 'mip-NeRF', 'regnerf': 'RegNeRF', 'freenerf': 'FreeNeRF'}
# Knob part -> the column it varies.
KNOB_PARTS = {'samples': 'num_samples', 'batch': 'batch_size', 'width': 'net_width',
              'precision': 'matmul_dtype'}
QUALITY = ('psnr', 'ssim', 'lpips', 'depth_mae')
# Column -> (name in tables and figures, format).
FORMATS = {'psnr': ('PSNR', '.2f'), 'ssim': ('SSIM', '.3f'), 'lpips': ('LPIPS', '.3f'),
           'object_psnr': ('Obj. PSNR', '.2f'), 'object_ssim': ('Obj. SSIM', '.3f'),
           'depth_mae': ('Depth MAE', '.4f'),
           'object_depth_median_rel': ('Obj. depth err.', '.2f'), 'ms_per_step': ('ms/step', '.1f'),
           'train_seconds': ('Train s', '.1f'), 'step': ('Steps', 'd'),
           'near_weight': ('Near weight', '.4f'), 'floater_fraction': ('Floater frac.', '.4f'),
           'render_seconds_per_image': ('Render s/image', '.3f'),
           'compile_seconds': ('Compile s', '.1f')}


def _number(value, kind):
  """int / float of a CSV cell; None for an empty cell (not applicable)."""
  if value is None:
    return None
  if isinstance(value, (int, float)) and not isinstance(value, bool):
    return kind(value) if kind is float or not math.isnan(value) else None
  text = str(value).strip()
  if not text:
    return None
  return int(float(text)) if kind is int else float(text)


def parse_row(raw):
  """Typed copy of one CSV row (string cells, or already typed values).

  Args:
    raw: mapping of column name to cell; parts as a ';'-joined string or a sequence of names.

  Returns:
    dict with ints / floats / None for the numeric columns and `parts` as a tuple of names.
  """
  missing = [c for c in REQUIRED if c not in raw]
  if missing:
    raise ValueError(f'points row lacks the columns {", ".join(missing)}: {dict(raw)}')
  row = dict(raw)
  for column in INT_COLUMNS:
    row[column] = _number(raw.get(column), int)
  for column in FLOAT_COLUMNS:
    row[column] = _number(raw.get(column), float)
  parts = raw['parts']
  if isinstance(parts, str):
    parts = parts.split(';')
  row['parts'] = tuple(p.strip() for p in parts if p and p.strip())
  for column in TEXT_COLUMNS:
    value = raw.get(column)
    row[column] = None if value is None or str(value).strip() == '' else str(value).strip()
  return row


def read_points(path):
  """Typed rows of a points CSV."""
  with open(path, newline='') as f:
    return [parse_row(r) for r in csv.DictReader(f)]


def group_runs(rows):
  """One record per run: its final row's values plus `evals`, its rows by checkpoint.

  The final row is the one marked final = 1, else the last checkpoint.
  """
  by_run = collections.defaultdict(list)
  for row in rows:
    by_run[row['run']].append(row)
  runs = []
  for evals in by_run.values():
    evals = sorted(evals, key=lambda r: (r['checkpoint'] or 0, r['train_seconds'] or 0.0))
    finals = [r for r in evals if r.get('final') == 1]
    run = dict(finals[-1] if finals else evals[-1])
    run['evals'] = evals
    runs.append(run)
  return sorted(runs, key=lambda r: r['run'])


def same(a, b):
  """Equal settings (floats up to rounding; None only equals None)."""
  if isinstance(a, float) or isinstance(b, float):
    return a is not None and b is not None and math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)
  return a == b


def finite(value):
  """A measured number (not None, not NaN)."""
  return value is not None and not (isinstance(value, float) and math.isnan(value))


def mean(values):
  """Mean of the values; None when any is missing (a mean of a subset would mislead)."""
  values = list(values)
  if not values or not all(finite(v) for v in values):
    return None
  return float(np.mean(values))


def ordered(values, order=()):
  """The distinct values, those listed in `order` first (in its order), None last."""
  values = set(values)
  first = [v for v in order if v in values]
  return first + sorted(values - set(first), key=lambda v: (v is None, 0 if v is None else v))


def scene_rank(key):
  """Sort key of a tuple key that starts with a scene kind: SCENE_ORDER first."""
  kind = key[0]
  return (SCENE_ORDER.index(kind) if kind in SCENE_ORDER else len(SCENE_ORDER), key)


def differences(run, ignore=(), base=DEFAULTS):
  """Settings of a run that differ from base (FreeNeRF-only ones only for FreeNeRF runs)."""
  keys = [k for k in base if k not in ignore]
  if run['method'] != 'freenerf':
    keys = [k for k in keys if k not in FREENERF_ONLY]
  return [k for k in keys if not same(run.get(k), base[k])]


def _pick(candidates, vary, base=DEFAULTS):
  """The candidate closest to base outside `vary` (then the base seed, then the lowest)."""
  def key(run):
    seed = run.get('seed')
    return (len(differences(run, tuple(vary) + ('seed',), base)),
            not same(seed, base['seed']), seed if seed is not None else 0, run['run'])
  return min(candidates, key=key)


def infer_base(runs):
  """The base settings of a CSV and the run they come from.

  The base run is the FreeNeRF 3-view run in the most parts (the driver puts it in every
  comparison; ties: closest to DEFAULTS, then name). Its knobs replace DEFAULTS, so a quick mode
  with smaller base knobs still compares against its own base.

  Returns:
    (settings dict with DEFAULTS' keys, run name or None when there is no such run).
  """
  candidates = [r for r in runs if r['method'] == DEFAULTS['method'] and
                r['num_views'] == DEFAULTS['num_views']]
  if not candidates:
    return dict(DEFAULTS), None
  run = min(candidates, key=lambda r: (-len(r['parts']), len(differences(r)), r['run']))
  return {k: run.get(k) for k in DEFAULTS}, run['run']


def in_part(runs, *parts):
  """The runs that belong to any of `parts`."""
  return [r for r in runs if any(p in r['parts'] for p in parts)]


def pick_runs(runs, key_fn, vary, base=DEFAULTS):
  """{key: run}: one run per key_fn(run), the one closest to base outside `vary`."""
  groups = collections.defaultdict(list)
  for run in runs:
    groups[key_fn(run)].append(run)
  return {k: _pick(v, vary, base) for k, v in groups.items()}


def pareto_front(xs, ys):
  """Indices of the points on the front 'highest y at no more x', in increasing x.

  A point is on the front when no other point has x <= its x and y >= its y with one of them
  strictly better. Of exactly equal points only the first (lowest index) is kept. Points with a
  missing or NaN coordinate are never on the front.

  Args:
    xs: costs (e.g. seconds).
    ys: qualities (e.g. PSNR).

  Returns:
    list of int indices into xs / ys, increasing in x (and in y).
  """
  points = [(x, -y, i) for i, (x, y) in enumerate(zip(xs, ys)) if finite(x) and finite(y)]
  front, best = [], -math.inf
  for x, neg_y, i in sorted(points):  # By x, then higher y first, then index.
    if -neg_y > best:
      front.append(i)
      best = -neg_y
  return front


def _setting_label(run, key):
  """The label of one setting in which a run differs from the base ('' for none)."""
  value = run.get(key)
  if key == 'method':
    return METHOD_NAMES.get(value, str(value))
  if key == 'num_views':
    return f'{value} views'
  if key in ('num_samples', 'batch_size', 'net_width'):
    return {'num_samples': 'S', 'batch_size': 'B', 'net_width': 'W'}[key] + f'={value}'
  if key == 'matmul_dtype':
    return 'bf16' if value == 'bfloat16' else str(value)
  if key == 'reg_end_ratio':
    return 'T_reg=–' if value is None else f'T_reg={value:.0%}'
  if key == 'mask_mode':
    if value == 'fixed' and run.get('fixed_ratio') is not None:
      return f'fixed {run["fixed_ratio"]:.0%}'
    return {'release_jax': 'release order'}.get(value, str(value))
  if key == 'occ_reg_mult':
    return 'no L_occ' if value == 0 else f'occ={value:g}'
  if key == 'occ_reg_range':
    return f'M={value}'
  if key == 'seed':
    return f'seed {value}'
  return ''


def run_label(run, base=DEFAULTS):
  """Short label of what sets a run apart from the base run, e.g. 'S=32', 'bf16', 'mip-NeRF'."""
  labels = [_setting_label(run, key) for key in differences(run, base=base)]
  return ', '.join(label for label in labels if label) or 'base'


def method_runs(runs, parts=('views',), base=DEFAULTS):
  """{(scene_kind, num_views, method): run} of the given parts."""
  return pick_runs(in_part(runs, *parts), lambda r: (r['scene_kind'], r['num_views'], r['method']),
                   vary=('method', 'num_views'), base=base)


def knob_runs(runs, part, base=DEFAULTS):
  """{(scene_kind, knob value): run} of a knob part at 3 views (FreeNeRF), with the base runs."""
  knob = KNOB_PARTS[part]
  selected = [r for r in in_part(runs, part)
              if r['num_views'] == base['num_views'] and r['method'] == base['method']]
  if selected:  # The base run shows the base value even where the driver left it out of the part.
    selected += [r for r in runs if not differences(r, ('seed',), base)]
  return pick_runs(selected, lambda r: (r['scene_kind'], r[knob]), vary=(knob,), base=base)


def pareto_points(runs, base=DEFAULTS, render=False):
  """{scene kind: [(run, row)]} of the 3-view points with a cost and a PSNR: every timed
  evaluation against training time, or (render) every run's final row against render time."""
  cost = 'render_seconds_per_image' if render else 'train_seconds'
  points = collections.defaultdict(list)
  for run in runs:
    if run['num_views'] != base['num_views']:
      continue
    for row in ([run] if render else run['evals']):
      if finite(row.get(cost)) and finite(row.get('psnr')):
        points[run['scene_kind']].append((run, row))
  return dict(points)


def pareto_panels(points, base=DEFAULTS, render=False):
  """{scene kind: (points, costs, PSNRs, labels, front indices)} of pareto_points(...)."""
  cost = 'render_seconds_per_image' if render else 'train_seconds'
  panels = {}
  for kind in ordered(points, SCENE_ORDER):
    pts = points[kind]
    xs, ys = [row[cost] for _, row in pts], [row['psnr'] for _, row in pts]
    panels[kind] = (pts, xs, ys, [run_label(run, base) for run, _ in pts], pareto_front(xs, ys))
  return panels


def fixed_ratio_runs(runs, base=DEFAULTS):
  """{(scene_kind, fixed ratio or None): run} of part fixed_ratio (None: the scheduled mask)."""
  return pick_runs(in_part(runs, 'fixed_ratio'),
                   lambda r: (r['scene_kind'], r['fixed_ratio'] if r['mask_mode'] == 'fixed'
                              else None), vary=('mask_mode', 'fixed_ratio'), base=base)


def view_gaps(runs, base=DEFAULTS):
  """{(scene_kind, num_views): (mip-NeRF final PSNR, FreeNeRF final PSNR)} of part views."""
  chosen = method_runs(runs, base=base)
  return {(k, v): (chosen[(k, v, 'mipnerf')]['psnr'], chosen[(k, v, 'freenerf')]['psnr'])
          for k, v, m in chosen if m == 'freenerf' and (k, v, 'mipnerf') in chosen}


def mean_gaps(gaps, kinds, views):
  """[(num_views, mean FreeNeRF - mip-NeRF gap over the kinds that have both)]."""
  return [(v, mean(gaps[(k, v)][1] - gaps[(k, v)][0] for k in kinds if (k, v) in gaps))
          for v in views]


def reg_length_runs(runs, base=DEFAULTS):
  """{(scene_kind, reg_end_ratio): run} of FreeNeRF runs of part reg_length."""
  return pick_runs([r for r in in_part(runs, 'reg_length') if r['method'] == 'freenerf'],
                   lambda r: (r['scene_kind'], r['reg_end_ratio']), vary=('reg_end_ratio',),
                   base=base)


def occ_runs(runs, base=DEFAULTS):
  """({(scene_kind, occ_reg_mult): run} of part occ, the kinds with runs with and without L_occ,
  the weights with L_occ first)."""
  chosen = pick_runs([r for r in in_part(runs, 'occ') if r['occ_reg_mult'] is not None],
                     lambda r: (r['scene_kind'], r['occ_reg_mult']), vary=('occ_reg_mult',),
                     base=base)
  counts = collections.Counter(kind for kind, _ in chosen)
  kinds = ordered({kind for kind in counts if counts[kind] > 1}, SCENE_ORDER)
  return chosen, kinds, ordered({k[1] for k in chosen})[::-1]


def occ_range_runs(runs, base=DEFAULTS):
  """[(run of part occ_range, the base run of its kind in part occ or None)] by scene order."""
  scaled = in_part(runs, 'occ_range')
  base_runs = pick_runs([r for r in in_part(runs, 'occ')
                         if same(r['occ_reg_mult'], base['occ_reg_mult'])],
                        lambda r: r['scene_kind'], vary=(), base=base)
  return [(run, base_runs.get(run['scene_kind']))
          for run in sorted(scaled, key=lambda r: SCENE_ORDER.index(r['scene_kind']))]


MASK_ORDERS = ('paper', 'release_jax')


def mask_order_runs(runs, base=DEFAULTS):
  """({(scene_kind, num_views, mask_mode): run} of part mask_order, [(kind, views)] that have
  both MASK_ORDERS)."""
  chosen = pick_runs([r for r in in_part(runs, 'mask_order') if r['mask_mode'] in MASK_ORDERS],
                     lambda r: (r['scene_kind'], r['num_views'], r['mask_mode']),
                     vary=('mask_mode', 'num_views'), base=base)
  groups = [(k, v) for k in ordered({c[0] for c in chosen}, SCENE_ORDER)
            for v in ordered({c[1] for c in chosen})
            if all((k, v, mode) in chosen for mode in MASK_ORDERS)]
  return chosen, groups


def baseline_runs(runs, base=DEFAULTS):
  """{(scene_kind, num_views, method): run} of part baselines."""
  return pick_runs(in_part(runs, 'baselines'),
                   lambda r: (r['scene_kind'], r['num_views'], r['method']), vary=('method',),
                   base=base)
