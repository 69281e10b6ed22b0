"""Camera paths for videos: camera-to-world matrices [N, 4, 4] in numpy (OpenGL camera axes).

Every path is a closed loop sampled WITHOUT its endpoint: `num_frames` frames at angles
2 pi k num_rotations / num_frames, k = 0 .. num_frames - 1, so a looping video shows no frame twice
and the frame after the last would equal frame 0 (for whole numbers of rotations). Pass
`endpoint=True` to append that closing frame (then num_frames counts it).

- `orbit_path`: a circle at one elevation around a target (object-centric Blender scenes, +z up).
- `spiral_path`: the forward-facing LLFF spiral around the average camera, looking at a focus point.
- `dtu_spiral_path`: a circle (optionally moving in and out) in front of an object seen by a rig of
  cameras on one side of it (DTU), looking at the point closest to the training optical axes.

`build_path` dispatches on the dataset loader's name through `PATH_BUILDERS`.
"""
import os

import numpy as np

from internal.geometry import camera



from internal.geometry import poses as poses_lib
def _poses(c2w):
  """float64 [M, 4, 4] of camera-to-world matrices [M, 3, 4] or [M, 4, 4]."""
  c2w = np.asarray(c2w, dtype=np.float64)
  if c2w.ndim != 3 or c2w.shape[1:] not in ((3, 4), (4, 4)) or len(c2w) == 0:
    raise ValueError(f'camera-to-world matrices must be [N, 4, 4] or [N, 3, 4], got {c2w.shape}')
  return poses_lib.pad_poses(c2w)


def path_angles(num_frames, num_rotations=1.0, endpoint=False):
  """Angles [num_frames] in radians, evenly spaced over num_rotations turns (see module doc)."""
  if num_frames < 1:
    raise ValueError(f'num_frames must be positive, got {num_frames}')
  steps = num_frames - 1 if endpoint else num_frames
  return 2.0 * np.pi * num_rotations * np.arange(num_frames) / max(steps, 1)


def closest_point_to_axes(c2w, min_conditioning=1e-6):
  """The point [3] with the least summed squared distance to the cameras' optical axes.

  Returns None when the axes (nearly) share one direction, so that no single point is closest.
  """
  c2w = _poses(c2w)
  dirs = camera.unit(c2w[:, :3, 2])
  projectors = np.eye(3) - dirs[:, :, None] * dirs[:, None, :]  # [M, 3, 3]: off-axis part.
  lhs = projectors.sum(axis=0)
  eigenvalues = np.linalg.eigvalsh(lhs)
  if eigenvalues[0] < min_conditioning * eigenvalues[-1]:
    return None
  rhs = np.einsum('mij,mj->i', projectors, c2w[:, :3, 3])
  return np.linalg.solve(lhs, rhs)


def focus_depth(near, far, dt=0.75):
  """The LLFF focus distance: 1 / ((1 - dt) / near + dt / far), a weighted mean of disparities."""
  if not 0 < near <= far:
    raise ValueError(f'the spiral needs scene depth bounds 0 < near <= far, got near={near}, '
                     f'far={far} (pass metric depths, not NDC bounds)')
  return 1.0 / ((1.0 - dt) / near + dt / far)


def spiral_path(c2w_train, near_bound, far_bound, num_frames, num_rotations=2.0,
                radius_percentile=90.0, dt=0.75, endpoint=False):
  """The forward-facing (LLFF) spiral: [num_frames, 4, 4].

  In the frame of `poses_lib.average_pose(c2w_train)` the camera k sits at
  (r_x cos a, r_y sin a, r_z sin(a / num_rotations)), a = `path_angles(...)[k]`: an ellipse in the
  average camera's image plane traversed num_rotations times while the camera moves forward and
  back once. The radii r are the `radius_percentile` percentile of |camera - mean camera| along
  each axis. Every camera looks at the focus point, `focus_depth(near_bound, far_bound, dt)` in
  front of the average camera, with the average camera's up direction.
  """
  c2w_train = _poses(c2w_train)
  centre = poses_lib.average_pose(_poses(c2w_train))
  local = (c2w_train[:, :3, 3] - centre[:3, 3]) @ centre[:3, :3]
  radii = np.percentile(np.abs(local), radius_percentile, axis=0)
  focus = centre[:3, 3] - focus_depth(near_bound, far_bound, dt) * centre[:3, 2]
  angles = path_angles(num_frames, num_rotations, endpoint)
  offsets = radii * np.stack([np.cos(angles), np.sin(angles),
                              np.sin(angles / num_rotations)], axis=-1)
  eyes = centre[:3, 3] + offsets @ centre[:3, :3].T
  return np.stack([poses_lib.look_at(eye, focus, up=centre[:3, 1]) for eye in eyes])


def dtu_spiral_path(c2w_train, num_frames, num_rotations=1.0, radius=None, elevation_deg=0.0,
                    distance_scale=1.0, depth_amplitude=0.0, target=None,
                    radius_percentile=90.0, endpoint=False):
  """A circle of cameras in front of an object seen from one side (DTU): [num_frames, 4, 4].

  The focus is `target`, else the point closest to the training optical axes (the origin when the
  axes are parallel). The circle's axis points from the focus towards the mean camera (tilted up by
  `elevation_deg` about the focus); its centre lies on that axis at distance_scale x the mean
  camera distance D. Camera k sits at angle a on the circle (a = `path_angles(...)[k]`), moved along
  the axis by depth_amplitude * D * sin(a / num_rotations), and looks at the focus.

  Args:
    radius: circle radius in world units; None takes the `radius_percentile` percentile of the
      training cameras' distances from the axis (or 0.1 D when they all sit on it).
  """
  c2w_train = _poses(c2w_train)
  positions = c2w_train[:, :3, 3]
  if target is None:
    target = closest_point_to_axes(c2w_train)
  focus = np.zeros(3) if target is None else np.asarray(target, dtype=np.float64)
  axis = camera.unit(positions.mean(axis=0) - focus)
  up = c2w_train[:, :3, 1].mean(axis=0)
  up = camera.unit(up - (up @ axis) * axis)
  right = np.cross(up, axis)
  distance = distance_scale * np.linalg.norm(positions - focus, axis=-1).mean()
  if radius is None:
    rel = positions - focus
    off_axis = np.linalg.norm(rel - np.outer(rel @ axis, axis), axis=-1)
    radius = np.percentile(off_axis, radius_percentile)
    radius = radius if radius > 1e-6 * distance else 0.1 * distance
  tilt = np.radians(elevation_deg)
  axis, up = np.cos(tilt) * axis + np.sin(tilt) * up, np.cos(tilt) * up - np.sin(tilt) * axis
  angles = path_angles(num_frames, num_rotations, endpoint)
  along = distance * (1.0 + depth_amplitude * np.sin(angles / num_rotations))
  eyes = (focus + along[:, None] * axis
          + radius * (np.cos(angles)[:, None] * right + np.sin(angles)[:, None] * up))
  return np.stack([poses_lib.look_at(eye, focus, up=up) for eye in eyes])


def _orbit_basis(up):
  """Unit vectors (e1, e2, up) [3] each: azimuth 0 along e1, 90 degrees along e2 = up x e1."""
  up = camera.unit(up)
  reference = np.array([1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
  e1 = camera.unit(reference - (reference @ up) * up)
  return e1, np.cross(up, e1), up


def orbit_path(radius, elevation_deg, num_frames, num_rotations=1.0, target=(0.0, 0.0, 0.0),
               up=(0.0, 0.0, 1.0), start_azimuth_deg=0.0, endpoint=False):
  """Cameras on a circle at `elevation_deg` above `target`, looking at it: [num_frames, 4, 4].

  With the default +z `up` (Blender scenes), azimuth 0 is +x and azimuths grow towards +y; each
  camera is at distance `radius` from the target. The camera's up is as close to `up` as its
  view allows (|elevation| must stay below 90 degrees).
  """
  if not abs(elevation_deg) < 90.0:
    raise ValueError(f'orbit elevation must be within (-90, 90) degrees, got {elevation_deg}')
  e1, e2, up = _orbit_basis(up)
  azimuths = np.radians(start_azimuth_deg) + path_angles(num_frames, num_rotations, endpoint)
  elevation = np.radians(elevation_deg)
  directions = np.cos(elevation) * (np.cos(azimuths)[:, None] * e1
                                    + np.sin(azimuths)[:, None] * e2) + np.sin(elevation) * up
  target = np.asarray(target, dtype=np.float64)
  return np.stack([poses_lib.look_at(target + radius * d, target, up=up) for d in directions])


def orbit_parameters(c2w_train, target=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0)):
  """(mean radius, mean elevation in degrees) of the training cameras about `target`."""
  rel = _poses(c2w_train)[:, :3, 3] - np.asarray(target, dtype=np.float64)
  radii = np.linalg.norm(rel, axis=-1)
  elevations = np.degrees(np.arcsin(np.clip(rel @ camera.unit(up) / radii, -1.0, 1.0)))
  return float(radii.mean()), float(elevations.mean())


def _blender_path(c2w_train, near, far, rc):
  del near, far
  radius, elevation = orbit_parameters(c2w_train)
  radius = radius if rc.orbit_radius is None else rc.orbit_radius
  elevation = elevation if rc.orbit_elevation_deg is None else rc.orbit_elevation_deg
  return orbit_path(radius, elevation, rc.num_frames, rc.num_rotations)


def _llff_path(c2w_train, near, far, rc):
  return spiral_path(c2w_train, near, far, rc.num_frames, rc.spiral_rotations,
                     rc.spiral_radius_percentile, rc.spiral_focus_dt)


def _dtu_path(c2w_train, near, far, rc):
  del near, far
  return dtu_spiral_path(c2w_train, rc.num_frames, rc.num_rotations, rc.dtu_radius,
                         rc.dtu_elevation_deg, rc.dtu_distance_scale, rc.dtu_depth_amplitude)


# Config.dataset_loader -> (train c2w [M, 4, 4], near, far, RenderConfig) -> path [N, 4, 4].
PATH_BUILDERS = {'blender': _blender_path, 'llff': _llff_path, 'dtu': _dtu_path}


def build_path(dataset_loader, c2w_train, near, far, render_config):
  """The video path of a dataset from its training cameras and bounds; [N, 4, 4].

  Raises:
    ValueError: no path is defined for `dataset_loader`.
  """
  if dataset_loader not in PATH_BUILDERS:
    raise ValueError(f'no camera path for Config.dataset_loader = {dataset_loader!r} (paths '
                     f'exist for {sorted(PATH_BUILDERS)}); render --path test or --poses FILE.npy, '
                     'or add a builder to camera_paths.PATH_BUILDERS')
  return PATH_BUILDERS[dataset_loader](c2w_train, near, far, render_config)


def load_poses(path):
  """Camera-to-world matrices [N, 4, 4] float64 from a .npy file of [N, 4, 4] or [N, 3, 4].

  Raises:
    FileNotFoundError / ValueError: naming the file and what is wrong with it.
  """
  if not os.path.isfile(path):
    raise FileNotFoundError(f'{path}: no such poses file; save camera-to-world matrices '
                            '[N, 4, 4] with numpy.save')
  try:
    poses = np.load(path)
  except (OSError, ValueError) as e:
    raise ValueError(f'{path}: not a numpy .npy file ({e}); save the poses with numpy.save') from e
  try:
    poses = _poses(poses)
  except ValueError as e:
    raise ValueError(f'{path}: {e}') from e
  if not np.all(np.isfinite(poses)):
    raise ValueError(f'{path}: the poses contain NaN or infinity')
  return poses
