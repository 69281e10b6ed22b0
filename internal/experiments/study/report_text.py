"""The study report: results.md (a section per comparison, with its figure, table and
sentences) and headlines.json (the sentences and their numbers), from a points CSV.

A section whose part has no rows is skipped with one line. The figures come from
internal/experiments/study/report_plots.py, the runs each section shows from
internal/experiments/study/report_data.py.
"""
import json
import os

from internal.experiments.study import report_compare
from internal.experiments.study import report_data as data
from internal.experiments.study import report_plots as plots


def _fmt(value, spec):
  if not data.finite(value):
    return '–'
  return format(int(value), 'd') if spec == 'd' else format(value, spec)


def _table(header, rows):
  lines = ['| ' + ' | '.join(header) + ' |', '|' + '---|' * len(header)]
  return lines + ['| ' + ' | '.join(str(c) for c in row) + ' |' for row in rows] + ['']


def _headers(keys):
  return [data.FORMATS[k][0] for k in keys]


def _metric_cells(run, keys):
  return [_fmt(run.get(k), data.FORMATS[k][1]) for k in keys]


def _percent(value):
  return '–' if value is None else f'{value:.0%}'


def _skip(title, why):
  return [f'## {title}', '', f'Skipped: {why}.', '']


def _figure(title, path, alt=None):
  return [f'## {title}', '', f'![{alt or title}]({os.path.basename(path)})', '']


def quality_vs_time_section(runs, out_dir, base):
  """PSNR vs train time per method (parts views, regnerf) and the final evaluations."""
  title = 'Quality vs training time'
  chosen = data.method_runs(runs, ('views', 'regnerf'), base)
  if not chosen:
    return _skip(title, "no rows of parts 'views' or 'regnerf'"), None
  path = plots.quality_vs_time(chosen, out_dir)
  keys = ('train_seconds', 'step', 'ms_per_step') + data.QUALITY
  methods = data.ordered({k[2] for k in chosen}, data.METHOD_ORDER)
  rows = [[kind, v, data.METHOD_NAMES.get(m, m)] + _metric_cells(chosen[(kind, v, m)], keys)
          for kind in data.ordered({k[0] for k in chosen}, data.SCENE_ORDER)
          for v in data.ordered({k[1] for k in chosen}) for m in methods
          if (kind, v, m) in chosen]
  lines = _figure(title, path, 'PSNR vs training time') + ['Final evaluation of each run:', '']
  return lines + _table(['Scene', 'Views', 'Method'] + _headers(keys), rows), path


def knob_section(runs, out_dir, part, base):
  """PSNR vs train time at 3 views per value of one knob part, and the final evaluations."""
  knob = data.KNOB_PARTS[part]
  title = f'Knob: {knob}'
  chosen = data.knob_runs(runs, part, base)
  if not chosen:
    return _skip(title, f"no 3-view FreeNeRF rows of part '{part}'"), None
  noise = report_compare.seed_noise(report_compare.seed_spreads(runs, base))
  path = plots.knob(chosen, part, base[knob], out_dir, noise and noise['mean_spread'])
  keys = ('ms_per_step', 'train_seconds', 'step', 'compile_seconds') + data.QUALITY
  rows = [[kind, value] + _metric_cells(chosen[(kind, value)], keys)
          for kind in data.ordered({k[0] for k in chosen}, data.SCENE_ORDER)
          for value in data.ordered({k[1] for k in chosen}) if (kind, value) in chosen]
  lines = _figure(title, path, f'PSNR vs time by {knob}') + [
      f'Final evaluation per {knob} (3 views, FreeNeRF, other knobs at the defaults):', '']
  return lines + _table(['Scene', knob] + _headers(keys), rows), path


def pareto_section(runs, out_dir, base, render=False):
  """The Pareto front per scene kind at 3 views: every eval point vs train time, or every run's
  final PSNR vs render time per image."""
  cost = 'render_seconds_per_image' if render else 'train_seconds'
  title = 'Pareto front: PSNR vs ' + ('render time' if render else 'training time')
  points = data.pareto_points(runs, base, render)
  if not points:
    return _skip(title, f'no 3-view rows with {cost} and PSNR'), None
  panels = data.pareto_panels(points, base, render)
  path = plots.pareto(panels, title, render, out_dir)
  rows = []
  for kind, (pts, _, _, labels, front) in panels.items():
    for i in front:
      run, row = pts[i]
      rows.append([kind, labels[i], run['run'], row['checkpoint'],
                   _fmt(row[cost], '.3f' if render else '.1f'), _fmt(row['psnr'], '.2f')])
  lines = _figure(title, path) + ['Points on the front (highest PSNR at no more cost):', '']
  return lines + _table(['Scene', 'Setting', 'Run', 'Checkpoint', data.FORMATS[cost][0],
                         'PSNR'], rows), path


def fixed_ratio_section(runs, out_dir, base):
  """Claim 1 (Fig. 2): final PSNR and depth MAE vs the fixed visible-frequency ratio."""
  title = 'Claim 1: fixed visible-frequency ratio (Fig. 2; the grid runs it without L_occ)'
  chosen = data.fixed_ratio_runs(runs, base)
  if not any(k[1] is not None for k in chosen):
    return _skip(title, "no rows of part 'fixed_ratio' with mask_mode 'fixed'"), None
  kinds = data.ordered({k[0] for k in chosen if k[1] is not None}, data.SCENE_ORDER)
  path = plots.fixed_ratio(chosen, kinds, out_dir)
  keys = data.QUALITY + ('floater_fraction',)
  rows = []
  for kind in kinds:
    for ratio in data.ordered({k[1] for k in chosen if k[0] == kind}):
      run = chosen[(kind, ratio)]
      shown = _percent(ratio) if ratio is not None else f'– ({run["mask_mode"]} schedule)'
      rows.append([kind, shown] + _metric_cells(run, keys))
  lines = _figure(title, path) + [
      'Final evaluation per visible fraction (a row without a fraction is the run of this '
      'part with the scheduled mask, for reference; dashed in the plot):', '']
  return lines + _table(['Scene', 'Visible fraction'] + _headers(keys), rows), path


def view_gap_section(runs, out_dir, base):
  """Claim 2: the FreeNeRF - mip-NeRF final PSNR gap vs the number of views."""
  title = 'Claim 2: FreeNeRF vs mip-NeRF as views grow'
  gaps = data.view_gaps(runs, base)
  if not gaps:
    return _skip(title, "no scene kind and view count of part 'views' with both mip-NeRF and "
                 'FreeNeRF'), None
  kinds = data.ordered({k for k, _ in gaps}, data.SCENE_ORDER)
  views = data.ordered({v for _, v in gaps})
  means = data.mean_gaps(gaps, kinds, views)
  path = plots.view_gaps(gaps, kinds, views, means, out_dir)
  rows = [[kind, v, _fmt(gaps[(kind, v)][0], '.2f'), _fmt(gaps[(kind, v)][1], '.2f'),
           _fmt(gaps[(kind, v)][1] - gaps[(kind, v)][0], '+.2f')]
          for kind in kinds for v in views if (kind, v) in gaps]
  rows += [['mean', v, '', '', _fmt(m, '+.2f')] for v, m in means]
  return _figure(title, path) + _table(
      ['Scene', 'Views', 'mip-NeRF PSNR', 'FreeNeRF PSNR', 'Gap (dB)'], rows), path


def reg_length_section(runs, out_dir, base):
  """Claim 3 (Fig. 7): final PSNR and LPIPS vs the regularization length."""
  title = 'Claim 3: regularization length (Fig. 7)'
  chosen = data.reg_length_runs(runs, base)
  if not chosen:
    return _skip(title, "no FreeNeRF rows of part 'reg_length'"), None
  kinds = data.ordered({k[0] for k in chosen}, data.SCENE_ORDER)
  path = plots.reg_length(chosen, kinds, out_dir)
  rows = [[kind, _percent(r)] + _metric_cells(chosen[(kind, r)], data.QUALITY)
          for kind in kinds for r in data.ordered({k[1] for k in chosen if k[0] == kind})]
  return _figure(title, path) + _table(['Scene', 'T_reg'] + _headers(data.QUALITY), rows), path


def occ_section(runs, out_dir, base):
  """Claim 4: near-camera floaters with vs without L_occ, then the occ_range table."""
  title = 'Claim 4: occlusion regularization (L_occ) and near-camera floaters'
  chosen, kinds, mults = data.occ_runs(runs, base)
  if not chosen:
    return _skip(title, "no rows of part 'occ'"), None
  if not kinds:
    return _skip(title, "no scene kind of part 'occ' with runs with and without L_occ"), None
  path = plots.occ(chosen, kinds, mults, out_dir)
  keys = ('near_weight', 'floater_fraction', 'depth_mae', 'psnr')
  rows = [[kind, _fmt(m, 'g')] + _metric_cells(chosen[(kind, m)], keys)
          for kind in kinds for m in mults if (kind, m) in chosen]
  lines = _figure(title, path) + _table(['Scene', 'occ_reg_mult'] + _headers(keys), rows)
  return lines + occ_range_table(runs, base), path


def occ_range_table(runs, base):
  """Part 'occ_range': L_occ with its M scaled to the study's samples vs the config's M.

  near_weight is measured over each run's own span (M of S coarse samples), so only the other
  columns compare across rows.
  """
  pairs = data.occ_range_runs(runs, base)
  if not pairs:
    return []
  keys = ('floater_fraction', 'depth_mae', 'psnr', 'lpips', 'near_weight')
  rows = []
  for run, base_run in pairs:
    if base_run:
      rows.append([run['scene_kind'], 'config (paper) M'] + _metric_cells(base_run, keys))
    rows.append([run['scene_kind'], f"M = {run['occ_reg_range']}"] + _metric_cells(run, keys))
  return ['', "L_occ's range M scaled to the study's samples (part 'occ_range'; near weight is "
          "over each run's own M, so it does not compare across rows):", ''] + _table(
              ['Scene', 'M'] + _headers(keys), rows)


def mask_order_section(runs, out_dir, base):
  """Claim 5: mask order 'paper' vs 'release_jax', final PSNR per scene kind (and views)."""
  title = "Claim 5: mask order ('paper' vs 'release_jax')"
  chosen, groups = data.mask_order_runs(runs, base)
  if not chosen:
    return _skip(title, "no rows of part 'mask_order' with mask_mode paper or release_jax"), None
  if not groups:
    return _skip(title, "no scene kind of part 'mask_order' with both mask orders"), None
  path = plots.mask_order(chosen, groups, out_dir)
  rows = []
  for k, v in groups:
    paper, release = chosen[(k, v, 'paper')]['psnr'], chosen[(k, v, 'release_jax')]['psnr']
    diff = release - paper if data.finite(paper) and data.finite(release) else None
    rows.append([k, v, _fmt(paper, '.2f'), _fmt(release, '.2f'), _fmt(diff, '+.2f')])
  return _figure(title, path) + _table(['Scene', 'Views', 'paper PSNR', 'release_jax PSNR',
                                        'release_jax - paper (dB)'], rows), path


BASELINE_KEYS = ('step', 'ms_per_step', 'psnr', 'ssim', 'object_psnr', 'object_ssim',
                 'depth_mae')


def baselines_section(runs, base):
  """Part 'baselines': mip-NeRF, RegNeRF and FreeNeRF for the same training time on the
  DTU-like scene, full-image and object metrics of their final evaluation."""
  title = 'Baselines: mip-NeRF, RegNeRF and FreeNeRF for the same training time'
  chosen = data.baseline_runs(runs, base)
  if not chosen:
    return _skip(title, "no rows of part 'baselines'")
  methods = data.ordered({k[2] for k in chosen}, data.METHOD_ORDER)
  rows = [[kind, v, data.METHOD_NAMES.get(m, m)] + _metric_cells(chosen[(kind, v, m)],
                                                                 BASELINE_KEYS)
          for kind, v in sorted({k[:2] for k in chosen}, key=data.scene_rank) for m in methods
          if (kind, v, m) in chosen]
  lines = [f'## {title}', '', 'Final evaluation of each run (object metrics: over the pixels '
           "of the scene's object masks; Steps: the steps trained in the budget):", '']
  return lines + _table(['Scene', 'Views', 'Method'] + _headers(BASELINE_KEYS), rows)


def knob_sentence(key, value, base_value, num_views, numbers):
  """One sentence of a report_compare.compare(...) result."""
  parts = []
  if numbers['step_time_pct'] is not None:
    parts.append(f"step time {numbers['step_time_pct']:+.0f} % ({numbers['ms_per_step']:.1f} "
                 f"vs {numbers['base_ms_per_step']:.1f} ms)")
  psnr = numbers['psnr_delta']
  parts.append('final PSNR ' + ('n/a' if psnr is None else f'{psnr:+.2f} dB'))
  if numbers['lpips_delta'] is not None:
    parts.append(f"LPIPS {numbers['lpips_delta']:+.3f}")
  if numbers['depth_mae_delta'] is not None:
    parts.append(f"depth MAE {numbers['depth_mae_delta']:+.4f}")
  return (f'{key} {value} instead of {base_value}: ' + ', '.join(parts) +
          f' (mean over {", ".join(numbers["scene_kinds"])}; {num_views} views).')


def seed_headline(spreads):
  """The seed-noise sentence and its numbers from report_compare.seed_spreads, or None."""
  numbers = report_compare.seed_noise(spreads)
  if numbers is None:
    return None
  counts = numbers.pop('seed_counts')
  sentence = (f"Seed noise: final PSNR spreads by {numbers['mean_spread']:.2f} dB (max - min) on "
              f"average over {numbers['settings']} setting(s) with {'/'.join(map(str, counts))} "
              f"seeds each (largest {numbers['max_spread']:.2f} dB); PSNR differences below "
              'that are within seed noise.')
  return dict(sentence=sentence, **numbers)


def headlines(runs, base):
  """The generated sentences and their numbers: {name: {'sentence': ..., numbers...}}."""
  out = {}
  comparisons = report_compare.knob_comparisons(runs, base)
  for name, (key, value, base_value, views, numbers) in comparisons.items():
    out[name] = dict(sentence=knob_sentence(key, value, base_value, views, numbers), key=key,
                     value=value, base_value=base_value, num_views=views, **numbers)
  seeds = seed_headline(report_compare.seed_spreads(runs, base))
  if seeds:
    out['seed_noise'] = seeds
  return out


def sentences_section(heads):
  lines = ['## What each knob buys and costs', '',
           "Each sentence compares final evaluations (the run's last checkpoint within its "
           'wall-time budget) of runs that differ only in the named setting; step time is the mean '
           'train step (ms_per_step), deltas are the setting minus the base.', '']
  sentences = [f'- {h["sentence"]}' for k, h in heads.items() if k != 'seed_noise']
  if not sentences:
    sentences = ['Skipped: no knob or method pairs with a base run in the CSV.']
  return lines + sentences + ['']


def seed_section(runs, heads, base):
  title = 'Seed noise'
  spreads = report_compare.seed_spreads(runs, base)
  if not spreads:
    return _skip(title, "no setting of part 'seeds' with several seeds")
  rows = [[k, data.METHOD_NAMES.get(m, m), v, ' '.join(map(str, s)), _fmt(min(p), '.2f'),
           _fmt(max(p), '.2f'), _fmt(max(p) - min(p), '.2f')]
          for (k, m, v), (s, p) in sorted(spreads.items(), key=lambda i: data.scene_rank(i[0]))]
  lines = [f'## {title}', '']
  lines += _table(['Scene', 'Method', 'Views', 'Seeds', 'Min PSNR', 'Max PSNR', 'Spread (dB)'],
                  rows)
  return lines + [heads['seed_noise']['sentence'], '']


def _header(runs, rows, source, base, base_run):
  settings = ', '.join(f'{k} {v}' for k, v in base.items())
  changed = [f'{k} {data.DEFAULTS[k]} -> {base[k]}' for k in data.differences(base)]
  return ['# Accuracy vs time: generated results', '',
          f'Generated by scripts/study_report.py from `{source}`: {len(runs)} runs, '
          f'{len(rows)} rows (evaluation checkpoints).', '',
          f'Base run: {settings}' + (f' (run {base_run})' if base_run else '') + '.' +
          (f' The CSV\'s base differs from the study defaults: {", ".join(changed)}.'
           if changed else '') +
          ' Where a part holds several runs of one setting, the run closest to the base is '
          'shown. Depth MAE is in ray-parameter units of the loader.', '']


# The sections with a figure, in report order: (runs, out_dir, base) -> (lines, path or None).
FIGURE_SECTIONS = (
    [quality_vs_time_section] +
    [lambda r, o, b, p=p: knob_section(r, o, p, b) for p in data.KNOB_PARTS] +
    [pareto_section, lambda r, o, b: pareto_section(r, o, b, render=True), fixed_ratio_section,
     view_gap_section, reg_length_section, occ_section, mask_order_section])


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
    rows = data.read_points(rows_or_csv_path)
    source = source or os.fspath(rows_or_csv_path)
  else:
    rows = [data.parse_row(r) for r in rows_or_csv_path]
    source = source or 'rows given in code'
  runs = data.group_runs(rows)
  os.makedirs(out_dir, exist_ok=True)
  base, base_run = data.infer_base(runs)
  heads = headlines(runs, base)
  lines = _header(runs, rows, source, base, base_run)
  paths = []
  for section in FIGURE_SECTIONS:
    section_lines, path = section(runs, out_dir, base)
    lines += section_lines
    if path:
      paths.append(path)
  lines += baselines_section(runs, base)
  lines += sentences_section(heads) + seed_section(runs, heads, base)
  md_path = os.path.join(out_dir, 'results.md')
  with open(md_path, 'w') as f:
    f.write('\n'.join(lines))
  json_path = os.path.join(out_dir, 'headlines.json')
  with open(json_path, 'w') as f:
    json.dump(heads, f, indent=1)
  return paths + [md_path, json_path]
