"""Pinhole camera geometry in numpy: intrinsics, pixel rays, projection, look-at poses, NDC rays,
projection-matrix decomposition and pose re-centring.

Conventions (shared by the loaders and the synthetic scene generator):
- Camera axes are OpenGL's: the camera looks down -z, +y is up, +x is right. A camera-to-world
  matrix `c2w` ([3, 4] or [4, 4]) maps camera coordinates to world coordinates; its columns are the
  camera's right, up and backward axes, then its position.
- Pixel (row i, column j) covers the continuous image square [j, j + 1] x [i, i + 1]; its centre is
  (x, y) = (j + 0.5, i + 0.5). Image rows go down, so camera +y points to smaller rows.
- Ray directions are NOT normalized: their camera-space z component is -1, so the ray parameter t is
  the z-depth (distance along the optical axis), not the Euclidean distance.
- Intrinsic matrices K are in OpenCV form in these continuous pixel coordinates (a centred camera
  has its principal point at (w / 2, h / 2)); downsampling an image by f maps x -> x / f, so
  K -> diag(1 / f, 1 / f, 1) K. (In OpenCV's integer-centre pixel coordinates the same map reads
  c -> (c + 0.5) / f - 0.5.)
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


def _gaps(x, axis):
  """Distances [h, w] between neighbours of x [h, w, 3] along `axis`; the last row (column) reuses
  the second-to-last gap, between rows n-3 and n-2, as the release's `dx[:, -2:-1]` does (a
  two-row image, which has one gap, reuses that one)."""
  gaps = np.linalg.norm(np.diff(x, axis=axis), axis=-1)
  reused = -2 if gaps.shape[axis] > 1 else -1
  return np.concatenate([gaps, np.take(gaps, [reused], axis=axis)], axis=axis)


def pixel_radii(directions):
  """mip-NeRF pixel-footprint radii [h, w, 1] from world directions [h, w, 3].

  The gap dx between each pixel's direction and the next row's; the last row reuses the
  second-to-last gap, as the release does (`_gaps`; a one-row image uses the gaps between columns).
  radius = dx * 2 / sqrt(12).
  """
  axis = 0 if directions.shape[0] > 1 else 1
  return _gaps(directions, axis)[..., None] * RADIUS_SCALE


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


def _pack_rays(origins, directions, viewdirs, radii, near, far):
  """float32 `Rays` of [h, w, ...] arrays with constant near/far and unit lossmult."""
  ones = np.ones(origins.shape[:-1] + (1,), dtype=np.float32)
  return rays_lib.Rays(
      origins=origins.astype(np.float32), directions=directions.astype(np.float32),
      viewdirs=viewdirs.astype(np.float32), radii=radii.astype(np.float32),
      near=ones * np.float32(near), far=ones * np.float32(far), lossmult=ones)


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
  return _pack_rays(origins, directions, viewdirs, pixel_radii(directions), near, far)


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


# General intrinsics (DTU): K in the OpenCV form, in the continuous pixel coordinates above.


def pixel_directions_k(intrinsics, h, w):
  """Camera-space directions [h, w, 3] through the pixel centres of K [3, 3], with z = -1.

  K maps OpenCV camera points to continuous pixel coordinates (pixel (i, j)'s centre is
  (j + 0.5, i + 0.5)); its last row must be (0, 0, 1). The OpenCV direction K^-1 (x, y, 1) becomes
  the OpenGL direction (x', -y', -1). `camera.intrinsics(focal, h, w)` gives `pixel_directions`.
  """
  k = np.asarray(intrinsics, dtype=np.float64)
  if k.shape != (3, 3) or not np.allclose(k[2], [0.0, 0.0, 1.0]):
    raise ValueError(f'intrinsics must be a [3, 3] K with last row (0, 0, 1), got {k.tolist()}')
  x, y = np.meshgrid(np.arange(w, dtype=np.float64) + 0.5, np.arange(h, dtype=np.float64) + 0.5,
                     indexing='xy')
  opencv = np.stack([x, y, np.ones_like(x)], axis=-1) @ np.linalg.inv(k).T
  return opencv * np.array([1.0, -1.0, -1.0])


def world_rays_k(c2w, intrinsics, h, w):
  """float64 origins [h, w, 3] and directions [h, w, 3] (camera z = -1) of a camera K [3, 3]."""
  rotation, position = _split_pose(c2w)
  directions = pixel_directions_k(intrinsics, h, w) @ rotation.T
  return np.broadcast_to(position, directions.shape), directions


# Rays with |direction z| below this are treated as if it were this (sign kept): a ray parallel to
# the z = const planes never meets them; the release yields NaN there, we stay finite (see NDC).
Z_EPS = 1e-6


def _safe_z(directions, eps):
  """A copy of directions [..., 3] whose z components are at least `eps` away from 0.

  The sign is kept; an exact 0 counts as negative (towards the scene of an OpenGL camera).
  """
  directions = np.array(directions, dtype=np.float64)
  z = directions[..., 2]
  sign = np.where(z > 0.0, 1.0, -1.0)
  directions[..., 2] = sign * np.maximum(np.abs(z), eps)
  return directions


def shift_origins(origins, directions, plane_z=0.0):
  """Moves origins [..., 3] along directions [..., 3] onto the plane z = plane_z.

  Returns the new origins [..., 3] and the ray parameter [...] they sit at (negative when the plane
  lies behind the origin). DTU's `near_origin`: near/far are then measured from the plane.
  For |direction z| < Z_EPS the parameter uses z = +-Z_EPS (see `_safe_z`): the origin stays on
  its ray, finitely far away, instead of becoming NaN.
  """
  origins = np.asarray(origins, dtype=np.float64)
  safe = _safe_z(directions, Z_EPS)
  t = (plane_z - origins[..., 2]) / safe[..., 2]
  return origins + t[..., None] * np.asarray(directions, dtype=np.float64), t


def rays_from_intrinsics(c2w, intrinsics, h, w, near, far, origin_plane_z=None):
  """Rays [h, w, ...] through the pixel centres of a pinhole camera with K [3, 3].

  As `rays_from_camera` (radii from the row gaps of the directions: 2 / sqrt(12) / f_y for zero
  skew), but with a general K; with `origin_plane_z` the origins are moved along the rays onto the
  plane z = origin_plane_z (`shift_origins`; radii, directions and near/far are unchanged, as in the
  release's DTU loader).
  """
  origins, directions = world_rays_k(c2w, intrinsics, h, w)
  if origin_plane_z is not None:
    origins, _ = shift_origins(origins, directions, origin_plane_z)
  viewdirs = directions / np.linalg.norm(directions, axis=-1, keepdims=True)
  return _pack_rays(origins, directions, viewdirs, pixel_radii(directions), near, far)


# Normalized device coordinates (LLFF). A world point (x, y, z) of the re-centred frame (cameras
# look along -z) maps to (-2 f / w * x / z, -2 f / h * y / z, 1 + 2 near / z): the plane z = -near
# goes to NDC z = -1 and z -> -infinity to NDC z = +1.


def world_to_ndc(points, focal, w, h, near=1.0):
  """NDC points [..., 3] of world points [..., 3] (z < 0; see the section comment)."""
  p = np.asarray(points, dtype=np.float64)
  x, y, z = p[..., 0], p[..., 1], p[..., 2]
  return np.stack([-2.0 * focal / w * x / z, -2.0 * focal / h * y / z, 1.0 + 2.0 * near / z], -1)


def ndc_to_world(points, focal, w, h, near=1.0):
  """World points [..., 3] of NDC points [..., 3] with NDC z < 1 (inverse of `world_to_ndc`)."""
  p = np.asarray(points, dtype=np.float64)
  z = 2.0 * near / (p[..., 2] - 1.0)
  return np.stack([-p[..., 0] * z * w / (2.0 * focal), -p[..., 1] * z * h / (2.0 * focal), z], -1)


def convert_to_ndc(origins, directions, focal, w, h, near=1.0):
  """NDC rays of world rays: origins [..., 3] and directions [..., 3] -> NDC origins, directions.

  Each origin first moves along its ray onto the near plane z = -near; the NDC origin is that
  point's NDC image and the NDC ray reaches NDC z = +1 (world z = -infinity) at t = 1, so t in
  [0, 1] covers the near plane to infinity; a world point at z maps to t = 1 + near / z.
  Directions with |z| < Z_EPS use z = +-Z_EPS, sign kept (an exact 0 counts as -Z_EPS): their rays
  stay finite (huge) where the release yields NaN. Returns float64 arrays.
  """
  if near <= 0:
    raise ValueError(f'NDC needs near > 0, got {near}')
  safe = _safe_z(directions, Z_EPS)
  origins, _ = shift_origins(origins, safe, -near)
  ox, oy, oz = origins[..., 0], origins[..., 1], origins[..., 2]
  dx, dy, dz = safe[..., 0], safe[..., 1], safe[..., 2]
  ax, ay = -2.0 * focal / w, -2.0 * focal / h
  ndc_origins = np.stack([ax * ox / oz, ay * oy / oz, 1.0 + 2.0 * near / oz], axis=-1)
  ndc_directions = np.stack([ax * (dx / dz - ox / oz), ay * (dy / dz - oy / oz),
                             -2.0 * near / oz], axis=-1)
  return ndc_origins, ndc_directions


def ndc_radii(ndc_origins):
  """Radii [h, w, 1] from NDC origins [h, w, 3]: the mean of the row and column neighbour gaps
  (`_gaps`, the last row and column reusing the second-to-last gap) times 2 / sqrt(12), exactly the
  release's LLFF radii; a one-row or one-column image uses the other direction only."""
  h, w = ndc_origins.shape[:2]
  gaps = [_gaps(ndc_origins, axis) for axis, size in ((0, h), (1, w)) if size > 1]
  if not gaps:
    raise ValueError('ndc_radii needs an image with more than one pixel')
  return np.mean(gaps, axis=0)[..., None] * RADIUS_SCALE


def ndc_rays(c2w, h, w, focal, near=1.0):
  """NDC rays [h, w, ...] of a centred pinhole camera (LLFF, as the release makes them).

  Origins/directions are `convert_to_ndc` of the world rays (ray bounds near 0, far 1 in NDC);
  viewdirs are the world directions, NOT normalized (camera z = -1: lengths 1 to ~1.3); radii are
  `ndc_radii` of the NDC origins.
  """
  origins, directions = world_rays(c2w, h, w, focal)
  ndc_origins, ndc_directions = convert_to_ndc(origins, directions, focal, w, h, near)
  return _pack_rays(ndc_origins, ndc_directions, directions, ndc_radii(ndc_origins), 0.0, 1.0)


# Projection matrices P = K [R | t] (OpenCV: world-to-camera x_cam = R x + t, looking along +z).

_OPENCV_FROM_OPENGL = np.diag([1.0, -1.0, -1.0, 1.0])


def rq_decomposition(m):
  """m [3, 3] = upper @ orthogonal with `upper` upper-triangular with a positive diagonal.

  Numpy's QR of the row-reversed transpose: with the exchange matrix E (E = E^T = E^-1),
  (E m)^T = q r gives m = (E r^T E) (E q^T), an upper-triangular times an orthogonal matrix; then
  the signs of the diagonal are moved from the first factor into the second.
  """
  m = np.asarray(m, dtype=np.float64)
  exchange = np.eye(3)[::-1]
  q, r = np.linalg.qr((exchange @ m).T)
  upper, orthogonal = exchange @ r.T @ exchange, exchange @ q.T
  signs = np.where(np.diag(upper) < 0.0, -1.0, 1.0)
  return upper * signs, signs[:, None] * orthogonal


def decompose_projection(projection):
  """K [3, 3] (K[2, 2] = 1, positive diagonal), R [3, 3] (det +1) and t [3] of P ~ K [R | t].

  P is known up to a non-zero scale, of either sign: when the RQ factor R has det -1 the camera is
  -P = K [-R | -t]. Raises ValueError for a singular left 3x3 block.
  """
  p = np.asarray(projection, dtype=np.float64)
  if p.shape != (3, 4):
    raise ValueError(f'a projection matrix is [3, 4], got shape {p.shape}')
  if abs(np.linalg.det(p[:, :3])) < 1e-12 * np.abs(p[:, :3]).max()**3:
    raise ValueError('the left 3x3 block of the projection matrix is singular')
  k, rotation = rq_decomposition(p[:, :3])
  column = p[:, 3]
  if np.linalg.det(rotation) < 0.0:
    rotation, column = -rotation, -column
  t = np.linalg.solve(k, column)
  return k / k[2, 2], rotation, t


def c2w_from_extrinsics(rotation, t):
  """OpenGL camera-to-world [4, 4] of an OpenCV world-to-camera x_cam = R x + t."""
  c2w = np.eye(4)
  c2w[:3, :3], c2w[:3, 3] = np.asarray(rotation).T, -np.asarray(rotation).T @ np.asarray(t)
  return c2w @ _OPENCV_FROM_OPENGL


def projection_matrix(intrinsics, c2w):
  """P = K [R | t] [3, 4] of K [3, 3] and an OpenGL camera-to-world [3, 4] or [4, 4]."""
  rotation, position = _split_pose(c2w)
  world_to_camera = (rotation @ _OPENCV_FROM_OPENGL[:3, :3]).T
  extrinsics = np.concatenate([world_to_camera, -world_to_camera @ position[:, None]], axis=1)
  return np.asarray(intrinsics, dtype=np.float64) @ extrinsics


def average_pose(c2w):
  """Camera-to-world [4, 4] at the mean position of poses [N, 3 or 4, 4], with the mean backward
  (z) axis and right = unit(mean up x backward), up = backward x right (the release's re-centring
  pose: applying its inverse puts the mean camera at the origin looking along -z)."""
  c2w = np.asarray(c2w, dtype=np.float64)
  backward = c2w[:, :3, 2].mean(axis=0)
  backward /= np.linalg.norm(backward)
  right = np.cross(c2w[:, :3, 1].mean(axis=0), backward)
  right /= np.linalg.norm(right)
  pose = np.eye(4)
  pose[:3, 0], pose[:3, 1], pose[:3, 2] = right, np.cross(backward, right), backward
  pose[:3, 3] = c2w[:, :3, 3].mean(axis=0)
  return pose


def pad_poses(c2w):
  """[N, 4, 4] float64 of camera-to-world matrices [N, 3, 4] or [N, 4, 4]."""
  c2w = np.asarray(c2w, dtype=np.float64)
  if c2w.shape[1] == 4:
    return c2w
  bottom = np.broadcast_to([0.0, 0.0, 0.0, 1.0], (len(c2w), 1, 4))
  return np.concatenate([c2w, bottom], axis=1)


def transform_poses(transform, c2w):
  """Poses [N, 4, 4] moved by a similarity `transform` [4, 4] (s R | t): positions x -> s R x + t,
  rotations R_c -> R R_c (kept orthonormal)."""
  transform = np.asarray(transform, dtype=np.float64)
  c2w = pad_poses(c2w)
  linear = transform[:3, :3]
  scale = np.cbrt(np.linalg.det(linear))
  out = np.array(c2w)
  out[:, :3, :3] = (linear / scale) @ c2w[:, :3, :3]
  out[:, :3, 3] = c2w[:, :3, 3] @ linear.T + transform[:3, 3]
  return out
