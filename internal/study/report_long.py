"""The long tier's report: test PSNR, object PSNR and object depth error against training time
for every method (the mean over seeds as a line, their range as a band), and a table of the final
and half-budget evaluations, from a points CSV (internal/study/run.py).

The half-budget evaluation is the same run at half its training time, with its schedules half-way:
what a run twice as long buys over it is an upper bound of what a finished half-length run would
lose.
"""
import collections
import os

import numpy as np

from internal.study import report_data as data
from internal.study import report_plots as plots

LONG_PARTS = ('long', 'long_noise', 'long_occ_range', 'long_fixed_ratio')
# The panels of the figure: column, axis label.
PANELS = (('psnr', 'test PSNR (dB)'), ('object_psnr', 'object PSNR (dB)'),
          ('object_depth_median_rel', 'object depth error (median rel.)'))


def variant(run):
  """The curve a run belongs to: its method, FreeNeRF with a changed L_occ M or a fixed mask
  apart."""
  method = run['method']
  if run.get('density_noise_scope') == 'level':
    return f'{method} release noise'
  if method == 'freenerf' and 'long_occ_range' in run['parts']:
    return f"freenerf M={run['occ_reg_range']}"
  if method == 'freenerf' and 'long_fixed_ratio' in run['parts']:
    return f"freenerf fixed {run['fixed_ratio']:.0%}, no L_occ"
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
  kinds = data.ordered({k for k, _ in groups}, data.SCENE_ORDER)
  variants = data.ordered({v for _, v in groups}, data.METHOD_ORDER)
  return kinds, variants


def figure(groups, out_dir):
  """long_tier.png: a row per scene kind, a panel per PANELS column; one colour per method
  (FreeNeRF's M variant dashed), the seed range as a band; the legend below the figure."""
  import matplotlib.pyplot as plt  # pylint: disable=g-import-not-at-top
  kinds, variants = _order(groups)
  fig, axes = plots.grid(len(kinds), len(PANELS), width=3.6, height=2.6)
  for i, kind in enumerate(kinds):
    for j, (key, label) in enumerate(PANELS):
      ax = axes[i][j]
      for name in variants:
        seed_runs = groups.get((kind, name))
        points = curve(seed_runs, key) if seed_runs else None
        if points is None:
          continue
        seconds, mean, low, high = points
        color = plots.METHOD_COLORS.get(name.split(' ')[0])
        style = '--' if ' ' in name else '-'
        ax.plot(seconds / 60, mean, style, color=color, marker='o', markersize=3,
                label=f"{variant_name(name)}, {len(seed_runs)} seed{'s' * (len(seed_runs) > 1)}")
        ax.fill_between(seconds / 60, low, high, color=color, alpha=0.2, linewidth=0)
      plots.style_axes(ax, f'{kind}, 3 views', 'training time (min)', label, legend=False)
  handles, labels = axes[0][0].get_legend_handles_labels()
  fig.legend(handles, labels, loc='lower center', ncol=max(len(labels), 1), fontsize=8,
             frameon=False)
  fig.tight_layout(rect=(0, 0.08, 1, 1))
  path = os.path.join(out_dir, 'long_tier.png')
  fig.savefig(path, dpi=plots.DPI)
  plt.close(fig)
  return path


def _spread(values, spec):
  """'mean (a / b)': the mean of the seeds' values and each value; '–' when one is missing."""
  if not values or not all(data.finite(v) for v in values):
    return '–'
  cells = ' / '.join(format(v, spec) for v in values)
  return f'{np.mean(values):{spec}} ({cells})' if len(values) > 1 else cells


def table_rows(groups):
  """One row per (scene kind, variant): seeds, steps, ms per step, then for each PANELS column
  its value at the end and at half the budget (mean over seeds, then each seed)."""
  kinds, variants = _order(groups)
  rows = []
  for kind in kinds:
    for name in variants:
      seed_runs = groups.get((kind, name))
      if not seed_runs:
        continue
      half = [_half(r) for r in seed_runs]
      cells = [kind, variant_name(name), len(seed_runs),
               _spread([r['step'] for r in seed_runs], '.0f'),
               _spread([r['ms_per_step'] for r in seed_runs], '.0f')]
      for key, _ in PANELS:
        spec = data.FORMATS[key][1]
        cells += [_spread([r.get(key) for r in seed_runs], spec),
                  _spread([h.get(key) if h else None for h in half], spec)]
      rows.append(cells)
  return rows


def _half(run):
  """The run's evaluation nearest half its final training time."""
  target = run['train_seconds'] / 2
  return min(run['evals'], key=lambda e: abs(e['train_seconds'] - target))


def write_report(csv_path, out_dir):
  """Writes long_tier.png and results.md into out_dir; returns their paths (no figure, and a
  line saying so, when no long-tier run has finished)."""
  runs = data.group_runs(data.read_points(csv_path))
  groups = seed_groups(runs)
  os.makedirs(out_dir, exist_ok=True)
  lines = ['# The long tier', '', f'From {csv_path}.', '']
  paths = []
  if not groups:
    lines += ['No long-tier run has finished yet.', '']
  else:
    paths.append(figure(groups, out_dir))
    lines += ['![test PSNR, object PSNR and object depth error vs training time](long_tier.png)',
              '', 'Each cell: the mean over seeds, then each seed. "half": the same runs at half '
              'their training time (schedules half-way).', '']
    header = ['Scene', 'Method', 'Seeds', 'Steps', 'ms/step']
    for key, _ in PANELS:
      header += [data.FORMATS[key][0], data.FORMATS[key][0] + ' (half)']
    lines += ['| ' + ' | '.join(header) + ' |', '|' + '---|' * len(header)]
    lines += ['| ' + ' | '.join(str(c) for c in row) + ' |' for row in table_rows(groups)]
    lines += ['']
  md_path = os.path.join(out_dir, 'results.md')
  with open(md_path, 'w') as f:
    f.write('\n'.join(lines))
  return paths + [md_path]
