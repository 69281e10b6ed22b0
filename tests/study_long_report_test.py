"""The long tier's report (internal/study/report_long.py) on rows written in code."""
import csv
import os

import numpy as np

from internal.study import report_data
from internal.study import report_long
from internal.study import run as study_run


def _rows(name, method, seed, psnrs, parts='long', occ_reg_range=''):
  """One long-tier run's rows: evaluations at 130, 260 ... s with the given test PSNRs."""
  rows = []
  for i, psnr in enumerate(psnrs):
    rows.append(dict(run=name, seed=seed, parts=parts, scene_kind='dtu', num_views=3,
                     method=method, occ_reg_range=occ_reg_range, checkpoint=i,
                     final=int(i == len(psnrs) - 1), train_seconds=130.0 * (i + 1) + seed,
                     step=100 * (i + 1), ms_per_step=650.0 + seed, psnr=psnr,
                     object_psnr=psnr - 4, object_depth_median_rel=0.5 - psnr / 100))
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


def test_curves_are_seed_means_with_their_range():
  runs = report_data.group_runs([report_data.parse_row(r) for r in ROWS])
  groups = report_long.seed_groups(runs)
  assert set(groups) == {('dtu', 'mipnerf'), ('dtu', 'freenerf'), ('dtu', 'freenerf M=4')}
  seconds, mean, low, high = report_long.curve(groups[('dtu', 'freenerf')], 'psnr')
  np.testing.assert_allclose(seconds, [130.5, 260.5, 390.5, 520.5])
  np.testing.assert_allclose(mean, [10, 12, 13.5, 15])
  np.testing.assert_allclose(low, [10, 12, 13, 14])
  np.testing.assert_allclose(high, [10, 12, 14, 16])


def test_the_table_gives_final_and_half_budget_values_per_seed():
  runs = report_data.group_runs([report_data.parse_row(r) for r in ROWS])
  rows = {r[1]: r for r in report_long.table_rows(report_long.seed_groups(runs))}
  assert list(rows) == ['mip-NeRF', 'FreeNeRF', 'FreeNeRF (M=4)']
  free = rows['FreeNeRF']
  assert free[2:5] == [2, '400 (400 / 400)', '650 (650 / 651)']
  assert free[5] == '15.00 (14.00 / 16.00)'  # Final test PSNR.
  assert free[6] == '12.00 (12.00 / 12.00)'  # At half the training time: checkpoint 1.
  assert rows['mip-NeRF'][5] == '8.50 (8.00 / 9.00)'


def test_the_report_is_written(tmp_path):
  paths = report_long.write_report(_write(ROWS, str(tmp_path / 'points.csv')),
                                   str(tmp_path / 'report'))
  assert [os.path.basename(p) for p in paths] == ['long_tier.png', 'results.md']
  assert os.path.getsize(paths[0]) > 10_000
  text = open(paths[1]).read()
  assert '| dtu | FreeNeRF | 2 |' in text and 'other' not in text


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
