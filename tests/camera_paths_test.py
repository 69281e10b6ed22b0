"""Camera paths: where the cameras are, where they look, closure of the loop, valid rotations."""
import numpy as np
import pytest

from internal.config import render_config
from internal.geometry import camera_paths
from internal.geometry import poses as poses_lib


def axis_miss(c2w, point):
  """Distances [N] from `point` to each camera's optical axis (the ray along -z)."""
  forward = -c2w[:, :3, 2] / np.linalg.norm(c2w[:, :3, 2], axis=-1, keepdims=True)
  rel = point - c2w[:, :3, 3]
  along = np.sum(rel * forward, axis=-1)
  assert np.all(along > 0), 'the point is behind a camera'
  return np.linalg.norm(rel - along[:, None] * forward, axis=-1)


def assert_rotations(c2w):
  rotations = c2w[:, :3, :3]
  np.testing.assert_allclose(rotations.transpose(0, 2, 1) @ rotations,
                             np.broadcast_to(np.eye(3), rotations.shape), atol=1e-10)
  np.testing.assert_allclose(np.linalg.det(rotations), 1.0, atol=1e-10)
  np.testing.assert_array_equal(c2w[:, 3], np.broadcast_to([0, 0, 0, 1], (len(c2w), 4)))


def random_rotation(rng):
  q, r = np.linalg.qr(rng.normal(size=(3, 3)))
  q *= np.sign(np.diag(r))
  return q if np.linalg.det(q) > 0 else -q


def forward_rig(rng, num=12):
  """LLFF-like cameras on a jittered patch of the z = 0 plane, all looking roughly along -z."""
  eyes = np.concatenate([rng.uniform(-1, 1, (num, 2)) * [0.6, 0.4], rng.normal(0, 0.05, (num, 1))],
                        axis=1)
  targets = eyes + np.array([0.0, 0.0, -10.0]) + rng.normal(0, 0.3, (num, 3))
  return np.stack([poses_lib.look_at(e, t, up=(0, 1, 0)) for e, t in zip(eyes, targets)])


def object_rig(rng, focus, num=15):
  """DTU-like cameras on one side of `focus` [3], looking exactly at it."""
  azimuths = np.radians(rng.uniform(-40, 40, num)) - np.pi / 2
  elevations = np.radians(rng.uniform(10, 45, num))
  directions = np.stack([np.cos(elevations) * np.cos(azimuths),
                         np.cos(elevations) * np.sin(azimuths), np.sin(elevations)], -1)
  return np.stack([poses_lib.look_at(focus + 3.0 * d, focus) for d in directions])


def test_path_angles_exclude_the_closing_frame_by_default():
  np.testing.assert_allclose(camera_paths.path_angles(4, 1.0), np.pi / 2 * np.arange(4))
  np.testing.assert_allclose(camera_paths.path_angles(5, 1.0, endpoint=True),
                             np.pi / 2 * np.arange(5))
  with pytest.raises(ValueError, match='num_frames'):
    camera_paths.path_angles(0)


def test_orbit_radius_elevation_and_gaze():
  target = np.array([0.3, -0.2, 0.1])
  path = camera_paths.orbit_path(4.0, 30.0, 24, target=target)
  rel = path[:, :3, 3] - target
  np.testing.assert_allclose(np.linalg.norm(rel, axis=-1), 4.0, rtol=1e-12)
  np.testing.assert_allclose(np.degrees(np.arcsin(rel[:, 2] / 4.0)), 30.0, atol=1e-10)
  np.testing.assert_allclose(axis_miss(path, target), 0.0, atol=1e-10)
  assert_rotations(path)
  assert np.all(path[:, 2, 1] > 0), 'cameras must stay upright (image up towards +z)'
  azimuths = np.unwrap(np.arctan2(rel[:, 1], rel[:, 0]))
  np.testing.assert_allclose(np.diff(azimuths), 2 * np.pi / 24, atol=1e-10)  # +x towards +y.


def test_orbit_around_another_up_axis():
  up = np.array([0.0, 1.0, 1.0]) / np.sqrt(2)
  path = camera_paths.orbit_path(2.0, -20.0, 10, up=up)
  np.testing.assert_allclose(path[:, :3, 3] @ up, 2.0 * np.sin(np.radians(-20.0)), atol=1e-10)
  np.testing.assert_allclose(axis_miss(path, np.zeros(3)), 0.0, atol=1e-10)
  assert_rotations(path)


@pytest.mark.parametrize('rotations', [1, 2])
def test_orbit_loop_closes(rotations):
  """Frame N (the one after the last) equals frame 0; endpoint=True appends exactly it."""
  path = camera_paths.orbit_path(4.0, 25.0, 12, rotations)
  closed = camera_paths.orbit_path(4.0, 25.0, 13, rotations, endpoint=True)
  np.testing.assert_allclose(closed[:12], path, atol=1e-12)
  np.testing.assert_allclose(closed[12], path[0], atol=1e-12)
  assert not np.allclose(path[-1], path[0])


def test_orbit_rejects_a_vertical_view():
  with pytest.raises(ValueError, match='elevation'):
    camera_paths.orbit_path(4.0, 90.0, 4)


def test_orbit_parameters_recover_the_rig():
  path = camera_paths.orbit_path(3.5, 40.0, 7, start_azimuth_deg=13.0)
  radius, elevation = camera_paths.orbit_parameters(path)
  assert radius == pytest.approx(3.5) and elevation == pytest.approx(40.0)


def test_average_pose_of_identical_cameras_is_that_camera():
  pose = poses_lib.look_at([1.0, 2.0, 3.0], [0.0, 0.5, 0.0])
  np.testing.assert_allclose(poses_lib.average_pose(np.stack([pose] * 3)), pose, atol=1e-12)


def test_spiral_looks_at_the_focus_and_stays_on_its_ellipse():
  rng = np.random.default_rng(0)
  rig = forward_rig(rng)
  near, far = 2.0, 20.0
  path = camera_paths.spiral_path(rig, near, far, 40, num_rotations=2)
  centre = poses_lib.average_pose(rig)
  depth = 1.0 / (0.25 / near + 0.75 / far)
  focus = centre[:3, 3] - depth * centre[:3, 2]
  np.testing.assert_allclose(axis_miss(path, focus), 0.0, atol=1e-9)
  assert_rotations(path)
  local = (path[:, :3, 3] - centre[:3, 3]) @ centre[:3, :3]
  radii = np.percentile(np.abs((rig[:, :3, 3] - centre[:3, 3]) @ centre[:3, :3]), 90, axis=0)
  np.testing.assert_allclose((local[:, 0] / radii[0])**2 + (local[:, 1] / radii[1])**2, 1.0,
                             atol=1e-9)
  assert np.all(np.abs(local[:, 2]) <= radii[2] + 1e-12)
  assert np.abs(local[:, 2]).max() > 0.9 * radii[2]  # It does move in and out.
  assert np.all(path[:, :3, 1] @ centre[:3, 1] > 0.9)  # Upright like the rig.


def test_spiral_loop_closes_after_its_rotations():
  rig = forward_rig(np.random.default_rng(1))
  path = camera_paths.spiral_path(rig, 1.0, 10.0, 30, num_rotations=2)
  closed = camera_paths.spiral_path(rig, 1.0, 10.0, 31, num_rotations=2, endpoint=True)
  np.testing.assert_allclose(closed[:30], path, atol=1e-12)
  np.testing.assert_allclose(closed[30], path[0], atol=1e-12)


def test_spiral_moves_with_the_rig():
  """Rotating and translating the training cameras moves the spiral the same way."""
  rng = np.random.default_rng(2)
  rig = forward_rig(rng)
  transform = np.eye(4)
  transform[:3, :3], transform[:3, 3] = random_rotation(rng), rng.normal(size=3)
  np.testing.assert_allclose(camera_paths.spiral_path(transform @ rig, 2.0, 8.0, 9),
                             transform @ camera_paths.spiral_path(rig, 2.0, 8.0, 9), atol=1e-9)


def test_spiral_rejects_ndc_bounds():
  with pytest.raises(ValueError, match='NDC'):
    camera_paths.spiral_path(forward_rig(np.random.default_rng(0)), 0.0, 1.0, 4)


def test_closest_point_to_axes():
  rng = np.random.default_rng(3)
  focus = np.array([0.1, -0.2, 0.3])
  np.testing.assert_allclose(camera_paths.closest_point_to_axes(object_rig(rng, focus)), focus,
                             atol=1e-9)
  parallel = np.stack([poses_lib.look_at([x, 0.0, 0.0], [x, 0.0, -1.0], up=(0, 1, 0))
                       for x in range(3)])
  assert camera_paths.closest_point_to_axes(parallel) is None


def test_dtu_spiral_geometry():
  rng = np.random.default_rng(4)
  focus = np.array([0.1, -0.2, 0.3])
  rig = object_rig(rng, focus)
  path = camera_paths.dtu_spiral_path(rig, 20, num_rotations=1, radius=0.5)
  np.testing.assert_allclose(axis_miss(path, focus), 0.0, atol=1e-9)
  assert_rotations(path)
  axis = rig[:, :3, 3].mean(0) - focus
  axis /= np.linalg.norm(axis)
  rel = path[:, :3, 3] - focus
  np.testing.assert_allclose(rel @ axis, 3.0, rtol=1e-9)  # Every rig camera is 3 from the focus.
  np.testing.assert_allclose(np.linalg.norm(rel - np.outer(rel @ axis, axis), axis=-1), 0.5,
                             rtol=1e-9)
  assert np.all(path[:, 2, 1] > 0)  # Upright like the rig (+z up).


def test_dtu_spiral_elevation_depth_and_closure():
  rng = np.random.default_rng(5)
  rig = object_rig(rng, np.zeros(3))
  flat = camera_paths.dtu_spiral_path(rig, 16, radius=0.4)
  tilted = camera_paths.dtu_spiral_path(rig, 16, radius=0.4, elevation_deg=15.0)
  centre = lambda p: p[:, :3, 3].mean(0) / np.linalg.norm(p[:, :3, 3].mean(0))
  assert np.degrees(np.arccos(centre(flat) @ centre(tilted))) == pytest.approx(15.0, abs=1e-6)
  assert centre(tilted)[2] > centre(flat)[2]
  moving = camera_paths.dtu_spiral_path(rig, 16, radius=0.4, depth_amplitude=0.2)
  along = moving[:, :3, 3] @ centre(flat)
  assert along.max() == pytest.approx(3.0 * 1.2, rel=1e-9) and along.min() < 3.0 * 0.85
  closed = camera_paths.dtu_spiral_path(rig, 17, radius=0.4, depth_amplitude=0.2, endpoint=True)
  np.testing.assert_allclose(closed[16], moving[0], atol=1e-12)
  np.testing.assert_allclose(closed[:16], moving, atol=1e-12)


def test_dtu_spiral_default_radius_and_origin_fallback():
  rig = np.stack([poses_lib.look_at([x, 2.0, 0.5], [x, 0.0, 0.5]) for x in (-0.5, 0.0, 0.5)])
  path = camera_paths.dtu_spiral_path(rig, 8)  # Parallel axes: looks at the origin.
  np.testing.assert_allclose(axis_miss(path, np.zeros(3)), 0.0, atol=1e-9)
  assert_rotations(path)


def test_build_path_dispatches_and_names_missing_loaders():
  rc = render_config.RenderConfig(num_frames=6)
  rig = camera_paths.orbit_path(4.0, 30.0, 8, start_azimuth_deg=5.0)
  path = camera_paths.build_path('blender', rig, 2.0, 6.0, rc)
  assert path.shape == (6, 4, 4)
  assert camera_paths.orbit_parameters(path) == pytest.approx((4.0, 30.0))
  assert camera_paths.build_path('llff', forward_rig(np.random.default_rng(0)), 1.0, 9.0,
                                 rc).shape == (6, 4, 4)
  assert camera_paths.build_path('dtu', rig, 2.0, 6.0, rc).shape == (6, 4, 4)
  with pytest.raises(ValueError, match="no camera path for Config.dataset_loader = 'other'"):
    camera_paths.build_path('other', rig, 2.0, 6.0, rc)


def test_load_poses(tmp_path):
  poses = camera_paths.orbit_path(4.0, 30.0, 3)
  np.save(tmp_path / 'p34.npy', poses[:, :3])
  np.testing.assert_allclose(camera_paths.load_poses(str(tmp_path / 'p34.npy')), poses)
  np.save(tmp_path / 'bad.npy', np.zeros((3, 4)))
  with pytest.raises(ValueError, match='bad.npy'):
    camera_paths.load_poses(str(tmp_path / 'bad.npy'))
  with pytest.raises(FileNotFoundError, match='missing.npy'):
    camera_paths.load_poses(str(tmp_path / 'missing.npy'))
