"""The long tier's report: test PSNR, depth error and floater share on every scene kind, object
PSNR and object depth error where the scene has object masks, against training time for every
method (the mean over seeds as a line, their range as a band), and tables of the final and
half-budget evaluations, from a points CSV (internal/experiments/study/run.py).

The half-budget evaluation is the same run at half its training time, with its schedules half-way:
what a run twice as long buys over it is an upper bound of what a finished half-length run would
lose.
"""
import collections
import os

import numpy as np

from internal.experiments.study import plan
from internal.experiments.study import report_data as data
from internal.experiments.study import report_plots as plots

# The curves of the main figure.
LONG_PARTS = ('long', 'long_noise', 'long_occ_range', 'long_regnerf_anneal')
# The knob table's runs: one knob, L_occ's M, a knob at that M.
KNOB_PARTS = ('long_knobs', 'long_occ_range', 'long_knobs_scaled_m')
# How the knob table names a LONG_KNOBS run.
KNOB_NAMES = {'num_samples': '{} samples', 'net_width': 'width {}', 'matmul_dtype': '{} matmuls'}
# One colour per knob, none a method's or a scene kind's (report_plots).
KNOB_COLORS = {'num_samples': 'tab:orange', 'net_width': 'tab:cyan', 'matmul_dtype': 'tab:pink'}
# The figure's name of each scene kind, with the kind the tables use; the report's order of kinds.
SCENE_TITLES = {'dtu': 'DTU-like (dtu)', 'llff': 'forward-facing (llff)',
                'blender': 'object on white (blender)'}
# The metrics of the main table and of the knob and Fig. 2 tables (whose figures show the first
# two): column, axis label.
METRICS = (('psnr', 'test PSNR (dB)'), ('object_psnr', 'object PSNR (dB)'),
           ('object_depth_median_rel', 'object depth error (median rel.)'))
# What the generator's exact depth gives on every scene: the second table's metrics.
DEPTH_METRICS = (('depth_mae', 'depth error (MAE along the ray)'),
                 ('floater_fraction', 'floater share of the pixels'))
# The columns of the main figure; a scene kind's row leaves out those not measured on it (the
# object metrics need object masks, which only the DTU layout has).
FIGURE_PANELS = (METRICS[0],) + DEPTH_METRICS + METRICS[1:]


def variant(run):
  """The curve a run belongs to: its method; the release's density noise, FreeNeRF with a
  changed L_occ M and RegNeRF with another depth smoothness anneal apart."""
  method = run['method']
  if run.get('density_noise_scope') == 'level':
    return f'{method} release noise'
  if method == 'freenerf' and 'long_occ_range' in run['parts']:
    return f"freenerf M={run['occ_reg_range']}"
  if method == 'regnerf' and 'long_regnerf_anneal' in run['parts']:
    return 'regnerf TV anneal of a 1500-step run'
  return method


def variant_name(name):
  method, _, rest = name.partition(' ')
  return data.METHOD_NAMES.get(method, method) + (f' ({rest})' if rest else '')


def seed_groups(runs):
  """{(scene_kind, variant): [run of each seed]} of the long tier's runs, seeds ascending."""
  groups = collections.defaultdict(list)
  for run in data.in_part(runs, *LONG_PARTS):
    groups[(run['scene_kind'], variant(run))].append(run)
  return {k: sorted(v, key=lambda r: r['seed'] or 0) for k, v in groups.items()}


def curve(seed_runs, key):
  """(seconds, mean, low, high) over the evaluations all seeds share (by checkpoint index):
  mean training time, and the mean, minimum and maximum of `key` over the seeds; arrays."""
  count = min(len(r['evals']) for r in seed_runs)
  rows = []
  for i in range(count):
    values = [r['evals'][i].get(key) for r in seed_runs]
    if not all(data.finite(v) for v in values):
      continue
    seconds = np.mean([r['evals'][i]['train_seconds'] for r in seed_runs])
    rows.append((seconds, np.mean(values), np.min(values), np.max(values)))
  return tuple(np.array(c) for c in zip(*rows)) if rows else None


def _order(groups):
  kinds = data.ordered({k for k, _ in groups}, tuple(SCENE_TITLES))
  variants = data.ordered({v for _, v in groups}, data.METHOD_ORDER)
  return kinds, variants


def _dtu_runs(runs, parts, key):
  """The DTU-like scene's runs of any of `parts`, sorted by `key`."""
  return sorted((r for r in data.in_part(runs, *parts) if r['scene_kind'] == 'dtu'), key=key)


def _legend_label(name, seed_counts):
  """'FreeNeRF, 2 seeds'; 'mip-NeRF, 1 - 2 seeds' when its curves have different seed counts."""
  low, high = min(seed_counts), max(seed_counts)
  counts = f'{low}' if low == high else f'{low} - {high}'
  return f"{name}, {counts} seed{'s' * (high > 1)}"


def _measured(groups, kind, key):
  """True when some curve of scene `kind` has values of `key`."""
  return any(curve(runs, key) is not None for (k, _), runs in groups.items() if k == kind)


def figure(groups, out_dir):
  """long_tier.png: a row per scene kind, a column per FIGURE_PANELS metric measured on any kind
  (a row has no panel of a metric not measured on its kind); one colour per method (variants
  dashed), the seed range as a band; the legend below the figure."""
  kinds, variants = _order(groups)
  labels = {name: _legend_label(variant_name(name),
                               [len(runs) for (_, v), runs in groups.items() if v == name])
            for name in variants}
  measured = {(kind, key) for kind in kinds for key, _ in FIGURE_PANELS
              if _measured(groups, kind, key)}
  panels = [(key, label) for key, label in FIGURE_PANELS
            if any((kind, key) in measured for kind in kinds)]
  fig, axes = plots.grid(len(kinds), len(panels), width=3.3, height=2.6)
  for i, kind in enumerate(kinds):
    for j, (key, label) in enumerate(panels):
      ax = axes[i][j]
      if (kind, key) not in measured:
        ax.remove()
        continue
      for name in variants:
        seed_runs = groups.get((kind, name))
        points = curve(seed_runs, key) if seed_runs else None
        if points is None:
          continue
        seconds, mean, low, high = points
        color = plots.METHOD_COLORS.get(name.split(' ')[0])
        style = '--' if ' ' in name else '-'
        ax.plot(seconds / 60, mean, style, color=color, marker='o', markersize=3,
                label=labels[name])
        ax.fill_between(seconds / 60, low, high, color=color, alpha=0.2, linewidth=0)
      plots.style_axes(ax, f'{SCENE_TITLES.get(kind, kind)}, 3 views', 'training time (min)',
                       label, legend=False)
  # Three labels a row: wider rows run past the figure's edges.
  return plots.save(fig, out_dir, 'long_tier.png', rect=_legend_below(fig, ncol=3))


def _legend_below(fig, ncol):
  """Puts one legend of every panel's curves (each label once: a curve may be on one row only)
  below the figure; returns the rect (left, bottom, right, top) that leaves it room."""
  legend = {}
  for ax in fig.axes:
    for handle, text in zip(*ax.get_legend_handles_labels()):
      legend.setdefault(text, handle)
  fig.legend(list(legend.values()), list(legend), loc='lower center', ncol=ncol, fontsize=8,
             frameon=False)
  legend_inches = 0.1 + 0.2 * -(-len(legend) // ncol)
  return (0, legend_inches / fig.get_figheight(), 1, 1)


def _spread(values, spec):
  """'mean (a / b)': the mean of the seeds' values and each value; '–' when one is missing."""
  if not values or not all(data.finite(v) for v in values):
    return '–'
  cells = ' / '.join(format(v, spec) for v in values)
  return f'{np.mean(values):{spec}} ({cells})' if len(values) > 1 else cells


def table_rows(groups, metrics=METRICS, costs=True):
  """One row per (scene kind, variant): seeds, with `costs` steps and ms per step, then for each
  of `metrics` its value at the end and at half the budget (mean over seeds, then each seed)."""
  kinds, variants = _order(groups)
  rows = []
  for kind in kinds:
    for name in variants:
      seed_runs = groups.get((kind, name))
      if not seed_runs:
        continue
      half = [_half(r) for r in seed_runs]
      cells = [kind, variant_name(name), len(seed_runs)]
      if costs:
        cells += [_spread([r['step'] for r in seed_runs], '.0f'),
                  _spread([r['ms_per_step'] for r in seed_runs], '.0f')]
      for key, _ in metrics:
        spec = data.FORMATS[key][1]
        cells += [_spread([r.get(key) for r in seed_runs], spec),
                  _spread([h.get(key) if h else None for h in half], spec)]
      rows.append(cells)
  return rows


def _half(run):
  """The run's evaluation nearest half its final training time."""
  target = run['train_seconds'] / 2
  return min(run['evals'], key=lambda e: abs(e['train_seconds'] - target))


def knob_fields(run):
  """The LONG_KNOBS fields a run changes."""
  return [field for field, value in plan.LONG_KNOBS if data.same(run.get(field), value)]


def knob_label(run):
  """'96 samples', 'L_occ M = 4', 'bfloat16 matmuls, L_occ M = 4': what a knob run (or FreeNeRF
  with L_occ's M changed) changes of FreeNeRF."""
  names = [KNOB_NAMES[field].format(run[field]) for field in knob_fields(run)]
  if run.get('occ_reg_range') is not None:
    names.append(f"L_occ M = {run['occ_reg_range']}")
  if not names:
    raise ValueError(f"run {run['run']} changes none of the long tier's knobs {plan.LONG_KNOBS} "
                     "and not L_occ's M")
  return ', '.join(names)


def knob_groups(runs):
  """{knob label: [run of each seed]} of the DTU-like scene's knob runs and FreeNeRF's runs with
  L_occ's M changed, seeds ascending; one-knob settings first."""
  groups = collections.defaultdict(list)
  for run in _dtu_runs(runs, KNOB_PARTS, lambda r: r['seed'] or 0):
    groups[knob_label(run)].append(run)
  return dict(sorted(groups.items(), key=lambda item: (item[0].count(','), item[0])))


def knob_table(runs, groups):
  """What a knob_groups setting buys on the DTU-like scene in the same time, each run set
  against FreeNeRF (LONG_BASE) at its own seed.

  Returns:
    (rows, base): rows of [setting, seeds, steps, ms per step, then per METRICS column its final
    value and, after PSNR, the gain over FreeNeRF at the same seed (each cell the mean over
    seeds, then each seed)], FreeNeRF's own row and its half-time row first; base is
    {seed: FreeNeRF's run} ({} when none finished, and no rows). A knob run whose seed has no
    FreeNeRF run has no gain ('–').
  """
  base = {r['seed'] or 0: r for r in groups.get(('dtu', 'freenerf'), [])}
  if not base:
    return [], {}

  def row(label, seed_values):
    """seed_values: [(seed, run or evaluation)]."""
    values = [v for _, v in seed_values]
    cells = [label, len(values), _spread([v['step'] for v in values], '.0f'),
             _spread([v['ms_per_step'] for v in values], '.0f')]
    for key, _ in METRICS:
      cells.append(_spread([v.get(key) for v in values], data.FORMATS[key][1]))
      if key == 'psnr':
        gains = [v['psnr'] - base[s]['psnr'] if s in base and data.finite(v.get('psnr'))
                 and data.finite(base[s]['psnr']) else None for s, v in seed_values]
        cells.append(_spread(gains, '+.2f'))
    return cells

  halves = [(s, dict(_half(r), ms_per_step=r['ms_per_step'])) for s, r in sorted(base.items())]
  minutes = lambda values: f"{np.mean([v['train_seconds'] for _, v in values]) / 60:.0f} min"
  full = sorted(base.items())
  rows = [row(f'FreeNeRF, {minutes(full)}', full),
          row(f'the same runs at {minutes(halves)}', halves)]
  rows += [row(label, [(r['seed'] or 0, r) for r in knob_runs])
           for label, knob_runs in knob_groups(runs).items()]
  return rows, base


def knob_figure(runs, out_dir, groups):
  """long_knobs.png: test and object PSNR vs training time of each knob_groups setting (L_occ's
  M changed dashed) and of FreeNeRF (the mean over seeds as a line, their range as a band) on the
  DTU-like scene; None without knob runs."""
  knobs = knob_groups(runs)
  if not knobs:
    return None
  series = [('FreeNeRF', groups.get(('dtu', 'freenerf'), []), plots.METHOD_COLORS['freenerf'],
             '-')]
  for label, seed_runs in knobs.items():  # L_occ's M dashed, as in the main figure.
    fields = knob_fields(seed_runs[0])
    series.append((label, seed_runs,
                   KNOB_COLORS[fields[0]] if fields else plots.METHOD_COLORS['freenerf'],
                   '--' if seed_runs[0].get('occ_reg_range') is not None else '-'))
  fig, axes = plots.grid(1, 2, width=3.8, height=2.8)
  for ax, (key, label) in zip(axes[0], METRICS[:2]):
    for name, seed_runs, color, style in series:
      points = curve(seed_runs, key) if seed_runs else None
      if points is None:
        continue
      seconds, mean, low, high = points
      ax.plot(seconds / 60, mean, style, color=color, marker='o', markersize=3,
              label=_legend_label(name, [len(seed_runs)]))
      ax.fill_between(seconds / 60, low, high, color=color, alpha=0.15, linewidth=0)
    plots.style_axes(ax, 'dtu, 3 views, FreeNeRF, knobs changed', 'training time (min)', label,
                     legend=False)
    plots.min_span(ax)
  return plots.save(fig, out_dir, 'long_knobs.png', rect=_legend_below(fig, ncol=2))


def fixed_ratio_table(runs, groups):
  """The paper's Fig. 2 on the DTU-like scene: rows of [visible share, seeds, steps, then each
  METRICS column's final value], the fixed-mask runs by share, then mip-NeRF (100 % visible, the
  seeds' mean and values)."""
  fixed = _dtu_runs(runs, ('long_fixed_ratio',), lambda r: r['fixed_ratio'])
  mip = groups.get(('dtu', 'mipnerf'), [])
  rows = [[f"{r['fixed_ratio']:.0%}", 1, f"{r['step']:.0f}"]
          + [_spread([r.get(key)], data.FORMATS[key][1]) for key, _ in METRICS] for r in fixed]
  if fixed and mip:
    rows.append(['100 % (mip-NeRF)', len(mip), _spread([r['step'] for r in mip], '.0f')]
                + [_spread([r.get(key) for r in mip], data.FORMATS[key][1])
                   for key, _ in METRICS])
  return rows


def fixed_ratio_figure(runs, out_dir, groups):
  """long_fixed_ratio.png: final test and object PSNR vs the visible share, mip-NeRF's seeds at
  100 % (mean, range as an error bar); None without fixed-mask runs."""
  fixed = _dtu_runs(runs, ('long_fixed_ratio',), lambda r: r['fixed_ratio'])
  if not fixed:
    return None
  mip = groups.get(('dtu', 'mipnerf'), [])
  fig, axes = plots.grid(1, 2, width=3.4, height=2.6)
  for ax, (key, label) in zip(axes[0], METRICS[:2]):
    points = [(r['fixed_ratio'], r[key]) for r in fixed if data.finite(r.get(key))]
    if points:
      ax.plot(*zip(*points), '-o', color=plots.METHOD_COLORS['freenerf'], markersize=4,
              label='fixed mask, no L_occ')
    values = [r.get(key) for r in mip]
    if values and all(data.finite(v) for v in values):
      ax.errorbar([1.0], [np.mean(values)], yerr=[[np.mean(values) - min(values)],
                                                  [max(values) - np.mean(values)]],
                  fmt='s', color=plots.METHOD_COLORS['mipnerf'], capsize=3,
                  label=_legend_label('mip-NeRF', [len(values)]))
    plots.style_axes(ax, 'dtu, 3 views, 16 min', 'visible share of the encoding', 'final ' + label)
    plots.min_span(ax)
  return plots.save(fig, out_dir, 'long_fixed_ratio.png')


def _markdown_table(header, rows):
  return (['| ' + ' | '.join(header) + ' |', '|' + '---|' * len(header)]
          + ['| ' + ' | '.join(str(c) for c in row) + ' |' for row in rows] + [''])


FIGURE_TEXT = ('test PSNR, depth error and floater share on every scene, object PSNR and object '
               'depth error where it has object masks, vs training time')


def _header(first, metrics):
  """A table's header: the `first` cells, then each metric's final and half-budget column."""
  return first + [cell for key, _ in metrics
                  for cell in (data.FORMATS[key][0], data.FORMATS[key][0] + ' (half)')]


def _main_section(groups, out_dir):
  """The main figure and its two tables: (the figure's path, Markdown lines)."""
  path = figure(groups, out_dir)
  lines = [f'![{FIGURE_TEXT}](long_tier.png)', '',
           'Each cell: the mean over seeds, then each seed. "half": the same runs at half their '
           'training time (schedules half-way).', '']
  lines += _markdown_table(_header(['Scene', 'Method', 'Seeds', 'Steps', 'ms/step'], METRICS),
                           table_rows(groups))
  lines += ['On every scene, against its exact depth: the depth MAE along the ray (in the units '
            "of the scene's rays, so compare within a scene) and the floater share (the share "
            'of pixels whose rendered depth lies in front of the true depth by more than '
            "`evaluation.FLOATER_MARGIN` of the rays' [near, far]).", '']
  lines += _markdown_table(_header(['Scene', 'Method', 'Seeds'], DEPTH_METRICS),
                           table_rows(groups, DEPTH_METRICS, costs=False))
  return path, lines


def write_report(csv_path, out_dir):
  """Writes long_tier.png, long_knobs.png and long_fixed_ratio.png (those with runs) and
  results.md into out_dir; returns their paths (no figure, and a line saying so, when no
  long-tier run has finished)."""
  runs = data.group_runs(data.read_points(csv_path))
  groups = seed_groups(runs)
  os.makedirs(out_dir, exist_ok=True)
  lines = ['# The long tier', '', f'From {csv_path}.', '']
  paths = []
  if not groups:
    lines += ['No long-tier run has finished yet.', '']
  else:
    path, section = _main_section(groups, out_dir)
    paths.append(path)
    lines += section
  knob_rows, base = knob_table(runs, groups)
  knob_path = knob_figure(runs, out_dir, groups) if base else None
  if knob_path:
    paths.append(knob_path)
    names = [data.FORMATS[key][0] for key, _ in METRICS]
    lines += ['## What a knob buys in the same time (DTU-like scene, FreeNeRF)', '',
              '![test and object PSNR vs training time, knobs changed](long_knobs.png)', '',
              'Each cell: the mean over seeds, then each seed. The gain: a run\'s test PSNR '
              'minus that of FreeNeRF (the config\'s L_occ M) at the same seed.', '']
    lines += _markdown_table(['Setting', 'Seeds', 'Steps', 'ms/step', names[0], 'gain (dB)']
                             + names[1:], knob_rows)
  ratio_path = fixed_ratio_figure(runs, out_dir, groups)
  if ratio_path:
    paths.append(ratio_path)
    lines += ["## The paper's Fig. 2: a fixed share of the encoding visible, no L_occ "
              '(DTU-like scene)', '',
              '![final test and object PSNR vs the visible share](long_fixed_ratio.png)', '',
              'The share is of the encoding vector (`enc[int(D * share):] = 0`, as in the '
              "release), over mip-NeRF's default layout [x, sin of every band, cos of every "
              'band], so below 100 % some bands show their sine without their cosine (below '
              '52 %, every band that shows).', '']
    lines += _markdown_table(['Visible', 'Seeds', 'Steps']
                             + [data.FORMATS[key][0] for key, _ in METRICS],
                             fixed_ratio_table(runs, groups))
  md_path = os.path.join(out_dir, 'results.md')
  with open(md_path, 'w') as f:
    f.write('\n'.join(lines))
  return paths + [md_path]
