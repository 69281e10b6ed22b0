"""Pinhole camera geometry: intrinsics, pixel rays, projection of points and NDC rays (poses and
projection matrices: internal/geometry/poses.py).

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

The ray functions that take `xnp` run on numpy (the loaders, float64 inside, float32 rays) and on
jax.numpy (RegNeRF's patches inside the jitted train step, float32): one implementation for both.
The others are numpy only.
"""
import dataclasses
from typing import Optional

import numpy as np

from internal.geometry import rays as rays_lib

# mip-NeRF's pixel-footprint radius: a square pixel of side `dx` has the variance of a disc of
# radius dx * 2 / sqrt(12).
RADIUS_SCALE = 2.0 / np.sqrt(12.0)
# The NDC near plane, as in the release: world z = -NDC_NEAR of the re-centred frame is NDC z = -1.
NDC_NEAR = 1.0
# Rays with |direction z| below this are treated as if it were this (sign kept): a ray parallel to
# the z = const planes never meets them, and its NDC ray stays finite (docs/release_differences.md,
# 'NDC guard').
Z_EPS = 1e-6


def _as_float(x, xnp):
  """x as an array of xnp's working precision: float64 in numpy, float32 in jax.numpy."""
  return xnp.asarray(x, dtype=np.float64 if xnp is np else np.float32)


def unit(v, xnp=np):
  """v [..., n] divided by its Euclidean length along the last axis (v must not be 0)."""
  v = xnp.asarray(v)
  return v / xnp.linalg.norm(v, axis=-1, keepdims=True)


def _matvec(matrix, vectors):
  """matrix [..., m, n] times vectors [..., n] -> [..., m] (broadcast), as n products summed.

  Products and sums, not a matmul: jax may compute float32 dots at reduced precision on
  accelerators (TF32 on GPUs, bfloat16 passes on TPUs).
  """
  return sum(matrix[..., :, j] * vectors[..., j, None] for j in range(vectors.shape[-1]))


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


# Camera-space directions through pixel centres, for any pixels (rows, cols) [...].


def pixel_grid(h, w, xnp=np):
  """Integer row and column indices [h, w] each of every pixel of an h x w image."""
  return xnp.meshgrid(xnp.arange(h), xnp.arange(w), indexing='ij')


def centred_directions(rows, cols, h, w, focal, xnp=np):
  """Directions [..., 3] through pixels (rows, cols) [...] of a centred pinhole camera, z = -1.

  Pixel (i, j) gets ((j - w / 2 + 0.5) / focal, -(i - h / 2 + 0.5) / focal, -1) (OpenGL axes).
  """
  x = (cols - 0.5 * w + 0.5) / focal
  y = -(rows - 0.5 * h + 0.5) / focal
  return xnp.stack([x, y, -xnp.ones_like(x)], axis=-1)


def _inverse_intrinsics(k):
  """K^-1 [3, 3] float64 of K [3, 3], checked to have the last row (0, 0, 1)."""
  k = np.asarray(k, dtype=np.float64)
  if k.shape != (3, 3) or not np.allclose(k[2], [0.0, 0.0, 1.0]):
    raise ValueError(f'intrinsics must be a [3, 3] K with last row (0, 0, 1), got {k.tolist()}')
  return np.linalg.inv(k)


def intrinsic_directions(k, rows, cols, xnp=np):
  """Directions [..., 3] through pixels (rows, cols) [...] of a camera with K [3, 3] (host array).

  K maps OpenCV camera points to continuous pixel coordinates; the OpenCV direction
  K^-1 (j + 0.5, i + 0.5, 1) becomes the OpenGL direction (x', -y', -1): z = -1.
  """
  k_inv = _as_float(_inverse_intrinsics(k), xnp)
  x = cols + 0.5
  opencv = _matvec(k_inv, xnp.stack([x, rows + 0.5, xnp.ones_like(x)], axis=-1))
  return opencv * xnp.asarray([1.0, -1.0, -1.0])


def pixel_directions(h, w, focal):
  """Directions [h, w, 3] through every pixel centre of a centred camera (`centred_directions`)."""
  return centred_directions(*pixel_grid(h, w), h, w, focal)


def pixel_directions_k(intrinsics, h, w):
  """Directions [h, w, 3] through every pixel centre of K [3, 3] (`intrinsic_directions`);
  `camera.intrinsics(focal, h, w)` gives `pixel_directions`."""
  return intrinsic_directions(intrinsics, *pixel_grid(h, w))


# Pixel footprints: gaps between the rays of neighbouring pixels.


def neighbour_gaps(values_at, rows, cols, axis, size, xnp=np):
  """|values_at(next pixel) - values_at(pixel)| [...] for pixels (rows, cols) [...].

  `values_at(rows, cols)` gives a vector [..., 3] per pixel; the next pixel is one row (axis 0) or
  column (axis 1) on. The last row (column) of an image with `size` of them reuses the
  second-to-last gap, between size - 3 and size - 2, as the release's `dx[:, -2:-1]` does (a
  two-row image, which has one gap, reuses that one; docs/release_differences.md, 'Pixel radii').
  """
  index = rows if axis == 0 else cols
  base = xnp.where(index < size - 1, index, max(size - 3, 0))
  if axis == 0:
    here, after = values_at(base, cols), values_at(base + 1, cols)
  else:
    here, after = values_at(rows, base), values_at(rows, base + 1)
  return xnp.linalg.norm(after - here, axis=-1)


def pixel_radii(directions):
  """mip-NeRF pixel-footprint radii [h, w, 1] from world directions [h, w, 3].

  The gap dx between each pixel's direction and the next row's (`neighbour_gaps`; a one-row
  image uses the gaps between columns); radius = dx * 2 / sqrt(12).
  """
  h, w = directions.shape[:2]
  axis, size = (0, h) if h > 1 else (1, w)
  gaps = neighbour_gaps(lambda r, c: directions[r, c], *pixel_grid(h, w), axis, size)
  return gaps[..., None] * RADIUS_SCALE


def ndc_radii(ndc_origins):
  """Radii [h, w, 1] from NDC origins [h, w, 3]: the mean of the row and column neighbour gaps
  (`neighbour_gaps`) times 2 / sqrt(12), exactly the release's LLFF radii; a one-row or
  one-column image uses the other direction only."""
  h, w = ndc_origins.shape[:2]
  return _mean_gaps(lambda r, c: ndc_origins[r, c], *pixel_grid(h, w), h, w, np)[..., None] * (
      RADIUS_SCALE)


def _mean_gaps(values_at, rows, cols, h, w, xnp):
  """Mean [...] of the row and column `neighbour_gaps` (only those of sides longer than 1)."""
  gaps = [neighbour_gaps(values_at, rows, cols, axis, size, xnp)
          for axis, size in ((0, h), (1, w)) if size > 1]
  if not gaps:
    raise ValueError('pixel radii need an image with more than one pixel')
  return sum(gaps) / len(gaps)


# World rays of camera-to-world poses.


def split_pose(c2w):
  """Rotation [3, 3] and position [3] of a camera-to-world matrix [3, 4] or [4, 4]."""
  c2w = np.asarray(c2w, dtype=np.float64)
  if c2w.shape not in ((3, 4), (4, 4)):
    raise ValueError(f'c2w must be [3, 4] or [4, 4], got shape {c2w.shape}')
  return c2w[:3, :3], c2w[:3, 3]


def _to_world(rotation, position, directions, xnp=np):
  """World origins and directions [..., 3] of camera-space directions [..., 3] of cameras with
  rotations [..., 3, 3] and positions [..., 3] (broadcast)."""
  directions = _matvec(rotation, directions)
  return xnp.broadcast_to(position, directions.shape), directions


def world_rays(c2w, h, w, focal):
  """float64 origins [h, w, 3] and directions [h, w, 3] (camera z = -1) of a pinhole camera."""
  return _to_world(*split_pose(c2w), pixel_directions(h, w, focal))


def world_rays_k(c2w, intrinsics, h, w):
  """float64 origins [h, w, 3] and directions [h, w, 3] (camera z = -1) of a camera K [3, 3]."""
  return _to_world(*split_pose(c2w), pixel_directions_k(intrinsics, h, w))


def project_points(points, c2w, h, w, focal):
  """Projects world points [..., 3] into a pinhole camera.

  Returns:
    xy: [..., 2] continuous pixel coordinates (x right, y down; pixel (i, j)'s centre is
      (j + 0.5, i + 0.5)), so `xy / (w, h)` is the relative image position.
    depth: [...] z-depth in front of the camera (positive for visible points).
  """
  rotation, position = split_pose(c2w)
  local = (np.asarray(points, dtype=np.float64) - position) @ rotation
  depth = -local[..., 2]
  x = focal * local[..., 0] / depth + 0.5 * w
  y = -focal * local[..., 1] / depth + 0.5 * h
  return np.stack([x, y], axis=-1), depth


# Moving origins along their rays, and normalized device coordinates (LLFF). A world point
# (x, y, z) of the re-centred frame (cameras look along -z) maps to
# (-2 f / w * x / z, -2 f / h * y / z, 1 + 2 near / z): the plane z = -near goes to NDC z = -1 and
# z -> -infinity to NDC z = +1.


def _safe_z(z, xnp):
  """Direction z components [...] at least Z_EPS away from 0, sign kept (0 counts as negative)."""
  return xnp.where(z > 0.0, 1.0, -1.0) * xnp.maximum(xnp.abs(z), Z_EPS)


def shift_origins(origins, directions, plane_z=0.0, xnp=np):
  """Moves origins [..., 3] along directions [..., 3] onto the plane z = plane_z.

  Returns the new origins [..., 3] and the ray parameter [...] they sit at (negative when the plane
  lies behind the origin). DTU's `near_origin`: near/far are then measured from the plane.
  For |direction z| < Z_EPS the parameter uses z = +-Z_EPS (see `_safe_z`): the origin stays on
  its ray, finitely far away, instead of becoming NaN.
  """
  origins, directions = _as_float(origins, xnp), _as_float(directions, xnp)
  t = (plane_z - origins[..., 2]) / _safe_z(directions[..., 2], xnp)
  return origins + t[..., None] * directions, t


def world_to_ndc(points, focal, w, h, near=NDC_NEAR):
  """NDC points [..., 3] of world points [..., 3] (z < 0; see the section comment)."""
  p = np.asarray(points, dtype=np.float64)
  x, y, z = p[..., 0], p[..., 1], p[..., 2]
  return np.stack([-2.0 * focal / w * x / z, -2.0 * focal / h * y / z, 1.0 + 2.0 * near / z], -1)


def ndc_to_world(points, focal, w, h, near=NDC_NEAR):
  """World points [..., 3] of NDC points [..., 3] with NDC z < 1 (inverse of `world_to_ndc`)."""
  p = np.asarray(points, dtype=np.float64)
  z = 2.0 * near / (p[..., 2] - 1.0)
  return np.stack([-p[..., 0] * z * w / (2.0 * focal), -p[..., 1] * z * h / (2.0 * focal), z], -1)


def convert_to_ndc(origins, directions, focal, w, h, near=NDC_NEAR, xnp=np):
  """NDC rays of world rays: origins [..., 3] and directions [..., 3] -> NDC origins, directions.

  Each origin first moves along its ray onto the near plane z = -near; the NDC origin is that
  point's NDC image and the NDC ray reaches NDC z = +1 (world z = -infinity) at t = 1, so t in
  [0, 1] covers the near plane to infinity; a world point at z maps to t = 1 + near / z.
  Directions with |z| < Z_EPS use z = +-Z_EPS, sign kept (an exact 0 counts as -Z_EPS): their rays
  stay finite (huge) (docs/release_differences.md, 'NDC guard'). Returns arrays of xnp's working
  precision.
  """
  if near <= 0:
    raise ValueError(f'NDC needs near > 0, got {near}')
  directions = _as_float(directions, xnp)
  dx, dy, dz = directions[..., 0], directions[..., 1], _safe_z(directions[..., 2], xnp)
  origins, _ = shift_origins(origins, xnp.stack([dx, dy, dz], axis=-1), -near, xnp)
  ox, oy, oz = origins[..., 0], origins[..., 1], origins[..., 2]
  ax, ay = -2.0 * focal / w, -2.0 * focal / h
  ndc_origins = xnp.stack([ax * ox / oz, ay * oy / oz, 1.0 + 2.0 * near / oz], axis=-1)
  ndc_directions = xnp.stack([ax * (dx / dz - ox / oz), ay * (dy / dz - oy / oz),
                              -2.0 * near / oz], axis=-1)
  return ndc_origins, ndc_directions


# The rays of an image's pixels: one implementation for whole images (numpy) and for pixel
# patches of random poses (jax.numpy, inside the jitted train step).


@dataclasses.dataclass(frozen=True)
class CameraModel:
  """How the rays of an image's pixels are made (static host values).

  Attributes:
    h, w: image size in pixels.
    focal: focal length in pixels (with `intrinsics`, informative only, except for NDC).
    near, far: ray bounds along the directions (0 and 1 for NDC).
    intrinsics: K [3, 3] (OpenCV form, continuous pixel coordinates), or None for a centred
      principal point and `focal`.
    ndc: NDC rays (LLFF): world rays converted with near plane NDC_NEAR (`convert_to_ndc`);
      viewdirs are the world directions, NOT normalized; radii are the mean row and column gaps of
      the NDC origins.
    origin_plane_z: move every origin along its ray onto the plane z = origin_plane_z (DTU's
      near_origin; radii, directions and near/far unchanged), or None.
  """
  h: int
  w: int
  focal: float
  near: float
  far: float
  intrinsics: Optional[np.ndarray] = None
  ndc: bool = False
  origin_plane_z: Optional[float] = None

  def __post_init__(self):
    if self.ndc and self.origin_plane_z is not None:
      raise ValueError('NDC rays start on the NDC near plane; leave origin_plane_z None')

  def directions(self, rows, cols, xnp=np):
    """Camera-space directions [..., 3] through pixels (rows, cols) [...]."""
    if self.intrinsics is None:
      return centred_directions(rows, cols, self.h, self.w, self.focal, xnp)
    return intrinsic_directions(self.intrinsics, rows, cols, xnp)


def _pack_rays(origins, directions, viewdirs, radii, near, far, xnp):
  """float32 `Rays` of [..., *] arrays with constant near/far and unit lossmult."""
  ones = xnp.ones(origins.shape[:-1] + (1,), dtype=np.float32)
  return rays_lib.Rays(
      origins=origins.astype(np.float32), directions=directions.astype(np.float32),
      viewdirs=viewdirs.astype(np.float32), radii=radii.astype(np.float32),
      near=ones * np.float32(near), far=ones * np.float32(far), lossmult=ones)


def pixel_rays(model, c2w, rows, cols, xnp=np):
  """Rays [...] of pixels (rows, cols) [...] of cameras c2w [..., 3 or 4, 4] (broadcast).

  Args:
    model: the `CameraModel` (image size, intrinsics, bounds, NDC or moved origins).
    c2w: camera-to-world matrices (OpenGL camera axes); [4, 4] for one camera.
    rows, cols: integer pixel indices [...] (`pixel_grid` for a whole image).
    xnp: numpy (computed in float64) or jax.numpy (float32, traceable).

  Returns:
    `Rays` of float32 xnp arrays: origins [..., 3] (the camera position, or moved onto the plane
    z = model.origin_plane_z), directions [..., 3] = R @ camera direction (camera z = -1, not
    normalized), viewdirs [..., 3] unit directions, radii [..., 1] (`neighbour_gaps` of the
    directions along rows, along columns for a one-row image, times 2 / sqrt(12)), near/far
    [..., 1] and lossmult [..., 1]; NDC rays as `CameraModel.ndc` says.
  """
  c2w = _as_float(c2w, xnp)
  world = lambda r, c: _to_world(c2w[..., :3, :3], c2w[..., :3, 3], model.directions(r, c, xnp),
                                 xnp)
  origins, directions = world(rows, cols)
  if model.ndc:
    to_ndc = lambda o, d: convert_to_ndc(o, d, model.focal, model.w, model.h, NDC_NEAR, xnp)
    viewdirs = directions
    origins, directions = to_ndc(origins, directions)
    radii = _mean_gaps(lambda r, c: to_ndc(*world(r, c))[0], rows, cols, model.h, model.w, xnp)
  else:
    viewdirs = unit(directions, xnp)
    axis, size = (0, model.h) if model.h > 1 else (1, model.w)
    radii = neighbour_gaps(lambda r, c: world(r, c)[1], rows, cols, axis, size, xnp)
    if model.origin_plane_z is not None:
      origins, _ = shift_origins(origins, directions, model.origin_plane_z, xnp)
  return _pack_rays(origins, directions, viewdirs, radii[..., None] * RADIUS_SCALE, model.near,
                    model.far, xnp)


def rays_from_camera(c2w, h, w, focal, near, far):
  """Rays [h, w, ...] (`pixel_rays`) of every pixel of a centred pinhole camera: c2w [3 or 4, 4]
  (OpenGL camera axes), focal length in pixels, scalar bounds along the directions (z-depth)."""
  split_pose(c2w)
  return pixel_rays(CameraModel(h=h, w=w, focal=focal, near=near, far=far), c2w,
                    *pixel_grid(h, w))


def rays_from_intrinsics(c2w, intrinsics, h, w, near, far, origin_plane_z=None):
  """As `rays_from_camera` for a camera with K [3, 3], with origins moved onto the plane
  z = origin_plane_z when it is given (`CameraModel`)."""
  split_pose(c2w)
  model = CameraModel(h=h, w=w, focal=float(np.asarray(intrinsics)[0, 0]), near=near, far=far,
                      intrinsics=intrinsics, origin_plane_z=origin_plane_z)
  return pixel_rays(model, c2w, *pixel_grid(h, w))
