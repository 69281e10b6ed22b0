"""Plots and tables of the accuracy-vs-time study from its points CSV (scripts/study.py writes it).

    python -m scripts.study_report --points runs/study/points.csv --out docs/accuracy_vs_time

The CSV has one row per (run, evaluation checkpoint). Runs are picked by the study part they
belong to (the `parts` column) plus their settings; where a part holds several runs of the same
setting (other seeds, other knobs), the run closest to the base is used. The base is the FreeNeRF
3-view run in the most parts (DEFAULTS when there is none), so quick mode's small knobs work. A
figure whose part has no rows is skipped with one line in results.md. Writes OUT/*.png,
OUT/results.md (embeds the PNGs by file name, gives the tables and the generated sentences) and
OUT/headlines.json (the sentences and their numbers); prints the sentences.
"""
import argparse
import collections
import csv
import json
import math
import os

import matplotlib
matplotlib.use('Agg')  # Files only; no display on the study machines.
import matplotlib.pyplot as plt  # pylint: disable=g-import-not-at-top
import numpy as np  # pylint: disable=g-import-not-at-top

# The base run's settings (FreeNeRF, 3 views, default knobs).
DEFAULTS = {'method': 'freenerf', 'num_views': 3, 'num_samples': 32, 'batch_size': 256,
            'net_width': 64, 'matmul_dtype': 'float32', 'reg_end_ratio': 0.9,
            'mask_mode': 'paper', 'occ_reg_mult': 0.01, 'occ_reg_range': None, 'seed': 0}
# Settings that only FreeNeRF has (mip-NeRF / RegNeRF rows leave them empty or 'none').
FREENERF_ONLY = ('reg_end_ratio', 'mask_mode', 'fixed_ratio', 'occ_reg_mult', 'occ_reg_range')
INT_COLUMNS = ('seed', 'num_views', 'num_samples', 'batch_size', 'net_width', 'checkpoint',
               'final', 'step', 'occ_reg_range')
FLOAT_COLUMNS = ('reg_end_ratio', 'fixed_ratio', 'occ_reg_mult', 'budget_seconds',
                 'train_seconds', 'compile_seconds', 'ms_per_step', 'psnr', 'ssim', 'lpips',
                 'depth_mae', 'near_weight', 'floater_fraction', 'render_seconds_per_image')
REQUIRED = ('run', 'parts', 'scene_kind', 'num_views', 'method', 'checkpoint', 'train_seconds',
            'psnr')
SCENE_ORDER = ('blender', 'dtu', 'llff')
METHOD_ORDER = ('mipnerf', 'regnerf', 'freenerf')
METHOD_NAMES = {'mipnerf': 'mip-NeRF', 'regnerf': 'RegNeRF', 'freenerf': 'FreeNeRF'}
METHOD_COLORS = {'mipnerf': 'tab:blue', 'regnerf': 'tab:green', 'freenerf': 'tab:red'}
# Knob part -> the column it varies.
KNOB_PARTS = {'samples': 'num_samples', 'batch': 'batch_size', 'width': 'net_width',
              'precision': 'matmul_dtype'}
# Column -> (table header, format).
FORMATS = {'psnr': ('PSNR', '.2f'), 'ssim': ('SSIM', '.3f'), 'lpips': ('LPIPS', '.3f'),
           'depth_mae': ('Depth MAE', '.4f'), 'ms_per_step': ('ms/step', '.1f'),
           'train_seconds': ('Train s', '.1f'), 'step': ('Steps', 'd'),
           'near_weight': ('Near weight', '.4f'), 'floater_fraction': ('Floater frac.', '.4f'),
           'render_seconds_per_image': ('Render s/image', '.3f'),
           'compile_seconds': ('Compile s', '.1f')}
QUALITY = ('psnr', 'ssim', 'lpips', 'depth_mae')
DPI = 100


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
  for column in ('run', 'scene_kind', 'method', 'matmul_dtype', 'mask_mode'):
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


def _same(a, b):
  if isinstance(a, float) or isinstance(b, float):
    return a is not None and b is not None and math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)
  return a == b


def differences(run, ignore=(), base=DEFAULTS):
  """Settings of a run that differ from base (FreeNeRF-only ones only for FreeNeRF runs)."""
  keys = [k for k in base if k not in ignore]
  if run['method'] != 'freenerf':
    keys = [k for k in keys if k not in FREENERF_ONLY]
  return [k for k in keys if not _same(run.get(k), base[k])]


def _pick(candidates, vary, base=DEFAULTS):
  """The candidate closest to base outside `vary` (then the base seed, then the lowest)."""
  def key(run):
    seed = run.get('seed')
    return (len(differences(run, tuple(vary) + ('seed',), base)),
            not _same(seed, base['seed']), seed if seed is not None else 0, run['run'])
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
  return [r for r in runs if any(p in r['parts'] for p in parts)]


def pick_runs(runs, key_fn, vary, base=DEFAULTS):
  """{key: run}: one run per key_fn(run), the one closest to base outside `vary`."""
  groups = collections.defaultdict(list)
  for run in runs:
    groups[key_fn(run)].append(run)
  return {k: _pick(v, vary, base) for k, v in groups.items()}


def _ordered(values, order=()):
  values = set(values)
  first = [v for v in order if v in values]
  # None (not applicable) last.
  return first + sorted(values - set(first), key=lambda v: (v is None, 0 if v is None else v))


def _scene_rank(key):
  """Sort key of a tuple key that starts with a scene kind: SCENE_ORDER first."""
  kind = key[0]
  return (SCENE_ORDER.index(kind) if kind in SCENE_ORDER else len(SCENE_ORDER), key)


def _finite(value):
  return value is not None and not (isinstance(value, float) and math.isnan(value))


def _mean(values):
  """Mean of the values; None when any is missing (a mean of a subset would mislead)."""
  values = list(values)
  if not values or not all(_finite(v) for v in values):
    return None
  return float(np.mean(values))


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
  points = [(x, -y, i) for i, (x, y) in enumerate(zip(xs, ys)) if _finite(x) and _finite(y)]
  front, best = [], -math.inf
  for x, neg_y, i in sorted(points):  # By x, then higher y first, then index.
    if -neg_y > best:
      front.append(i)
      best = -neg_y
  return front


def run_label(run, base=DEFAULTS):
  """Short label of what sets a run apart from the base run, e.g. 'S=32', 'bf16', 'mip-NeRF'."""
  labels = []
  for key in differences(run, base=base):
    value = run.get(key)
    if key == 'method':
      labels.append(METHOD_NAMES.get(value, str(value)))
    elif key == 'num_views':
      labels.append(f'{value} views')
    elif key == 'num_samples':
      labels.append(f'S={value}')
    elif key == 'batch_size':
      labels.append(f'B={value}')
    elif key == 'net_width':
      labels.append(f'W={value}')
    elif key == 'matmul_dtype':
      labels.append('bf16' if value == 'bfloat16' else str(value))
    elif key == 'reg_end_ratio':
      labels.append('T_reg=–' if value is None else f'T_reg={value:.0%}')
    elif key == 'mask_mode':
      if value == 'fixed' and run.get('fixed_ratio') is not None:
        labels.append(f'fixed {run["fixed_ratio"]:.0%}')
      else:
        labels.append({'release_jax': 'release order'}.get(value, str(value)))
    elif key == 'occ_reg_mult':
      labels.append('no L_occ' if value == 0 else f'occ={value:g}')
    elif key == 'occ_reg_range':
      labels.append(f'M={value}')
    elif key == 'seed':
      labels.append(f'seed {value}')
  return ', '.join(labels) or 'base'


def _fmt(value, spec):
  if not _finite(value):
    return '–'
  return format(int(value), 'd') if spec == 'd' else format(value, spec)


def _table(header, rows):
  lines = ['| ' + ' | '.join(header) + ' |', '|' + '---|' * len(header)]
  return lines + ['| ' + ' | '.join(str(c) for c in row) + ' |' for row in rows] + ['']


def _value_text(key, value):
  if key == 'method':
    return METHOD_NAMES.get(value, str(value))
  if key == 'reg_end_ratio' or key == 'fixed_ratio':
    return '–' if value is None else f'{value:.0%}'
  return str(value)


def _grid(nrows, ncols, width=3.4, height=2.5):
  fig, axes = plt.subplots(nrows, ncols, figsize=(width * ncols, height * nrows), squeeze=False)
  return fig, axes


def _save(fig, out_dir, name):
  path = os.path.join(out_dir, name)
  fig.tight_layout()
  fig.savefig(path, dpi=DPI)
  plt.close(fig)
  return path


def _curve(ax, run, **style):
  """PSNR vs train seconds of one run, a marker at each eval checkpoint."""
  points = [(e['train_seconds'], e['psnr']) for e in run['evals']
            if _finite(e['train_seconds']) and _finite(e['psnr'])]
  if points:
    xs, ys = zip(*points)
    ax.plot(xs, ys, marker='o', markersize=3, linewidth=1.2, **style)


def _style_time_axes(ax, title):
  ax.set_title(title, fontsize=9)
  ax.set_xlabel('training wall time (s)', fontsize=8)
  ax.set_ylabel('test PSNR (dB)', fontsize=8)
  ax.tick_params(labelsize=7)
  ax.grid(alpha=0.3)
  if ax.get_legend_handles_labels()[0]:
    ax.legend(fontsize=7)


def _metric_rows(run, keys):
  return [_fmt(run.get(k), FORMATS[k][1]) for k in keys]


def _skip(title, why):
  return [f'## {title}', '', f'Skipped: {why}.', '']


def fig_quality_vs_time(runs, out_dir, base=DEFAULTS):
  """PSNR vs train time; panels scene kind x view count, one line per method (parts views,
  regnerf)."""
  title = 'Quality vs training time'
  chosen = method_runs(runs, ('views', 'regnerf'), base)
  if not chosen:
    return _skip(title, "no rows of parts 'views' or 'regnerf'"), None
  kinds = _ordered({k[0] for k in chosen}, SCENE_ORDER)
  views = _ordered({k[1] for k in chosen})
  fig, axes = _grid(len(kinds), len(views))
  for i, kind in enumerate(kinds):
    for j, v in enumerate(views):
      ax = axes[i][j]
      for method in _ordered({k[2] for k in chosen}, METHOD_ORDER):
        run = chosen.get((kind, v, method))
        if run:
          _curve(ax, run, color=METHOD_COLORS.get(method), label=METHOD_NAMES.get(method, method))
      if not any(k[:2] == (kind, v) for k in chosen):
        ax.text(0.5, 0.5, 'no runs', ha='center', va='center', transform=ax.transAxes, fontsize=8)
      _style_time_axes(ax, f'{kind}, {v} views')
  fig.suptitle('Test PSNR vs training wall time', fontsize=10)
  path = _save(fig, out_dir, 'quality_vs_time.png')
  keys = ('train_seconds', 'step', 'ms_per_step') + QUALITY
  rows = [[kind, v, METHOD_NAMES.get(m, m)] + _metric_rows(chosen[(kind, v, m)], keys)
          for kind in kinds for v in views for m in _ordered({k[2] for k in chosen}, METHOD_ORDER)
          if (kind, v, m) in chosen]
  lines = [f'## {title}', '', f'![PSNR vs training time]({os.path.basename(path)})', '',
           'Final evaluation of each run:', '']
  lines += _table(['Scene', 'Views', 'Method'] + [FORMATS[k][0] for k in keys], rows)
  return lines, path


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


def fig_knob(runs, out_dir, part, base=DEFAULTS):
  """PSNR vs train time at 3 views, one panel per scene kind, one line per value of the knob."""
  knob = KNOB_PARTS[part]
  title = f'Knob: {knob}'
  chosen = knob_runs(runs, part, base)
  if not chosen:
    return _skip(title, f"no 3-view FreeNeRF rows of part '{part}'"), None
  kinds = _ordered({k[0] for k in chosen}, SCENE_ORDER)
  values = _ordered({k[1] for k in chosen})
  colors = plt.get_cmap('viridis')(np.linspace(0.0, 0.85, len(values)))
  fig, axes = _grid(1, len(kinds))
  for j, kind in enumerate(kinds):
    ax = axes[0][j]
    for value, color in zip(values, colors):
      if (kind, value) in chosen:
        note = ' (base)' if _same(value, base[knob]) else ''
        _curve(ax, chosen[(kind, value)], color=color, label=f'{knob} {value}{note}')
    _style_time_axes(ax, f'{kind}, 3 views')
  fig.suptitle(f'Test PSNR vs training wall time by {knob} (FreeNeRF)', fontsize=10)
  path = _save(fig, out_dir, f'knob_{part}.png')
  keys = ('ms_per_step', 'train_seconds', 'step', 'compile_seconds') + QUALITY
  rows = [[kind, value] + _metric_rows(chosen[(kind, value)], keys)
          for kind in kinds for value in values if (kind, value) in chosen]
  lines = [f'## {title}', '', f'![PSNR vs time by {knob}]({os.path.basename(path)})', '',
           f'Final evaluation per {knob} (3 views, FreeNeRF, other knobs at the defaults):', '']
  lines += _table(['Scene', knob] + [FORMATS[k][0] for k in keys], rows)
  return lines, path


def _pareto_panel(ax, xs, ys, labels, xlabel, title):
  ax.scatter(xs, ys, s=8, color='0.6', label='all points')
  front = pareto_front(xs, ys)
  fx, fy = [xs[i] for i in front], [ys[i] for i in front]
  # Step line: the best PSNR reachable at no more cost, held until the next front point.
  ax.step(fx + [max(xs)], fy + [fy[-1]], where='post', color='tab:red', linewidth=1.2,
          label='Pareto front')
  ax.scatter(fx, fy, s=14, color='tab:red', zorder=3)
  middle = (min(xs) + max(xs)) / 2
  for i in front:  # Labels point inwards so the right-hand ones stay inside the panel.
    right = xs[i] > middle
    ax.annotate(labels[i], (xs[i], ys[i]), textcoords='offset points',
                xytext=(-4 if right else 4, -9), ha='right' if right else 'left', fontsize=6)
  ax.set_title(title, fontsize=9)
  ax.set_xlabel(xlabel, fontsize=8)
  ax.set_ylabel('test PSNR (dB)', fontsize=8)
  ax.tick_params(labelsize=7)
  ax.grid(alpha=0.3)
  ax.legend(fontsize=7, loc='lower right')
  return front


def fig_pareto(runs, out_dir, base=DEFAULTS, render=False):
  """Pareto front per scene kind at 3 views: every eval point vs train time, or every run's final
  PSNR vs render time per image."""
  cost = 'render_seconds_per_image' if render else 'train_seconds'
  title = 'Pareto front: PSNR vs ' + ('render time' if render else 'training time')
  selected = [r for r in runs if r['num_views'] == base['num_views']]
  points = collections.defaultdict(list)  # scene kind -> [(run, row)]
  for run in selected:
    for row in ([run] if render else run['evals']):
      if _finite(row.get(cost)) and _finite(row.get('psnr')):
        points[run['scene_kind']].append((run, row))
  if not points:
    return _skip(title, f'no 3-view rows with {cost} and PSNR'), None
  kinds = _ordered(points, SCENE_ORDER)
  fig, axes = _grid(1, len(kinds), width=4.2, height=3.2)
  rows = []
  xlabel = 'render time per test image (s)' if render else 'training wall time (s)'
  for j, kind in enumerate(kinds):
    pts = points[kind]
    xs, ys = [p[1][cost] for p in pts], [p[1]['psnr'] for p in pts]
    labels = [run_label(p[0], base) for p in pts]
    front = _pareto_panel(axes[0][j], xs, ys, labels, xlabel,
                          f'{kind}, 3 views' + ('' if render else ' (every eval)'))
    for i in front:
      run, row = pts[i]
      rows.append([kind, labels[i], run['run'], row['checkpoint'],
                   _fmt(row[cost], '.3f' if render else '.1f'), _fmt(row['psnr'], '.2f')])
  name = 'pareto_render.png' if render else 'pareto_train.png'
  fig.suptitle(title + (' (final PSNR of each run)' if render else ''), fontsize=10)
  path = _save(fig, out_dir, name)
  lines = [f'## {title}', '', f'![{title}]({name})', '',
           'Points on the front (highest PSNR at no more cost):', '']
  lines += _table(['Scene', 'Setting', 'Run', 'Checkpoint', FORMATS[cost][0], 'PSNR'], rows)
  return lines, path


def _line_panel(ax, chosen, kinds, key, xlabel, ylabel, xfmt=None):
  """One line per scene kind of run[key] vs x; chosen maps (kind, x) -> run.

  Returns:
    {scene kind: line colour} of the kinds drawn.
  """
  colors = {}
  for kind in kinds:
    pts = sorted((x, chosen[(k, x)][key]) for k, x in chosen if k == kind and x is not None and
                 _finite(chosen[(k, x)].get(key)))
    if pts:
      colors[kind] = ax.plot(*zip(*pts), marker='o', markersize=4, label=kind)[0].get_color()
  plotted = bool(colors)
  if not plotted:
    ax.text(0.5, 0.5, f'{ylabel}: not measured', ha='center', va='center', transform=ax.transAxes,
            fontsize=8)
  ax.set_xlabel(xlabel, fontsize=8)
  ax.set_ylabel(ylabel, fontsize=8)
  ax.tick_params(labelsize=7)
  if xfmt:
    ax.xaxis.set_major_formatter(matplotlib.ticker.PercentFormatter(1.0))
  ax.grid(alpha=0.3)
  if plotted:
    ax.legend(fontsize=7)
  return colors


def fig_claim1(runs, out_dir, base=DEFAULTS):
  """Claim 1 (Fig. 2): final PSNR and depth MAE vs the fixed visible-frequency ratio."""
  title = 'Claim 1: fixed visible-frequency ratio (Fig. 2)'
  chosen = pick_runs(in_part(runs, 'fixed_ratio'),
                     lambda r: (r['scene_kind'], r['fixed_ratio'] if r['mask_mode'] == 'fixed'
                                else None), vary=('mask_mode', 'fixed_ratio'), base=base)
  if not any(k[1] is not None for k in chosen):
    return _skip(title, "no rows of part 'fixed_ratio' with mask_mode 'fixed'"), None
  kinds = _ordered({k[0] for k in chosen if k[1] is not None}, SCENE_ORDER)
  fig, axes = _grid(1, 2)
  for ax, key, ylabel in ((axes[0][0], 'psnr', 'final test PSNR (dB)'),
                          (axes[0][1], 'depth_mae', 'final depth MAE (ray units)')):
    colors = _line_panel(ax, chosen, kinds, key, 'visible frequency fraction', ylabel, xfmt=True)
    for kind, color in colors.items():
      reference = chosen.get((kind, None))
      if reference and _finite(reference.get(key)):  # The scheduled mask, for comparison.
        ax.axhline(reference[key], color=color, linestyle='--', linewidth=0.9)
  fig.suptitle('Fixed frequency mask: quality and depth error vs visible fraction', fontsize=10)
  path = _save(fig, out_dir, 'claim1_fixed_ratio.png')
  keys = QUALITY + ('floater_fraction',)
  rows = []
  for kind in kinds:
    for ratio in _ordered({k[1] for k in chosen if k[0] == kind}):
      run = chosen[(kind, ratio)]
      shown = _value_text('fixed_ratio', ratio) if ratio is not None else (
          f'– ({run["mask_mode"]} schedule)')
      rows.append([kind, shown] + _metric_rows(run, keys))
  lines = [f'## {title}', '', f'![{title}]({os.path.basename(path)})', '',
           'Final evaluation per visible fraction (a row without a fraction is the run of this '
           'part with the scheduled mask, for reference; dashed in the plot):', '']
  lines += _table(['Scene', 'Visible fraction'] + [FORMATS[k][0] for k in keys], rows)
  return lines, path


def view_gaps(runs, base=DEFAULTS):
  """{(scene_kind, num_views): (mip-NeRF final PSNR, FreeNeRF final PSNR)} of part views."""
  chosen = method_runs(runs, base=base)
  return {(k, v): (chosen[(k, v, 'mipnerf')]['psnr'], chosen[(k, v, 'freenerf')]['psnr'])
          for k, v, m in chosen if m == 'freenerf' and (k, v, 'mipnerf') in chosen}


def fig_claim2(runs, out_dir, base=DEFAULTS):
  """Claim 2: the FreeNeRF - mip-NeRF final PSNR gap vs the number of views."""
  title = 'Claim 2: FreeNeRF vs mip-NeRF as views grow'
  gaps = view_gaps(runs, base)
  if not gaps:
    return _skip(title, "no scene kind and view count of part 'views' with both mip-NeRF and "
                 'FreeNeRF'), None
  kinds = _ordered({k for k, _ in gaps}, SCENE_ORDER)
  views = _ordered({v for _, v in gaps})
  fig, axes = _grid(1, 1, width=4.4, height=3.0)
  ax = axes[0][0]
  for kind in kinds:
    pts = [(v, gaps[(kind, v)][1] - gaps[(kind, v)][0]) for v in views if (kind, v) in gaps]
    ax.plot(*zip(*pts), marker='o', markersize=4, label=kind)
  means = [(v, _mean(gaps[(k, v)][1] - gaps[(k, v)][0] for k in kinds if (k, v) in gaps))
           for v in views]
  ax.plot(*zip(*means), color='black', linestyle='--', marker='s', markersize=4, label='mean')
  ax.axhline(0.0, color='0.5', linewidth=0.8)
  ax.set_xticks(views)
  ax.set_xlabel('number of training views', fontsize=8)
  ax.set_ylabel('PSNR gap FreeNeRF - mip-NeRF (dB)', fontsize=8)
  ax.set_title('Final PSNR gap vs views', fontsize=9)
  ax.tick_params(labelsize=7)
  ax.grid(alpha=0.3)
  ax.legend(fontsize=7)
  path = _save(fig, out_dir, 'claim2_views.png')
  rows = [[kind, v, _fmt(gaps[(kind, v)][0], '.2f'), _fmt(gaps[(kind, v)][1], '.2f'),
           _fmt(gaps[(kind, v)][1] - gaps[(kind, v)][0], '+.2f')]
          for kind in kinds for v in views if (kind, v) in gaps]
  rows += [['mean', v, '', '', _fmt(m, '+.2f')] for v, m in means]
  lines = [f'## {title}', '', f'![{title}]({os.path.basename(path)})', '']
  lines += _table(['Scene', 'Views', 'mip-NeRF PSNR', 'FreeNeRF PSNR', 'Gap (dB)'], rows)
  return lines, path


def fig_claim3(runs, out_dir, base=DEFAULTS):
  """Claim 3 (Fig. 7): final PSNR and LPIPS vs the regularization length."""
  title = 'Claim 3: regularization length (Fig. 7)'
  chosen = pick_runs([r for r in in_part(runs, 'reg_length') if r['method'] == 'freenerf'],
                     lambda r: (r['scene_kind'], r['reg_end_ratio']), vary=('reg_end_ratio',),
                     base=base)
  if not chosen:
    return _skip(title, "no FreeNeRF rows of part 'reg_length'"), None
  kinds = _ordered({k[0] for k in chosen}, SCENE_ORDER)
  fig, axes = _grid(1, 2)
  xlabel = 'T_reg (fraction of training)'
  _line_panel(axes[0][0], chosen, kinds, 'psnr', xlabel, 'final test PSNR (dB)', xfmt=True)
  _line_panel(axes[0][1], chosen, kinds, 'lpips', xlabel, 'final test LPIPS', xfmt=True)
  fig.suptitle('Regularization length: PSNR vs LPIPS', fontsize=10)
  path = _save(fig, out_dir, 'claim3_reg_length.png')
  keys = QUALITY
  rows = [[kind, _value_text('reg_end_ratio', r)] + _metric_rows(chosen[(kind, r)], keys)
          for kind in kinds for r in _ordered({k[1] for k in chosen if k[0] == kind})]
  lines = [f'## {title}', '', f'![{title}]({os.path.basename(path)})', '']
  lines += _table(['Scene', 'T_reg'] + [FORMATS[k][0] for k in keys], rows)
  return lines, path


def _bars(ax, groups, series, values, ylabel, title):
  """Grouped bars: values[(group, series)] (missing -> no bar)."""
  width = 0.8 / max(len(series), 1)
  x = np.arange(len(groups))
  for s, (name, label) in enumerate(series):
    shown = [(i, values.get((g, name))) for i, g in enumerate(groups)]
    shown = [(i, h) for i, h in shown if _finite(h)]  # A zero bar would read as measured.
    if shown:
      at, heights = zip(*shown)
      ax.bar(x[list(at)] + (s - (len(series) - 1) / 2) * width, heights, width, label=label)
  ax.set_xticks(x)
  ax.set_xticklabels([str(g) if not isinstance(g, tuple) else f'{g[0]}, {g[1]} views'
                      for g in groups], fontsize=7)
  ax.set_ylabel(ylabel, fontsize=8)
  ax.set_title(title, fontsize=9)
  ax.tick_params(labelsize=7)
  ax.grid(alpha=0.3, axis='y')
  ax.legend(fontsize=7)


def fig_claim4(runs, out_dir, base=DEFAULTS):
  """Claim 4: near-camera floaters with vs without L_occ (grouped bars per scene kind)."""
  title = 'Claim 4: occlusion regularization (L_occ) and near-camera floaters'
  chosen = pick_runs([r for r in in_part(runs, 'occ') if r['occ_reg_mult'] is not None],
                     lambda r: (r['scene_kind'], r['occ_reg_mult']), vary=('occ_reg_mult',),
                     base=base)
  if not chosen:
    return _skip(title, "no rows of part 'occ'"), None
  kinds = _ordered({k[0] for k in chosen if [c[0] for c in chosen].count(k[0]) > 1}, SCENE_ORDER)
  if not kinds:
    return _skip(title, "no scene kind of part 'occ' with runs with and without L_occ"), None
  mults = _ordered({k[1] for k in chosen})[::-1]  # With L_occ first.
  series = [(m, 'without L_occ' if m == 0 else f'L_occ x {m:g}') for m in mults]
  metrics = (('near_weight', 'weight in first M samples'),
             ('floater_fraction', 'floater pixel fraction'), ('depth_mae', 'depth MAE (ray units)'))
  fig, axes = _grid(1, len(metrics), width=3.2)
  for j, (key, ylabel) in enumerate(metrics):
    _bars(axes[0][j], kinds, series, {k: r.get(key) for k, r in chosen.items()}, ylabel,
          FORMATS[key][0])
  fig.suptitle('Near-camera floaters with and without L_occ (final eval)', fontsize=10)
  path = _save(fig, out_dir, 'claim4_occ.png')
  keys = ('near_weight', 'floater_fraction', 'depth_mae', 'psnr')
  rows = [[kind, _fmt(m, 'g')] + _metric_rows(chosen[(kind, m)], keys)
          for kind in kinds for m in mults if (kind, m) in chosen]
  lines = [f'## {title}', '', f'![{title}]({os.path.basename(path)})', '']
  lines += _table(['Scene', 'occ_reg_mult'] + [FORMATS[k][0] for k in keys], rows)
  return lines + occ_range_table(runs, base), path


def occ_range_table(runs, base=DEFAULTS):
  """Part 'occ_range': L_occ with its M scaled to the study's samples vs the config's M.

  near_weight is measured over each run's own span (M of S coarse samples), so only the other
  columns compare across rows.
  """
  scaled = in_part(runs, 'occ_range')
  if not scaled:
    return []
  keys = ('floater_fraction', 'depth_mae', 'psnr', 'lpips', 'near_weight')
  base_runs = pick_runs([r for r in in_part(runs, 'occ') if _same(r['occ_reg_mult'],
                                                                  base['occ_reg_mult'])],
                        lambda r: r['scene_kind'], vary=(), base=base)
  rows = []
  for run in sorted(scaled, key=lambda r: SCENE_ORDER.index(r['scene_kind'])):
    kind = run['scene_kind']
    if kind in base_runs:
      rows.append([kind, 'config (paper) M'] + _metric_rows(base_runs[kind], keys))
    rows.append([kind, f"M = {run['occ_reg_range']}"] + _metric_rows(run, keys))
  return ['', "L_occ's range M scaled to the study's samples (part 'occ_range'; near weight is "
          "over each run's own M, so it does not compare across rows):", ''] + _table(
              ['Scene', 'M'] + [FORMATS[k][0] for k in keys], rows)


def fig_claim5(runs, out_dir, base=DEFAULTS):
  """Claim 5: mask order 'paper' vs 'release_jax', final PSNR per scene kind (and views)."""
  title = "Claim 5: mask order ('paper' vs 'release_jax')"
  chosen = pick_runs([r for r in in_part(runs, 'mask_order')
                      if r['mask_mode'] in ('paper', 'release_jax')],
                     lambda r: (r['scene_kind'], r['num_views'], r['mask_mode']),
                     vary=('mask_mode', 'num_views'), base=base)
  if not chosen:
    return _skip(title, "no rows of part 'mask_order' with mask_mode paper or release_jax"), None
  # Scene kinds and view counts that have both orders.
  groups = [(k, v) for k in _ordered({c[0] for c in chosen}, SCENE_ORDER)
            for v in _ordered({c[1] for c in chosen})
            if (k, v, 'paper') in chosen and (k, v, 'release_jax') in chosen]
  if not groups:
    return _skip(title, "no scene kind of part 'mask_order' with both mask orders"), None
  modes = ('paper', 'release_jax')
  fig, axes = _grid(1, 1, width=max(4.0, 1.3 * len(groups) + 1.5), height=3.0)
  _bars(axes[0][0], groups, [(m, m) for m in modes],
        {(c[:2], c[2]): r['psnr'] for c, r in chosen.items()}, 'final test PSNR (dB)',
        'Final PSNR by mask order')
  shown = [chosen[g + (m,)]['psnr'] for g in groups for m in modes]
  shown = [v for v in shown if _finite(v)]
  if shown:  # Bars start near the lowest value so small differences stay visible.
    axes[0][0].set_ylim(min(shown) - 1.0, max(shown) + 0.5)
  path = _save(fig, out_dir, 'claim5_mask_order.png')
  rows = []
  for k, v in groups:
    paper, release = chosen[(k, v, 'paper')]['psnr'], chosen[(k, v, 'release_jax')]['psnr']
    diff = release - paper if _finite(paper) and _finite(release) else None
    rows.append([k, v, _fmt(paper, '.2f'), _fmt(release, '.2f'), _fmt(diff, '+.2f')])
  lines = [f'## {title}', '', f'![{title}]({os.path.basename(path)})', '']
  lines += _table(['Scene', 'Views', 'paper PSNR', 'release_jax PSNR',
                   'release_jax - paper (dB)'], rows)
  return lines, path


def compare(pairs, key, value, base_value, num_views):
  """One knob sentence and its numbers, averaged over the scene kinds that have both runs.

  Args:
    pairs: {scene_kind: (run with the value, base run)}.
    key: the setting's column name ('num_samples', 'method', ...).
    value, base_value: the setting compared and the base setting.
    num_views: view count of the runs (for the sentence).

  Returns:
    dict with 'sentence' and the numbers behind it (None where a metric is missing), or None
    when no scene kind has both runs.
  """
  if not pairs:
    return None
  kinds = _ordered(pairs, SCENE_ORDER)

  def mean(metric, which):  # which: 0 the compared run, 1 the base run.
    return _mean(pairs[k][which][metric] for k in kinds)

  ms, base_ms = mean('ms_per_step', 0), mean('ms_per_step', 1)
  deltas = {m: (None if mean(m, 0) is None or mean(m, 1) is None else mean(m, 0) - mean(m, 1))
            for m in QUALITY}
  pct = None if ms is None or not base_ms else 100.0 * (ms / base_ms - 1.0)
  parts = []
  if pct is not None:
    parts.append(f'step time {pct:+.0f} % ({ms:.1f} vs {base_ms:.1f} ms)')
  parts.append('final PSNR ' + ('n/a' if deltas['psnr'] is None else f'{deltas["psnr"]:+.2f} dB'))
  if deltas['lpips'] is not None:
    parts.append(f'LPIPS {deltas["lpips"]:+.3f}')
  if deltas['depth_mae'] is not None:
    parts.append(f'depth MAE {deltas["depth_mae"]:+.4f}')
  sentence = (f'{key} {value} instead of {base_value}: ' + ', '.join(parts) +
              f' (mean over {", ".join(kinds)}; {num_views} views).')
  return {'sentence': sentence, 'key': key, 'value': value, 'base_value': base_value,
          'num_views': num_views, 'scene_kinds': kinds, 'ms_per_step': ms,
          'base_ms_per_step': base_ms, 'step_time_pct': pct,
          'psnr_delta': deltas['psnr'], 'ssim_delta': deltas['ssim'],
          'lpips_delta': deltas['lpips'], 'depth_mae_delta': deltas['depth_mae']}


def knob_headlines(runs, base=DEFAULTS):
  """{name: compare(...)} for every non-base knob value and for mip-NeRF at each view count."""
  out = {}
  for part, knob in KNOB_PARTS.items():
    chosen = knob_runs(runs, part, base)
    for value in _ordered({v for _, v in chosen}):
      if _same(value, base[knob]):
        continue
      pairs = {k: (chosen[(k, value)], chosen[(k, b)]) for k, b in chosen
               if _same(b, base[knob]) and (k, value) in chosen}
      result = compare(pairs, knob, value, base[knob], base['num_views'])
      if result:
        out[f'{knob}={value}'] = result
  chosen = method_runs(runs, base=base)
  for views in _ordered({k[1] for k in chosen}):
    pairs = {k: (chosen[(k, v, 'mipnerf')], chosen[(k, v, 'freenerf')]) for k, v, m in chosen
             if v == views and m == 'freenerf' and (k, v, 'mipnerf') in chosen}
    result = compare(pairs, 'method', 'mipnerf', 'freenerf', views)
    if result:
      out[f'method=mipnerf@{views}views'] = result
  return out


def seed_spreads(runs, base=DEFAULTS):
  """{(scene_kind, method, num_views): (seeds, final PSNRs)} of part seeds, >= 2 seeds each."""
  chosen = pick_runs(in_part(runs, 'seeds'),
                     lambda r: (r['scene_kind'], r['method'], r['num_views'], r['seed']),
                     vary=('method', 'num_views', 'seed'), base=base)
  groups = collections.defaultdict(dict)
  for (kind, method, views, seed), run in chosen.items():
    if _finite(run['psnr']):
      groups[(kind, method, views)][seed] = run['psnr']
  return {k: (sorted(v), [v[s] for s in sorted(v)]) for k, v in groups.items() if len(v) >= 2}


def seed_headline(spreads):
  if not spreads:
    return None
  values = [max(p) - min(p) for _, p in spreads.values()]
  counts = sorted({len(s) for s, _ in spreads.values()})
  mean = float(np.mean(values))
  sentence = (f'Seed noise: final PSNR spreads by {mean:.2f} dB (max - min) on average over '
              f'{len(values)} setting(s) with {"/".join(map(str, counts))} seeds each (largest '
              f'{max(values):.2f} dB); PSNR differences below that are within seed noise.')
  return {'sentence': sentence, 'mean_spread': mean, 'max_spread': max(values),
          'settings': len(values)}


def headlines(runs, base=DEFAULTS):
  """The generated sentences and their numbers: {name: {'sentence': ..., numbers...}}."""
  out = knob_headlines(runs, base)
  seeds = seed_headline(seed_spreads(runs, base))
  if seeds:
    out['seed_noise'] = seeds
  return out


def knob_section(heads):
  lines = ['## What each knob buys and costs', '',
           "Each sentence compares final evaluations (the run's last checkpoint within its "
           'wall-time budget) of runs that differ only in the named setting; step time is the mean '
           'train step (ms_per_step), deltas are the setting minus the base.', '']
  sentences = [f'- {h["sentence"]}' for k, h in heads.items() if k != 'seed_noise']
  if not sentences:
    sentences = ['Skipped: no knob or method pairs with a base run in the CSV.']
  return lines + sentences + ['']


def seed_section(runs, heads, base=DEFAULTS):
  title = 'Seed noise'
  spreads = seed_spreads(runs, base)
  if not spreads:
    return _skip(title, "no setting of part 'seeds' with several seeds")
  rows = [[k, METHOD_NAMES.get(m, m), v, ' '.join(map(str, s)), _fmt(min(p), '.2f'),
           _fmt(max(p), '.2f'), _fmt(max(p) - min(p), '.2f')]
          for (k, m, v), (s, p) in sorted(spreads.items(), key=lambda i: _scene_rank(i[0]))]
  lines = [f'## {title}', '']
  lines += _table(['Scene', 'Method', 'Views', 'Seeds', 'Min PSNR', 'Max PSNR', 'Spread (dB)'],
                  rows)
  return lines + [heads['seed_noise']['sentence'], '']


def write_report(rows_or_csv_path, out_dir, source=None):
  """Writes the study's PNGs, results.md and headlines.json into out_dir.

  Args:
    rows_or_csv_path: path of a points CSV, or its rows (dicts of string or typed cells).
    out_dir: output folder (created).
    source: name of the CSV for the header line (default: the path, or 'rows given in code').

  Returns:
    list of the written paths (PNGs, then results.md and headlines.json).
  """
  if isinstance(rows_or_csv_path, (str, os.PathLike)):
    rows = read_points(rows_or_csv_path)
    source = source or os.fspath(rows_or_csv_path)
  else:
    rows = [parse_row(r) for r in rows_or_csv_path]
    source = source or 'rows given in code'
  runs = group_runs(rows)
  os.makedirs(out_dir, exist_ok=True)
  base, base_run = infer_base(runs)
  heads = headlines(runs, base)
  settings = ', '.join(f'{k} {v}' for k, v in base.items())
  changed = [f'{k} {DEFAULTS[k]} -> {base[k]}' for k in differences(base)]
  lines = ['# Accuracy vs time: generated results', '',
           f'Generated by scripts/study_report.py from `{source}`: {len(runs)} runs, '
           f'{len(rows)} rows (evaluation checkpoints).', '',
           f'Base run: {settings}' + (f' (run {base_run})' if base_run else '') + '.' +
           (f' The CSV\'s base differs from the study defaults: {", ".join(changed)}.'
            if changed else '') +
           ' Where a part holds several runs of one setting, the run closest to the base is '
           'shown. Depth MAE is in ray-parameter units of the loader.', '']
  paths = []
  figures = [fig_quality_vs_time] + [
      lambda r, o, b, p=p: fig_knob(r, o, p, b) for p in KNOB_PARTS]
  figures += [fig_pareto, lambda r, o, b: fig_pareto(r, o, b, render=True), fig_claim1,
              fig_claim2, fig_claim3, fig_claim4, fig_claim5]
  for figure in figures:
    section, path = figure(runs, out_dir, base)
    lines += section
    if path:
      paths.append(path)
  lines += knob_section(heads) + seed_section(runs, heads, base)
  md_path = os.path.join(out_dir, 'results.md')
  with open(md_path, 'w') as f:
    f.write('\n'.join(lines))
  json_path = os.path.join(out_dir, 'headlines.json')
  with open(json_path, 'w') as f:
    json.dump(heads, f, indent=1)
  return paths + [md_path, json_path]


def main(argv=None):
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument('--points', default='runs/study/points.csv', help='the study points CSV')
  parser.add_argument('--out', default='docs/accuracy_vs_time', help='output folder')
  args = parser.parse_args(argv)
  if not os.path.isfile(args.points):
    raise SystemExit(f'error: {args.points} not found; run scripts/study.py first.')
  paths = write_report(args.points, args.out)
  for path in paths:
    print(f'wrote {path}')
  with open(os.path.join(args.out, 'headlines.json')) as f:
    heads = json.load(f)
  for head in heads.values():
    print(head['sentence'])
  return heads


if __name__ == '__main__':
  main()
