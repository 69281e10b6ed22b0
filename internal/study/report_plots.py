"""The study report's figures: each function draws the runs a comparison selected
(internal/study/report_data.py) into one PNG in out_dir and returns its path."""
import os

import matplotlib
matplotlib.use('Agg')  # Files only; no display on the study machines.
import matplotlib.pyplot as plt  # pylint: disable=g-import-not-at-top
import matplotlib.ticker  # pylint: disable=g-import-not-at-top
import numpy as np  # pylint: disable=g-import-not-at-top

from internal.study import report_data as data  # pylint: disable=g-import-not-at-top

METHOD_COLORS = {'mipnerf': 'tab:blue', 'regnerf': 'tab:green', 'freenerf': 'tab:red'}
DPI = 100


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
            if data.finite(e['train_seconds']) and data.finite(e['psnr'])]
  if points:
    xs, ys = zip(*points)
    ax.plot(xs, ys, marker='o', markersize=3, linewidth=1.2, **style)


def _style_axes(ax, title, xlabel, ylabel, legend=True):
  if title:
    ax.set_title(title, fontsize=9)
  ax.set_xlabel(xlabel, fontsize=8)
  ax.set_ylabel(ylabel, fontsize=8)
  ax.tick_params(labelsize=7)
  ax.grid(alpha=0.3)
  if legend and ax.get_legend_handles_labels()[0]:
    ax.legend(fontsize=7)


def _style_time_axes(ax, title):
  _style_axes(ax, title, 'training wall time (s)', 'test PSNR (dB)')


def quality_vs_time(chosen, out_dir):
  """Panels scene kind x view count, one PSNR-vs-time line per method; chosen maps
  (scene_kind, num_views, method) -> run."""
  kinds = data.ordered({k[0] for k in chosen}, data.SCENE_ORDER)
  views = data.ordered({k[1] for k in chosen})
  methods = data.ordered({k[2] for k in chosen}, data.METHOD_ORDER)
  fig, axes = _grid(len(kinds), len(views))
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
  return _save(fig, out_dir, 'quality_vs_time.png')


def knob(chosen, part, base_value, out_dir):
  """One panel per scene kind, one PSNR-vs-time line per value of the part's knob; chosen maps
  (scene_kind, value) -> run."""
  name = data.KNOB_PARTS[part]
  kinds = data.ordered({k[0] for k in chosen}, data.SCENE_ORDER)
  values = data.ordered({k[1] for k in chosen})
  colors = plt.get_cmap('viridis')(np.linspace(0.0, 0.85, len(values)))
  fig, axes = _grid(1, len(kinds))
  for j, kind in enumerate(kinds):
    ax = axes[0][j]
    for value, color in zip(values, colors):
      if (kind, value) in chosen:
        note = ' (base)' if data.same(value, base_value) else ''
        _curve(ax, chosen[(kind, value)], color=color, label=f'{name} {value}{note}')
    _style_time_axes(ax, f'{kind}, 3 views')
  fig.suptitle(f'Test PSNR vs training wall time by {name} (FreeNeRF)', fontsize=10)
  return _save(fig, out_dir, f'knob_{part}.png')


def _pareto_panel(ax, xs, ys, labels, front, xlabel, title):
  ax.scatter(xs, ys, s=8, color='0.6', label='all points')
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
  _style_axes(ax, title, xlabel, 'test PSNR (dB)', legend=False)
  ax.legend(fontsize=7, loc='lower right')


def pareto(panels, title, render, out_dir):
  """One panel per scene kind of report_data.pareto_panels: the points and their front."""
  fig, axes = _grid(1, len(panels), width=4.2, height=3.2)
  xlabel = 'render time per test image (s)' if render else 'training wall time (s)'
  for j, (kind, (_, xs, ys, labels, front)) in enumerate(panels.items()):
    _pareto_panel(axes[0][j], xs, ys, labels, front, xlabel,
                  f'{kind}, 3 views' + ('' if render else ' (every eval)'))
  fig.suptitle(title + (' (final PSNR of each run)' if render else ''), fontsize=10)
  return _save(fig, out_dir, 'pareto_render.png' if render else 'pareto_train.png')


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
      colors[kind] = ax.plot(*zip(*pts), marker='o', markersize=4, label=kind)[0].get_color()
  if not colors:
    ax.text(0.5, 0.5, f'{ylabel}: not measured', ha='center', va='center', transform=ax.transAxes,
            fontsize=8)
  ax.xaxis.set_major_formatter(matplotlib.ticker.PercentFormatter(1.0))
  _style_axes(ax, '', xlabel, ylabel)
  return colors


def fixed_ratio(chosen, kinds, out_dir):
  """Claim 1: final PSNR and depth MAE vs the fixed visible fraction, the scheduled mask's run
  (key (kind, None)) dashed."""
  fig, axes = _grid(1, 2)
  for ax, key, ylabel in ((axes[0][0], 'psnr', 'final test PSNR (dB)'),
                          (axes[0][1], 'depth_mae', 'final depth MAE (ray units)')):
    colors = _line_panel(ax, chosen, kinds, key, 'visible frequency fraction', ylabel)
    for kind, color in colors.items():
      reference = chosen.get((kind, None))
      if reference and data.finite(reference.get(key)):
        ax.axhline(reference[key], color=color, linestyle='--', linewidth=0.9)
  fig.suptitle('Fixed frequency mask: quality and depth error vs visible fraction', fontsize=10)
  return _save(fig, out_dir, 'claim1_fixed_ratio.png')


def view_gaps(gaps, kinds, views, means, out_dir):
  """Claim 2: the FreeNeRF - mip-NeRF final PSNR gap vs views, per kind and their mean."""
  fig, axes = _grid(1, 1, width=4.4, height=3.0)
  ax = axes[0][0]
  for kind in kinds:
    pts = [(v, gaps[(kind, v)][1] - gaps[(kind, v)][0]) for v in views if (kind, v) in gaps]
    ax.plot(*zip(*pts), marker='o', markersize=4, label=kind)
  ax.plot(*zip(*means), color='black', linestyle='--', marker='s', markersize=4, label='mean')
  ax.axhline(0.0, color='0.5', linewidth=0.8)
  ax.set_xticks(views)
  _style_axes(ax, 'Final PSNR gap vs views', 'number of training views',
              'PSNR gap FreeNeRF - mip-NeRF (dB)')
  return _save(fig, out_dir, 'claim2_views.png')


def reg_length(chosen, kinds, out_dir):
  """Claim 3: final PSNR and LPIPS vs the regularization length."""
  fig, axes = _grid(1, 2)
  xlabel = 'T_reg (fraction of training)'
  _line_panel(axes[0][0], chosen, kinds, 'psnr', xlabel, 'final test PSNR (dB)')
  _line_panel(axes[0][1], chosen, kinds, 'lpips', xlabel, 'final test LPIPS')
  fig.suptitle('Regularization length: PSNR vs LPIPS', fontsize=10)
  return _save(fig, out_dir, 'claim3_reg_length.png')


def _bars(ax, groups, series, values, ylabel, title):
  """Grouped bars: values[(group, series)] (missing -> no bar)."""
  width = 0.8 / max(len(series), 1)
  x = np.arange(len(groups))
  for s, (name, label) in enumerate(series):
    shown = [(i, values.get((g, name))) for i, g in enumerate(groups)]
    shown = [(i, h) for i, h in shown if data.finite(h)]  # A zero bar would read as measured.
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


OCC_METRICS = (('near_weight', 'weight in first M samples'),
               ('floater_fraction', 'floater pixel fraction'),
               ('depth_mae', 'depth MAE (ray units)'))


def occ(chosen, kinds, mults, out_dir):
  """Claim 4: near-camera floaters with vs without L_occ (grouped bars per scene kind)."""
  series = [(m, 'without L_occ' if m == 0 else f'L_occ x {m:g}') for m in mults]
  fig, axes = _grid(1, len(OCC_METRICS), width=3.2)
  for j, (key, ylabel) in enumerate(OCC_METRICS):
    _bars(axes[0][j], kinds, series, {k: r.get(key) for k, r in chosen.items()}, ylabel,
          data.FORMATS[key][0])
  fig.suptitle('Near-camera floaters with and without L_occ (final eval)', fontsize=10)
  return _save(fig, out_dir, 'claim4_occ.png')


def mask_order(chosen, groups, out_dir):
  """Claim 5: final PSNR by mask order per (scene kind, views) group."""
  modes = data.MASK_ORDERS
  fig, axes = _grid(1, 1, width=max(4.0, 1.3 * len(groups) + 1.5), height=3.0)
  _bars(axes[0][0], groups, [(m, m) for m in modes],
        {(c[:2], c[2]): r['psnr'] for c, r in chosen.items()}, 'final test PSNR (dB)',
        'Final PSNR by mask order')
  shown = [chosen[g + (m,)]['psnr'] for g in groups for m in modes]
  shown = [v for v in shown if data.finite(v)]
  if shown:  # Bars start near the lowest value so small differences stay visible.
    axes[0][0].set_ylim(min(shown) - 1.0, max(shown) + 0.5)
  return _save(fig, out_dir, 'claim5_mask_order.png')
