"""Tests of internal/data/data_check.py and scripts/check_data.py on generated layouts, intact and
damaged (a missing scan, calibration file or mask folder, a truncated poses_bounds.npy, a wrong
image size, a missing transforms file)."""
import os
import shutil

import imageio.v3 as iio
import numpy as np
import pytest

from internal.config import configs
from internal.data import data_check
from internal.data.synthetic import scenes
from internal.data.synthetic import writers
from scripts import check_data


@pytest.fixture(scope='module')
def generated(tmp_path_factory):
  """DTU scans 8 and 21, an LLFF scene 'fern', a Blender scene 'lego' (tiny, generated)."""
  root = tmp_path_factory.mktemp('data')
  for scan in (8, 21):
    writers.write_scene(scenes.get_scene('table'), str(root / 'dtu'), 32, fmt='dtu', scan=scan)
  writers.write_scene(scenes.get_scene('forward'), str(root / 'llff' / 'fern'), 64, fmt='llff',
                      num_views=16, factors=(8,))
  writers.write_scene(scenes.get_scene('spheres'), str(root / 'blender' / 'lego'), 16,
                      num_train=100, num_val=1, num_test=4)
  return root


@pytest.fixture()
def copy(generated, tmp_path):
  def make(name):
    target = str(tmp_path / name)
    shutil.copytree(str(generated / name), target)
    return target
  return make


def run(capsys, *argv):
  code = check_data.main(list(argv))
  return code, capsys.readouterr().out


@pytest.mark.slow
def test_intact_dtu_runs_every_table(copy, capsys):
  root = copy('dtu')
  code, out = run(capsys, '--dataset', 'dtu', root, '--scenes', '8', 'scan21')
  assert code == 0, out
  assert 'Calibration/cal18/: 49 of 49' in out and 'Rectified/: 2 of 2 scans' in out
  for views in (3, 6, 9):
    assert f'[ok] DTU {views} views: 2 of 2 scenes' in out
  assert '[ok] DTU object metrics (masked): 2 of 2' in out
  assert 'missing' not in out
  assert len(out.splitlines()) <= 25


@pytest.mark.slow
def test_dtu_with_the_paper_scans_lists_the_absent_ones_on_one_line(copy, capsys):
  code, out = run(capsys, '--dataset', 'dtu', copy('dtu'))
  assert code == 1
  assert 'DTU 3 views: 2 of 15 scenes' in out
  absent = [line for line in out.splitlines() if 'scan folders missing' in line]
  assert len(absent) == 1 and 'scan30' in absent[0] and 'scan8' not in absent[0]
  assert len(out.splitlines()) <= 25


def test_missing_scan(copy, capsys):
  root = copy('dtu')
  shutil.rmtree(os.path.join(root, 'Rectified', 'scan21'))
  code, out = run(capsys, '--dataset', 'dtu', root, '--scenes', '8', '21')
  assert code == 1
  assert 'scan folders missing: scan21' in out
  assert '[--] DTU 3 views: 1 of 2 scenes (not: scan21)' in out


def test_missing_calibration_file_stops_every_scan(copy, capsys):
  root = copy('dtu')
  os.remove(os.path.join(root, 'Calibration', 'cal18', 'pos_017.txt'))
  code, out = run(capsys, '--dataset', 'dtu', root, '--scenes', '8', '21')
  assert code == 1
  assert 'Calibration/cal18/: 48 of 49' in out
  assert 'pos_017.txt: calibration file missing' in out
  assert '[--] DTU 9 views: 0 of 2 scenes' in out


def test_missing_mask_folder_only_stops_the_object_metrics(copy, capsys):
  root = copy('dtu')
  shutil.rmtree(os.path.join(root, 'idrmasks'))
  code, out = run(capsys, '--dataset', 'dtu', root, '--scenes', '8', '21')
  assert code == 1
  assert 'idrmasks/: mask folder missing' in out
  assert '[ok] DTU 3 views: 2 of 2 scenes' in out
  assert '[--] DTU object metrics (masked): 0 of 2' in out


def test_missing_test_view_image_and_mask(copy, capsys):
  root = copy('dtu')
  os.remove(os.path.join(root, 'Rectified', 'scan8', 'rect_002_3_r5000.png'))  # test id 1
  os.remove(os.path.join(root, 'idrmasks', 'scan21', '001.png'))
  code, out = run(capsys, '--dataset', 'dtu', root, '--scenes', '8', '21')
  assert code == 1
  assert 'Rectified/scan8/: 1 of the 34 used images missing (rect_002_3_r5000.png)' in out
  assert 'idrmasks/scan21/: masks of 1 of the 25 test views missing (001.png)' in out
  assert '[--] DTU 3 views: 1 of 2 scenes (not: scan8)' in out
  assert '[--] DTU object metrics (masked): 0 of 2' in out


def test_intact_llff_root_and_single_scene(copy, capsys):
  root = copy('llff')
  code, out = run(capsys, '--dataset', 'llff', root, '--scenes', 'fern')
  assert code == 0, out
  assert 'fern: 16 poses, 16 images in images_8/ of 8x6' in out
  code, out = run(capsys, '--dataset', 'llff', os.path.join(root, 'fern'))
  assert code == 0 and '[ok] LLFF 9 views: 1 of 1 scenes' in out
  code, out = run(capsys, '--dataset', 'llff', root)
  assert code == 1 and 'LLFF 3 views: 1 of 8 scenes (not: flower' in out


def test_truncated_poses_bounds(copy, capsys):
  root = copy('llff')
  path = os.path.join(root, 'fern', 'poses_bounds.npy')
  with open(path, 'rb') as f:
    data = f.read()
  with open(path, 'wb') as f:
    f.write(data[:len(data) - 100])
  code, out = run(capsys, '--dataset', 'llff', root, '--scenes', 'fern')
  assert code == 1
  assert 'fern/poses_bounds.npy: cannot read' in out
  assert '[--] LLFF 3 views: 0 of 1 scenes (not: fern)' in out


def test_wrong_image_size(copy, capsys):
  root = copy('llff')
  iio.imwrite(os.path.join(root, 'fern', 'images_8', 'image003.png'),
              np.zeros((12, 16, 3), np.uint8))
  code, out = run(capsys, '--dataset', 'llff', root, '--scenes', 'fern')
  assert code == 1
  assert 'fern/images_8/: 1 image(s) not about 8x6 (hwf / 8) (image003.png)' in out


def test_blender_intact_and_without_test_split(copy, capsys):
  root = copy('blender')
  code, out = run(capsys, '--dataset', 'blender', root, '--scenes', 'lego')
  assert code == 0 and 'lego: 100 train frames, 4 test frames, 16x16' in out
  os.remove(os.path.join(root, 'lego', 'transforms_test.json'))
  code, out = run(capsys, '--dataset', 'blender', root, '--scenes', 'lego')
  assert code == 1 and 'lego/transforms_test.json: missing' in out
  assert '[--] Blender 8 views: 0 of 1 scenes' in out


def test_not_a_folder_is_an_error(tmp_path):
  with pytest.raises(SystemExit, match='error: .* is not a folder'):
    check_data.main(['--dataset', 'dtu', str(tmp_path / 'nothing')])


@pytest.mark.parametrize('dataset', data_check.DATASETS)
def test_paper_factors_are_the_configs(dataset):
  config = configs.load_config([os.path.join(configs.CONFIG_DIR, f'{dataset}.gin')])
  assert config.factor == data_check.PAPER_FACTORS[dataset]
