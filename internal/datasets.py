"""Dataset loading (the `Views` container, shared file helpers, the Blender layout) and batching.

Loaders only load: `load_blender` here, `internal.dtu.load_dtu` and `internal.llff.load_llff` read
images, cameras and bounds into `Views`. Rays come from the shared camera model through
`image_rays(views, i)`, the single entry point of training, evaluation and rendering (it picks the
camera model of `Views.ray_kind`); `RayDataset`, `BatchSampler` and `Prefetcher` turn them into
training batches, each with its own seeded random generator.

Depth maps (when a scene folder has `{frame}_depth.npy` files, e.g. from `internal.synthetic`) are
z-depth along the optical axis with 0 where there is no depth (background). Downsampling averages
the valid (> 0) depths of each block; a block without any valid depth stays 0. In `Views` a depth
is the ray parameter t of the surface along the rays of `image_rays` (the z-depth for rays that
start at the camera; DTU and LLFF loaders convert).

Every problem with the files on disk raises `DatasetError`, with one line that names the file and
the fix.
"""
import dataclasses
import json
import os
import queue
import threading
from typing import Optional, Tuple

import imageio.v3 as iio
import jax
import numpy as np

from internal import camera
from internal import errors
from internal import rays as rays_lib

SPLITS_FILE = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                           'configs', 'splits.json')
BLENDER_SPLITS = ('train', 'val', 'test')
# How `image_rays` turns a view into rays: 'pinhole' (origins at the camera), 'near_origin'
# (pinhole, origins moved along the rays onto the plane z = 0: DTU) or 'ndc' (LLFF).
RAY_KINDS = ('pinhole', 'near_origin', 'ndc')


DatasetError = errors.DatasetError  # A dataset on disk cannot be loaded as asked (one line).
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
    alphas: [N, H, W] float32 opacity, or None when the images have no alpha channel.
    depths: [N, H, W] float32 ray parameter t of the surface along `image_rays` (z-depth for
      Blender; 0 = none), or None when the folder has no depth files.
    names: the frames' names: `file_path` entries (Blender, e.g. './train/r_26') or image files
      relative to the data folder (DTU, LLFF).
    ids: [N] int indices of the frames within their split file or scan (from 0).
    masks: [N, H, W] bool object masks (DTU with a mask folder), or None.
    intrinsics: [N, 3, 3] float32 per-view K (OpenCV form, continuous pixel coordinates, see
      internal/camera.py), or None for a centred principal point and `focal`.
    ray_kind: one of RAY_KINDS: how `image_rays` makes the rays.
    transform: [4, 4] float64 similarity (s R | t) that maps points of the files' world frame to
      the loader's frame (re-centring and scaling), or None for the identity; ray parameters stay
      the same (a ray o + t d maps to T o + t (s R d)).
    bounds: [N, 2] float32 per-view (near, far) scene depths in the loader's world units
      (LLFF's poses_bounds, scaled), or None.
  """
  images: np.ndarray
  c2w: np.ndarray
  focal: float
  h: int
  w: int
  near: float
  far: float
  alphas: Optional[np.ndarray]
  depths: Optional[np.ndarray]
  names: Tuple[str, ...]
  ids: np.ndarray
  masks: Optional[np.ndarray] = None
  intrinsics: Optional[np.ndarray] = None
  ray_kind: str = 'pinhole'
  transform: Optional[np.ndarray] = None
  bounds: Optional[np.ndarray] = None

  def __post_init__(self):
    if self.ray_kind not in RAY_KINDS:
      raise ValueError(f'Views.ray_kind {self.ray_kind!r}; use one of {RAY_KINDS}')

  @property
  def num_images(self):
    return len(self.images)


def one_line(error):
  """An exception's text on one line."""
  return ' '.join(str(error).split())


def load_splits(path=SPLITS_FILE):
  """The view selections of configs/splits.json as a dict (see its "notes" entry)."""
  try:
    with open(path) as f:
      return json.load(f)
  except (OSError, ValueError) as e:
    raise DatasetError(f'{path}: cannot read the view splits ({one_line(e)}); restore '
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


def _train_ids(num_frames, num_views, train_ids, splits_file, source):
  """Frame ids of the train split: all, the given ids, or the first `num_views` few-shot ids."""
  if num_views is None and train_ids is None:
    return np.arange(num_frames)
  if train_ids is None:
    ids, origin = load_splits(splits_file)['blender']['train_ids'], splits_file
  else:
    ids, origin = train_ids, 'the train_ids argument'
  ids = first_ids(ids, num_views, origin)
  check_ids(ids, num_frames, source)
  return np.asarray(ids, dtype=int)


def _read_json(path):
  """The parsed transforms file at `path`, checked for camera_angle_x and frames."""
  if not os.path.isfile(path):
    raise DatasetError(f'{path}: file missing; a Blender scene folder needs '
                       'transforms_{train,val,test}.json (python -m internal.synthetic writes one)')
  try:
    with open(path) as f:
      meta = json.load(f)
  except (OSError, ValueError) as e:
    raise DatasetError(f'{path}: not valid JSON ({one_line(e)}); regenerate the file') from e
  if not isinstance(meta, dict) or 'camera_angle_x' not in meta or not meta.get('frames'):
    raise DatasetError(f'{path}: needs "camera_angle_x" and a non-empty "frames" list; '
                       'regenerate the file')
  return meta


def _check_pose(frame, source, k):
  """A frame's transform_matrix as a float64 [4, 4], checked to be finite and non-singular."""
  try:
    matrix = np.asarray(frame['transform_matrix'], dtype=np.float64)
  except (KeyError, TypeError, ValueError) as e:
    raise DatasetError(f'{source}: frame {k} has no numeric transform_matrix ({one_line(e)}); '
                       'fix the frame') from e
  if matrix.shape == (3, 4):
    matrix = np.concatenate([matrix, [[0.0, 0.0, 0.0, 1.0]]], axis=0)
  if matrix.shape != (4, 4):
    raise DatasetError(f'{source}: frame {k} transform_matrix has shape {matrix.shape}; '
                       'it must be 4x4 (or 3x4)')
  if not np.all(np.isfinite(matrix)):
    raise DatasetError(f'{source}: frame {k} transform_matrix is not finite; fix the camera pose')
  if abs(np.linalg.det(matrix[:3, :3])) < 1e-8:
    raise DatasetError(f'{source}: frame {k} transform_matrix has a singular rotation; '
                       'fix the camera pose')
  check_rotation(matrix[:3, :3], source, k, 'transform_matrix')
  return matrix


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


def camera_angle(meta, source):
  """The horizontal field of view of a transforms file, checked to lie in (0, pi) radians."""
  angle = meta.get('camera_angle_x')
  if isinstance(angle, bool) or not isinstance(angle, (int, float)) or not (
      np.isfinite(angle) and 0 < angle < np.pi):
    raise DatasetError(f'{source}: camera_angle_x = {angle!r}; it must be a field of view in '
                       '(0, pi) radians; fix the file')
  return float(angle)


def _image_path(data_dir, frame, source, k):
  """The image file of a frame (`file_path` plus .png when it has no extension)."""
  if not isinstance(frame.get('file_path'), str):
    raise DatasetError(f'{source}: frame {k} has no "file_path"; fix the frame')
  path = os.path.join(data_dir, frame['file_path'])
  return path if os.path.splitext(path)[1] else path + '.png'


def read_image(path):
  """An image file (read with pillow: 8-bit RGB or RGBA PNG) as float32 [H, W, 3 or 4] in [0, 1]."""
  if not os.path.isfile(path):
    raise DatasetError(f'{path}: image missing; restore it or remove its frame from the json')
  try:
    image = iio.imread(path, plugin='pillow')
  except Exception as e:  # imageio raises many types for corrupt files.
    raise DatasetError(f'{path}: cannot read image ({one_line(e)}); re-export or regenerate '
                       'it') from e
  if image.ndim != 3 or image.shape[-1] not in (3, 4):
    raise DatasetError(f'{path}: image of shape {image.shape}; expected RGB or RGBA')
  if image.dtype not in (np.uint8, np.uint16):
    raise DatasetError(f'{path}: image of dtype {image.dtype}; expected 8- or 16-bit PNG')
  return image.astype(np.float32) / np.iinfo(image.dtype).max


def read_depth(path, shape):
  """A depth file as float32 [H, W], checked against the image shape [H, W]."""
  try:
    depth = np.load(path).astype(np.float32)
  except Exception as e:  # np.load raises many types for corrupt files.
    raise DatasetError(f'{path}: cannot read depth ({one_line(e)}); regenerate it') from e
  if depth.shape != tuple(shape):
    raise DatasetError(f'{path}: depth of shape {depth.shape} but its image is {tuple(shape)}; '
                       'regenerate it')
  if not np.all(np.isfinite(depth)):
    raise DatasetError(f'{path}: depth holds NaN or inf (use 0 where there is none); '
                       'regenerate it')
  return depth


def depth_path(image_path):
  """The depth file beside an image: its path without extension plus '_depth.npy'."""
  return os.path.splitext(image_path)[0] + '_depth.npy'


def _read_frames(data_dir, frames, source):
  """Images [N, H, W, C], poses [N, 4, 4] and depths [N, H, W] or None of selected frames."""
  images, poses, paths = [], [], []
  for k, frame in frames:
    poses.append(_check_pose(frame, source, k))
    path = _image_path(data_dir, frame, source, k)
    image = read_image(path)
    if images and image.shape != images[0].shape:
      raise DatasetError(f'{path}: image is {image.shape} but {paths[0]} is {images[0].shape}; '
                         'all frames of a split must have one size and channel count')
    images.append(image)
    paths.append(path)
  has_depth = [os.path.isfile(depth_path(p)) for p in paths]
  depths = None
  if any(has_depth):
    if not all(has_depth):
      missing = depth_path(paths[has_depth.index(False)])
      raise DatasetError(f'{missing}: depth missing while other frames have one; regenerate '
                         'the scene or delete all depth files')
    depths = np.stack([read_depth(depth_path(p), images[0].shape[:2]) for p in paths])
  return np.stack(images), np.stack(poses), depths, paths[0]


def composite(rgba, white_background=True):
  """RGB [..., 3] of RGBA [..., 4] over a white (or black) background: rgb * a + bg * (1 - a)."""
  rgb, alpha = rgba[..., :3], rgba[..., 3:]
  return rgb * alpha + (1.0 - alpha) if white_background else rgb * alpha


def downsample(x, factor):
  """Block means [N, H / factor, W / factor, ...] of x [N, H, W, ...] (area averaging)."""
  if factor == 1:
    return x
  n, h, w = x.shape[:3]
  blocks = x.reshape((n, h // factor, factor, w // factor, factor) + x.shape[3:])
  return blocks.mean(axis=(2, 4))


def downsample_depth(depths, factor):
  """Block means [N, H / f, W / f] of the valid (> 0) depths [N, H, W]; 0 where none is valid."""
  valid = (depths > 0).astype(np.float64)
  total = downsample(np.where(depths > 0, depths, 0.0).astype(np.float64), factor)
  count = downsample(valid, factor)
  with np.errstate(invalid='ignore', divide='ignore'):
    return np.where(count > 0, total / count, 0.0).astype(np.float32)


def check_factor(factor, shape, path):
  """Raises DatasetError unless the integer `factor` divides both image sides."""
  if not isinstance(factor, (int, np.integer)) or factor < 1:
    raise DatasetError(f'{path}: factor {factor!r} must be a positive integer')
  if shape[0] % factor or shape[1] % factor:
    raise DatasetError(f'{path}: image size {shape[0]}x{shape[1]} is not divisible by factor '
                       f'{factor}; pick a factor that divides both sides')


def _select_ids(split, num_frames, source, num_train_views, train_ids, num_test_views,
                splits_file):
  """Frame ids [n] of `split` per the few-shot protocol and the overriding arguments."""
  if split == 'val':
    return np.arange(num_frames)
  if split == 'train':
    return _train_ids(num_frames, num_train_views, train_ids, splits_file, source)
  if num_test_views is None:
    num_test_views = load_splits(splits_file)['blender'].get('num_test_views')
  return evenly_spaced(num_frames, num_test_views)


def load_blender(data_dir, split, factor=1, white_background=True, num_train_views=None,
                 train_ids=None, num_test_views=None, near=2.0, far=6.0,
                 splits_file=SPLITS_FILE):
  """Loads one split of a Blender-layout scene folder.

  Args:
    data_dir: folder with transforms_{train,val,test}.json and the images they name.
    split: 'train', 'val' or 'test'.
    factor: integer downsampling factor (block means; the focal length is divided by it).
    white_background: composite RGBA on white (else on black).
    num_train_views: train split only: None for every frame, n for the first n few-shot ids.
    train_ids: train split only: ids overriding configs/splits.json ("blender.train_ids").
    num_test_views: test split only: views sampled evenly from the split; None reads
      configs/splits.json ("blender.num_test_views", 25); a number >= the frame count keeps all.
    near, far: ray bounds in z-depth.
    splits_file: the JSON file with the view selections.

  Returns:
    `Views` of the selected frames, in the order of the selection.
  """
  if split not in BLENDER_SPLITS:
    raise DatasetError(f'{data_dir}: unknown split {split!r}; use one of {BLENDER_SPLITS}')
  if not os.path.isdir(data_dir):
    raise DatasetError(f'{data_dir}: no such folder; pass a Blender scene folder (write one with '
                       'python -m internal.synthetic --out DIR)')
  source = os.path.join(data_dir, f'transforms_{split}.json')
  meta = _read_json(source)
  angle = camera_angle(meta, source)
  frames = meta['frames']
  ids = _select_ids(split, len(frames), source, num_train_views, train_ids, num_test_views,
                    splits_file)
  images, poses, depths, first = _read_frames(data_dir, [(k, frames[k]) for k in ids], source)
  check_factor(factor, images.shape[1:3], first)
  alphas = images[..., 3] if images.shape[-1] == 4 else None
  rgb = composite(images, white_background) if alphas is not None else images
  h, w = images.shape[1] // factor, images.shape[2] // factor
  full_focal = camera.focal_from_fov(angle, images.shape[2])
  return Views(
      images=downsample(rgb, factor).astype(np.float32),
      c2w=poses.astype(np.float32),
      focal=float(full_focal / factor), h=h, w=w, near=float(near), far=float(far),
      alphas=None if alphas is None else downsample(alphas, factor).astype(np.float32),
      depths=None if depths is None else downsample_depth(depths, factor),
      names=tuple(frames[k]['file_path'] for k in ids),
      ids=np.asarray(ids))


def camera_model(views, i=None):
  """The `camera.CameraModel` of view i, per `views.ray_kind`; for i None, the one model of new
  cameras of these views (per-view intrinsics replaced by their mean, as
  `render_utils.views_with_cameras` does)."""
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


@dataclasses.dataclass(frozen=True)
class RayDataset:
  """Every ray of a split as flat arrays; image k owns rows [k * h * w, (k + 1) * h * w).

  Attributes:
    rays: `Rays` with leading dim [num_images * h * w].
    rgb: [num_images * h * w, 3] target colours.
    num_images, h, w: the per-image structure of the rows.
  """
  rays: rays_lib.Rays
  rgb: np.ndarray
  num_images: int
  h: int
  w: int

  @property
  def pixels_per_image(self):
    return self.h * self.w

  @classmethod
  def from_views(cls, views):
    """Builds the flat rays [N * H * W, ...] of `views` (row-major per image)."""
    per_image = [image_rays(views, i) for i in range(views.num_images)]
    rays = jax.tree.map(lambda *xs: np.concatenate([x.reshape(-1, x.shape[-1]) for x in xs]),
                        *per_image)
    rgb = views.images.reshape(-1, 3)
    return cls(rays=rays, rgb=rgb, num_images=views.num_images, h=views.h, w=views.w)

  def gather(self, indices):
    """The `Batch` of flat row indices [B] (numpy arrays with leading dim [B])."""
    return rays_lib.Batch(rays=jax.tree.map(lambda x: x[indices], self.rays),
                          rgb=self.rgb[indices])


BATCHING_MODES = ('single_image', 'all_images')


def centre_crop_pixels(h, w, fraction):
  """Flat pixel indices [n] (row-major) of the centre crop NeRF's precrop samples from: rows
  [h // 2 - dh, h // 2 + dh) with dh = max(1, int(h // 2 * fraction)), and likewise columns."""
  if not 0 < fraction <= 1:
    raise ValueError(f'precrop_fraction must be in (0, 1], got {fraction}')
  dh, dw = max(1, int(h // 2 * fraction)), max(1, int(w // 2 * fraction))
  rows = np.arange(max(0, h // 2 - dh), min(h, h // 2 + dh))
  cols = np.arange(max(0, w // 2 - dw), min(w, w // 2 + dw))
  return (rows[:, None] * w + cols[None, :]).reshape(-1)


class BatchSampler:
  """An endless iterator of random `Batch`es of exactly `batch_size` rays (with replacement).

  Modes: 'single_image' draws every batch from one randomly chosen image (RegNeRF's default);
  'all_images' draws rays uniformly from every image. The sampler owns its numpy Generator, so a
  seed fixes the whole sequence. With `precrop_steps` (NeRF), the batches of train steps
  start_step + 1 .. precrop_steps draw only pixels of the centre crop of each image
  (`centre_crop_pixels`); the sampler counts the batches it made, so prefetching does not matter.
  """

  def __init__(self, dataset, batch_size, mode='single_image', seed=0, precrop_steps=0,
               precrop_fraction=0.5, start_step=0):
    if mode not in BATCHING_MODES:
      raise ValueError(f'batching mode {mode!r}; use one of {BATCHING_MODES}')
    if batch_size < 1:
      raise ValueError(f'batch_size must be positive, got {batch_size}')
    self.dataset, self.batch_size, self.mode = dataset, batch_size, mode
    self._rng = np.random.default_rng(seed)
    self.precrop_steps = precrop_steps
    self._crop = (centre_crop_pixels(dataset.h, dataset.w, precrop_fraction)
                  if precrop_steps > 0 else None)
    self.step = start_step  # the train step of the last batch made

  def _pixels(self, size):
    """Pixel indices within an image [size]: anywhere, or in the centre crop while precropping."""
    if self._crop is not None and self.step <= self.precrop_steps:
      return self._crop[self._rng.integers(0, len(self._crop), size)]
    return self._rng.integers(0, self.dataset.pixels_per_image, size)

  def sample_indices(self):
    """Flat row indices [batch_size] of the next batch (the batch of train step self.step + 1)."""
    data, size = self.dataset, self.batch_size
    self.step += 1
    if self.mode == 'single_image':
      image = self._rng.integers(data.num_images)
      return image * data.pixels_per_image + self._pixels(size)
    if self._crop is not None and self.step <= self.precrop_steps:
      return self._rng.integers(0, data.num_images, size) * data.pixels_per_image + self._pixels(
          size)
    return self._rng.integers(0, data.num_images * data.pixels_per_image, size)

  def __iter__(self):
    return self

  def __next__(self):
    return self.dataset.gather(self.sample_indices())


class Prefetcher:
  """Iterates `iterable` in a background thread, `depth` items ahead.

  Each item goes through `put_fn` (e.g. `jax.device_put`) in the thread. Errors of the source are
  re-raised by `__next__`. Only the thread may advance the source, so the sequence equals plain
  iteration of it. Call `close()` (or use `with`) to stop the thread early.
  """

  def __init__(self, iterable, depth=2, put_fn=None):
    if depth < 1:
      raise ValueError(f'prefetch depth must be positive, got {depth}')
    self._queue = queue.Queue(maxsize=depth)
    self._stop = threading.Event()
    self._done = False
    self._thread = threading.Thread(target=self._fill, args=(iter(iterable), put_fn), daemon=True)
    self._thread.start()

  def _put(self, message):
    """Queues a (kind, value) message unless stopped; False once stopped."""
    while not self._stop.is_set():
      try:
        self._queue.put(message, timeout=0.05)
        return True
      except queue.Full:
        continue
    return False

  def _fill(self, iterator, put_fn):
    try:
      for item in iterator:
        if not self._put(('item', item if put_fn is None else put_fn(item))):
          return
      self._put(('end', None))
    except Exception as e:  # handed to the consumer, which re-raises it.
      self._put(('error', e))

  def __iter__(self):
    return self

  def __next__(self):
    if self._done:
      raise StopIteration
    kind, value = self._queue.get()
    if kind == 'item':
      return value
    self._done = True
    if kind == 'error':
      raise value
    raise StopIteration

  def close(self):
    """Stops the background thread and drops queued items."""
    self._stop.set()
    self._done = True
    while self._thread.is_alive():
      try:
        self._queue.get(timeout=0.05)
      except queue.Empty:
        pass
    self._thread.join()

  def __enter__(self):
    return self

  def __exit__(self, *exc):
    self.close()


def prefetch(iterable, depth=2, put_fn=None):
  """A `Prefetcher` over `iterable` (see there)."""
  return Prefetcher(iterable, depth=depth, put_fn=put_fn)
