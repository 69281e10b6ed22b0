"""Tests of internal/geometry/camera.py: pixel directions, rays, radii, projection and look-at poses."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from internal.geometry import camera


from internal.geometry import poses as poses_lib
# mip-NeRF's footprint: a pixel of side dx gets a disc of radius dx * 2 / sqrt(12).
RADIUS_SCALE = 2.0 / np.sqrt(12.0)


def _random_pose(seed):
  """A random rotation (det +1) and position as a [4, 4] camera-to-world matrix."""
  rng = np.random.default_rng(seed)
  q, r = np.linalg.qr(rng.normal(size=(3, 3)))
  q = q * np.sign(np.diag(r))
  if np.linalg.det(q) < 0:
    q[:, 0] = -q[:, 0]
  c2w = np.eye(4)
  c2w[:3, :3], c2w[:3, 3] = q, rng.normal(size=3) * 3
  return c2w


def test_focal_and_fov_round_trip():
  focal = camera.focal_from_fov(0.6911112070083618, 800)
  assert focal == pytest.approx(1111.1110311937682)
  assert camera.fov_from_focal(focal, 800) == pytest.approx(0.6911112070083618)


def test_pixel_directions_follow_the_closed_form():
  h, w, focal = 3, 4, 2.0
  dirs = camera.pixel_directions(h, w, focal)
  assert dirs.shape == (h, w, 3)
  i, j = np.meshgrid(np.arange(h), np.arange(w), indexing='ij')
  np.testing.assert_allclose(dirs[..., 0], (j - w / 2 + 0.5) / focal)
  np.testing.assert_allclose(dirs[..., 1], -(i - h / 2 + 0.5) / focal)
  np.testing.assert_array_equal(dirs[..., 2], -1.0)
  # Pixel centres are symmetric about the principal point.
  np.testing.assert_allclose(dirs[:, ::-1, 0], -dirs[..., 0])
  np.testing.assert_allclose(dirs[::-1, :, 1], -dirs[..., 1])


def test_intrinsics_map_directions_to_pixel_centres():
  h, w, focal = 5, 7, 3.5
  k = camera.intrinsics(focal, h, w)
  dirs = camera.pixel_directions(h, w, focal)
  opencv = dirs * np.array([1.0, -1.0, -1.0])  # OpenGL camera axes -> OpenCV axes
  pixels = opencv @ k.T
  pixels = pixels[..., :2] / pixels[..., 2:]
  i, j = np.meshgrid(np.arange(h), np.arange(w), indexing='ij')
  np.testing.assert_allclose(pixels, np.stack([j + 0.5, i + 0.5], -1), atol=1e-12)


def test_rays_from_camera_fields():
  c2w = _random_pose(0)
  h, w, focal = 6, 5, 4.0
  rays = camera.rays_from_camera(c2w, h, w, focal, near=2.0, far=6.0)
  for field, width in (('origins', 3), ('directions', 3), ('viewdirs', 3), ('radii', 1),
                       ('near', 1), ('far', 1), ('lossmult', 1)):
    value = getattr(rays, field)
    assert value.shape == (h, w, width), field
    assert value.dtype == np.float32, field
  expected = camera.pixel_directions(h, w, focal) @ c2w[:3, :3].T
  np.testing.assert_allclose(rays.directions, expected, rtol=1e-6, atol=1e-6)
  np.testing.assert_allclose(rays.origins, np.broadcast_to(c2w[:3, 3], (h, w, 3)), rtol=1e-6)
  np.testing.assert_allclose(np.linalg.norm(rays.viewdirs, axis=-1), 1.0, rtol=1e-6)
  np.testing.assert_allclose(np.cross(rays.viewdirs, rays.directions), 0.0, atol=1e-6)
  np.testing.assert_array_equal(rays.near, 2.0)
  np.testing.assert_array_equal(rays.far, 6.0)
  np.testing.assert_array_equal(rays.lossmult, 1.0)
  # The camera-space z of every direction is -1: t along directions is z-depth.
  camera_z = np.asarray(rays.directions, np.float64) @ c2w[:3, 2]
  np.testing.assert_allclose(camera_z, -1.0, rtol=1e-6)


def test_rays_accept_3x4_and_4x4():
  c2w = _random_pose(1)
  a = camera.rays_from_camera(c2w, 4, 4, 3.0, 1.0, 2.0)
  b = camera.rays_from_camera(c2w[:3], 4, 4, 3.0, 1.0, 2.0)
  np.testing.assert_array_equal(a.directions, b.directions)
  np.testing.assert_array_equal(a.origins, b.origins)
  with pytest.raises(ValueError, match='c2w'):
    camera.rays_from_camera(np.eye(3), 4, 4, 3.0, 1.0, 2.0)


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_radii_match_closed_form_for_constant_gap(seed):
  focal = 37.5
  rays = camera.rays_from_camera(_random_pose(seed), 9, 11, focal, 2.0, 6.0)
  np.testing.assert_allclose(rays.radii, 2.0 / np.sqrt(12.0) / focal, rtol=1e-5)


def test_radii_use_row_gaps_and_the_last_row_reuses_the_second_to_last_gap():
  """Row gaps 1, 2, 3: the release's dx[:, -2:-1] gives the last row the gap 2, not 3."""
  rows = np.array([0.0, 1.0, 3.0, 6.0])[:, None, None]
  directions = np.concatenate([np.zeros((4, 2, 2)), np.broadcast_to(rows, (4, 2, 1))], -1)
  radii = camera.pixel_radii(directions)[..., 0] / RADIUS_SCALE
  np.testing.assert_allclose(radii, np.array([[1, 1], [2, 2], [3, 3], [2, 2]]))


def test_radii_of_two_rows_reuse_their_only_gap():
  directions = np.zeros((2, 3, 3))
  directions[1, :, 2] = 0.5
  radii = camera.pixel_radii(directions)[..., 0] / RADIUS_SCALE
  np.testing.assert_allclose(radii, 0.5)


def test_radii_of_a_single_row_use_column_gaps():
  radii = camera.pixel_radii(camera.pixel_directions(1, 4, 2.0))
  np.testing.assert_allclose(radii, RADIUS_SCALE / 2.0)


def test_project_points_inverts_rays():
  c2w = _random_pose(3)
  h, w, focal = 7, 9, 6.0
  rays = camera.rays_from_camera(c2w, h, w, focal, 0.0, 1.0)
  t = np.random.default_rng(0).uniform(1.0, 5.0, (h, w, 1))
  xy, depth = camera.project_points(rays.origins + t * rays.directions, c2w, h, w, focal)
  i, j = np.meshgrid(np.arange(h), np.arange(w), indexing='ij')
  np.testing.assert_allclose(xy, np.stack([j + 0.5, i + 0.5], -1), atol=1e-4)
  np.testing.assert_allclose(depth, t[..., 0], rtol=1e-5)


def test_look_at_builds_an_opengl_camera():
  eye, target = np.array([1.0, -3.0, 2.0]), np.array([0.2, 0.1, -0.3])
  c2w = poses_lib.look_at(eye, target)
  rotation = c2w[:3, :3]
  np.testing.assert_allclose(rotation.T @ rotation, np.eye(3), atol=1e-12)
  assert np.linalg.det(rotation) == pytest.approx(1.0)
  forward = (target - eye) / np.linalg.norm(target - eye)
  np.testing.assert_allclose(rotation @ [0.0, 0.0, -1.0], forward, atol=1e-12)
  assert rotation[2, 1] > 0  # camera up leans towards world +z
  assert abs(rotation[2, 0]) < 1e-12  # camera right stays horizontal
  np.testing.assert_array_equal(c2w[:3, 3], eye)
  np.testing.assert_array_equal(c2w[3], [0, 0, 0, 1])
  # The target projects to the image centre.
  xy, _ = camera.project_points(target, c2w, 10, 20, 5.0)
  np.testing.assert_allclose(xy, [10.0, 5.0], atol=1e-9)


def test_look_at_rejects_view_parallel_to_up():
  with pytest.raises(ValueError, match='parallel'):
    poses_lib.look_at([0.0, 0.0, 4.0], [0.0, 0.0, 0.0])


def test_general_intrinsics_reduce_to_the_centred_camera():
  h, w, focal = 5, 7, 3.5
  np.testing.assert_allclose(camera.pixel_directions_k(camera.intrinsics(focal, h, w), h, w),
                             camera.pixel_directions(h, w, focal), atol=1e-12)
  c2w = _random_pose(4)
  a = camera.rays_from_camera(c2w, h, w, focal, 2.0, 6.0)
  b = camera.rays_from_intrinsics(c2w, camera.intrinsics(focal, h, w), h, w, 2.0, 6.0)
  for x, y in zip((a.origins, a.directions, a.viewdirs, a.radii, a.near, a.far),
                  (b.origins, b.directions, b.viewdirs, b.radii, b.near, b.far)):
    np.testing.assert_allclose(x, y, rtol=1e-6, atol=1e-6)
  with pytest.raises(ValueError, match='last row'):
    camera.pixel_directions_k(np.ones((3, 3)), h, w)


def test_off_centre_intrinsics_project_back_to_the_pixel_centres():
  k = np.array([[40.0, 0.3, 21.0], [0.0, 38.0, 13.0], [0.0, 0.0, 1.0]])
  dirs = camera.pixel_directions_k(k, 6, 9)
  np.testing.assert_array_equal(dirs[..., 2], -1.0)
  pixels = (dirs * [1.0, -1.0, -1.0]) @ k.T
  i, j = np.meshgrid(np.arange(6), np.arange(9), indexing='ij')
  np.testing.assert_allclose(pixels[..., :2], np.stack([j + 0.5, i + 0.5], -1), atol=1e-12)


def test_shift_origins_moves_along_the_ray_onto_the_plane():
  rng = np.random.default_rng(0)
  origins, directions = rng.normal(size=(20, 3)), rng.normal(size=(20, 3))
  shifted, t = camera.shift_origins(origins, directions, 0.25)
  np.testing.assert_allclose(shifted[:, 2], 0.25, atol=1e-12)
  np.testing.assert_allclose(shifted, origins + t[:, None] * directions, atol=1e-12)
  rays = camera.rays_from_intrinsics(_random_pose(5), camera.intrinsics(4.0, 3, 4), 3, 4, 0.5,
                                     3.5, origin_plane_z=0.0)
  np.testing.assert_allclose(rays.origins[..., 2], 0.0, atol=1e-5)
  parallel, _ = camera.shift_origins(origins[:1], [[1.0, 0.0, 0.0]], 0.0)
  assert np.all(np.isfinite(parallel))


def test_average_pose_and_similarity_transforms():
  poses = np.stack([_random_pose(s) for s in range(6)])
  average = poses_lib.average_pose(poses)
  np.testing.assert_allclose(average[:3, :3].T @ average[:3, :3], np.eye(3), atol=1e-12)
  assert np.linalg.det(average[:3, :3]) == pytest.approx(1.0)
  np.testing.assert_allclose(average[:3, 3], poses[:, :3, 3].mean(0))
  similarity = np.diag([2.0, 2.0, 2.0, 1.0]) @ np.linalg.inv(average)
  moved = poses_lib.transform_poses(similarity, poses)
  np.testing.assert_allclose(poses_lib.average_pose(moved), np.eye(4), atol=1e-12)
  np.testing.assert_allclose(moved[:, :3, :3] @ [0.0, 0.0, 1.0], (
      np.linalg.inv(average)[:3, :3] @ poses[:, :3, 2].T).T, atol=1e-12)
  distances = np.linalg.norm(poses[0, :3, 3] - poses[1, :3, 3])
  assert np.linalg.norm(moved[0, :3, 3] - moved[1, :3, 3]) == pytest.approx(2 * distances)


# The ray functions run on numpy (loaders, float64 inside) and jax.numpy (jitted patch sampling,
# float32): both array modules give the same numbers to float32 precision.


def _agree(jnp_value, np_value, rtol=1e-5):
  """jnp_value is a float32 jax array equal to np_value up to float32 rounding (atol relative to
  the largest magnitude, for outputs computed by cancellation)."""
  assert isinstance(jnp_value, jax.Array) and jnp_value.dtype == jnp.float32
  np_value = np.asarray(np_value, np.float64)
  np.testing.assert_allclose(np.asarray(jnp_value, np.float64), np_value, rtol=rtol,
                             atol=rtol * max(np.abs(np_value).max(), 1e-30))


# Directions along and across the axes (z = 0: parallel to the z planes), and generic ones.
AXIS_DIRECTIONS = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0],
                            [0.3, -0.4, 0.0], [0.0, 0.0, -0.5], [0.2, 0.1, -1.0],
                            [-0.7, 0.4, 2e-7], [0.5, -0.5, -1e-3]])


@pytest.mark.slow
def test_unit_and_directions_agree_between_numpy_and_jax():
  _agree(camera.unit(jnp.asarray(AXIS_DIRECTIONS), jnp), camera.unit(AXIS_DIRECTIONS))
  h, w = 5, 7
  rows, cols = camera.pixel_grid(h, w, jnp)
  np.testing.assert_array_equal(np.stack(camera.pixel_grid(h, w)), np.stack([rows, cols]))
  _agree(camera.centred_directions(rows, cols, h, w, 3.5, jnp),
         camera.pixel_directions(h, w, 3.5))
  k = np.array([[40.0, 0.3, 21.0], [0.0, 38.0, 13.0], [0.0, 0.0, 1.0]])
  _agree(camera.intrinsic_directions(k, rows, cols, jnp), camera.pixel_directions_k(k, h, w))


@pytest.mark.slow
def test_shift_origins_and_ndc_agree_between_numpy_and_jax():
  rng = np.random.default_rng(1)
  origins = rng.normal(size=AXIS_DIRECTIONS.shape) * [0.3, 0.3, 0.1]
  directions = AXIS_DIRECTIONS
  j_origins, j_directions = jnp.asarray(origins, jnp.float32), jnp.asarray(directions, jnp.float32)
  for plane in (0.0, -1.0):
    j_shifted, j_t = camera.shift_origins(j_origins, j_directions, plane, jnp)
    shifted, t = camera.shift_origins(origins, directions, plane)
    _agree(j_shifted, shifted)
    _agree(j_t, t)
  j_ndc = camera.convert_to_ndc(j_origins, j_directions, 30.0, 40, 30, xnp=jnp)
  for j_value, value in zip(j_ndc, camera.convert_to_ndc(origins, directions, 30.0, 40, 30)):
    assert np.all(np.isfinite(np.asarray(j_value)))
    _agree(j_value, value)


@pytest.mark.slow
def test_neighbour_gaps_agree_between_numpy_and_jax():
  rng = np.random.default_rng(2)
  values = rng.normal(size=(4, 6, 3))
  for axis, size in ((0, 4), (1, 6)):
    gaps = camera.neighbour_gaps(lambda r, c: values[r, c], *camera.pixel_grid(4, 6), axis, size)
    j_values = jnp.asarray(values, jnp.float32)
    j_gaps = camera.neighbour_gaps(lambda r, c: j_values[r, c], *camera.pixel_grid(4, 6, jnp),
                                   axis, size, jnp)
    _agree(j_gaps, gaps)
  # The last row reuses the gap between the second- and third-to-last rows (see pixel_radii).
  np.testing.assert_allclose(camera.pixel_radii(values)[-1], camera.pixel_radii(values)[-3])


def _axis_poses():
  """Cameras [4, 4, 4]: looking down -z, down +x (its centre rays parallel to the z planes), up
  +z, and a generic pose."""
  down_x = poses_lib.look_at([1.0, 0.5, 0.2], [3.0, 0.5, 0.2])
  up_z = poses_lib.look_at([0.1, 0.2, -2.0], [0.1, 0.2, 1.0], up=(0.0, 1.0, 0.0))
  return np.stack([np.eye(4), down_x, up_z, _random_pose(6)])


@pytest.mark.parametrize('kind', ['pinhole', 'intrinsics', 'near_origin', 'ndc'])
def test_pixel_rays_agree_between_numpy_and_jax(kind):
  """Whole images of odd size (the centre pixel's ray lies on the optical axis) under jit."""
  h, w, focal = 5, 7, 4.0
  k = np.array([[4.2, 0.1, 3.6], [0.0, 3.9, 2.4], [0.0, 0.0, 1.0]])
  model = {
      'pinhole': camera.CameraModel(h=h, w=w, focal=focal, near=2.0, far=6.0),
      'intrinsics': camera.CameraModel(h=h, w=w, focal=focal, near=2.0, far=6.0, intrinsics=k),
      'near_origin': camera.CameraModel(h=h, w=w, focal=focal, near=0.5, far=3.5, intrinsics=k,
                                        origin_plane_z=0.0),
      'ndc': camera.CameraModel(h=h, w=w, focal=focal, near=0.0, far=1.0, ndc=True),
  }[kind]
  poses = _axis_poses()[:1] if kind == 'ndc' else _axis_poses()  # NDC: forward-facing cameras
  rows, cols = camera.pixel_grid(h, w, jnp)
  fn = jax.jit(lambda c2w: camera.pixel_rays(model, c2w[:, None, None], rows, cols, jnp))
  got = fn(jnp.asarray(poses, jnp.float32))
  for n, c2w in enumerate(poses):
    expected = camera.pixel_rays(model, c2w, *camera.pixel_grid(h, w))
    for field in expected.__dataclass_fields__:
      _agree(getattr(got, field)[n], getattr(expected, field))
  centre = camera.pixel_rays(model, np.eye(4), *camera.pixel_grid(h, w))
  if kind == 'pinhole':  # the identity camera's centre ray is exactly -z
    np.testing.assert_array_equal(centre.directions[h // 2, w // 2], [0.0, 0.0, -1.0])
