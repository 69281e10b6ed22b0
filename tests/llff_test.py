"""Tests of internal/data/llff.py and the NDC camera functions on tiny generated LLFF-layout scenes."""
import os
import shutil

import imageio.v3 as iio
import numpy as np
import pytest

from internal.core import errors
from internal.data import batching
from internal.data import llff
from internal.data.synthetic import raycast
from internal.data.synthetic import scenes
from internal.data.synthetic import writers
from internal.data import views as views_lib
from internal.geometry import camera
from internal.geometry import poses as poses_lib

# mip-NeRF's footprint: a pixel of side dx gets a disc of radius dx * 2 / sqrt(12).
RADIUS_SCALE = 2.0 / np.sqrt(12.0)
SCENE = scenes.get_scene('forward')
NUM_VIEWS = 21  # test ids 0, 8, 16; 18 others


@pytest.fixture(scope='module')
def scene_dir(tmp_path_factory):
  """A 48x64 forward scene with 21 views and an images_4/ folder (12x16)."""
  out = str(tmp_path_factory.mktemp('llff'))
  writers.write_scene(SCENE, out, 64, fmt='llff', num_views=NUM_VIEWS, factors=(4,))
  return out


def _random_rays(seed, num=50):
  """World rays looking roughly along -z from near the origin: origins, directions [num, 3]."""
  rng = np.random.default_rng(seed)
  origins = rng.uniform(-0.3, 0.3, (num, 3))
  directions = np.concatenate([rng.uniform(-0.6, 0.6, (num, 2)), -np.ones((num, 1))], -1)
  return origins, directions * rng.uniform(0.5, 2.0, (num, 1))


# NDC.


def test_ndc_maps_the_near_plane_to_minus_one_and_infinity_to_one():
  focal, w, h = 30.0, 40, 30
  origins, directions = _random_rays(0)
  ndc_o, ndc_d = camera.convert_to_ndc(origins, directions, focal, w, h, near=1.0)
  np.testing.assert_allclose(ndc_o[:, 2], -1.0, atol=1e-12)  # origins on the near plane
  np.testing.assert_allclose((ndc_o + ndc_d)[:, 2], 1.0, atol=1e-12)  # t = 1 is infinity
  far_away = origins + 1e9 * directions
  np.testing.assert_allclose(camera.world_to_ndc(far_away, focal, w, h), ndc_o + ndc_d, atol=1e-6)
  plane = origins + ((-1.0 - origins[:, 2]) / directions[:, 2])[:, None] * directions
  np.testing.assert_allclose(camera.world_to_ndc(plane, focal, w, h)[:, 2], -1.0, atol=1e-12)
  np.testing.assert_allclose(camera.world_to_ndc(plane, focal, w, h), ndc_o, atol=1e-12)


def test_ndc_rays_pass_through_the_ndc_images_of_their_world_points():
  focal, w, h = 30.0, 40, 30
  origins, directions = _random_rays(1)
  ndc_o, ndc_d = camera.convert_to_ndc(origins, directions, focal, w, h)
  t_world = np.random.default_rng(2).uniform(2.0, 50.0, (len(origins), 1))
  points = origins + t_world * directions
  t_ndc = 1.0 + 1.0 / points[:, 2:]  # near = 1
  np.testing.assert_allclose(ndc_o + t_ndc * ndc_d, camera.world_to_ndc(points, focal, w, h),
                             atol=1e-9)
  np.testing.assert_allclose(camera.ndc_to_world(camera.world_to_ndc(points, focal, w, h), focal,
                                                 w, h), points, rtol=1e-9)


def test_ndc_stays_finite_for_rays_parallel_to_the_image_plane():
  origins = np.zeros((4, 3)) + [0.1, 0.2, -0.5]
  directions = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 1e-9], [0.3, 0.0, -1e-9], [0.2, 0.1, -1.0]])
  with np.errstate(all='ignore'):  # the release's formula: t = -(near + o_z) / d_z
    t = -(1.0 + origins[:, 2]) / directions[:, 2]
    assert np.isnan(origins[0, 2] + t[0] * directions[0, 2])
  with np.errstate(all='raise'):
    ndc_o, ndc_d = camera.convert_to_ndc(origins, directions, 30.0, 40, 30)
  assert np.all(np.isfinite(ndc_o)) and np.all(np.isfinite(ndc_d))
  # Equal to the rays whose z components are clipped to +-Z_EPS, sign kept (0 counts as -).
  clipped = directions.copy()
  clipped[:3, 2] = [-camera.Z_EPS, camera.Z_EPS, -camera.Z_EPS]
  expected = camera.convert_to_ndc(origins, clipped, 30.0, 40, 30)
  np.testing.assert_allclose(ndc_o, expected[0])
  np.testing.assert_allclose(ndc_d, expected[1])
  assert ndc_d[1, 2] == ndc_d[3, 2] == pytest.approx(2.0)


def test_ndc_radii_average_row_and_column_gaps():
  rows, cols = np.array([0.0, 1.0, 3.0]), np.array([0.0, 2.0, 2.5, 6.5])
  grid = np.stack(list(np.meshgrid(rows, cols, indexing='ij')) + [np.zeros((3, 4))], -1)
  radii = camera.ndc_radii(grid)[..., 0] / RADIUS_SCALE
  # The last row and column reuse the second-to-last gap (the release's dx[:, -2:-1]).
  row_gaps = np.array([1.0, 2.0, 1.0])[:, None]
  col_gaps = np.array([2.0, 0.5, 4.0, 0.5])[None, :]
  np.testing.assert_allclose(radii, (row_gaps + col_gaps) / 2)


# Split.


def test_train_views_use_python_rounding_of_a_linspace():
  rest = list(range(20))
  assert llff.train_subset(rest, 3) == [0, 10, 19]  # linspace 0, 9.5, 19
  # linspace(0, 17, 3) = 0, 8.5, 17: halves round to even (8), not up (9).
  assert llff.train_subset(list(range(18)), 3) == [0, 8, 17]
  assert llff.train_subset(list(range(18)), 6) == [0, 3, 7, 10, 14, 17]  # 3.4, 6.8, 10.2, 13.6
  assert llff.train_subset(rest, 1) == [0]
  assert llff.train_subset(rest, None) == rest


def test_split_ids():
  test = [0, 8, 16]
  assert llff.split_ids('test', NUM_VIEWS) == test
  rest = [i for i in range(NUM_VIEWS) if i not in test]
  assert llff.split_ids('train', NUM_VIEWS) == rest
  assert llff.split_ids('train', NUM_VIEWS, num_train_views=3) == [1, 10, 20]  # rest[0, 8, 17]
  assert llff.split_ids('test', NUM_VIEWS, llff_hold=5) == [0, 5, 10, 15, 20]
  assert llff.split_ids('train', 6, test_ids=[2], train_ids=[4, 0, 5], num_train_views=2) == [4, 0]
  assert llff.split_ids('train', 6, test_ids=[2, 3]) == [0, 1, 4, 5]
  with pytest.raises(errors.DatasetError, match='test views'):
    llff.split_ids('train', NUM_VIEWS, train_ids=[1, 8])
  assert views_lib.load_splits()['llff']['test_every'] == 8


def test_loader_picks_the_split_files(scene_dir):
  train = llff.load_llff(scene_dir, 'train', factor=4, num_train_views=3)
  assert train.names == ('images_4/image001.png', 'images_4/image010.png',
                         'images_4/image020.png')
  test = llff.load_llff(scene_dir, 'test', factor=4)
  np.testing.assert_array_equal(test.ids, [0, 8, 16])
  image = iio.imread(os.path.join(scene_dir, 'images_4', 'image008.png')) / 255.0
  np.testing.assert_allclose(test.images[1], image, atol=1e-6)
  assert test.images.shape == (3, 12, 16, 3)


# Cameras and rays.


def test_poses_bounds_round_trip_the_written_cameras(scene_dir):
  c2w, hwf, bounds = llff.read_poses_bounds(os.path.join(scene_dir, 'poses_bounds.npy'))
  np.testing.assert_allclose(c2w, SCENE.rig.random_poses(NUM_VIEWS, seed=[0, 0]), atol=1e-12)
  np.testing.assert_allclose(hwf, np.broadcast_to(
      [48, 64, camera.focal_from_fov(SCENE.rig.camera_angle_x, 64)], (NUM_VIEWS, 3)))
  depth = np.load(os.path.join(scene_dir, 'images', 'image005_depth.npy'))
  np.testing.assert_allclose(bounds[5], [depth[depth > 0].min(), depth.max()], rtol=1e-6)


def test_normalization_scales_the_nearest_bound_and_recentres(scene_dir):
  views = [llff.load_llff(scene_dir, split, factor=4) for split in ('train', 'test')]
  bounds = np.concatenate([v.bounds for v in views])
  assert bounds.min() == pytest.approx(1 / 0.75, rel=1e-6)
  c2w = np.concatenate([v.c2w for v in views])
  np.testing.assert_allclose(poses_lib.average_pose(c2w), np.eye(4), atol=1e-6)
  assert views[0].focal == pytest.approx(camera.focal_from_fov(SCENE.rig.camera_angle_x, 64) / 4)
  assert (views[0].near, views[0].far, views[0].ray_kind) == (0.0, 1.0, 'ndc')


def test_rays_through_ndc_and_back_hit_the_scene_at_the_stored_depth(scene_dir):
  views = llff.load_llff(scene_dir, 'train', factor=1, num_train_views=3)
  inverse = np.linalg.inv(views.transform)
  for k in range(3):
    rays = views_lib.image_rays(views, k)
    o, d = np.asarray(rays.origins, np.float64), np.asarray(rays.directions, np.float64)
    start = camera.ndc_to_world(o, views.focal, views.w, views.h)
    mid = camera.ndc_to_world(o + 0.5 * d, views.focal, views.w, views.h)
    origins = start @ inverse[:3, :3].T + inverse[:3, 3]  # the files' world frame
    directions = (mid - start) @ inverse[:3, :3].T
    t = raycast.hit_distance(SCENE, origins, directions)
    assert np.all(np.isfinite(t))  # the back wall closes the scene
    hits = start + t[..., None] * (mid - start)  # in the loader's frame
    ndc_t = 1.0 + 1.0 / hits[..., 2]
    np.testing.assert_allclose(ndc_t, views.depths[k], atol=2e-6)
    assert np.all((views.depths[k] > 0) & (views.depths[k] < 1))


def test_ray_fields_follow_the_release(scene_dir):
  views = llff.load_llff(scene_dir, 'train', factor=4, num_train_views=2)
  rays = views_lib.image_rays(views, 1)
  world_o, world_d = camera.world_rays(views.c2w[1], views.h, views.w, views.focal)
  np.testing.assert_allclose(rays.viewdirs, world_d, rtol=1e-6)  # not normalized
  lengths = np.linalg.norm(rays.viewdirs, axis=-1)
  assert lengths.min() >= 1.0 and 1.1 < lengths.max() < 1.3
  ndc_o, ndc_d = camera.convert_to_ndc(world_o, world_d, views.focal, views.w, views.h)
  np.testing.assert_allclose(rays.origins, ndc_o, atol=1e-6)
  np.testing.assert_allclose(rays.directions, ndc_d, atol=1e-5)
  np.testing.assert_allclose(rays.radii, camera.ndc_radii(ndc_o), rtol=1e-5)
  np.testing.assert_array_equal(rays.near, 0.0)
  np.testing.assert_array_equal(rays.far, 1.0)
  dataset = batching.RayDataset.from_views(views)
  assert dataset.rays.origins.shape == (2 * 12 * 16, 3)


def test_downsampled_depths_agree_with_the_centre_rays(scene_dir):
  views = llff.load_llff(scene_dir, 'test', factor=4)
  for k in range(views.num_images):
    rays = views_lib.image_rays(views, k)
    o, d = np.asarray(rays.origins, np.float64), np.asarray(rays.directions, np.float64)
    start = camera.ndc_to_world(o, views.focal, views.w, views.h)
    mid = camera.ndc_to_world(o + 0.5 * d, views.focal, views.w, views.h)
    inverse = np.linalg.inv(views.transform)
    t = raycast.hit_distance(SCENE, start @ inverse[:3, :3].T + inverse[:3, 3],
                             (mid - start) @ inverse[:3, :3].T)
    ndc_t = 1.0 + 1.0 / (start + t[..., None] * (mid - start))[..., 2]
    assert np.median(np.abs(ndc_t - views.depths[k])) < 1e-3


# Bad inputs: every case raises DatasetError with a one-line message naming the file.


@pytest.fixture(scope='module')
def small_dir(tmp_path_factory):
  out = str(tmp_path_factory.mktemp('llff_small'))
  writers.write_scene(SCENE, out, 16, fmt='llff', num_views=10, factors=(2,))
  return out


@pytest.fixture
def broken_dir(small_dir, tmp_path):
  return shutil.copytree(small_dir, str(tmp_path / 'llff'))


def _poses_path(d):
  return os.path.join(d, 'poses_bounds.npy')


def _break_missing_poses(d):
  os.remove(_poses_path(d))
  return {}, 'poses_bounds.npy'


def _break_poses_shape(d):
  np.save(_poses_path(d), np.load(_poses_path(d))[:, :15])
  return {}, 'poses_bounds.npy'


def _break_corrupt_poses(d):
  with open(_poses_path(d), 'wb') as f:
    f.write(b'not numpy')
  return {}, 'poses_bounds.npy'


def _break_negative_bound(d):
  table = np.load(_poses_path(d))
  table[3, 15] = -1.0
  np.save(_poses_path(d), table)
  return {}, 'poses_bounds.npy'


def _break_missing_folder(d):
  return {'factor': 8}, 'images_8'


def _break_image_count(d):
  os.remove(os.path.join(d, 'images_2', 'image009.png'))
  return {}, 'images_2'


def _break_image_size(d):
  iio.imwrite(os.path.join(d, 'images_2', 'image003.png'), np.zeros((3, 4, 3), np.uint8))
  return {}, 'image003.png'


def _break_wrong_folder(d):
  shutil.rmtree(os.path.join(d, 'images_2'))
  shutil.copytree(os.path.join(d, 'images'), os.path.join(d, 'images_2'))
  return {}, 'image001.png'


def _break_missing_depth(d):
  os.remove(os.path.join(d, 'images_2', 'image004_depth.npy'))
  return {}, 'image004_depth.npy'


def _break_too_many_views(d):
  return {'num_train_views': 9}, 'non-test'


def _break_ids_out_of_range(d):
  return {'train_ids': [1, 12]}, 'images_2'


BREAKS = [_break_missing_poses, _break_poses_shape, _break_corrupt_poses, _break_negative_bound,
          _break_missing_folder, _break_image_count, _break_image_size, _break_wrong_folder,
          _break_missing_depth, _break_too_many_views, _break_ids_out_of_range]


@pytest.mark.parametrize('damage', BREAKS, ids=[b.__name__[7:] for b in BREAKS])
def test_bad_inputs_raise_dataset_error_naming_the_file(broken_dir, damage):
  kwargs, file_name = damage(broken_dir)
  with pytest.raises(errors.DatasetError) as info:
    llff.load_llff(broken_dir, 'train', **{'factor': 2, **kwargs})
  message = str(info.value)
  assert file_name in message
  assert '\n' not in message


def test_error_messages_say_how_to_fix(broken_dir):
  with pytest.raises(errors.DatasetError, match='downsample the originals'):
    llff.load_llff(broken_dir, 'train', factor=8)
  os.remove(os.path.join(broken_dir, 'images_2', 'image009.png'))
  with pytest.raises(errors.DatasetError, match='holds 9 images but .* has 10 poses'):
    llff.load_llff(broken_dir, 'train', factor=2)
