"""The numbers behind the study report's sentences: each knob value against the base setting
(step time and quality deltas, averaged over the scene kinds that have both runs) and the seed
spread of the final PSNR."""
import collections

import numpy as np

from internal.experiments.study import report_data as data


def compare(pairs):
  """The numbers of one knob comparison, averaged over the scene kinds that have both runs.

  Args:
    pairs: {scene_kind: (run with the compared setting, base run)}.

  Returns:
    dict of 'scene_kinds', the data.mean 'ms_per_step' of both sides, 'step_time_pct' and the
    '{metric}_delta' of data.QUALITY (None where a metric is missing), or None without pairs.
  """
  if not pairs:
    return None
  kinds = data.ordered(pairs, data.SCENE_ORDER)

  def side_mean(metric, which):  # which: 0 the compared run, 1 the base run.
    return data.mean(pairs[k][which][metric] for k in kinds)

  ms, base_ms = side_mean('ms_per_step', 0), side_mean('ms_per_step', 1)
  deltas = {m: (None if side_mean(m, 0) is None or side_mean(m, 1) is None
                else side_mean(m, 0) - side_mean(m, 1)) for m in data.QUALITY}
  pct = None if ms is None or not base_ms else 100.0 * (ms / base_ms - 1.0)
  return {'scene_kinds': kinds, 'ms_per_step': ms, 'base_ms_per_step': base_ms,
          'step_time_pct': pct, 'psnr_delta': deltas['psnr'], 'ssim_delta': deltas['ssim'],
          'lpips_delta': deltas['lpips'], 'depth_mae_delta': deltas['depth_mae']}

def knob_comparisons(runs, base=data.DEFAULTS):
  """{name: (key, value, base value, num_views, compare(...))} for every non-base knob value
  and for mip-NeRF at each view count."""
  out = {}
  for part, knob in data.KNOB_PARTS.items():
    chosen = data.knob_runs(runs, part, base)
    for value in data.ordered({v for _, v in chosen}):
      if data.same(value, base[knob]):
        continue
      pairs = {k: (chosen[(k, value)], chosen[(k, b)]) for k, b in chosen
               if data.same(b, base[knob]) and (k, value) in chosen}
      numbers = compare(pairs)
      if numbers:
        out[f'{knob}={value}'] = (knob, value, base[knob], base['num_views'], numbers)
  chosen = data.method_runs(runs, base=base)
  for views in data.ordered({k[1] for k in chosen}):
    pairs = {k: (chosen[(k, v, 'mipnerf')], chosen[(k, v, 'freenerf')]) for k, v, m in chosen
             if v == views and m == 'freenerf' and (k, v, 'mipnerf') in chosen}
    numbers = compare(pairs)
    if numbers:
      out[f'method=mipnerf@{views}views'] = ('method', 'mipnerf', 'freenerf', views, numbers)
  return out

def seed_spreads(runs, base=data.DEFAULTS):
  """{(scene_kind, method, num_views): (seeds, final PSNRs)} of part seeds, >= 2 seeds each."""
  chosen = data.pick_runs(data.in_part(runs, 'seeds'),
                     lambda r: (r['scene_kind'], r['method'], r['num_views'], r['seed']),
                     vary=('method', 'num_views', 'seed'), base=base)
  groups = collections.defaultdict(dict)
  for (kind, method, views, seed), run in chosen.items():
    if data.finite(run['psnr']):
      groups[(kind, method, views)][seed] = run['psnr']
  return {k: (sorted(v), [v[s] for s in sorted(v)]) for k, v in groups.items() if len(v) >= 2}

def seed_noise(spreads):
  """The spread numbers of seed_spreads(...): data.mean and largest final-PSNR spread (max - min)
  over the settings, their count and seed counts; None without spreads."""
  if not spreads:
    return None
  values = [max(p) - min(p) for _, p in spreads.values()]
  return {'mean_spread': float(np.mean(values)), 'max_spread': max(values),
          'settings': len(values), 'seed_counts': sorted({len(s) for s, _ in spreads.values()})}
