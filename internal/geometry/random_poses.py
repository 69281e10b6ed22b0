"""RegNeRF's unobserved views: random camera poses per dataset, and P x P pixel patches of them.

Pose pools are drawn once per run on the host (numpy, seeded), `POSE_SAMPLERS[loader](views, n,
rng) -> c2w [n, 4, 4]`, from the training views (OpenGL camera axes, the loaders' frames):
  - 'blender': on the sphere of the training cameras' mean radius about the origin, upper
    hemisphere (elevation uniform in area between 0 and `max_elevation_deg`), looking at the
    origin with +z up.
  - 'dtu': as the release draws them, over the scan's whole camera rig (`views.rig_c2w`, all 49
    cameras whichever views are loaded; the loaded views when it is None): positions uniform in
    the box [-r, r] per axis of the rig's average pose, r the rig cameras' largest absolute
    coordinate along that world axis; each camera looks at the point closest to the rig's optical
    axes plus N(0, `focus_jitter`^2) per axis, with the rig's mean up direction.
  - 'llff': around the training cameras: positions uniform in the box [-s, s] (per axis of the
    average camera's frame) about the mean camera position, s the largest offset of a training
    camera along that axis; cameras look at the focus point of the LLFF spiral (`focus_depth` of
    the scene's depth bounds in front of the average camera), with its up direction.

Patch rays are built inside the jitted step (jnp, float32) from a pool and the training views'
camera model (`views.camera_model(train_views)`: the same image size, bounds and ray kind, NDC
for LLFF, and the mean of per-view intrinsics) by `sample_patches`: each patch is a contiguous
P x P block of pixels of one random pose, its rays made by `camera.pixel_rays`, the function that
makes the views' own rays (`views.image_rays`), so they equal the rays of that pixel block of a
view with that pose to float32 rounding.
"""
import jax
import jax.numpy as jnp
import numpy as np

from internal.geometry import camera
from internal.geometry import camera_paths
from internal.geometry import poses as poses_lib


def blender_poses(views, num, rng, max_elevation_deg=85.0):
  """Cameras on the training cameras' sphere, upper hemisphere, looking at the origin; [n, 4, 4]."""
  positions = np.asarray(views.c2w, np.float64)[:, :3, 3]
  radius = np.linalg.norm(positions, axis=-1).mean()
  z = rng.uniform(0.0, np.sin(np.radians(max_elevation_deg)), num)  # uniform in area
  phi = rng.uniform(0.0, 2.0 * np.pi, num)
  rho = np.sqrt(1.0 - z**2)
  eyes = radius * np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=-1)
  return np.stack([poses_lib.look_at(eye, np.zeros(3), up=(0.0, 0.0, 1.0)) for eye in eyes])


def dtu_poses(views, num, rng, focus_jitter=0.125):
  """Cameras in the box of the DTU rig's positions, looking near its focus point; [n, 4, 4]."""
  rig = np.asarray(views.c2w if views.rig_c2w is None else views.rig_c2w, np.float64)
  focus = camera_paths.closest_point_to_axes(rig)
  if focus is None:
    raise ValueError('dtu_poses needs camera axes that meet near one point; these cameras all '
                     'look the same way')
  average = poses_lib.average_pose(rig)
  half_widths = np.abs(rig[:, :3, 3]).max(axis=0)
  eyes = (rng.uniform(-1.0, 1.0, (num, 3)) * half_widths) @ average[:3, :3].T + average[:3, 3]
  targets = focus + focus_jitter * rng.standard_normal((num, 3))
  up = rig[:, :3, 1].mean(axis=0)
  return np.stack([poses_lib.look_at(eye, target, up=up) for eye, target in zip(eyes, targets)])


def llff_poses(views, num, rng):
  """Cameras perturbed within the spread of the training cameras, looking at the spiral's focus
  point; [n, 4, 4]. Needs `views.bounds` (the LLFF loader sets them)."""
  if views.bounds is None:
    raise ValueError('llff_poses needs the views\' scene depth bounds (Views.bounds); load the '
                     'views with the LLFF loader')
  c2w = np.asarray(views.c2w, np.float64)
  centre = poses_lib.average_pose(c2w)
  local = (c2w[:, :3, 3] - centre[:3, 3]) @ centre[:3, :3]
  spread = np.abs(local).max(axis=0)
  depth = camera_paths.focus_depth(float(np.min(views.bounds)), float(np.max(views.bounds)))
  focus = centre[:3, 3] - depth * centre[:3, 2]
  offsets = rng.uniform(-1.0, 1.0, (num, 3)) * spread
  eyes = centre[:3, 3] + offsets @ centre[:3, :3].T
  return np.stack([poses_lib.look_at(eye, focus, up=centre[:3, 1]) for eye in eyes])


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


def patch_rays(model, c2w, rows0, cols0, patch_size):
  """Rays [N, P, P, ...] (float32 jnp) of the P x P pixel blocks with top-left pixels
  (rows0, cols0) [N] of cameras c2w [N, 4, 4] of `model` (a `camera.CameraModel`); pixel (a, b)
  of patch n is image pixel (rows0[n] + a, cols0[n] + b)."""
  offsets = jnp.arange(patch_size)
  rows = rows0[:, None, None] + offsets[None, :, None]
  cols = cols0[:, None, None] + offsets[None, None, :]
  rows, cols = jnp.broadcast_arrays(rows, cols)
  return camera.pixel_rays(model, jnp.asarray(c2w, jnp.float32)[:, None, None], rows, cols,
                           xnp=jnp)


def sample_patches(key, model, pool, num_patches, patch_size):
  """`num_patches` random P x P patches of random poses of `pool` [M, 4, 4] (traced) seen by the
  training views' `camera.CameraModel` (`views.camera_model(train_views)`).

  Returns:
    (rays [N, P, P, ...], pose indices [N], top-left rows [N], top-left cols [N]).
  """
  if patch_size > min(model.h, model.w):
    raise ValueError(f'patch_size {patch_size} exceeds the image size {model.h}x{model.w}; use a '
                     'smaller Config.patch_size')
  pose_key, row_key, col_key = jax.random.split(key, 3)
  index = jax.random.randint(pose_key, (num_patches,), 0, pool.shape[0])
  rows0 = jax.random.randint(row_key, (num_patches,), 0, model.h - patch_size + 1)
  cols0 = jax.random.randint(col_key, (num_patches,), 0, model.w - patch_size + 1)
  return patch_rays(model, pool[index], rows0, cols0, patch_size), index, rows0, cols0
