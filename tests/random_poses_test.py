"""Tests of internal/geometry/random_poses.py: pose pools per dataset and P x P patch rays of valid cameras."""
import dataclasses
import functools

import jax
import numpy as np
import pytest

from internal.data import views as views_lib
from internal.geometry import camera
from internal.geometry import camera_paths
from internal.geometry import poses as poses_lib
from internal.geometry import random_poses
from tests.helpers import tiny_views

P = 8


KINDS = ('blender', 'dtu', 'llff')


@functools.lru_cache(maxsize=None)
def _patches(kind, num_patches=6, pool_size=5):
  views = tiny_views.for_dataset(kind)
  pool = random_poses.pose_pool(kind, views, pool_size, seed=3)
  cam = views_lib.camera_model(views)
  fn = jax.jit(lambda key, pool: random_poses.sample_patches(key, cam, pool, num_patches, P))
  rays, index, rows0, cols0 = jax.device_get(fn(jax.random.key(1), pool))
  return views, pool, rays, index, rows0, cols0


def _axis_miss(c2w, point):
  """Distance [N] of `point` from the optical axes of cameras c2w [N, 4, 4]."""
  rel = point - c2w[:, :3, 3]
  forward = -c2w[:, :3, 2]
  return np.linalg.norm(np.cross(rel, forward), axis=-1)


@pytest.mark.slow
@pytest.mark.parametrize('kind', KINDS)
def test_patch_rays_equal_the_image_rays_of_their_pixels(kind):
  """Every patch is the P x P pixel block (rows0 + a, cols0 + b) of the image that
  views_lib.image_rays makes for its pose: origins, directions, viewdirs, radii, near, far."""
  views, pool, rays, index, rows0, cols0 = _patches(kind)
  assert rays.origins.shape == (6, P, P, 3) and rays.radii.shape == (6, P, P, 1)
  assert np.all((rows0 >= 0) & (rows0 <= views.h - P) & (cols0 >= 0) & (cols0 <= views.w - P))
  for n in range(len(index)):
    full = views_lib.image_rays(views_lib.views_with_cameras(views, pool[index[n]][None]), 0)
    block = (slice(rows0[n], rows0[n] + P), slice(cols0[n], cols0[n] + P))
    for field in ('origins', 'directions', 'viewdirs', 'radii', 'near', 'far', 'lossmult'):
      np.testing.assert_allclose(getattr(rays, field)[n], getattr(full, field)[block], rtol=2e-5,
                                 atol=2e-6, err_msg=f'{kind} patch {n} {field}')


def _pixel_coordinates(views, c2w, world_directions):
  """Continuous pixel coordinates [..., 2] (x, y) of world directions seen by camera c2w."""
  model = views_lib.camera_model(views)
  k = camera.intrinsics(model.focal, model.h, model.w) if model.intrinsics is None else (
      model.intrinsics)
  local = world_directions.astype(np.float64) @ c2w[:3, :3].astype(np.float64)
  opencv = local * np.array([1.0, -1.0, -1.0])
  pixels = opencv @ k.T
  return pixels[..., :2] / pixels[..., 2:]


@pytest.mark.parametrize('kind', [pytest.param('blender', marks=pytest.mark.slow), 'dtu',
                                  pytest.param('llff', marks=pytest.mark.slow)])
def test_patches_are_contiguous_pixel_grids_of_one_camera(kind):
  views, pool, rays, index, rows0, cols0 = _patches(kind)
  # LLFF feeds the world directions as viewdirs; its `directions` are NDC.
  world = rays.viewdirs if kind == 'llff' else rays.directions
  for n in range(len(index)):
    c2w = pool[index[n]]
    xy = _pixel_coordinates(views, c2w, world[n])
    # Neighbouring rays differ by exactly one pixel step, starting at the patch corner (float32
    # rays projected back: measured 2e-6 px).
    np.testing.assert_allclose(np.diff(xy, axis=1), np.broadcast_to([1.0, 0.0], (P, P - 1, 2)),
                               atol=1e-5)
    np.testing.assert_allclose(np.diff(xy, axis=0), np.broadcast_to([0.0, 1.0], (P - 1, P, 2)),
                               atol=1e-5)
    np.testing.assert_allclose(xy[0, 0], [cols0[n] + 0.5, rows0[n] + 0.5], atol=1e-5)
    position = c2w[:3, 3].astype(np.float64)
    if kind == 'blender':  # every ray starts at the camera
      np.testing.assert_allclose(rays.origins[n], np.broadcast_to(position, (P, P, 3)), atol=1e-6)
      continue
    if kind == 'dtu':  # on its camera ray, moved onto the plane z = 0
      points = rays.origins[n].astype(np.float64)
      np.testing.assert_allclose(points[..., 2], 0.0, atol=1e-6)
    else:  # NDC origins are the world points where the camera rays cross z = -1
      points = camera.ndc_to_world(rays.origins[n], views.focal, views.w, views.h, near=1.0)
      np.testing.assert_allclose(points[..., 2], -1.0, atol=1e-5)
    unit = world[n] / np.linalg.norm(world[n], axis=-1, keepdims=True)
    miss = np.linalg.norm(np.cross(points - position, unit), axis=-1)
    assert miss.max() < 1e-5, (kind, miss.max())


def test_blender_poses_on_the_upper_sphere_looking_at_the_origin():
  views = tiny_views.for_dataset('blender')
  pool = random_poses.pose_pool('blender', views, 200, seed=0).astype(np.float64)
  radius = np.linalg.norm(views.c2w[:, :3, 3], axis=-1).mean()
  np.testing.assert_allclose(np.linalg.norm(pool[:, :3, 3], axis=-1), radius, rtol=1e-6)
  assert np.all(pool[:, 2, 3] >= 0) and pool[:, 2, 3].max() > 0.8 * radius
  assert np.all(_axis_miss(pool, np.zeros(3)) < 1e-5)
  np.testing.assert_allclose(np.linalg.det(pool[:, :3, :3]), 1.0, atol=1e-5)


def _rig_views(rig_c2w):
  return dataclasses.replace(tiny_views.for_dataset('dtu'), rig_c2w=rig_c2w.astype(np.float32))


def _rig(focus=(0.0, 0.0, -1.2)):
  """A DTU-like rig: 5 x 5 cameras on a cap about `focus`, moved so that their mean position
  is the origin (as dtu.normalization leaves it), all looking at `focus`."""
  angles = np.radians(np.linspace(-30.0, 30.0, 5))
  cap = np.array([[np.sin(a) * np.cos(b), np.sin(b), np.cos(a) * np.cos(b)]
                  for a in angles for b in angles])
  eyes = cap - cap.mean(axis=0)
  return np.stack([poses_lib.look_at(e, focus, up=(0.0, 1.0, 0.0)) for e in eyes])


def test_dtu_poses_fill_the_rigs_box_and_look_near_its_focus_point():
  rig = _rig()
  views = _rig_views(rig)
  pool = random_poses.pose_pool('dtu', views, 4000, seed=0).astype(np.float64)
  average = poses_lib.average_pose(rig)
  half_widths = np.abs(rig[:, :3, 3]).max(0)
  local = (pool[:, :3, 3] - average[:3, 3]) @ average[:3, :3]
  assert np.all(np.abs(local) <= half_widths + 1e-6)
  assert np.all(np.abs(local).max(0) > 0.95 * half_widths)  # The whole box, not the 3 views'.
  focus = camera_paths.closest_point_to_axes(rig)
  assert _axis_miss(rig, focus).max() < 1e-5
  # The optical axes miss the focus by the jitter's component across them: for N(0, s^2) per
  # axis that distance is Rayleigh(s), median s sqrt(2 ln 2); 6 % is about three standard errors
  # of a median of 4000 draws.
  misses = _axis_miss(pool, focus)
  assert np.median(misses) == pytest.approx(0.125 * np.sqrt(2 * np.log(2)), rel=0.06)
  assert np.all(pool[:, :3, 2] @ (pool[:, :3, 3] - focus).mean(0) > 0)  # -z faces the focus
  assert np.all(pool[:, :3, 1] @ rig[:, :3, 1].mean(0) > 0.5)  # No rolled cameras.
  np.testing.assert_allclose(np.linalg.det(pool[:, :3, :3]), 1.0, atol=1e-5)


def test_dtu_poses_come_from_the_rig_not_from_the_loaded_views():
  rig = _rig()
  views = _rig_views(rig)
  pool = random_poses.pose_pool('dtu', views, 500, seed=0)
  narrow = random_poses.pose_pool('dtu', dataclasses.replace(views, rig_c2w=None), 500, seed=0)
  spread = lambda p: np.ptp(p[:, :3, 3], axis=0)
  assert np.all(spread(pool) > 0.9 * np.ptp(rig[:, :3, 3], axis=0))
  assert not np.allclose(spread(pool), spread(narrow))


def test_dtu_poses_refuse_cameras_that_all_look_one_way():
  rig = np.stack([poses_lib.look_at([x, 0.0, 0.0], [x, 0.0, -1.0], up=(0.0, 1.0, 0.0))
                  for x in (-1.0, 0.0, 1.0)])
  with pytest.raises(ValueError, match='look the same way'):
    random_poses.pose_pool('dtu', _rig_views(rig), 5)


def test_llff_poses_within_the_spread_looking_at_the_focus():
  views = tiny_views.for_dataset('llff')
  pool = random_poses.pose_pool('llff', views, 300, seed=0).astype(np.float64)
  c2w = views.c2w.astype(np.float64)
  centre = poses_lib.average_pose(c2w)
  local = (c2w[:, :3, 3] - centre[:3, 3]) @ centre[:3, :3]
  spread = np.abs(local).max(0)
  pool_local = (pool[:, :3, 3] - centre[:3, 3]) @ centre[:3, :3]
  assert np.all(np.abs(pool_local) <= spread + 1e-6)
  assert np.all(np.abs(pool_local).max(0) > 0.8 * spread)
  depth = 1.0 / (0.25 / 1.3 + 0.75 / 7.0)
  focus = centre[:3, 3] - depth * centre[:3, 2]
  assert np.all(_axis_miss(pool, focus) < 1e-4)
  assert np.all(pool[:, 2, 2] > 0.9)  # still forward-facing (looking along -z)


def test_pools_are_seeded_and_checked():
  views = tiny_views.for_dataset('dtu')
  a = random_poses.pose_pool('dtu', views, 10, seed=4)
  np.testing.assert_array_equal(a, random_poses.pose_pool('dtu', views, 10, seed=4))
  assert not np.array_equal(a, random_poses.pose_pool('dtu', views, 10, seed=5))
  with pytest.raises(ValueError, match="loader 'nope'"):
    random_poses.pose_pool('nope', views, 10)
  with pytest.raises(ValueError, match='patch_size 40'):
    random_poses.sample_patches(jax.random.key(0), views_lib.camera_model(views),
                                a, 2, 40)
