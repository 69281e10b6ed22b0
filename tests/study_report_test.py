"""The study report (internal/experiments/study/report_*, scripts/study_report.py): hand-computed tables,
sentences and Pareto fronts of a synthetic CSV."""
import csv
import json

import matplotlib.image
import pytest

from internal.experiments.study import report_data
from internal.experiments.study import report_text
from scripts import study_report

COLUMNS = ('run', 'seed', 'parts', 'scene_kind', 'num_views', 'method', 'num_samples',
           'batch_size', 'net_width', 'matmul_dtype', 'reg_end_ratio', 'mask_mode', 'fixed_ratio',
           'occ_reg_mult', 'budget_seconds', 'checkpoint', 'final', 'train_seconds', 'step',
           'compile_seconds', 'ms_per_step', 'psnr', 'ssim', 'lpips', 'depth_mae', 'near_weight',
           'floater_fraction', 'render_seconds_per_image')
# The base of the synthetic rows below (the study's own base is report_data.DEFAULTS).
TEST_BASE = dict(report_data.DEFAULTS, num_samples=64, batch_size=512)
BASE_PARTS = 'views;samples;precision;fixed_ratio;occ;mask_order;seeds'


def run_rows(run, parts, scene, psnr, ms=60.0, lpips=0.3, depth=0.1, render=1.0, first=None,
             **settings):
  """Two eval rows of one run as CSV strings: checkpoint 0 at 10 s (PSNR - 5, unless `first`
  gives (seconds, PSNR)) and the final one at 20 s with the given metrics."""
  base = dict(seed=0, num_views=3, method='freenerf', num_samples=64, batch_size=512,
              net_width=64, matmul_dtype='float32', reg_end_ratio=0.9, mask_mode='paper',
              fixed_ratio='', occ_reg_mult=0.01)
  base.update(settings)
  if base['method'] != 'freenerf':
    base.update(reg_end_ratio='', mask_mode='none', occ_reg_mult=0)
  first = first or (10.0, psnr - 5.0)
  rows = []
  for checkpoint, (seconds, value) in enumerate([first, (20.0, psnr)]):
    rows.append(dict(base, run=run, parts=parts, scene_kind=scene, budget_seconds=20,
                     checkpoint=checkpoint, final=checkpoint, train_seconds=seconds,
                     step=int(seconds * 10), compile_seconds=3.0, ms_per_step=ms, psnr=value,
                     ssim=0.8, lpips=lpips, depth_mae=depth, near_weight=0.05,
                     floater_fraction=0.1, render_seconds_per_image=render))
  return rows


def synthetic_rows():
  rows = []
  rows += run_rows('base_b', BASE_PARTS, 'blender', 20.0, ms=60.0, lpips=0.30, depth=0.10)
  rows += run_rows('base_d', BASE_PARTS, 'dtu', 18.0, ms=70.0, lpips=0.40, depth=0.20)
  rows += run_rows('s32_b', 'samples', 'blender', 19.5, ms=36.0, lpips=0.31, depth=0.11,
                   render=0.5, first=(8.0, 16.0), num_samples=32)
  rows += run_rows('s32_d', 'samples', 'dtu', 17.3, ms=42.0, lpips=0.42, depth=0.23,
                   num_samples=32)
  rows += run_rows('bf16_b', 'precision', 'blender', 19.9, ms=45.0, lpips='', depth=0.10,
                   render=0.8, matmul_dtype='bfloat16')
  rows += run_rows('mip3_b', 'views', 'blender', 17.0, ms=50.0, lpips=0.5, depth=0.3,
                   render=0.9, method='mipnerf')
  rows += run_rows('mip3_d', 'views', 'dtu', 16.0, ms=50.0, lpips=0.6, depth=0.4,
                   method='mipnerf')
  rows += run_rows('free6_b', 'views', 'blender', 24.0, num_views=6)
  rows += run_rows('mip6_b', 'views', 'blender', 23.5, num_views=6, method='mipnerf')
  for name, ratio, psnr, depth in (('fix10', 0.1, 18.0, 0.15), ('fix50', 0.5, 17.0, 0.25),
                                   ('fix100', 1.0, 12.0, 0.5)):
    rows += run_rows(name, 'fixed_ratio', 'blender', psnr, depth=depth, mask_mode='fixed',
                     fixed_ratio=ratio)
  rows += run_rows('occ0_b', 'occ', 'blender', 19.0, depth=0.3, occ_reg_mult=0)
  rows[-1].update(near_weight=0.2, floater_fraction=0.3)
  rows += run_rows('release_b', 'mask_order', 'blender', 19.75, mask_mode='release_jax')
  rows += run_rows('seed1_b', 'seeds', 'blender', 20.3, seed=1)
  rows += run_rows('seed1_d', 'seeds', 'dtu', 17.6, seed=1)
  return rows


def write_csv(path, rows):
  with open(path, 'w', newline='') as f:
    writer = csv.DictWriter(f, fieldnames=COLUMNS)
    writer.writeheader()
    writer.writerows(rows)
  return path


@pytest.fixture(scope='module')
def report(tmp_path_factory):
  """The report of the synthetic CSV, written once through main() (the command line)."""
  root = tmp_path_factory.mktemp('study')
  points = write_csv(root / 'points.csv', synthetic_rows())
  heads = study_report.main(['--points', str(points), '--out', str(root / 'out')])
  return root / 'out', heads


@pytest.mark.slow
def test_pngs_are_small_valid_images(report):
  out, _ = report
  expected = {'quality_vs_time.png', 'knob_samples.png', 'knob_precision.png',
              'pareto_train.png', 'pareto_render.png', 'claim1_fixed_ratio.png',
              'claim2_views.png', 'claim4_occ.png', 'claim5_mask_order.png'}
  assert {p.name for p in out.glob('*.png')} == expected
  for name in expected:
    data = (out / name).read_bytes()
    assert data[:8] == b'\x89PNG\r\n\x1a\n', name
    assert 5_000 < len(data) < 150_000, (name, len(data))
    image = matplotlib.image.imread(out / name)
    assert image.shape[0] >= 200 and image.shape[1] >= 300, (name, image.shape)
  results = (out / 'results.md').read_text()
  for name in expected:
    assert f']({name})' in results


@pytest.mark.slow
def test_header_and_skipped_parts(report):
  results = (report[0] / 'results.md').read_text()
  assert 'from `' in results and 'points.csv`: 16 runs, 32 rows' in results
  assert "Skipped: no FreeNeRF rows of part 'reg_length'." in results
  assert "Skipped: no 3-view FreeNeRF rows of part 'batch'." in results
  assert "Skipped: no 3-view FreeNeRF rows of part 'width'." in results
  assert 'claim3_reg_length.png' not in results
  assert not (report[0] / 'claim3_reg_length.png').exists()


@pytest.mark.slow
def test_knob_sentences_are_hand_computed(report):
  results = (report[0] / 'results.md').read_text()
  # ms: (36 + 42) / 2 = 39 vs (60 + 70) / 2 = 65 -> -40 %; PSNR (-0.5 - 0.7) / 2; LPIPS
  # (0.01 + 0.02) / 2; depth (0.01 + 0.03) / 2.
  samples = ('num_samples 32 instead of 64: step time -40 % (39.0 vs 65.0 ms), final PSNR '
             '-0.60 dB, LPIPS +0.015, depth MAE +0.0200 (mean over blender, dtu; 3 views).')
  # Only blender has a bf16 run, and it has no LPIPS: the sentence leaves LPIPS out.
  bf16 = ('matmul_dtype bfloat16 instead of float32: step time -25 % (45.0 vs 60.0 ms), final '
          'PSNR -0.10 dB, depth MAE +0.0000 (mean over blender; 3 views).')
  # mip-NeRF: ms 50 vs 65 -> -23 %; PSNR 16.5 - 19; LPIPS 0.55 - 0.35; depth 0.35 - 0.15.
  mip3 = ('method mipnerf instead of freenerf: step time -23 % (50.0 vs 65.0 ms), final PSNR '
          '-2.50 dB, LPIPS +0.200, depth MAE +0.2000 (mean over blender, dtu; 3 views).')
  mip6 = ('method mipnerf instead of freenerf: step time +0 % (60.0 vs 60.0 ms), final PSNR '
          '-0.50 dB, LPIPS +0.000, depth MAE +0.0000 (mean over blender; 6 views).')
  for sentence in (samples, bf16, mip3, mip6):
    assert f'- {sentence}' in results
  _, heads = report
  assert heads['num_samples=32']['sentence'] == samples
  assert heads['num_samples=32']['step_time_pct'] == pytest.approx(-40.0)
  assert heads['num_samples=32']['psnr_delta'] == pytest.approx(-0.6)
  assert heads['matmul_dtype=bfloat16']['lpips_delta'] is None
  assert heads['method=mipnerf@3views']['psnr_delta'] == pytest.approx(-2.5)
  assert set(heads) == {'num_samples=32', 'matmul_dtype=bfloat16', 'method=mipnerf@3views',
                        'method=mipnerf@6views', 'seed_noise'}
  saved = json.loads((report[0] / 'headlines.json').read_text())
  assert saved['num_samples=32']['sentence'] == samples


@pytest.mark.slow
def test_tables_hold_the_final_values(report):
  results = (report[0] / 'results.md').read_text()
  # Knob table: scene, value, ms/step, train s, steps, compile s, PSNR, SSIM, LPIPS, depth.
  assert '| blender | 32 | 36.0 | 20.0 | 200 | 3.0 | 19.50 | 0.800 | 0.310 | 0.1100 |' in results
  assert ('| blender | bfloat16 | 45.0 | 20.0 | 200 | 3.0 | 19.90 | 0.800 | – | 0.1000 |'
          in results)
  # Fixed ratio: the sweep plus the scheduled-mask base run for reference.
  assert '| blender | 50% | 17.00 | 0.800 | 0.300 | 0.2500 | 0.1000 |' in results
  assert '| blender | 100% | 12.00 |' in results
  assert '| blender | – (paper schedule) | 20.00 |' in results
  assert '| dtu | – (paper schedule)' not in results  # dtu has no fixed-ratio run.
  # Claim 2: gaps 3.0 and 2.0 at 3 views (mean 2.5), 0.5 at 6 views.
  assert '| blender | 3 | 17.00 | 20.00 | +3.00 |' in results
  assert '| dtu | 3 | 16.00 | 18.00 | +2.00 |' in results
  assert '| mean | 3 |  |  | +2.50 |' in results
  assert '| mean | 6 |  |  | +0.50 |' in results
  # Claim 4: with L_occ first, then without.
  assert '| blender | 0.01 | 0.0500 | 0.1000 | 0.1000 | 20.00 |' in results
  assert '| blender | 0 | 0.2000 | 0.3000 | 0.3000 | 19.00 |' in results
  assert '| dtu | 0.01 |' not in results  # Only one side of the comparison.
  # Claim 5: release_jax - paper.
  assert '| blender | 3 | 20.00 | 19.75 | -0.25 |' in results
  assert '| dtu | 3 | 18.00 |' not in results
  # Seeds: spreads 0.30 (blender) and 0.40 (dtu).
  assert '| blender | FreeNeRF | 3 | 0 1 | 20.00 | 20.30 | 0.30 |' in results
  assert '| dtu | FreeNeRF | 3 | 0 1 | 17.60 | 18.00 | 0.40 |' in results
  assert 'final PSNR spreads by 0.35 dB (max - min) on average over 2 setting(s)' in results


@pytest.mark.slow
def test_pareto_tables_name_the_front_runs(report):
  results = (report[0] / 'results.md').read_text()
  train = results.split('## Pareto front: PSNR vs training time')[1].split('## ')[0]
  # Blender: S=32's first eval (8 s, 16.0 dB) beats every 10 s point (at most 20.3 - 5); at 20 s
  # the seed-1 run is best. Nothing else is on the front.
  blender = [line for line in train.splitlines() if line.startswith('| blender')]
  assert blender == ['| blender | S=32 | s32_b | 0 | 8.0 | 16.00 |',
                     '| blender | seed 1 | seed1_b | 1 | 20.0 | 20.30 |']
  render = results.split('## Pareto front: PSNR vs render time')[1].split('## ')[0]
  blender = [line.split(' | ')[1] for line in render.splitlines() if line.startswith('| blender')]
  # 0.5 s S=32 (19.5), 0.8 s bf16 (19.9), 1.0 s: seed 1 (20.3) beats the base (20.0) there.
  assert blender == ['S=32', 'bf16', 'seed 1']


def test_pareto_front_function():
  assert report_data.pareto_front([3.0], [1.0]) == [0]
  assert report_data.pareto_front([], []) == []
  # Costs 1, 2, 3 with rising quality; 4 is slower and worse than 3.
  assert report_data.pareto_front([2, 1, 3, 4], [5, 4, 6, 5.5]) == [1, 0, 2]
  # Equal cost: only the better one; equal quality: only the cheaper one.
  assert report_data.pareto_front([1, 1, 2], [3, 4, 4]) == [1]
  # Exactly equal points: the first (lowest index) only.
  assert report_data.pareto_front([1, 2, 2], [1, 5, 5]) == [0, 1]
  # Missing or NaN coordinates never count.
  assert report_data.pareto_front([1, None, 2, 0.5], [1, 9, float('nan'), None]) == [0]
  # A point better than all: alone on the front.
  assert report_data.pareto_front([5, 1, 2], [1, 2, 3]) == [1, 2]


def test_run_labels():
  label = lambda row: report_data.run_label(row, base=TEST_BASE)
  row = report_data.parse_row(run_rows('r', 'samples', 'dtu', 10.0, num_samples=32)[0])
  assert label(row) == 'S=32'
  row = report_data.parse_row(run_rows('r', 'views', 'dtu', 10.0, method='mipnerf')[0])
  assert row['reg_end_ratio'] is None and row['occ_reg_mult'] == 0.0
  assert label(row) == 'mip-NeRF'  # Its empty FreeNeRF knobs are not listed.
  row = report_data.parse_row(run_rows('r', 'x', 'dtu', 10.0, net_width=128,
                                        matmul_dtype='bfloat16', occ_reg_mult=0)[0])
  assert label(row) == 'W=128, bf16, no L_occ'
  row = report_data.parse_row(run_rows('r', 'x', 'dtu', 10.0, mask_mode='fixed',
                                        fixed_ratio=0.3)[0])
  assert label(row) == 'fixed 30%'
  assert label(report_data.parse_row(run_rows('r', 'x', 'dtu', 1.0)[0])) == (
      'base')


@pytest.mark.slow
def test_rows_in_code_and_a_quick_mode_subset(tmp_path):
  """Typed rows work as input; a CSV with only the views part skips every other figure."""
  rows = [r for r in synthetic_rows() if r['run'] in ('base_b', 'mip3_b')]
  rows = [report_data.parse_row(r) for r in rows]
  rows = [dict(r, parts=('views',)) for r in rows]
  paths = report_text.write_report(rows, tmp_path / 'out')
  names = sorted(p.rsplit('/', 1)[-1] for p in map(str, paths))
  assert names == ['claim2_views.png', 'headlines.json', 'pareto_render.png', 'pareto_train.png',
                   'quality_vs_time.png', 'results.md']
  results = (tmp_path / 'out' / 'results.md').read_text()
  assert '`rows given in code`: 2 runs, 4 rows' in results
  assert results.count('Skipped: ') == 10  # 4 knobs, claims 1 3 4 5, baselines, seeds.
  assert "Skipped: no setting of part 'seeds' with several seeds." in results
  assert '| blender | 3 | 17.00 | 20.00 | +3.00 |' in results


def test_no_rows_at_all(tmp_path):
  paths = report_text.write_report([], tmp_path)
  assert [p.rsplit('/', 1)[-1] for p in map(str, paths)] == ['results.md', 'headlines.json']
  results = (tmp_path / 'results.md').read_text()
  assert ': 0 runs, 0 rows' in results
  assert 'Skipped: no knob or method pairs with a base run in the CSV.' in results


def test_missing_column_is_an_error():
  with pytest.raises(ValueError, match='psnr'):
    report_data.parse_row({'run': 'a', 'parts': 'views', 'scene_kind': 'dtu', 'num_views': '3',
                            'method': 'freenerf', 'checkpoint': '0', 'train_seconds': '1'})


@pytest.mark.slow
def test_a_quick_mode_base_is_inferred_from_the_csv(tmp_path):
  """Quick mode's base has small knobs: sentences and labels compare with that base, not 64."""
  quick = dict(num_samples=4, batch_size=64, net_width=8)
  rows = run_rows('q_base', 'views;samples;batch', 'dtu', 10.0, ms=20.0, render=1.0, **quick)
  rows += run_rows('q_s16', 'samples', 'dtu', 11.0, ms=30.0, render=2.0,
                   **dict(quick, num_samples=16))
  rows += run_rows('q_mip', 'views', 'dtu', 9.0, ms=10.0, render=0.5, method='mipnerf', **quick)
  report_text.write_report(rows, tmp_path)
  results = (tmp_path / 'results.md').read_text()
  assert 'num_samples 4, batch_size 64, net_width 8' in results and '(run q_base)' in results
  d = report_data.DEFAULTS
  assert (f"num_samples {d['num_samples']} -> 4, batch_size {d['batch_size']} -> 64, "
          f"net_width {d['net_width']} -> 8") in results
  # ms 30 vs 20 -> +50 %; PSNR 11 - 10.
  assert ('- num_samples 16 instead of 4: step time +50 % (30.0 vs 20.0 ms), final PSNR +1.00 dB, '
          'LPIPS +0.000, depth MAE +0.0000 (mean over dtu; 3 views).') in results
  # Render front: mip-NeRF (0.5 s, 9 dB), the base (1 s, 10 dB), S=16 (2 s, 11 dB).
  render = results.split('## Pareto front: PSNR vs render time')[1].split('## ')[0]
  assert [line.split(' | ')[1] for line in render.splitlines() if line.startswith('| dtu')] == [
      'mip-NeRF', 'base', 'S=16']
  assert "Skipped: no 3-view FreeNeRF rows of part 'batch'." not in results  # Base only.


@pytest.mark.slow
def test_the_occ_range_table_sets_scaled_m_beside_the_configs_m(tmp_path):
  rows = run_rows('d_base', 'views;occ', 'dtu', 14.0, depth=0.6)
  rows += run_rows('d_no_occ', 'occ', 'dtu', 14.5, depth=0.3, occ_reg_mult=0)
  rows += run_rows('d_m3', 'occ_range', 'dtu', 14.75, depth=0.25, occ_reg_range=3)
  report_text.write_report(rows, tmp_path)
  results = (tmp_path / 'results.md').read_text()
  assert '| dtu | config (paper) M | 0.1000 | 0.6000 | 14.00 |' in results
  assert '| dtu | M = 3 | 0.1000 | 0.2500 | 14.75 |' in results
  row = report_data.parse_row(rows[-1])
  assert report_data.run_label(row, base=TEST_BASE) == 'M=3'


@pytest.mark.slow
def test_the_baselines_table_holds_full_and_object_metrics(tmp_path):
  rows = run_rows('d_free', 'views;baselines', 'dtu', 14.0, object_psnr=16.0, object_ssim=0.7)
  rows += run_rows('d_mip', 'views;baselines', 'dtu', 13.0, ms=50.0, method='mipnerf',
                   object_psnr=15.5, object_ssim=0.65)
  rows += run_rows('d_reg', 'regnerf;baselines', 'dtu', 10.0, ms=150.0, method='regnerf',
                   object_psnr=9.0, object_ssim=0.4)
  report_text.write_report(rows, tmp_path)
  section = (tmp_path / 'results.md').read_text().split('## Baselines')[1].split('## ')[0]
  # Scene, views, method, steps, ms/step, PSNR, SSIM, object PSNR, object SSIM, depth MAE.
  assert [line for line in section.splitlines() if line.startswith('| dtu')] == [
      '| dtu | 3 | mip-NeRF | 200 | 50.0 | 13.00 | 0.800 | 15.50 | 0.650 | 0.1000 |',
      '| dtu | 3 | RegNeRF | 200 | 150.0 | 10.00 | 0.800 | 9.00 | 0.400 | 0.1000 |',
      '| dtu | 3 | FreeNeRF | 200 | 60.0 | 14.00 | 0.800 | 16.00 | 0.700 | 0.1000 |']
