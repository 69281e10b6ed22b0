"""RegNeRF's unobserved views: random camera poses per dataset, and P x P pixel patches of them.

Pose pools are drawn once per run on the host (numpy, seeded), `POSE_SAMPLERS[loader](views, n,
rng) -> c2w [n, 4, 4]`, from the training views (OpenGL camera axes, the loaders' frames):
  - 'blender': on the sphere of the training cameras' mean radius about the origin, upper
    hemisphere (elevation uniform in area between 0 and `max_elevation_deg`), looking at the
    origin with +z up.
  - 'dtu': on the sphere cap about the scene centre (the point closest to the training optical
    axes) at the training cameras' mean distance from it; the cap is centred on the direction of
    the mean training camera and its angular radius is the largest angle of a training camera
    from that direction (at least `min_cap_deg`); cameras look at the centre, with the training
    cameras' mean up direction.
  - 'llff': around the training cameras: positions uniform in the box [-s, s] (per axis of the
    average camera's frame) about the mean camera position, s the largest offset of a training
    camera along that axis; cameras look at the focus point of the LLFF spiral (`focus_depth` of
    the scene's depth bounds in front of the average camera), with its up direction.

Patch rays are built inside the jitted step (jnp, float32) from a pool and the training views'
camera (`PatchCamera`: the same intrinsics, image size, bounds and ray kind, NDC for LLFF) by
`sample_patches`: each patch is a contiguous P x P block of pixels of one random pose, its rays
exactly those `datasets.image_rays` would give that pixel block (origins, directions, viewdirs,
radii, near/far), to float32 rounding.
"""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from internal import camera
from internal import camera_paths
from internal import datasets
from internal import rays as rays_lib


def _unit(v):
  v = np.asarray(v, dtype=np.float64)
  return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _cap_directions(axis, max_angle, num, rng):
  """Unit vectors [num, 3] uniform in area on the cap of angular radius max_angle about axis."""
  axis = _unit(axis)
  helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
  e1 = _unit(np.cross(axis, helper))
  e2 = np.cross(axis, e1)
  cos_theta = rng.uniform(np.cos(max_angle), 1.0, num)
  sin_theta = np.sqrt(np.maximum(0.0, 1.0 - cos_theta**2))
  phi = rng.uniform(0.0, 2.0 * np.pi, num)
  return (cos_theta[:, None] * axis + sin_theta[:, None] * (
      np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2))


def blender_poses(views, num, rng, max_elevation_deg=85.0):
  """Cameras on the training cameras' sphere, upper hemisphere, looking at the origin; [n, 4, 4]."""
  positions = np.asarray(views.c2w, np.float64)[:, :3, 3]
  radius = np.linalg.norm(positions, axis=-1).mean()
  z = rng.uniform(0.0, np.sin(np.radians(max_elevation_deg)), num)  # uniform in area
  phi = rng.uniform(0.0, 2.0 * np.pi, num)
  rho = np.sqrt(1.0 - z**2)
  eyes = radius * np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=-1)
  return np.stack([camera.look_at(eye, np.zeros(3), up=(0.0, 0.0, 1.0)) for eye in eyes])


def scene_centre(views):
  """The point [3] closest to the training optical axes; for (near) parallel axes, the point
  (near + far) / 2 along the mean viewing direction in front of the mean camera."""
  c2w = np.asarray(views.c2w, np.float64)
  centre = camera_paths.closest_point_to_axes(c2w)
  if centre is None:
    forward = -_unit(c2w[:, :3, 2].mean(axis=0))
    centre = c2w[:, :3, 3].mean(axis=0) + 0.5 * (views.near + views.far) * forward
  return centre


def dtu_poses(views, num, rng, min_cap_deg=10.0):
  """Cameras on the sphere cap of the training cameras about the scene centre; [n, 4, 4]."""
  c2w = np.asarray(views.c2w, np.float64)
  centre = scene_centre(views)
  offsets = c2w[:, :3, 3] - centre
  radius = np.linalg.norm(offsets, axis=-1).mean()
  axis = _unit(offsets.mean(axis=0))
  angles = np.arccos(np.clip(_unit(offsets) @ axis, -1.0, 1.0))
  cap = max(float(angles.max()), np.radians(min_cap_deg))
  eyes = centre + radius * _cap_directions(axis, cap, num, rng)
  up = c2w[:, :3, 1].mean(axis=0)
  return np.stack([camera.look_at(eye, centre, up=up) for eye in eyes])


def llff_poses(views, num, rng):
  """Cameras perturbed within the spread of the training cameras, looking at the spiral's focus
  point; [n, 4, 4]. Needs `views.bounds` (the LLFF loader sets them)."""
  if views.bounds is None:
    raise ValueError('llff_poses needs the views\' scene depth bounds (Views.bounds); load the '
                     'views with the LLFF loader')
  c2w = np.asarray(views.c2w, np.float64)
  centre = camera.average_pose(c2w)
  local = (c2w[:, :3, 3] - centre[:3, 3]) @ centre[:3, :3]
  spread = np.abs(local).max(axis=0)
  depth = camera_paths.focus_depth(float(np.min(views.bounds)), float(np.max(views.bounds)))
  focus = centre[:3, 3] - depth * centre[:3, 2]
  offsets = rng.uniform(-1.0, 1.0, (num, 3)) * spread
  eyes = centre[:3, 3] + offsets @ centre[:3, :3].T
  return np.stack([camera.look_at(eye, focus, up=centre[:3, 1]) for eye in eyes])


# Config.dataset_loader -> (views, num, rng) -> c2w [num, 4, 4].
POSE_SAMPLERS = {'blender': blender_poses, 'dtu': dtu_poses, 'llff': llff_poses}


def pose_pool(loader, views, num, seed=0):
  """`num` random poses float32 [num, 4, 4] for the dataset `loader`, from a seeded generator."""
  if loader not in POSE_SAMPLERS:
    raise ValueError(f'no random-pose sampler for dataset loader {loader!r}; use one of '
                     f'{sorted(POSE_SAMPLERS)}')
  if num < 1:
    raise ValueError(f'the random pose pool needs at least one pose, got {num}')
  rng = np.random.default_rng([seed, 7])
  return POSE_SAMPLERS[loader](views, num, rng).astype(np.float32)


@dataclasses.dataclass(frozen=True)
class PatchCamera:
  """The camera model that patch rays share with the training views (static, host values).

  Attributes:
    intrinsics: K [3, 3] (OpenCV form, continuous pixel coordinates; the mean of per-view K).
    h, w: image size in pixels.
    near, far: ray bounds (0 and 1 for NDC).
    ray_kind: one of datasets.RAY_KINDS.
    focal: focal length in pixels (NDC uses it with h, w).
  """
  intrinsics: np.ndarray
  h: int
  w: int
  near: float
  far: float
  ray_kind: str
  focal: float

  @classmethod
  def from_views(cls, views):
    k = views.intrinsics
    k = camera.intrinsics(views.focal, views.h, views.w) if k is None else np.mean(k, axis=0)
    return cls(intrinsics=np.asarray(k, np.float64), h=int(views.h), w=int(views.w),
               near=float(views.near), far=float(views.far), ray_kind=views.ray_kind,
               focal=float(views.focal))


def _safe_z(directions):
  """directions [..., 3] with |z| >= camera.Z_EPS, sign kept (0 counts as negative)."""
  z = directions[..., 2]
  z = jnp.where(z > 0, 1.0, -1.0) * jnp.maximum(jnp.abs(z), camera.Z_EPS)
  return directions.at[..., 2].set(z)


def _shift_origins(origins, directions, plane_z):
  """Origins moved along directions onto the plane z = plane_z (camera.shift_origins)."""
  t = (plane_z - origins[..., 2]) / _safe_z(directions)[..., 2]
  return origins + t[..., None] * directions


def _camera_directions(cam, rows, cols):
  """Camera-space directions [..., 3] (z = -1 for zero skew) through pixels (rows, cols) [...]."""
  k_inv = jnp.asarray(np.linalg.inv(cam.intrinsics), jnp.float32)
  x = cols.astype(jnp.float32)[..., None] + 0.5
  y = rows.astype(jnp.float32)[..., None] + 0.5
  opencv = x * k_inv[:, 0] + y * k_inv[:, 1] + k_inv[:, 2]
  return opencv * jnp.asarray([1.0, -1.0, -1.0], jnp.float32)


def _world_rays(cam, c2w, rows, cols):
  """World origins and directions [..., 3] of pixels [...] of cameras c2w [..., 4, 4]."""
  d = _camera_directions(cam, rows, cols)
  directions = jnp.einsum('...ij,...j->...i', c2w[..., :3, :3], d)
  origins = jnp.broadcast_to(c2w[..., :3, 3], directions.shape)
  return origins, directions


def _to_ndc(cam, origins, directions):
  """camera.convert_to_ndc in jnp (NDC near plane datasets.NDC_NEAR)."""
  near = datasets.NDC_NEAR
  safe = _safe_z(directions)
  origins = _shift_origins(origins, safe, -near)
  ox, oy, oz = origins[..., 0], origins[..., 1], origins[..., 2]
  dx, dy, dz = safe[..., 0], safe[..., 1], safe[..., 2]
  ax, ay = -2.0 * cam.focal / cam.w, -2.0 * cam.focal / cam.h
  ndc_origins = jnp.stack([ax * ox / oz, ay * oy / oz, 1.0 + 2.0 * near / oz], axis=-1)
  ndc_directions = jnp.stack([ax * (dx / dz - ox / oz), ay * (dy / dz - oy / oz),
                              -2.0 * near / oz], axis=-1)
  return ndc_origins, ndc_directions


def _gap(fn, rows, cols, axis, size):
  """|fn(next pixel) - fn(pixel)| along axis (0 rows, 1 cols); the last pixel reuses the gap
  before it, as camera.pixel_radii / camera.ndc_radii do."""
  if axis == 0:
    base = jnp.minimum(rows, size - 2)
    return jnp.linalg.norm(fn(base + 1, cols) - fn(base, cols), axis=-1)
  base = jnp.minimum(cols, size - 2)
  return jnp.linalg.norm(fn(rows, base + 1) - fn(rows, base), axis=-1)


def pixel_rays(cam, c2w, rows, cols):
  """The rays of pixels (rows, cols) [...] of cameras c2w [..., 4, 4] (broadcast), as
  `datasets.image_rays` makes them for cam.ray_kind; a `Rays` of float32 jnp arrays [..., *]."""
  origins, directions = _world_rays(cam, c2w, rows, cols)
  if cam.ray_kind == 'ndc':
    viewdirs = directions
    origins, directions = _to_ndc(cam, origins, directions)
    ndc_origin = lambda r, c: _to_ndc(cam, *_world_rays(cam, c2w, r, c))[0]
    gaps = [_gap(ndc_origin, rows, cols, axis, size)
            for axis, size in ((0, cam.h), (1, cam.w)) if size > 1]
    radii = sum(gaps) / len(gaps)
  else:
    viewdirs = directions / jnp.linalg.norm(directions, axis=-1, keepdims=True)
    world_dir = lambda r, c: _world_rays(cam, c2w, r, c)[1]
    axis, size = (0, cam.h) if cam.h > 1 else (1, cam.w)
    radii = _gap(world_dir, rows, cols, axis, size)
    if cam.ray_kind == 'near_origin':
      origins = _shift_origins(origins, directions, 0.0)
  ones = jnp.ones(origins.shape[:-1] + (1,), jnp.float32)
  return rays_lib.Rays(origins=origins, directions=directions, viewdirs=viewdirs,
                       radii=radii[..., None] * camera.RADIUS_SCALE, near=ones * cam.near,
                       far=ones * cam.far, lossmult=ones)


def patch_rays(cam, c2w, rows0, cols0, patch_size):
  """Rays [N, P, P, ...] of the P x P pixel blocks with top-left pixels (rows0, cols0) [N] of
  cameras c2w [N, 4, 4]; pixel (a, b) of patch n is image pixel (rows0[n] + a, cols0[n] + b)."""
  offsets = jnp.arange(patch_size)
  rows = rows0[:, None, None] + offsets[None, :, None]
  cols = cols0[:, None, None] + offsets[None, None, :]
  rows, cols = jnp.broadcast_arrays(rows, cols)
  return pixel_rays(cam, jnp.asarray(c2w, jnp.float32)[:, None, None], rows, cols)


def sample_patches(key, cam, pool, num_patches, patch_size):
  """`num_patches` random P x P patches of random poses of `pool` [M, 4, 4] (traced).

  Returns:
    (rays [N, P, P, ...], pose indices [N], top-left rows [N], top-left cols [N]).
  """
  if patch_size > min(cam.h, cam.w):
    raise ValueError(f'patch_size {patch_size} exceeds the image size {cam.h}x{cam.w}; use a '
                     'smaller Config.patch_size')
  pose_key, row_key, col_key = jax.random.split(key, 3)
  index = jax.random.randint(pose_key, (num_patches,), 0, pool.shape[0])
  rows0 = jax.random.randint(row_key, (num_patches,), 0, cam.h - patch_size + 1)
  cols0 = jax.random.randint(col_key, (num_patches,), 0, cam.w - patch_size + 1)
  return patch_rays(cam, pool[index], rows0, cols0, patch_size), index, rows0, cols0
