"""The long tier's report (internal/experiments/study/report_long.py) on rows written in code."""
import csv
import os

import numpy as np
import pytest

from internal.experiments.study import report_data
from internal.experiments.study import report_long
from internal.experiments.study import run as study_run


def _rows(name, method, seed, psnrs, parts='long', occ_reg_range='', **settings):
  """One long-tier run's rows: evaluations at 130, 260 ... s with the given test PSNRs (the other
  metrics follow from them)."""
  rows = []
  settings = dict(dict(num_samples=48, net_width=128, matmul_dtype='float32'), **settings)
  for i, psnr in enumerate(psnrs):
    rows.append(dict(run=name, seed=seed, parts=parts, scene_kind='dtu', num_views=3,
                     method=method, occ_reg_range=occ_reg_range, checkpoint=i,
                     final=int(i == len(psnrs) - 1), train_seconds=130.0 * (i + 1) + seed,
                     step=100 * (i + 1), ms_per_step=650.0 + seed, psnr=psnr,
                     object_psnr=psnr - 4, object_depth_median_rel=0.5 - psnr / 100,
                     depth_mae=1 / psnr, floater_fraction=0.3 - psnr / 100, **settings))
  return rows


def _write(rows, path):
  with open(path, 'w', newline='') as f:
    writer = csv.DictWriter(f, study_run.COLUMNS, restval='')
    writer.writeheader()
    writer.writerows(rows)
  return path


ROWS = (_rows('mip0', 'mipnerf', 0, [10, 9, 8, 8]) + _rows('mip1', 'mipnerf', 1, [11, 10, 9, 9])
        + _rows('free0', 'freenerf', 0, [10, 12, 13, 14]) + _rows('free1', 'freenerf', 1,
                                                                  [10, 12, 14, 16])
        + _rows('freeM', 'freenerf', 0, [10, 11, 12, 13], 'long_occ_range', 4)
        + _rows('other', 'freenerf', 0, [30, 30], 'views'))
KNOB_ROWS = (_rows('samples', 'freenerf', 0, [9, 11, 12, 13.5], 'long_knobs', num_samples=96)
             + _rows('bf16', 'freenerf', 0, [10, 12, 13, 14.25], 'long_knobs',
                     matmul_dtype='bfloat16')
             + _rows('bf16_1', 'freenerf', 1, [10, 12, 14, 16.75], 'long_knobs',
                     matmul_dtype='bfloat16')
             + _rows('bf16M', 'freenerf', 0, [10, 11, 12.5, 13.25], 'long_knobs_scaled_m', 4,
                     matmul_dtype='bfloat16'))
RATIO_ROWS = [dict(r, mask_mode='fixed', fixed_ratio=ratio, occ_reg_mult=0.0)
              for ratio, psnrs in ((0.75, [10, 9.5]), (0.1, [10, 11]))
              for r in _rows(f'fixed{ratio}', 'freenerf', 0, psnrs, 'long_fixed_ratio')]


def test_curves_are_seed_means_with_their_range():
  runs = report_data.group_runs([report_data.parse_row(r) for r in ROWS])
  groups = report_long.seed_groups(runs)
  assert set(groups) == {('dtu', 'mipnerf'), ('dtu', 'freenerf'), ('dtu', 'freenerf M=4')}
  seconds, mean, low, high = report_long.curve(groups[('dtu', 'freenerf')], 'psnr')
  np.testing.assert_allclose(seconds, [130.5, 260.5, 390.5, 520.5])
  np.testing.assert_allclose(mean, [10, 12, 13.5, 15])
  np.testing.assert_allclose(low, [10, 12, 13, 14])
  np.testing.assert_allclose(high, [10, 12, 14, 16])


def test_regnerf_with_another_tv_anneal_is_a_curve_of_its_own():
  rows = (_rows('reg0', 'regnerf', 0, [12, 14], tv_anneal_fraction=0.0117)
          + _rows('reg_1500', 'regnerf', 0, [8, 8], 'long_regnerf_anneal'))
  runs = report_data.group_runs([report_data.parse_row(r) for r in rows])
  groups = report_long.seed_groups(runs)
  assert [r['run'] for r in groups[('dtu', 'regnerf')]] == ['reg0']
  assert [r['run'] for r in groups[('dtu', 'regnerf TV anneal of a 1500-step run')]] == [
      'reg_1500']


def test_the_table_gives_final_and_half_budget_values_per_seed():
  runs = report_data.group_runs([report_data.parse_row(r) for r in ROWS])
  rows = {r[1]: r for r in report_long.table_rows(report_long.seed_groups(runs))}
  assert list(rows) == ['mip-NeRF', 'FreeNeRF', 'FreeNeRF (M=4)']
  free = rows['FreeNeRF']
  assert free[2:5] == [2, '400 (400 / 400)', '650 (650 / 651)']
  assert free[5] == '15.00 (14.00 / 16.00)'  # Final test PSNR.
  assert free[6] == '12.00 (12.00 / 12.00)'  # At half the training time: checkpoint 1.
  assert rows['mip-NeRF'][5] == '8.50 (8.00 / 9.00)'


def test_the_knob_table_sets_each_knob_run_against_freenerf_at_its_seed():
  runs = report_data.group_runs([report_data.parse_row(r) for r in ROWS + KNOB_ROWS])
  rows, base = report_long.knob_table(runs, report_long.seed_groups(runs))
  assert {s: r['run'] for s, r in base.items()} == {0: 'free0', 1: 'free1'}
  # One-knob settings first; L_occ's M is a knob too, and bfloat16 at that M adds to it or not.
  assert [r[0] for r in rows] == ['FreeNeRF, 9 min', 'the same runs at 4 min', '96 samples',
                                  'L_occ M = 4', 'bfloat16 matmuls',
                                  'bfloat16 matmuls, L_occ M = 4']
  assert rows[0][1:6] == [2, '400 (400 / 400)', '650 (650 / 651)', '15.00 (14.00 / 16.00)',
                          '+0.00 (+0.00 / +0.00)']
  # Checkpoint 1 of each seed, against the same seed's end.
  assert rows[1][1:3] == [2, '200 (200 / 200)']
  assert rows[1][4:6] == ['12.00 (12.00 / 12.00)', '-3.00 (-2.00 / -4.00)']
  assert rows[2][1:6] == [1, '400', '650', '13.50', '-0.50']  # Seed 0 only.
  assert rows[3][1:6] == [1, '400', '650', '13.00', '-1.00']
  assert rows[4][4:7] == ['15.50 (14.25 / 16.75)', '+0.50 (+0.25 / +0.75)',
                          '11.50 (10.25 / 12.75)']  # Object PSNR: PSNR - 4.
  assert rows[5][1:6] == [1, '400', '650', '13.25', '-0.75']  # Against M = 10, as every row.
  # Knob runs never join FreeNeRF's seed curves, nor the M variant's.
  groups = report_long.seed_groups(runs)
  assert len(groups[('dtu', 'freenerf')]) == 2
  assert [r['run'] for r in groups[('dtu', 'freenerf M=4')]] == ['freeM']


def test_a_knob_seed_without_freenerf_at_that_seed_has_no_gain():
  runs = report_data.group_runs([report_data.parse_row(r) for r in
                                 ROWS[:12] + KNOB_ROWS])  # FreeNeRF: seed 0 only.
  rows, base = report_long.knob_table(runs, report_long.seed_groups(runs))
  assert list(base) == [0] and rows[3][0] == 'bfloat16 matmuls'  # No M = 4 run here.
  assert rows[3][5] == '–'


def test_a_knob_run_that_changes_no_long_knob_is_refused():
  runs = report_data.group_runs([report_data.parse_row(r) for r in
                                 _rows('odd', 'freenerf', 0, [10], 'long_knobs')])
  with pytest.raises(ValueError, match='odd'):
    report_long.knob_label(runs[0])


def test_the_fixed_ratio_table_puts_mipnerf_at_full_visibility():
  runs = report_data.group_runs([report_data.parse_row(r) for r in ROWS + RATIO_ROWS])
  rows = report_long.fixed_ratio_table(runs, report_long.seed_groups(runs))
  assert [r[0] for r in rows] == ['10%', '75%', '100 % (mip-NeRF)']
  assert rows[0][1:4] == [1, '200', '11.00'] and rows[1][3] == '9.50'
  assert rows[2][1:4] == [2, '400 (400 / 400)', '8.50 (8.00 / 9.00)']
  # Fixed-mask runs stay out of the method curves.
  assert set(report_long.seed_groups(runs)) == {('dtu', 'mipnerf'), ('dtu', 'freenerf'),
                                                ('dtu', 'freenerf M=4')}


@pytest.mark.slow
def test_the_report_is_written(tmp_path):
  paths = report_long.write_report(
      _write(ROWS + KNOB_ROWS + RATIO_ROWS, str(tmp_path / 'points.csv')),
      str(tmp_path / 'report'))
  assert [os.path.basename(p) for p in paths] == ['long_tier.png', 'long_knobs.png',
                                                  'long_fixed_ratio.png', 'results.md']
  assert all(os.path.getsize(p) > 10_000 for p in paths[:3])
  text = open(paths[-1]).read()
  assert '| dtu | FreeNeRF | 2 |' in text and 'other' not in text
  assert ('| Scene | Method | Seeds | Depth MAE | Depth MAE (half) | Floater frac. '
          '| Floater frac. (half) |') in text
  assert ('| bfloat16 matmuls | 2 | 400 (400 / 400) | 650 (650 / 651) | 15.50 (14.25 / 16.75) '
          '| +0.50 (+0.25 / +0.75) |') in text
  assert '| 100 % (mip-NeRF) | 2 |' in text
  # The headings the next test checks for absence.
  assert '## What a knob buys' in text and "## The paper's Fig. 2" in text


def test_without_knob_or_fixed_ratio_runs_their_sections_are_left_out(tmp_path):
  methods_only = [r for r in ROWS if r['parts'] != 'long_occ_range']  # M is a knob too.
  paths = report_long.write_report(_write(methods_only, str(tmp_path / 'points.csv')),
                                   str(tmp_path / 'report'))
  assert [os.path.basename(p) for p in paths] == ['long_tier.png', 'results.md']
  text = open(paths[-1]).read()
  assert '## What a knob buys' not in text and "## The paper's Fig. 2" not in text


def test_no_finished_run_is_said_plainly(tmp_path):
  paths = report_long.write_report(_write(ROWS[-2:], str(tmp_path / 'points.csv')),
                                   str(tmp_path / 'report'))
  assert len(paths) == 1
  assert 'No long-tier run has finished yet.' in open(paths[0]).read()


def test_a_missing_metric_leaves_a_dash():
  missing = 'object_psnr'
  rows = [dict(r, **{missing: ''}) for r in _rows('m', 'mipnerf', 0, [10, 9])]
  runs = report_data.group_runs([report_data.parse_row(r) for r in rows])
  groups = report_long.seed_groups(runs)
  assert report_long.curve(groups[('dtu', 'mipnerf')], missing) is None
  assert report_long.table_rows(groups)[0][7] == '–'


def _figure(monkeypatch, tmp_path, rows):
  """The main figure of `rows` (not saved)."""
  figures = []
  monkeypatch.setattr(report_long.plots, 'save',
                      lambda fig, out_dir, name, rect=None: figures.append(fig) or name)
  runs = report_data.group_runs([report_data.parse_row(r) for r in rows])
  report_long.figure(report_long.seed_groups(runs), str(tmp_path))
  (fig,) = figures
  return fig


def _place(ax):
  spec = ax.get_subplotspec()
  return spec.rowspan.start, spec.colspan.start


NO_OBJECTS = dict(object_psnr='', object_depth_median_rel='')
LLFF = [dict(r, scene_kind='llff', **NO_OBJECTS) for r in _rows('llff0', 'freenerf', 0, [15, 16])]
BLENDER = [dict(r, scene_kind='blender', **NO_OBJECTS)
           for r in _rows('blender0', 'regnerf', 0, [17, 18])]


@pytest.mark.slow
def test_figure_shows_depth_and_floaters_on_every_scene_and_objects_where_masked(
    tmp_path, monkeypatch):
  fig = _figure(monkeypatch, tmp_path, ROWS + LLFF + BLENDER)
  labels = [label for _, label in report_long.FIGURE_PANELS]
  assert labels == ['test PSNR (dB)', 'depth error (MAE along the ray)',
                    'floater share of the pixels', 'object PSNR (dB)',
                    'object depth error (median rel.)']
  # DTU-like first with all five; the other scenes have no object masks, and no panel for them.
  assert [(_place(ax), ax.get_title(), ax.get_ylabel()) for ax in fig.axes] == (
      [((0, j), 'DTU-like (dtu), 3 views', labels[j]) for j in range(5)]
      + [((1, j), 'forward-facing (llff), 3 views', labels[j]) for j in range(3)]
      + [((2, j), 'object on white (blender), 3 views', labels[j]) for j in range(3)])
  assert all(ax.lines and not ax.texts for ax in fig.axes)
  # Each panel draws its own column: the forward-facing scene's depth MAE and floater share.
  depth, floaters = fig.axes[6].lines[0], fig.axes[7].lines[0]
  np.testing.assert_allclose(depth.get_xdata(), [130 / 60, 260 / 60])
  np.testing.assert_allclose(depth.get_ydata(), [1 / 15, 1 / 16])
  np.testing.assert_allclose(floaters.get_ydata(), [0.15, 0.14])
  (legend,) = fig.legends
  assert [t.get_text() for t in legend.get_texts()] == [
      'mip-NeRF, 2 seeds', 'FreeNeRF, 1 - 2 seeds', 'FreeNeRF (M=4), 1 seed', 'RegNeRF, 1 seed']


def test_figure_leaves_out_the_columns_nothing_measured(tmp_path, monkeypatch):
  no_depth = [dict(r, depth_mae='', floater_fraction='') for r in ROWS]
  fig = _figure(monkeypatch, tmp_path, no_depth + [dict(r, depth_mae='') for r in LLFF])
  assert [(_place(ax), ax.get_ylabel()) for ax in fig.axes] == [
      ((0, 0), 'test PSNR (dB)'), ((0, 2), 'object PSNR (dB)'),
      ((0, 3), 'object depth error (median rel.)'), ((1, 0), 'test PSNR (dB)'),
      ((1, 1), 'floater share of the pixels')]


def test_the_depth_table_covers_every_scene():
  runs = report_data.group_runs([report_data.parse_row(r) for r in ROWS + LLFF + BLENDER])
  rows = report_long.table_rows(report_long.seed_groups(runs), report_long.DEPTH_METRICS,
                                costs=False)
  assert [r[:3] for r in rows] == [['dtu', 'mip-NeRF', 2], ['dtu', 'FreeNeRF', 2],
                                   ['dtu', 'FreeNeRF (M=4)', 1], ['llff', 'FreeNeRF', 1],
                                   ['blender', 'RegNeRF', 1]]
  # Final and half-budget depth MAE, then floater share: FreeNeRF's seeds end at 14 and 16 dB.
  assert rows[1][3:] == [f'{(1 / 14 + 1 / 16) / 2:.4f} ({1 / 14:.4f} / {1 / 16:.4f})',
                         '0.0833 (0.0833 / 0.0833)', '0.1500 (0.1600 / 0.1400)',
                         '0.1800 (0.1800 / 0.1800)']
  assert rows[3][3:] == ['0.0625', '0.0667', '0.1400', '0.1500']
