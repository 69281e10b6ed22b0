"""Tests of internal/data/dtu.py (and its camera helpers) on tiny generated DTU-layout scans."""
import os
import shutil

import imageio.v3 as iio
import numpy as np
import pytest

from internal.core import errors
from internal.data import dtu
from internal.data import dtu_layout
from internal.data import image_io
from internal.data.synthetic import raycast
from internal.data.synthetic import scenes
from internal.data.synthetic import writers
from internal.data import views as views_lib
from internal.geometry import camera
from internal.geometry import poses as poses_lib

SCENE = scenes.get_scene('table')
TRAIN_IDS = [25, 22, 28, 40, 44, 48, 0, 8, 13]
TEST_IDS = [1, 2, 9, 10, 11, 12, 14, 15, 23, 24, 26, 27, 29, 30, 31, 32, 33, 34, 35, 41, 42, 43,
            45, 46, 47]
TEST_SCANS = [8, 21, 30, 31, 34, 38, 40, 41, 45, 55, 63, 82, 103, 110, 114]


@pytest.fixture(scope='module')
def root(tmp_path_factory):
  """A 60x80 synthetic scan 8 with all 49 views (images, depths, masks, calibration)."""
  out = str(tmp_path_factory.mktemp('dtu'))
  writers.write_scene(SCENE, out, 80, fmt='dtu')
  return out


def _dirs(root):
  return os.path.join(root, 'Rectified'), os.path.join(root, 'idrmasks')


def _random_camera(seed):
  """A random K (positive diagonal, skew), rotation (det +1) and translation."""
  rng = np.random.default_rng(seed)
  k = np.array([[rng.uniform(500, 3000), rng.uniform(-5, 5), rng.uniform(300, 900)],
                [0.0, rng.uniform(500, 3000), rng.uniform(200, 700)], [0.0, 0.0, 1.0]])
  q, r = np.linalg.qr(rng.normal(size=(3, 3)))
  q = q * np.sign(np.diag(r))
  if np.linalg.det(q) < 0:
    q[:, 0] = -q[:, 0]
  return k, q, rng.normal(size=3) * 100


def test_splits_file_holds_the_pixelnerf_protocol():
  splits = views_lib.load_splits()['dtu']
  assert splits['train_ids'] == TRAIN_IDS
  assert splits['test_ids'] == TEST_IDS
  assert splits['test_scans'] == TEST_SCANS
  assert dtu.excluded_ids() == [3, 4, 5, 6, 7, 16, 17, 18, 19, 20, 21, 36, 37, 38, 39]


@pytest.mark.parametrize('seed', [0, 1, 2])
@pytest.mark.parametrize('scale', [1.0, 0.013, -2.5])
def test_decomposition_recovers_k_r_t(seed, scale):
  k, rotation, t = _random_camera(seed)
  projection = scale * k @ np.concatenate([rotation, t[:, None]], axis=1)
  k2, rotation2, t2 = poses_lib.decompose_projection(projection)
  np.testing.assert_allclose(k2, k, rtol=1e-9, atol=1e-9)
  np.testing.assert_allclose(rotation2, rotation, atol=1e-12)
  np.testing.assert_allclose(t2, t, rtol=1e-9)
  assert np.linalg.det(rotation2) == pytest.approx(1.0)


def test_rq_decomposition_factors():
  m = np.random.default_rng(3).normal(size=(3, 3))
  upper, orthogonal = poses_lib.rq_decomposition(m)
  np.testing.assert_allclose(upper @ orthogonal, m, atol=1e-12)
  np.testing.assert_allclose(np.tril(upper, -1), 0.0, atol=1e-15)
  assert np.all(np.diag(upper) > 0)
  np.testing.assert_allclose(orthogonal @ orthogonal.T, np.eye(3), atol=1e-12)


def test_projection_matrix_round_trips_an_opengl_pose():
  k, _, _ = _random_camera(4)
  c2w = poses_lib.look_at([1.0, -3.0, 2.0], [0.1, 0.2, -0.3])
  k2, rotation, t = poses_lib.decompose_projection(poses_lib.projection_matrix(k, c2w))
  np.testing.assert_allclose(k2, k, rtol=1e-9)
  np.testing.assert_allclose(poses_lib.c2w_from_extrinsics(rotation, t), c2w, atol=1e-9)
  # P maps a world point to the pixel camera.project_points finds (centred K).
  k = camera.intrinsics(40.0, 30, 50)
  point = np.array([0.3, -0.2, 0.1, 1.0])
  uvw = poses_lib.projection_matrix(k, c2w) @ point
  xy, _ = camera.project_points(point[:3], c2w, 30, 50, 40.0)
  np.testing.assert_allclose(uvw[:2] / uvw[2], xy, atol=1e-9)


def test_file_names():
  assert dtu.image_file(0) == 'rect_001_3_r5000.png'
  assert dtu.image_file(48) == 'rect_049_3_r5000.png'
  assert dtu.image_file(49) == 'rect_050_3_r7000.png'
  assert dtu.image_file(4, 'max') == 'rect_005_max.png'
  assert dtu.calibration_path('/d/Rectified', 0) == '/d/Calibration/cal18/pos_001.txt'
  assert dtu.mask_path('/m', 8, 3) == '/m/scan8/003.png'
  for scan in (40, 55, 63, 110, 114):
    assert dtu.mask_path('/m', scan, 3) == f'/m/scan{scan}/mask/003.png'
  assert dtu.scan_number('scan21') == dtu.scan_number(21) == 21


def _tree(root, *scan_folders):
  """Empty scanN/ folders at `scan_folders` (paths under root); returns root."""
  for folder in scan_folders:
    os.makedirs(os.path.join(root, folder))
  return root


@pytest.mark.parametrize('name, scans, given', [
    ('regnerf', 'Rectified', ''), ('regnerf', 'Rectified', 'Rectified'),
    ('release', 'Rectified/images', ''), ('release', 'Rectified/images', 'Rectified'),
    ('release', 'Rectified/images', 'Rectified/images')])
def test_find_layout_from_each_folder_a_user_may_pass(tmp_path, name, scans, given):
  root = _tree(str(tmp_path), f'{scans}/scan8', f'{scans}/scan21')
  layout = dtu_layout.find_layout(os.path.join(root, given))
  masks = {'regnerf': 'idrmasks', 'release': 'Rectified/mask'}[name]
  assert layout == dtu_layout.Layout(name, root, os.path.join(root, scans),
                              os.path.join(os.path.dirname(os.path.join(root, scans)),
                                           'Calibration', 'cal18'),
                              os.path.join(root, masks))
  # The cameras are where the loader reads them: the scans folder's ../Calibration/cal18.
  assert layout.calibration_dir == os.path.dirname(dtu.calibration_path(layout.data_dir, 0))
  assert layout.describe().startswith({'regnerf': "RegNeRF's, in ",
                                       'release': "the FreeNeRF release's, in "}[name])


def test_find_layout_takes_a_relative_path(tmp_path, monkeypatch):
  _tree(str(tmp_path), 'data/Rectified/images/scan8')
  monkeypatch.chdir(tmp_path)
  layout = dtu_layout.find_layout('data/Rectified')
  assert (layout.name, layout.root) == ('release', str(tmp_path / 'data'))


def test_a_tree_without_scan_folders_names_the_folders_looked_in(tmp_path):
  root = _tree(str(tmp_path), 'Rectified/scans_here_not', 'Calibration/cal18')
  open(os.path.join(root, 'Rectified', 'scan8'), 'w').close()  # A file, not a scan folder.
  with pytest.raises(errors.DatasetError) as raised:
    dtu_layout.find_layout(root)
  message = str(raised.value)
  assert '\n' not in message and 'no DTU scan folders (scanN/)' in message
  assert f"{root}/Rectified/images, {root}/Rectified;" in message
  # A plan made where the data is not (scripts.reproduce --status) gets the default tree.
  assert dtu_layout.find_layout(root, 'regnerf') == dtu_layout.layout_at(root, 'regnerf')


@pytest.mark.parametrize('num_views', [3, 9])
def test_train_split_reads_the_listed_views(root, num_views):
  data_dir, _ = _dirs(root)
  views = dtu.load_dtu(data_dir, 'train', 8, num_train_views=num_views)
  ids = TRAIN_IDS[:num_views]
  assert views.names == tuple(f'scan8/rect_{i + 1:03d}_3_r5000.png' for i in ids)
  np.testing.assert_array_equal(views.ids, ids)
  assert views.images.shape == (num_views, 15, 20, 3) and views.images.dtype == np.float32
  full = iio.imread(os.path.join(data_dir, 'scan8', f'rect_{ids[-1] + 1:03d}_3_r5000.png'))
  np.testing.assert_allclose(views.images[-1], image_io.downsample(full[None] / 255.0, 4)[0],
                             atol=1e-6)
  assert (views.near, views.far, views.ray_kind) == (0.5, 3.5, 'near_origin')
  assert views.masks is None


def test_test_split_and_overrides(root):
  data_dir, _ = _dirs(root)
  assert tuple(dtu.load_dtu(data_dir, 'test', 8).ids) == tuple(TEST_IDS)
  views = dtu.load_dtu(data_dir, 'train', 'scan8', train_ids=[5, 1, 7], num_train_views=2)
  assert tuple(views.ids) == (5, 1)
  assert tuple(dtu.load_dtu(data_dir, 'test', 8, test_ids=[3, 4]).ids) == (3, 4)
  assert dtu.load_dtu(data_dir, 'train', 8).num_images == 9


def test_poses_are_recentred_and_scaled(root):
  data_dir, _ = _dirs(root)
  _, files_c2w = dtu.read_cameras(data_dir)
  everything = dtu.load_dtu(data_dir, 'test', 8, test_ids=range(49), factor=4)
  positions = everything.c2w[:, :3, 3].astype(np.float64)
  assert np.abs(positions).max() == pytest.approx(1.0, rel=1e-6)
  np.testing.assert_allclose(positions.mean(axis=0), 0.0, atol=1e-6)
  np.testing.assert_allclose(poses_lib.average_pose(everything.c2w), np.eye(4), atol=1e-6)
  transform = everything.transform
  np.testing.assert_allclose(files_c2w[:, :3, 3] @ transform[:3, :3].T + transform[:3, 3],
                             positions, atol=1e-6)
  rotations = everything.c2w[:, :3, :3].astype(np.float64)
  np.testing.assert_allclose(rotations @ rotations.transpose(0, 2, 1), np.broadcast_to(
      np.eye(3), (49, 3, 3)), atol=1e-6)
  # Every split carries the whole rig (RegNeRF's random poses), in the same frame as its views.
  train = dtu.load_dtu(data_dir, 'train', 8, num_train_views=3)
  np.testing.assert_array_equal(train.rig_c2w, everything.c2w)
  np.testing.assert_array_equal(train.rig_c2w[train.ids], train.c2w)


def _file_frame_rays(views, k):
  """float64 origins and directions [H, W, 3] of view k's rays in the files' world frame."""
  rays = views_lib.image_rays(views, k)
  inverse = np.linalg.inv(views.transform)
  origins = np.asarray(rays.origins, np.float64) @ inverse[:3, :3].T + inverse[:3, 3]
  return origins, np.asarray(rays.directions, np.float64) @ inverse[:3, :3].T


def test_rays_hit_the_analytic_scene_at_the_stored_depth(root):
  data_dir, _ = _dirs(root)
  views = dtu.load_dtu(data_dir, 'train', 8, factor=1, num_train_views=3)
  rng = np.random.default_rng(0)
  for k in range(3):
    rays = views_lib.image_rays(views, k)
    np.testing.assert_allclose(rays.origins[..., 2], 0.0, atol=1e-5)  # near_origin
    fy = views.intrinsics[k, 1, 1]
    np.testing.assert_allclose(rays.radii, 2 / np.sqrt(12) / fy, rtol=1e-4)
    i, j = rng.integers(views.h, size=300), rng.integers(views.w, size=300)
    origins, directions = _file_frame_rays(views, k)
    depth = views.depths[k, i, j].astype(np.float64)
    hit = depth > 0
    assert hit.sum() > 100 and (~hit).sum() > 5
    t = raycast.hit_distance(SCENE, origins[i, j], directions[i, j])
    np.testing.assert_allclose(t[hit], depth[hit], rtol=1e-5)
    assert np.all(np.isinf(t[~hit]))
    assert np.all((depth[hit] > views.near) & (depth[hit] < views.far))


def test_downsampled_intrinsics_average_the_full_resolution_rays(root):
  data_dir, _ = _dirs(root)
  full = dtu.load_dtu(data_dir, 'train', 8, factor=1, num_train_views=2)
  quarter = dtu.load_dtu(data_dir, 'train', 8, factor=4, num_train_views=2)
  np.testing.assert_allclose(quarter.intrinsics, np.diag([0.25, 0.25, 1]) @ full.intrinsics,
                             rtol=1e-6)
  cx, cy = full.intrinsics[0, 0, 2], full.intrinsics[0, 1, 2]
  # Continuous coordinates: c / 4; in OpenCV's integer-centre coordinates: (c' + 0.5) / 4 - 0.5.
  assert quarter.intrinsics[0, 0, 2] == pytest.approx(cx / 4)
  assert quarter.intrinsics[0, 1, 2] - 0.5 == pytest.approx(((cy - 0.5) + 0.5) / 4 - 0.5)
  for k in range(2):
    fine = views_lib.image_rays(full, k).directions.astype(np.float64)
    coarse = views_lib.image_rays(quarter, k).directions.astype(np.float64)
    blocks = fine.reshape(15, 4, 20, 4, 3).mean(axis=(1, 3))
    np.testing.assert_allclose(coarse, blocks, atol=1e-6)


def _object_hits(views, k):
  """[H, W] bool: the loader's ray of each pixel of view k hits an object (not the table)."""
  origins, directions = _file_frame_rays(views, k)
  _, index = raycast.intersect(SCENE, origins.reshape(-1, 3), directions.reshape(-1, 3))
  return ((index >= 0) & (index < len(SCENE.objects))).reshape(views.h, views.w)


def test_masks_align_with_the_objects(root):
  data_dir, mask_dir = _dirs(root)
  kwargs = dict(test_ids=[1, 30], mask_dir=mask_dir)
  full = dtu.load_dtu(data_dir, 'test', 8, factor=1, **kwargs)
  area = dtu.load_dtu(data_dir, 'test', 8, factor=4, **kwargs)
  released = dtu.load_dtu(data_dir, 'test', 8, factor=4, resize_mode='released', **kwargs)
  assert full.masks.dtype == bool and area.masks.shape == (2, 15, 20)
  for k in range(2):
    hits = _object_hits(full, k)
    np.testing.assert_array_equal(full.masks[k], hits)
    assert 0.1 < hits.mean() < 0.8
    blocks = hits.reshape(15, 4, 20, 4)
    np.testing.assert_array_equal(area.masks[k], blocks.all(axis=(1, 3)))
    np.testing.assert_array_equal(released.masks[k], blocks[:, 1:3, :, 1:3].all(axis=(1, 3)))
    assert area.masks[k].sum() < released.masks[k].sum()
    assert np.all(_object_hits(area, k)[area.masks[k]])


def test_resize_modes_on_hand_computed_arrays():
  x = np.array([[0, 1, 2, 3], [4, 5, 6, 7], [8, 9, 10, 11], [12, 13, 14, 100]], float)[None]
  np.testing.assert_allclose(dtu.resize(x, 4, 'area'), [[[205 / 16]]])
  np.testing.assert_allclose(dtu.resize(x, 4, 'released'), [[[7.5]]])  # (5 + 6 + 9 + 10) / 4
  halves = [[[2.5, 4.5], [10.5, 33.75]]]
  np.testing.assert_allclose(dtu.resize(x, 2, 'area'), halves)
  np.testing.assert_allclose(dtu.resize(x, 2, 'released'), halves)
  odd = np.arange(9.0).reshape(1, 3, 3) ** 2
  np.testing.assert_allclose(dtu.resize(odd, 3, 'released'), [[[16.0]]])  # the centre pixel
  six = np.arange(36.0).reshape(1, 6, 6) ** 2
  np.testing.assert_allclose(dtu.resize(six, 6, 'released'), [[[np.mean(six[0, 2:4, 2:4])]]])
  np.testing.assert_array_equal(dtu.resize(x, 1, 'released'), x)
  with pytest.raises(ValueError, match='resize mode'):
    dtu.resize(x, 2, 'bilinear')


def test_released_mode_is_the_mean_of_the_central_2x2_at_factor_4(root):
  x = np.random.default_rng(0).uniform(size=(2, 8, 12, 3))
  central = (x[:, 1::4, 1::4] + x[:, 1::4, 2::4] + x[:, 2::4, 1::4] + x[:, 2::4, 2::4]) / 4
  np.testing.assert_allclose(dtu.resize(x, 4, 'released'), central, atol=1e-12)
  data_dir, _ = _dirs(root)
  views = dtu.load_dtu(data_dir, 'train', 8, num_train_views=1, resize_mode='released')
  full = iio.imread(os.path.join(data_dir, 'scan8', 'rect_026_3_r5000.png'))[None] / 255.0
  np.testing.assert_allclose(views.images, dtu.downsample_released(full, 4), atol=1e-6)


def test_mask_threshold(tmp_path):
  grey = np.array([[0, 127, 128], [200, 254, 255]], np.uint8)
  iio.imwrite(tmp_path / 'grey.png', grey)
  iio.imwrite(tmp_path / 'rgb.png', np.stack([grey, grey, np.full_like(grey, 255)], -1))
  for name in ('grey.png', 'rgb.png'):
    np.testing.assert_array_equal(dtu.read_mask(str(tmp_path / name)), grey == 255)
    np.testing.assert_array_equal(dtu.read_mask(str(tmp_path / name), 128), grey >= 128)


def test_depths_follow_the_resize_mode(root):
  data_dir, _ = _dirs(root)
  released = dtu.load_dtu(data_dir, 'train', 8, num_train_views=1, resize_mode='released')
  area = dtu.load_dtu(data_dir, 'train', 8, num_train_views=1)
  hits = (released.depths > 0) & (area.depths > 0)
  assert hits.mean() > 0.5
  assert np.median(np.abs(released.depths - area.depths)[hits]) < 0.02


# Bad inputs: every case raises DatasetError with a one-line message naming the file.


@pytest.fixture(scope='module')
def small_root(tmp_path_factory):
  out = str(tmp_path_factory.mktemp('dtu_small'))
  writers.write_scene(SCENE, out, 16, fmt='dtu')
  return out


@pytest.fixture
def broken_root(small_root, tmp_path):
  return shutil.copytree(small_root, str(tmp_path / 'dtu'))


def _calibration(root, i):
  return os.path.join(root, 'Calibration', 'cal18', f'pos_{i:03d}.txt')


def _break_missing_scan(root):
  return {'scan': 21}, 'scan21'


def _break_missing_image(root):
  os.remove(os.path.join(root, 'Rectified', 'scan8', 'rect_023_3_r5000.png'))
  return {}, 'rect_023_3_r5000.png'


def _break_missing_calibration(root):
  os.remove(_calibration(root, 17))  # an excluded view: every camera sets the re-centring
  return {}, 'pos_017.txt'


def _break_garbled_calibration(root):
  with open(_calibration(root, 3), 'w') as f:
    f.write('1 2 3 4\n5 six 7 8\n9 10 11 12\n')
  return {}, 'pos_003.txt'


def _break_binary_calibration(root):
  with open(_calibration(root, 3), 'wb') as f:
    f.write(b'\xff\xfe\x00garbage')
  return {}, 'pos_003.txt'


def _break_wrong_count(root):
  with open(_calibration(root, 5), 'w') as f:
    f.write('1 2 3 4\n5 6 7 8\n9 10 11\n')
  return {}, 'pos_005.txt'


def _break_singular_calibration(root):
  with open(_calibration(root, 6), 'w') as f:
    f.write('1 2 3 4\n2 4 6 8\n0 0 0 1\n')
  return {}, 'pos_006.txt'


def _break_missing_mask(root):
  os.remove(os.path.join(root, 'idrmasks', 'scan8', '022.png'))
  return {'mask_dir': os.path.join(root, 'idrmasks')}, '022.png'


def _break_mask_size(root):
  iio.imwrite(os.path.join(root, 'idrmasks', 'scan8', '025.png'), np.zeros((4, 4), np.uint8))
  return {'mask_dir': os.path.join(root, 'idrmasks')}, '025.png'


def _break_missing_depth(root):
  os.remove(os.path.join(root, 'Rectified', 'scan8', 'rect_029_depth.npy'))
  return {}, 'rect_029_depth.npy'


def _break_factor(root):
  return {'factor': 3}, 'rect_026_3_r5000.png'


def _break_too_many_views(root):
  return {'num_train_views': 10}, 'splits.json'


def _break_ids_out_of_range(root):
  return {'train_ids': [3, 49]}, 'scan8'


def _break_light(root):
  return {'light': '9'}, 'Rectified'


BREAKS = [_break_missing_scan, _break_missing_image, _break_missing_calibration,
          _break_garbled_calibration, _break_binary_calibration, _break_wrong_count,
          _break_singular_calibration, _break_missing_mask, _break_mask_size,
          _break_missing_depth, _break_factor, _break_too_many_views, _break_ids_out_of_range,
          _break_light]


@pytest.mark.parametrize('damage', BREAKS, ids=[b.__name__[7:] for b in BREAKS])
def test_bad_inputs_raise_dataset_error_naming_the_file(broken_root, damage):
  kwargs, file_name = damage(broken_root)
  kwargs = {'scan': 8, **kwargs}
  with pytest.raises(errors.DatasetError) as info:
    dtu.load_dtu(os.path.join(broken_root, 'Rectified'), 'train', **kwargs)
  message = str(info.value)
  assert file_name in message
  assert '\n' not in message
