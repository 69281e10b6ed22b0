"""Both DTU trees (RegNeRF's and the released FreeNeRF configs', internal/data/dtu.py LAYOUTS) through
everything that takes a DTU root: the generated writer, the loader, scripts.check_data and
scripts.reproduce, from each folder a user may pass; a tree of neither kind is one error line."""
import os

import numpy as np
import pytest

from internal.data import dtu
from internal.data import dtu_layout
from internal.data.synthetic import scenes
from internal.data.synthetic import writers
from scripts import check_data
from scripts import reproduce

# The folders a user may pass, relative to the tree's root.
GIVEN = {'regnerf': ('', 'Rectified'), 'release': ('', 'Rectified', 'Rectified/images')}
# Scan 40 keeps its masks in scanN/mask/ (dtu.MASK_SUBFOLDER_SCANS) in both trees.
SCANS = (8, 40)


@pytest.fixture(scope='module')
def trees(tmp_path_factory):
  """{layout name: root} of a 32x24 generated 'table' scene, scans 8 and 40, in each tree."""
  roots = {}
  for name in GIVEN:
    roots[name] = str(tmp_path_factory.mktemp(name))
    for scan in SCANS:
      writers.write_scene(scenes.get_scene('table'), roots[name], 32, fmt='dtu', scan=scan,
                          layout=name)
  return roots


@pytest.mark.slow
def test_the_release_tree_is_the_release_configs_paths(trees):
  root = trees['release']
  assert os.path.isfile(os.path.join(root, 'Rectified', 'images', 'scan8', 'rect_001_3_r5000.png'))
  assert os.path.isfile(os.path.join(root, 'Rectified', 'Calibration', 'cal18', 'pos_049.txt'))
  assert os.path.isfile(os.path.join(root, 'Rectified', 'mask', 'scan8', '000.png'))
  assert os.path.isfile(os.path.join(root, 'Rectified', 'mask', 'scan40', 'mask', '000.png'))
  assert sorted(os.listdir(root)) == ['Rectified', 'synthetic.json']


def test_an_unknown_layout_is_refused(tmp_path):
  with pytest.raises(ValueError, match="layout 'idr'; use one of release, regnerf"):
    writers.write_scene(scenes.get_scene('table'), str(tmp_path), 32, fmt='dtu', layout='idr')


@pytest.mark.slow
def test_both_trees_load_the_same_views(trees):
  loaded = []
  for name, root in trees.items():
    layout = dtu_layout.find_layout(root)
    loaded.append(dtu.load_dtu(layout.data_dir, 'test', 40, factor=4, mask_dir=layout.mask_dir))
  release, regnerf = loaded
  np.testing.assert_array_equal(release.images, regnerf.images)
  np.testing.assert_array_equal(release.c2w, regnerf.c2w)
  np.testing.assert_array_equal(release.masks, regnerf.masks)
  assert release.masks.any() and not release.masks.all()


@pytest.mark.slow
@pytest.mark.parametrize('name, given', [(n, g) for n, folders in GIVEN.items() for g in folders])
def test_check_data_passes_on_every_root_of_both_trees(trees, capsys, name, given):
  code = check_data.main(['--dataset', 'dtu', os.path.join(trees[name], given),
                          '--scenes', *map(str, SCANS)])
  out = capsys.readouterr().out
  assert code == 0, out
  layout_lines = [line for line in out.splitlines() if line.startswith('layout: ')]
  assert layout_lines == [f'layout: {dtu_layout.layout_at(trees[name], name).describe()}']
  scans = dtu_layout.LAYOUTS[name].scans
  calibration = os.path.relpath(dtu_layout.layout_at(trees[name], name).calibration_dir, trees[name])
  assert f'{calibration}/: 49 of 49 projection matrices' in out
  assert f'{scans}/: 2 of 2 scans' in out
  assert f'{dtu_layout.LAYOUTS[name].masks}/: test-view masks of 2 scans' in out
  assert '[ok] DTU object metrics (masked): 2 of 2 scans' in out


@pytest.mark.slow
def test_check_data_names_the_releases_folders_in_what_is_missing(trees, capsys, tmp_path):
  root = str(tmp_path / 'data')
  os.symlink(trees['release'], root)
  code = check_data.main(['--dataset', 'dtu', root, '--scenes', '8', '21'])
  out = capsys.readouterr().out
  assert code == 1
  assert 'Rectified/images/: scan folders missing: scan21' in out


def _plan_args(data_dir, *extra):
  return reproduce.make_parser().parse_args(
      ['--dataset', 'dtu', '--views', '3', '--methods', 'freenerf', '--scenes', '8', '40',
       '--data_dir', data_dir, '--out', '/o', *extra])


@pytest.mark.slow
@pytest.mark.parametrize('name, given', [(n, g) for n, folders in GIVEN.items() for g in folders])
def test_reproduce_binds_the_trees_folders(trees, name, given):
  layout = dtu_layout.layout_at(trees[name], name)
  runs = reproduce.plan(_plan_args(os.path.join(trees[name], given)))
  assert [r.name for r in runs] == ['scan8_3_freenerf', 'scan40_3_freenerf']
  assert f'Config.data_dir = "{layout.data_dir}"' in runs[1].train_cmd
  assert 'Config.dtu_scan = 40' in runs[1].train_cmd
  assert f'Config.dtu_mask_dir = "{layout.mask_dir}"' in runs[1].eval_cmd
  assert not any('dtu_mask_dir' in b for b in runs[1].train_cmd)
  custom = reproduce.plan(_plan_args(os.path.join(trees[name], given), '--mask_dir', '/m'))
  assert 'Config.dtu_mask_dir = "/m"' in custom[0].eval_cmd


@pytest.mark.slow
def test_reproduce_dry_run_on_the_release_tree(trees, capsys, tmp_path):
  code = reproduce.main(['--dataset', 'dtu', '--views', '3', '--methods', 'freenerf', '--scenes',
                         '8', '--data_dir', os.path.join(trees['release'], 'Rectified'),
                         '--out', str(tmp_path / 'runs'), '--dry_run'])
  out = capsys.readouterr().out
  assert code == 0
  images = os.path.join(trees['release'], 'Rectified', 'images')
  assert out.count(f"'Config.data_dir = \"{images}\"'") == 2  # train.py and eval.py
  assert out.count('Config.dtu_mask_dir = ') == 1


def test_reproduce_refuses_a_tree_of_neither_kind_in_one_line(tmp_path, capsys):
  os.makedirs(tmp_path / 'dtu' / 'Rectified' / 'images')  # No scan folders.
  with pytest.raises(SystemExit) as raised:
    reproduce.main(['--dataset', 'dtu', '--views', '3', '--methods', 'freenerf', '--scenes', '8',
                    '--data_dir', str(tmp_path / 'dtu'), '--out', str(tmp_path / 'runs')])
  message = str(raised.value)
  assert message.startswith('error: ') and '\n' not in message
  assert 'no DTU scan folders (scanN/)' in message
  assert not os.path.exists(tmp_path / 'runs')  # Nothing planned or started.


def test_check_data_refuses_a_tree_of_neither_kind_in_one_line(tmp_path):
  os.makedirs(tmp_path / 'Calibration' / 'cal18')
  with pytest.raises(SystemExit) as raised:
    check_data.main(['--dataset', 'dtu', str(tmp_path)])
  message = str(raised.value)
  assert message.startswith(f'error: {tmp_path}: no DTU scan folders') and '\n' not in message
