"""Pinhole camera geometry in numpy: intrinsics, pixel rays, projection, look-at poses.

Conventions (shared by the loaders and the synthetic scene generator):
- Camera axes are OpenGL's: the camera looks down -z, +y is up, +x is right. A camera-to-world
  matrix `c2w` ([3, 4] or [4, 4]) maps camera coordinates to world coordinates; its columns are the
  camera's right, up and backward axes, then its position.
- Pixel (row i, column j) covers the continuous image square [j, j + 1] x [i, i + 1]; its centre is
  (x, y) = (j + 0.5, i + 0.5). Image rows go down, so camera +y points to smaller rows.
- Ray directions are NOT normalized: their camera-space z component is -1, so the ray parameter t is
  the z-depth (distance along the optical axis), not the Euclidean distance.
"""
import numpy as np

from internal import rays as rays_lib

# mip-NeRF's pixel-footprint radius: a square pixel of side `dx` has the variance of a disc of
# radius dx * 2 / sqrt(12).
RADIUS_SCALE = 2.0 / np.sqrt(12.0)


def focal_from_fov(camera_angle_x, width):
  """Focal length in pixels from a horizontal field of view (radians) and the image width."""
  return 0.5 * width / np.tan(0.5 * camera_angle_x)


def fov_from_focal(focal, width):
  """Horizontal field of view in radians from a focal length in pixels and the image width."""
  return 2.0 * np.arctan(0.5 * width / focal)


def intrinsics(focal, h, w):
  """Pinhole intrinsic matrix K [3, 3] in the OpenCV form (pixel y down, camera looking along +z).

  The principal point is the image centre (w / 2, h / 2) in continuous pixel coordinates, where
  pixel centres sit at half-integers. K maps the OpenCV camera point (x, -y, -z) of an OpenGL camera
  point (x, y, z) to homogeneous pixel coordinates.
  """
  return np.array([[focal, 0.0, 0.5 * w], [0.0, focal, 0.5 * h], [0.0, 0.0, 1.0]])


def pixel_directions(h, w, focal):
  """Camera-space directions [h, w, 3] through the pixel centres, with z = -1 (OpenGL axes).

  Pixel (i, j) gets ((j - w / 2 + 0.5) / focal, -(i - h / 2 + 0.5) / focal, -1).
  """
  x = (np.arange(w, dtype=np.float64) - 0.5 * w + 0.5) / focal
  y = -(np.arange(h, dtype=np.float64) - 0.5 * h + 0.5) / focal
  xx, yy = np.meshgrid(x, y, indexing='xy')
  return np.stack([xx, yy, -np.ones_like(xx)], axis=-1)


def pixel_radii(directions):
  """mip-NeRF pixel-footprint radii [h, w, 1] from world directions [h, w, 3].

  The gap dx between each pixel's direction and the next row's; the last row reuses the gap of the
  row before it (a one-row image uses the gap between columns). radius = dx * 2 / sqrt(12).
  """
  axis = 0 if directions.shape[0] > 1 else 1
  gaps = np.linalg.norm(np.diff(directions, axis=axis), axis=-1)
  last = np.take(gaps, [-1], axis=axis)
  gaps = np.concatenate([gaps, last], axis=axis)
  return gaps[..., None] * RADIUS_SCALE


def _split_pose(c2w):
  """Rotation [3, 3] and position [3] of a camera-to-world matrix [3, 4] or [4, 4]."""
  c2w = np.asarray(c2w, dtype=np.float64)
  if c2w.shape not in ((3, 4), (4, 4)):
    raise ValueError(f'c2w must be [3, 4] or [4, 4], got shape {c2w.shape}')
  return c2w[:3, :3], c2w[:3, 3]


def world_rays(c2w, h, w, focal):
  """float64 origins [h, w, 3] and directions [h, w, 3] (camera z = -1) of a pinhole camera."""
  rotation, position = _split_pose(c2w)
  directions = pixel_directions(h, w, focal) @ rotation.T
  return np.broadcast_to(position, directions.shape), directions


def rays_from_camera(c2w, h, w, focal, near, far):
  """Rays [h, w, ...] through the pixel centres of a pinhole camera.

  Args:
    c2w: [3, 4] or [4, 4] camera-to-world matrix (OpenGL camera axes).
    h, w: image height and width in pixels.
    focal: focal length in pixels.
    near, far: scalar bounds along `directions` (z-depth units).

  Returns:
    `Rays` of float32 numpy arrays: origins [h, w, 3] (the camera position), directions [h, w, 3]
    = R @ camera direction (camera z = -1, not normalized), viewdirs [h, w, 3] unit directions,
    radii [h, w, 1] (see `pixel_radii`), near/far [h, w, 1] and lossmult [h, w, 1] of ones.
  """
  origins, directions = world_rays(c2w, h, w, focal)
  viewdirs = directions / np.linalg.norm(directions, axis=-1, keepdims=True)
  ones = np.ones((h, w, 1), dtype=np.float32)
  return rays_lib.Rays(
      origins=origins.astype(np.float32),
      directions=directions.astype(np.float32),
      viewdirs=viewdirs.astype(np.float32),
      radii=pixel_radii(directions).astype(np.float32),
      near=ones * np.float32(near),
      far=ones * np.float32(far),
      lossmult=ones)


def project_points(points, c2w, h, w, focal):
  """Projects world points [..., 3] into a pinhole camera.

  Returns:
    xy: [..., 2] continuous pixel coordinates (x right, y down; pixel (i, j)'s centre is
      (j + 0.5, i + 0.5)), so `xy / (w, h)` is the relative image position.
    depth: [...] z-depth in front of the camera (positive for visible points).
  """
  rotation, position = _split_pose(c2w)
  local = (np.asarray(points, dtype=np.float64) - position) @ rotation
  depth = -local[..., 2]
  x = focal * local[..., 0] / depth + 0.5 * w
  y = -focal * local[..., 1] / depth + 0.5 * h
  return np.stack([x, y], axis=-1), depth


def look_at(eye, target, up=(0.0, 0.0, 1.0)):
  """Camera-to-world matrix [4, 4] of a camera at `eye` [3] looking at `target` [3].

  OpenGL axes: the camera's -z points at the target, +x is right and +y is as close to `up` as the
  view direction allows. Raises ValueError when the view direction is parallel to `up`.
  """
  eye = np.asarray(eye, dtype=np.float64)
  forward = np.asarray(target, dtype=np.float64) - eye
  forward /= np.linalg.norm(forward)
  right = np.cross(forward, np.asarray(up, dtype=np.float64))
  norm = np.linalg.norm(right)
  if norm < 1e-9:
    raise ValueError(f'look_at: view direction {forward} is parallel to up {up}; pick another up')
  right /= norm
  true_up = np.cross(right, forward)
  c2w = np.eye(4)
  c2w[:3, 0], c2w[:3, 1], c2w[:3, 2], c2w[:3, 3] = right, true_up, -forward, eye
  return c2w
