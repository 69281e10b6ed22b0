"""The loaded views of one split (`Views`), which views a split holds, and their rays.

Loaders only load: `internal.data.blender`, `internal.data.dtu` and `internal.data.llff` read
images, cameras and bounds into `Views`, picking train and test ids with the helpers here
(configs/splits.json holds the few-shot selections) and checking the cameras they read. Rays come
from the shared camera model through `image_rays(views, i)`, the single entry point of training,
evaluation and rendering (`camera_model` picks the model of `Views.ray_kind`); RegNeRF's patches of
unseen poses use the same model (`camera_model(views)`).

In `Views` a depth is the ray parameter t of the surface along the rays of `image_rays` (the
z-depth for rays that start at the camera; the DTU and LLFF loaders convert).
"""
import dataclasses
import json
import os
from typing import Optional, Tuple

import jax
import numpy as np

import internal
from internal.core import errors
from internal.core.errors import DatasetError
from internal.data import image_io
from internal.geometry import camera
from internal.geometry import rays as rays_lib

SPLITS_FILE = os.path.join(internal.PROJECT_ROOT, 'configs', 'splits.json')
# How `image_rays` turns a view into rays: 'pinhole' (origins at the camera), 'near_origin'
# (pinhole, origins moved along the rays onto the plane z = 0: DTU) or 'ndc' (LLFF).
RAY_KINDS = ('pinhole', 'near_origin', 'ndc')
# |R^T R - I| allowed of a camera rotation: files store rotations to a few digits at least.
ROTATION_TOLERANCE = 1e-2


@dataclasses.dataclass(frozen=True)
class Views:
  """The loaded views of one split.

  Attributes:
    images: [N, H, W, 3] float32 RGB in [0, 1] (composited on the background colour).
    c2w: [N, 4, 4] float32 camera-to-world matrices (OpenGL camera axes) in the loader's frame.
    focal: focal length in pixels (already divided by the downsampling factor); with `intrinsics`
      the mean of their f_x and f_y (informative only: rays use `intrinsics`).
    h, w: image height and width in pixels.
    near, far: ray bounds along the rays' directions (z-depth units; 0 and 1 in NDC).
    names: the frames' names: `file_path` entries (Blender, e.g. './train/r_26') or image files
      relative to the data folder (DTU, LLFF).
    ids: [N] int indices of the frames within their split file or scan (from 0).
    alphas: [N, H, W] float32 opacity, or None when the images have no alpha channel.
    depths: [N, H, W] float32 ray parameter t of the surface along `image_rays` (z-depth for
      Blender; 0 = none), or None when the folder has no depth files.
    masks: [N, H, W] bool object masks (DTU with a mask folder), or None.
    intrinsics: [N, 3, 3] float32 per-view K (OpenCV form, continuous pixel coordinates, see
      internal/geometry/camera.py), or None for a centred principal point and `focal`.
    ray_kind: one of RAY_KINDS: how `image_rays` makes the rays.
    transform: [4, 4] float64 similarity (s R | t) that maps points of the files' world frame to
      the loader's frame (re-centring and scaling), or None for the identity; ray parameters stay
      the same (a ray o + t d maps to T o + t (s R d)).
    bounds: [N, 2] float32 per-view (near, far) scene depths in the loader's world units
      (LLFF's poses_bounds, scaled), or None.
    rig_c2w: [M, 4, 4] float32 poses of every camera of the capture rig (DTU: the scan's 49
      camera files, whichever split was loaded) in the loader's frame, or None. RegNeRF draws its
      unobserved DTU poses over the rig, as the release does.
  """
  images: np.ndarray
  c2w: np.ndarray
  focal: float
  h: int
  w: int
  near: float
  far: float
  names: Tuple[str, ...]
  ids: np.ndarray
  alphas: Optional[np.ndarray] = None
  depths: Optional[np.ndarray] = None
  masks: Optional[np.ndarray] = None
  intrinsics: Optional[np.ndarray] = None
  ray_kind: str = 'pinhole'
  transform: Optional[np.ndarray] = None
  bounds: Optional[np.ndarray] = None
  rig_c2w: Optional[np.ndarray] = None

  def __post_init__(self):
    if self.ray_kind not in RAY_KINDS:
      raise ValueError(f'Views.ray_kind {self.ray_kind!r}; use one of {RAY_KINDS}')

  @property
  def num_images(self):
    return len(self.images)


# Which frames a split holds (configs/splits.json and the loaders' arguments).


def load_splits(path=SPLITS_FILE):
  """The view selections of configs/splits.json as a dict (see its "notes" entry)."""
  try:
    with open(path) as f:
      return json.load(f)
  except (OSError, ValueError) as e:
    raise DatasetError(f'{path}: cannot read the view splits ({errors.one_line(e)}); restore '
                       'configs/splits.json or pass splits_file') from e


def evenly_spaced(num_frames, num):
  """Indices [min(num, num_frames)] sampled evenly from range(num_frames) (rounded linspace)."""
  if num is None or num >= num_frames:
    return np.arange(num_frames)
  return np.round(np.linspace(0, num_frames - 1, num)).astype(int)


def first_ids(ids, num_views, origin):
  """The first `num_views` of `ids` (all for None) as a list; `origin` names where ids came from."""
  ids = [int(i) for i in ids]
  if num_views is None:
    return ids
  if not 1 <= num_views <= len(ids):
    raise DatasetError(f'{origin}: asked for {num_views} train views but {len(ids)} train ids '
                       f'are listed; use 1 <= num_train_views <= {len(ids)} or list more ids')
  return ids[:num_views]


def check_ids(ids, num_frames, source, what='train'):
  """Raises DatasetError unless every id lies in range(num_frames) of `source`."""
  bad = [i for i in ids if not 0 <= i < num_frames]
  if bad:
    raise DatasetError(f'{source}: {what} ids {bad} are out of range for its {num_frames} frames; '
                       f'generate more views or choose other ids')


# Checks of the cameras a loader read from its files.


def check_rotation(rotation, source, frame, what='rotation'):
  """Raises DatasetError unless the camera rotation [3, 3] is finite and orthonormal."""
  rotation = np.asarray(rotation, dtype=np.float64)
  if not np.all(np.isfinite(rotation)):
    raise DatasetError(f'{source}: frame {frame} {what} is not finite; fix the camera pose')
  error = np.abs(rotation.T @ rotation - np.eye(3)).max()
  if not error <= ROTATION_TOLERANCE:
    raise DatasetError(f'{source}: frame {frame} {what} is not a rotation (|R^T R - I| = '
                       f'{error:.3g}, its axes must be orthonormal); fix the camera pose')


def check_focal(focal, source, frame, what='focal length'):
  """Raises DatasetError unless a focal length in pixels is finite and positive."""
  if not (np.isfinite(focal) and focal > 0):
    raise DatasetError(f'{source}: frame {frame} has {what} {float(focal)!r}; it must be a finite '
                       'number of pixels > 0; fix the camera intrinsics')


# Rays of the views.


def camera_model(views, i=None):
  """The `camera.CameraModel` of view i, per `views.ray_kind`; for i None, the one model of new
  cameras of these views (per-view intrinsics replaced by their mean, as `views_with_cameras`
  does)."""
  k = views.intrinsics
  if k is not None:
    k = np.asarray(np.mean(k, axis=0) if i is None else k[i], dtype=np.float64)
  return camera.CameraModel(
      h=int(views.h), w=int(views.w), focal=float(views.focal), near=float(views.near),
      far=float(views.far), intrinsics=k, ndc=views.ray_kind == 'ndc',
      origin_plane_z=0.0 if views.ray_kind == 'near_origin' else None)


def image_rays(views, i):
  """Rays [H, W, ...] (float32 numpy) through every pixel of view i (train, eval, render):
  `camera.pixel_rays` of its `camera_model`. Raises DatasetError for non-finite rays."""
  rays = camera.pixel_rays(camera_model(views, i), views.c2w[i],
                           *camera.pixel_grid(views.h, views.w))
  for name, value in zip(rays_lib.Rays.__dataclass_fields__, jax.tree_util.tree_leaves(rays)):
    if not np.all(np.isfinite(value)):
      raise DatasetError(f'view {views.names[i]}: its camera gives non-finite rays ({name}); '
                         'check its pose and intrinsics')
  return rays


# New views of loaded ones: other cameras, lower resolution.


def views_with_cameras(views, c2w):
  """`views` (intrinsics, bounds, ray kind) seen from the cameras c2w [N, 4, 4], no ground truth.

  The images are a broadcast black placeholder (no memory), so `num_images` is N; rays still come
  from `image_rays`, as for the dataset's own views. Per-view intrinsics become their mean for
  every new camera.
  """
  c2w = np.asarray(c2w, np.float32)
  n = len(c2w)
  placeholder = np.broadcast_to(np.zeros((1, 1, 1, 3), np.float32), (n, views.h, views.w, 3))
  intrinsics = views.intrinsics
  if intrinsics is not None:
    intrinsics = np.broadcast_to(np.mean(intrinsics, axis=0), (n, 3, 3)).astype(np.float32)
  return dataclasses.replace(views, images=placeholder, c2w=c2w, alphas=None, depths=None,
                             masks=None, bounds=None, intrinsics=intrinsics,
                             names=tuple(f'frame_{i:04d}' for i in range(n)), ids=np.arange(n))


def downscale_views(views, factor):
  """`views` at 1 / factor resolution for previews: h // factor, w // factor, focal / factor.

  Ground-truth images, opacities, masks and depths are block-averaged (after cropping to a
  multiple of the factor) and per-view intrinsics scaled, so they stay aligned with the rays.
  """
  if factor == 1:
    return views
  if not isinstance(factor, int) or factor < 1 or factor > min(views.h, views.w):
    raise ValueError(f'preview factor {factor!r} must be an integer in '
                     f'[1, {min(views.h, views.w)}]')
  h, w = views.h // factor, views.w // factor

  def shrink(x, fn=image_io.downsample):
    return None if x is None else fn(np.asarray(x)[:, :h * factor, :w * factor], factor)
  masks, intrinsics = views.masks, views.intrinsics
  if masks is not None:
    masks = shrink(masks.astype(np.float32)) >= 0.5
  if intrinsics is not None:
    intrinsics = np.array(intrinsics, np.float32)
    intrinsics[:, :2] /= factor  # f and the principal point, in continuous pixel coordinates.
  return dataclasses.replace(views, images=shrink(views.images), alphas=shrink(views.alphas),
                             depths=shrink(views.depths, image_io.downsample_depth), masks=masks,
                             intrinsics=intrinsics, focal=views.focal / factor, h=h, w=w)
