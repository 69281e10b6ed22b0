"""The study report's figures: each function draws the runs a comparison selected
(internal/experiments/study/report_data.py) into one PNG in out_dir and returns its path."""
import os

import matplotlib
matplotlib.use('Agg')  # Files only; no display on the study machines.
import matplotlib.pyplot as plt  # pylint: disable=g-import-not-at-top
import matplotlib.ticker  # pylint: disable=g-import-not-at-top
import numpy as np  # pylint: disable=g-import-not-at-top

from internal.experiments.study import report_data as data  # pylint: disable=g-import-not-at-top

# One colour per method and per scene kind in every figure (the two sets never share a colour);
# bars of other series in greys.
METHOD_COLORS = {'mipnerf': 'tab:blue', 'regnerf': 'tab:green', 'freenerf': 'tab:red'}
SCENE_COLORS = {'blender': 'tab:purple', 'dtu': 'tab:brown', 'llff': 'tab:olive'}
SERIES_GREYS = ('0.25', '0.55', '0.75', '0.9')
DPI = 100
# Every PSNR axis spans at least this many dB, so a 0.2 dB gap does not fill a panel.
MIN_PSNR_SPAN = 3.0


def grid(nrows, ncols, width=3.4, height=2.5):
  fig, axes = plt.subplots(nrows, ncols, figsize=(width * ncols, height * nrows), squeeze=False)
  return fig, axes


def save(fig, out_dir, name, rect=(0, 0, 1, 1)):
  """Writes `fig` as out_dir/name, laid out within `rect` (room left for a legend below), and
  closes it; returns the path."""
  path = os.path.join(out_dir, name)
  fig.tight_layout(rect=rect)
  fig.savefig(path, dpi=DPI)
  plt.close(fig)
  return path


def _points(run):
  """(train seconds, PSNR) of each of a run's evaluations that has both."""
  return [(e['train_seconds'], e['psnr']) for e in run['evals']
          if data.finite(e['train_seconds']) and data.finite(e['psnr'])]


def _curve(ax, run, **style):
  """PSNR vs train seconds of one run, a marker at each eval checkpoint."""
  points = _points(run)
  if points:
    xs, ys = zip(*points)
    ax.plot(xs, ys, marker='o', markersize=3, linewidth=1.2, **style)


def style_axes(ax, title, xlabel, ylabel, legend=True):
  if title:
    ax.set_title(title, fontsize=9)
  ax.set_xlabel(xlabel, fontsize=8)
  ax.set_ylabel(ylabel, fontsize=8)
  ax.tick_params(labelsize=7)
  ax.grid(alpha=0.3)
  if legend and ax.get_legend_handles_labels()[0]:
    ax.legend(fontsize=7)


def min_span(ax, span=MIN_PSNR_SPAN):
  """Widens the y-range of `ax` around its centre to at least `span`."""
  low, high = ax.get_ylim()
  if high - low < span:
    centre = (low + high) / 2
    ax.set_ylim(centre - span / 2, centre + span / 2)


def _style_time_axes(ax, title):
  style_axes(ax, title, 'training wall time (s)', 'test PSNR (dB)')
  min_span(ax)


def quality_vs_time(chosen, out_dir):
  """Panels scene kind x view count, one PSNR-vs-time line per method; chosen maps
  (scene_kind, num_views, method) -> run."""
  kinds = data.ordered({k[0] for k in chosen}, data.SCENE_ORDER)
  views = data.ordered({k[1] for k in chosen})
  methods = data.ordered({k[2] for k in chosen}, data.METHOD_ORDER)
  fig, axes = grid(len(kinds), len(views))
  for i, kind in enumerate(kinds):
    for j, v in enumerate(views):
      ax = axes[i][j]
      for method in methods:
        run = chosen.get((kind, v, method))
        if run:
          _curve(ax, run, color=METHOD_COLORS.get(method),
                 label=data.METHOD_NAMES.get(method, method))
      if not any(k[:2] == (kind, v) for k in chosen):
        ax.text(0.5, 0.5, 'no runs', ha='center', va='center', transform=ax.transAxes, fontsize=8)
      _style_time_axes(ax, f'{kind}, {v} views')
  fig.suptitle('Test PSNR vs training wall time', fontsize=10)
  return save(fig, out_dir, 'quality_vs_time.png')


def _noise_band(ax, run, noise):
  """The base run's PSNR curve +- `noise` (the seeds' final-PSNR spread) as a grey band: a knob's
  curve inside it is not told apart from seed noise."""
  points = _points(run)
  if points and noise:
    xs, ys = (np.array(v) for v in zip(*points))
    ax.fill_between(xs, ys - noise, ys + noise, color='0.5', alpha=0.15, linewidth=0,
                    label=f'base +- seed spread ({noise:.2f} dB)')


def knob(chosen, part, base_value, out_dir, noise=None):
  """One panel per scene kind, one PSNR-vs-time line per value of the part's knob, the base
  run's seed-noise band behind them; chosen maps (scene_kind, value) -> run."""
  name = data.KNOB_PARTS[part]
  kinds = data.ordered({k[0] for k in chosen}, data.SCENE_ORDER)
  values = data.ordered({k[1] for k in chosen})
  colors = plt.get_cmap('viridis')(np.linspace(0.0, 0.85, len(values)))
  fig, axes = grid(1, len(kinds))
  for j, kind in enumerate(kinds):
    ax = axes[0][j]
    for value, color in zip(values, colors):
      if (kind, value) in chosen:
        note = ' (base)' if data.same(value, base_value) else ''
        if note:
          _noise_band(ax, chosen[(kind, value)], noise)
        _curve(ax, chosen[(kind, value)], color=color, label=f'{name} {value}{note}')
    _style_time_axes(ax, f'{kind}, 3 views')
  fig.suptitle(f'Test PSNR vs training wall time by {name} (FreeNeRF)', fontsize=10)
  return save(fig, out_dir, f'knob_{part}.png')


def _pareto_panel(ax, xs, ys, front, xlabel, title):
  """The points, their front as a step line; the front's settings are in the report's table."""
  ax.scatter(xs, ys, s=8, color='0.6', label='all points')
  fx, fy = [xs[i] for i in front], [ys[i] for i in front]
  # Step line: the best PSNR reachable at no more cost, held until the next front point.
  ax.step(fx + [max(xs)], fy + [fy[-1]], where='post', color='tab:red', linewidth=1.2,
          label='Pareto front')
  ax.scatter(fx, fy, s=14, color='tab:red', zorder=3)
  style_axes(ax, title, xlabel, 'test PSNR (dB)', legend=False)
  min_span(ax)
  ax.legend(fontsize=7, loc='lower right')


def pareto(panels, title, render, out_dir):
  """One panel per scene kind of report_data.pareto_panels: the points and their front."""
  fig, axes = grid(1, len(panels), width=4.2, height=3.2)
  xlabel = 'render time per test image (s)' if render else 'training wall time (s)'
  for j, (kind, (_, xs, ys, _, front)) in enumerate(panels.items()):
    _pareto_panel(axes[0][j], xs, ys, front, xlabel,
                  f'{kind}, 3 views' + ('' if render else ' (every eval)'))
  fig.suptitle(title + (' (final PSNR of each run)' if render else ''), fontsize=10)
  return save(fig, out_dir, 'pareto_render.png' if render else 'pareto_train.png')


def _line_panel(ax, chosen, kinds, key, xlabel, ylabel):
  """One line per scene kind of run[key] vs x (a fraction); chosen maps (kind, x) -> run.

  Returns:
    {scene kind: line colour} of the kinds drawn.
  """
  colors = {}
  for kind in kinds:
    pts = sorted((x, chosen[(k, x)][key]) for k, x in chosen if k == kind and x is not None and
                 data.finite(chosen[(k, x)].get(key)))
    if pts:
      colors[kind] = ax.plot(*zip(*pts), marker='o', markersize=4, label=kind,
                             color=SCENE_COLORS.get(kind))[0].get_color()
  if not colors:
    ax.text(0.5, 0.5, f'{ylabel}: not measured', ha='center', va='center', transform=ax.transAxes,
            fontsize=8)
  ax.xaxis.set_major_formatter(matplotlib.ticker.PercentFormatter(1.0))
  style_axes(ax, '', xlabel, ylabel)
  if key == 'psnr':
    min_span(ax)
  return colors


def fixed_ratio(chosen, kinds, out_dir):
  """Claim 1: final PSNR and depth MAE vs the fixed visible fraction, the scheduled mask's run
  (key (kind, None)) dashed."""
  fig, axes = grid(1, 2)
  for ax, key, ylabel in ((axes[0][0], 'psnr', 'final test PSNR (dB)'),
                          (axes[0][1], 'depth_mae', 'final depth MAE (ray units)')):
    colors = _line_panel(ax, chosen, kinds, key, 'visible frequency fraction', ylabel)
    for kind, color in colors.items():
      reference = chosen.get((kind, None))
      if reference and data.finite(reference.get(key)):
        ax.axhline(reference[key], color=color, linestyle='--', linewidth=0.9)
  fig.suptitle('Fixed frequency mask: quality and depth error vs visible fraction', fontsize=10)
  return save(fig, out_dir, 'claim1_fixed_ratio.png')


def view_gaps(gaps, kinds, views, means, out_dir):
  """Claim 2: the FreeNeRF - mip-NeRF final PSNR gap vs views, per kind and their mean."""
  fig, axes = grid(1, 1, width=4.4, height=3.0)
  ax = axes[0][0]
  for kind in kinds:
    pts = [(v, gaps[(kind, v)][1] - gaps[(kind, v)][0]) for v in views if (kind, v) in gaps]
    ax.plot(*zip(*pts), marker='o', markersize=4, label=kind, color=SCENE_COLORS.get(kind))
  ax.plot(*zip(*means), color='black', linestyle='--', marker='s', markersize=4, label='mean')
  ax.axhline(0.0, color='0.5', linewidth=0.8)
  ax.set_xticks(views)
  style_axes(ax, 'Final PSNR gap vs views', 'number of training views',
              'PSNR gap FreeNeRF - mip-NeRF (dB)')
  return save(fig, out_dir, 'claim2_views.png')


def reg_length(chosen, kinds, out_dir):
  """Claim 3: final PSNR and LPIPS vs the regularization length."""
  fig, axes = grid(1, 2)
  xlabel = 'T_reg (fraction of training)'
  _line_panel(axes[0][0], chosen, kinds, 'psnr', xlabel, 'final test PSNR (dB)')
  _line_panel(axes[0][1], chosen, kinds, 'lpips', xlabel, 'final test LPIPS')
  fig.suptitle('Regularization length: PSNR vs LPIPS', fontsize=10)
  return save(fig, out_dir, 'claim3_reg_length.png')


def _bars(ax, groups, series, values, ylabel, title):
  """Grouped bars: values[(group, series)] (missing -> no bar)."""
  width = 0.8 / max(len(series), 1)
  x = np.arange(len(groups))
  for s, (name, label) in enumerate(series):
    shown = [(i, values.get((g, name))) for i, g in enumerate(groups)]
    shown = [(i, h) for i, h in shown if data.finite(h)]  # A zero bar would read as measured.
    if shown:
      at, heights = zip(*shown)
      ax.bar(x[list(at)] + (s - (len(series) - 1) / 2) * width, heights, width, label=label,
             color=SERIES_GREYS[s % len(SERIES_GREYS)], edgecolor='black', linewidth=0.5)
  ax.set_xticks(x)
  ax.set_xticklabels([str(g) if not isinstance(g, tuple) else f'{g[0]}, {g[1]} views'
                      for g in groups], fontsize=7)
  ax.set_ylabel(ylabel, fontsize=8)
  ax.set_title(title, fontsize=9)
  ax.tick_params(labelsize=7)
  ax.grid(alpha=0.3, axis='y')
  ax.legend(fontsize=7)


OCC_METRICS = (('near_weight', 'weight in first M samples'),
               ('floater_fraction', 'floater pixel fraction'),
               ('depth_mae', 'depth MAE (ray units)'))


def occ(chosen, kinds, mults, out_dir):
  """Claim 4: near-camera floaters with vs without L_occ (grouped bars per scene kind)."""
  series = [(m, 'without L_occ' if m == 0 else f'L_occ x {m:g}') for m in mults]
  fig, axes = grid(1, len(OCC_METRICS), width=3.2)
  for j, (key, ylabel) in enumerate(OCC_METRICS):
    _bars(axes[0][j], kinds, series, {k: r.get(key) for k, r in chosen.items()}, ylabel,
          data.FORMATS[key][0])
  fig.suptitle('Near-camera floaters with and without L_occ (final eval)', fontsize=10)
  return save(fig, out_dir, 'claim4_occ.png')


def mask_order(chosen, groups, out_dir):
  """Claim 5: final PSNR by mask order per (scene kind, views) group."""
  modes = data.MASK_ORDERS
  fig, axes = grid(1, 1, width=max(4.0, 1.3 * len(groups) + 1.5), height=3.0)
  _bars(axes[0][0], groups, [(m, m) for m in modes],
        {(c[:2], c[2]): r['psnr'] for c, r in chosen.items()}, 'final test PSNR (dB)',
        'Final PSNR by mask order')
  # Bars start at 0 dB: a gap of a few tenths stays as small as it is (the table has its value).
  return save(fig, out_dir, 'claim5_mask_order.png')
