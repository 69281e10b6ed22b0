"""Tests of internal/data/views.py: the Views container, split ids, camera models and new views."""
import numpy as np
import pytest

from internal.core import errors
from internal.data import views as views_lib
from internal.geometry import camera


def _views(n=3, h=6, w=8, **fields):
  """Views without files: n cameras looking down -z from along the x axis."""
  c2w = np.tile(np.eye(4, dtype=np.float32), (n, 1, 1))
  c2w[:, 0, 3] = np.arange(n)
  return views_lib.Views(images=np.zeros((n, h, w, 3), np.float32), c2w=c2w, focal=5.0, h=h, w=w,
                         near=2.0, far=6.0, names=tuple(f'v{i}' for i in range(n)),
                         ids=np.arange(n), **fields)


def test_optional_fields_default_to_none_and_ray_kind_is_checked():
  views = _views()
  for field in ('alphas', 'depths', 'masks', 'intrinsics', 'transform', 'bounds'):
    assert getattr(views, field) is None, field
  assert views.ray_kind == 'pinhole' and views.num_images == 3
  with pytest.raises(ValueError, match='ray_kind'):
    _views(ray_kind='fisheye')


def test_split_ids():
  np.testing.assert_array_equal(views_lib.evenly_spaced(10, 4), [0, 3, 6, 9])
  np.testing.assert_array_equal(views_lib.evenly_spaced(3, None), [0, 1, 2])
  assert views_lib.first_ids([5, 2, 7], 2, 'here') == [5, 2]
  with pytest.raises(errors.DatasetError, match='here: asked for 4 train views but 3'):
    views_lib.first_ids([5, 2, 7], 4, 'here')
  with pytest.raises(errors.DatasetError, match=r'src: test ids \[9\] are out of range'):
    views_lib.check_ids([1, 9], 5, 'src', 'test')


def test_camera_model_follows_the_ray_kind_and_the_intrinsics():
  k = np.stack([camera.intrinsics(5.0, 6, 8), camera.intrinsics(7.0, 6, 8)]).astype(np.float32)
  dtu_like = _views(n=2, intrinsics=k, ray_kind='near_origin')
  first, shared = views_lib.camera_model(dtu_like, 0), views_lib.camera_model(dtu_like)
  assert first.origin_plane_z == 0.0 and not first.ndc
  np.testing.assert_array_equal(first.intrinsics, k[0])
  np.testing.assert_allclose(shared.intrinsics, k.mean(axis=0))
  llff_like = views_lib.camera_model(_views(ray_kind='ndc'), 1)
  assert llff_like.ndc and llff_like.origin_plane_z is None and llff_like.intrinsics is None
  assert (llff_like.h, llff_like.w, llff_like.near, llff_like.far) == (6, 8, 2.0, 6.0)


def test_image_rays_are_the_camera_rays_of_the_view():
  views = _views()
  rays = views_lib.image_rays(views, 2)
  expected = camera.rays_from_camera(views.c2w[2], 6, 8, 5.0, 2.0, 6.0)
  for field in expected.__dataclass_fields__:
    np.testing.assert_array_equal(getattr(rays, field), getattr(expected, field))
  broken = _views()
  broken.c2w[1, 0, 0] = np.nan
  with pytest.raises(errors.DatasetError, match='view v1: its camera gives non-finite rays'):
    views_lib.image_rays(broken, 1)


def test_new_cameras_and_previews_keep_the_camera_model():
  k = np.stack([camera.intrinsics(5.0, 6, 8), camera.intrinsics(7.0, 6, 8)]).astype(np.float32)
  views = _views(n=2, intrinsics=k, ray_kind='near_origin', masks=np.ones((2, 6, 8), bool))
  frames = views_lib.views_with_cameras(views, np.tile(np.eye(4), (5, 1, 1)))
  assert frames.num_images == 5 and frames.masks is None and frames.ray_kind == 'near_origin'
  np.testing.assert_allclose(frames.intrinsics, np.broadcast_to(k.mean(axis=0), (5, 3, 3)))
  small = views_lib.downscale_views(views, 2)
  assert (small.h, small.w, small.focal) == (3, 4, 2.5) and small.masks.shape == (2, 3, 4)
  np.testing.assert_allclose(small.intrinsics[:, :2], k[:, :2] / 2)
  with pytest.raises(ValueError, match='preview factor'):
    views_lib.downscale_views(views, 7)
