"""Tests of internal/data/blender.py (the Blender loader) on tiny generated scenes."""
import dataclasses
import json
import os
import shutil

import imageio.v3 as iio
import numpy as np
import pytest

from internal.core import errors
from internal.data import blender
from internal.data import image_io
from internal.data.synthetic import raycast
from internal.data.synthetic import scenes
from internal.data.synthetic import writers
from internal.data import views as views_lib
from internal.geometry import camera

FEW_SHOT_IDS = [26, 86, 2, 55, 75, 93, 16, 73, 8]
SCENE = scenes.get_scene('spheres')


@pytest.fixture(scope='module')
def blender_dir(tmp_path_factory):
  """A 32x32 spheres scene with enough train frames for the few-shot ids, and 30 test frames."""
  out = str(tmp_path_factory.mktemp('spheres32'))
  writers.write_scene(SCENE, out, 32, num_train=94, num_val=2, num_test=30)
  return out


@pytest.fixture(scope='module')
def small_dir(tmp_path_factory):
  """A 16x16 spheres scene with 4 train, 1 val and 3 test frames."""
  out = str(tmp_path_factory.mktemp('spheres16'))
  writers.write_scene(SCENE, out, 16, num_train=4, num_val=1, num_test=3)
  return out


@pytest.fixture
def broken_dir(small_dir, tmp_path):
  """A fresh copy of small_dir to damage."""
  return shutil.copytree(small_dir, str(tmp_path / 'scene'))


def test_splits_file_holds_the_protocol():
  splits = views_lib.load_splits()
  assert splits['blender']['train_ids'] == FEW_SHOT_IDS
  assert splits['blender']['num_test_views'] == 25


def test_views_fields(blender_dir):
  views = blender.load_blender(blender_dir, 'val')
  assert views.images.shape == (2, 32, 32, 3) and views.images.dtype == np.float32
  assert views.alphas.shape == (2, 32, 32)
  assert views.depths.shape == (2, 32, 32)
  assert views.c2w.shape == (2, 4, 4)
  assert (views.h, views.w, views.near, views.far) == (32, 32, 2.0, 6.0)
  assert views.focal == pytest.approx(camera.focal_from_fov(0.6911112070083618, 32))
  assert views.names == ('./val/r_0', './val/r_1')


def test_views_defaults_leave_blender_as_it_was(blender_dir):
  views = blender.load_blender(blender_dir, 'val')
  assert views.ray_kind == 'pinhole'
  assert views.masks is None and views.intrinsics is None and views.transform is None
  assert views.bounds is None
  with pytest.raises(ValueError, match='ray_kind'):
    dataclasses.replace(views, ray_kind='fisheye')


@pytest.mark.parametrize('num_views', [3, 9])
def test_few_shot_train_split_picks_the_listed_frames(blender_dir, num_views):
  views = blender.load_blender(blender_dir, 'train', num_train_views=num_views)
  ids = FEW_SHOT_IDS[:num_views]
  assert views.names == tuple(f'./train/r_{i}' for i in ids)
  with open(os.path.join(blender_dir, 'transforms_train.json')) as f:
    frames = json.load(f)['frames']
  np.testing.assert_allclose(views.c2w, [frames[i]['transform_matrix'] for i in ids], rtol=1e-6)
  image = iio.imread(os.path.join(blender_dir, f'train/r_{ids[-1]}.png')).astype(np.float32) / 255
  rgb = image[..., :3] * image[..., 3:] + 1 - image[..., 3:]
  np.testing.assert_allclose(views.images[-1], rgb, atol=1e-6)


def test_train_split_overrides(blender_dir):
  assert blender.load_blender(blender_dir, 'train').num_images == 94
  views = blender.load_blender(blender_dir, 'train', train_ids=[5, 1, 7], num_train_views=2)
  assert views.names == ('./train/r_5', './train/r_1')
  views = blender.load_blender(blender_dir, 'train', train_ids=[4, 0])
  assert views.names == ('./train/r_4', './train/r_0')


def test_test_split_is_sampled_evenly(blender_dir, small_dir):
  views = blender.load_blender(blender_dir, 'test')
  expected = np.round(np.linspace(0, 29, 25)).astype(int)
  assert views.names == tuple(f'./test/r_{i}' for i in expected)
  assert blender.load_blender(blender_dir, 'test', num_test_views=5).names == tuple(
      f'./test/r_{i}' for i in (0, 7, 14, 22, 29))
  assert blender.load_blender(blender_dir, 'test', num_test_views=100).num_images == 30
  assert blender.load_blender(small_dir, 'test').names == ('./test/r_0', './test/r_1',
                                                           './test/r_2')


def test_background_compositing(blender_dir):
  white = blender.load_blender(blender_dir, 'val')
  black = blender.load_blender(blender_dir, 'val', white_background=False)
  background = white.alphas == 0
  assert background.any() and (~background).any()
  np.testing.assert_array_equal(white.images[background], 1.0)
  np.testing.assert_array_equal(black.images[background], 0.0)
  np.testing.assert_allclose(white.images[~background], black.images[~background], atol=1e-6)
  np.testing.assert_array_equal(background, white.depths == 0)


def _pixel_sample(views, num, seed):
  """Random (image, row, column) index arrays [num]."""
  rng = np.random.default_rng(seed)
  return (rng.integers(views.num_images, size=num), rng.integers(views.h, size=num),
          rng.integers(views.w, size=num))


def _rays_at(views, n, i, j):
  """float64 origins and directions [M, 3] of the loader's rays at pixels (n, i, j)."""
  rays = [views_lib.image_rays(views, k) for k in range(views.num_images)]
  origins = np.stack([np.asarray(r.origins, np.float64) for r in rays])[n, i, j]
  directions = np.stack([np.asarray(r.directions, np.float64) for r in rays])[n, i, j]
  return origins, directions


def test_stored_depth_puts_loader_rays_on_the_analytic_surface(blender_dir):
  views = blender.load_blender(blender_dir, 'train', num_train_views=9)
  n, i, j = _pixel_sample(views, 400, seed=0)
  origins, directions = _rays_at(views, n, i, j)
  depth = views.depths[n, i, j].astype(np.float64)
  hit = depth > 0
  assert hit.sum() > 50 and (~hit).sum() > 50
  points = origins[hit] + depth[hit, None] * directions[hit]
  assert np.all(raycast.surface_distance(SCENE, points) < 1e-4 * depth[hit])
  t = raycast.hit_distance(SCENE, origins, directions)
  np.testing.assert_allclose(t[hit], depth[hit], rtol=1e-5)
  assert np.all(np.isinf(t[~hit]))


def test_factor_two_keeps_intrinsics_consistent(blender_dir):
  full = blender.load_blender(blender_dir, 'train', num_train_views=3)
  half = blender.load_blender(blender_dir, 'train', num_train_views=3, factor=2)
  assert (half.h, half.w) == (16, 16)
  assert half.focal == pytest.approx(full.focal / 2)
  np.testing.assert_allclose(half.images, image_io.downsample(full.images, 2), atol=1e-6)
  np.testing.assert_allclose(
      half.images[0, 3, 5], full.images[0, 6:8, 10:12].reshape(-1, 3).mean(0), atol=1e-6)
  # A world point projects to the same relative image position at both resolutions.
  points = np.random.default_rng(0).uniform(-1.0, 1.0, (50, 3))
  for k in range(3):
    xy_full, _ = camera.project_points(points, full.c2w[k], full.h, full.w, full.focal)
    xy_half, _ = camera.project_points(points, half.c2w[k], half.h, half.w, half.focal)
    np.testing.assert_allclose(xy_full / 32, xy_half / 16, atol=1e-5)


def _analytic_hits(views, k):
  """Analytic t [H, W] and surface index [H, W] (-1 on a miss) of the loader's rays of view k."""
  rays = views_lib.image_rays(views, k)
  origins = np.asarray(rays.origins, np.float64).reshape(-1, 3)
  directions = np.asarray(rays.directions, np.float64).reshape(-1, 3)
  t, index = raycast.intersect(SCENE, origins, directions)
  return t.reshape(views.h, views.w), index.reshape(views.h, views.w)


def _blocks(x):
  """[32, 32] -> [16, 16, 4] values of each 2x2 block."""
  return x.reshape(16, 2, 16, 2).transpose(0, 2, 1, 3).reshape(16, 16, 4)


def test_downsampled_depth_agrees_with_the_downsampled_rays(blender_dir):
  full = blender.load_blender(blender_dir, 'train', num_train_views=9)
  half = blender.load_blender(blender_dir, 'train', num_train_views=9, factor=2)
  deviations = []
  for k in range(9):
    blocks = _blocks(full.depths[k])
    valid = blocks > 0
    count = valid.sum(-1)
    mean = np.where(count > 0, np.where(valid, blocks, 0).sum(-1) / np.maximum(count, 1), 0)
    np.testing.assert_allclose(half.depths[k], mean, rtol=1e-6)  # mean of the valid depths
    # Blocks whose four pixels and centre ray all hit one surface: the centre's depth lies within
    # the block's depth spread, up to the curvature of the surface across the block.
    t, index = _analytic_hits(half, k)
    same = np.all(_blocks(_analytic_hits(full, k)[1]) == index[..., None], -1) & (index >= 0)
    spread = blocks.max(-1) - blocks.min(-1)
    deviation = np.abs(t - half.depths[k])[same]
    assert np.all(deviation <= spread[same] + 0.03)
    deviations.append(deviation)
  deviations = np.concatenate(deviations)
  assert len(deviations) > 200 and np.median(deviations) < 0.01


@pytest.mark.parametrize('factor', [1, 2])
def test_radii_match_the_closed_form(blender_dir, factor):
  views = blender.load_blender(blender_dir, 'val', factor=factor)
  rays = views_lib.image_rays(views, 1)
  assert rays.origins.shape == (views.h, views.w, 3)
  np.testing.assert_allclose(rays.radii, 2 / np.sqrt(12) / views.focal, rtol=1e-5)
  np.testing.assert_array_equal(rays.near, 2.0)
  np.testing.assert_array_equal(rays.far, 6.0)


# Bad inputs: every case raises DatasetError (that type itself, not merely a ValueError) with a
# one-line message naming the file and the problem.


def _write_json(path, meta):
  with open(path, 'w') as f:
    json.dump(meta, f)


def _edit_frame(scene_dir, k, matrix):
  path = os.path.join(scene_dir, 'transforms_train.json')
  with open(path) as f:
    meta = json.load(f)
  meta['frames'][k]['transform_matrix'] = matrix
  _write_json(path, meta)


# Each break damages a copy of the small scene and returns (data_dir, load_blender kwargs, the file
# the message names, what it says about the file).


def _break_missing_folder(d):
  return os.path.join(d, 'nowhere'), {}, 'nowhere', 'no such folder'


def _break_missing_json(d):
  os.remove(os.path.join(d, 'transforms_train.json'))
  return d, {}, 'transforms_train.json', 'file missing'


def _break_invalid_json(d):
  with open(os.path.join(d, 'transforms_train.json'), 'w') as f:
    f.write('{"frames": [')
  return d, {}, 'transforms_train.json', 'not valid JSON'


def _break_missing_image(d):
  os.remove(os.path.join(d, 'train', 'r_1.png'))
  return d, {}, 'r_1.png', 'image missing'


def _break_corrupt_image(d):
  with open(os.path.join(d, 'train', 'r_1.png'), 'wb') as f:
    f.write(b'\x89PNG not really')
  return d, {}, 'r_1.png', 'cannot read image'


def _break_image_size(d):
  iio.imwrite(os.path.join(d, 'train', 'r_2.png'), np.zeros((8, 8, 4), np.uint8))
  return d, {}, 'r_2.png', 'all frames of a split must have one size'


def _break_nan_pose(d):
  _edit_frame(d, 1, [[float('nan')] * 4] * 4)
  return d, {}, 'transforms_train.json', 'frame 1 transform_matrix is not finite'


def _break_singular_pose(d):
  _edit_frame(d, 2, [[0.0, 0.0, 0.0, 1.0]] * 3 + [[0.0, 0.0, 0.0, 1.0]])
  return d, {}, 'transforms_train.json', 'frame 2 transform_matrix has a singular rotation'


def _break_too_many_views(d):
  return d, {'num_train_views': 10}, 'splits.json', 'asked for 10 train views but 9'


def _break_ids_out_of_range(d):  # few-shot id 26 of 4 frames
  return d, {'num_train_views': 1}, 'transforms_train.json', 'train ids [26] are out of range'


def _break_factor(d):
  return d, {'factor': 3}, 'r_0.png', 'not divisible by factor 3'


def _break_missing_depth(d):
  os.remove(os.path.join(d, 'train', 'r_3_depth.npy'))
  return d, {}, 'r_3_depth.npy', 'depth missing while other views have one'


def _break_corrupt_depth(d):
  with open(os.path.join(d, 'train', 'r_0_depth.npy'), 'wb') as f:
    f.write(b'garbage')
  return d, {}, 'r_0_depth.npy', 'cannot read depth'


BREAKS = [_break_missing_folder, _break_missing_json, _break_invalid_json, _break_missing_image,
          _break_corrupt_image, _break_image_size, _break_nan_pose, _break_singular_pose,
          _break_too_many_views, _break_ids_out_of_range, _break_factor, _break_missing_depth,
          _break_corrupt_depth]


@pytest.mark.parametrize('damage', BREAKS, ids=[b.__name__[7:] for b in BREAKS])
def test_bad_inputs_raise_dataset_error_naming_the_file_and_the_problem(broken_dir, damage):
  data_dir, kwargs, file_name, problem = damage(broken_dir)
  with pytest.raises(errors.DatasetError) as info:
    blender.load_blender(data_dir, 'train', **kwargs)
  assert type(info.value) is errors.DatasetError  # pylint: disable=unidiomatic-typecheck
  message = str(info.value)
  assert '\n' not in message
  assert file_name in message and problem in message, message


def test_loader_reads_rgb_images_without_alpha(broken_dir):
  for k in range(4):
    path = os.path.join(broken_dir, 'train', f'r_{k}.png')
    iio.imwrite(path, iio.imread(path)[..., :3])
  views = blender.load_blender(broken_dir, 'train')
  assert views.alphas is None and views.images.shape == (4, 16, 16, 3)
