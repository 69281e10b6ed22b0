"""LLFF loader (forward-facing scenes) at the RegNeRF protocol of FreeNeRF's LLFF numbers.

Layout (the LLFF release's, or `python -m internal.data.synthetic --format llff`):
  <data_dir>/poses_bounds.npy     float [N, 17]: per image a row-major 3x5 matrix [R | t | hwf]
                                  (rotation columns ordered down, right, back; hwf = full-resolution
                                  height, width, focal) and its (near, far) scene depths
  <data_dir>/images/              the full-resolution images (factor 1)
  <data_dir>/images_{f}/          the images downsampled by f (images_8: 378x504 for LLFF)
  ..._depth.npy beside an image   optional z-depth (0 = none), as written by internal.data.synthetic
Images are the folder's .png/.jpg/.jpeg files in sorted name order, one per row of poses_bounds.

Cameras, as the release: rotations are reordered to OpenGL's right, up, back; positions and bounds
are scaled by 1 / (0.75 * the smallest near bound), so the nearest bound becomes 1 / 0.75; then
the poses are re-centred with their average pose (`poses_lib.average_pose`: mean position, mean
backward axis, mean up axis; its inverse is applied). `Views.transform` is this similarity and
`Views.bounds` the scaled bounds. The focal length is divided by the factor. Rays are in NDC
(ray kind 'ndc' of `camera.CameraModel`: near plane world z = -camera.NDC_NEAR = -1, bounds 0 and
1): radii average the row and column gaps of the NDC origins and viewdirs are the world
directions, not normalized (camera z = -1).

Split: every `llff_hold`-th image (ids 0, 8, 16, ... for configs/splits.json's "llff.test_every"
of 8) is a test view; the train views are the rest, or n of them picked by Python's `round`
(halves to even) of linspace(0, len(rest) - 1, n), as the release. `test_ids` / `train_ids` pick
views of one's own capture by their image index instead (train ids must not be test ids).

Depths (`Views.depths`) are converted to the NDC ray parameter of the surface along `image_rays`:
t = 1 + 1 / z for the surface point's z in the loader's frame.
"""
import os

import numpy as np

from internal.core.errors import DatasetError
from internal.data import image_io
from internal.data import views as views_lib
from internal.geometry import camera
from internal.geometry import poses as poses_lib

BOUND_MARGIN = 0.75  # the nearest bound is scaled to 1 / BOUND_MARGIN
IMAGE_EXTENSIONS = ('.png', '.jpg', '.jpeg')
SPLITS = ('train', 'test')


def read_poses_bounds(path):
  """OpenGL camera-to-world [N, 4, 4], hwf [N, 3] and bounds [N, 2] of poses_bounds.npy."""
  table = image_io.read_file(
      path, lambda p: np.load(p).astype(np.float64), 'file missing; an LLFF scene folder needs '
      'poses_bounds.npy (LLFF\'s imgs2poses.py makes it from COLMAP; python -m internal.data.synthetic '
      '--format llff writes one)', 'cannot read', 'regenerate it',
      exceptions=(Exception,))  # np.load raises many types for corrupt files.
  if table.ndim != 2 or table.shape[1] != 17 or len(table) == 0:
    raise DatasetError(f'{path}: array of shape {table.shape}; poses_bounds.npy must be '
                       '[N, 17] (a 3x5 pose and 2 bounds per image); regenerate it')
  if not np.all(np.isfinite(table)):
    raise DatasetError(f'{path}: holds non-finite numbers; regenerate it')
  matrices, bounds = table[:, :15].reshape(-1, 3, 5), table[:, 15:]
  if np.any(bounds <= 0):
    raise DatasetError(f'{path}: depth bounds must be positive; regenerate it')
  for k, matrix in enumerate(matrices):  # Intrinsics and rotation of every frame (row).
    height, width, focal = matrix[:, 4]
    if not (height >= 1 and width >= 1):
      raise DatasetError(f'{path}: frame {k} has image size {height:g}x{width:g}; it '
                         'must be at least 1x1 pixels; regenerate it')
    views_lib.check_focal(focal, path, k)
    views_lib.check_rotation(matrix[:, :3], path, k)
  down, right, back = matrices[:, :, 0], matrices[:, :, 1], matrices[:, :, 2]
  c2w = np.tile(np.eye(4), (len(table), 1, 1))
  c2w[:, :3, 0], c2w[:, :3, 1], c2w[:, :3, 2], c2w[:, :3, 3] = right, -down, back, matrices[:, :, 3]
  return c2w, matrices[:, :, 4], bounds


def normalization(c2w, bounds):
  """The similarity [4, 4] (scale, then re-centre) of poses [N, 4, 4] with bounds [N, 2]."""
  scale = np.diag([1.0, 1.0, 1.0, 0.0]) / (bounds.min() * BOUND_MARGIN)
  scale[3, 3] = 1.0
  recentre = np.linalg.inv(poses_lib.average_pose(poses_lib.transform_poses(scale, c2w)))
  return recentre @ scale


def image_folder(data_dir, factor):
  """<data_dir>/images for factor 1, else <data_dir>/images_{factor}."""
  return os.path.join(data_dir, 'images' if factor == 1 else f'images_{factor}')


def list_images(folder, data_dir, factor):
  """The sorted image files of `folder`; DatasetError when the folder is missing."""
  if not os.path.isdir(folder):
    fix = ('put the full-resolution images there' if factor == 1 else
           f'downsample the originals in {os.path.join(data_dir, "images")} by {factor} into it '
           f'(e.g. mogrify -path {folder} -resize {100 / factor:g}% images/*) or pick another '
           'factor')
    raise DatasetError(f'{folder}: image folder missing; {fix}')
  return sorted(f for f in os.listdir(folder) if f.lower().endswith(IMAGE_EXTENSIONS))


def train_subset(rest, num_views):
  """`num_views` of the ids `rest`, evenly spaced: rest[round(x)] for x in linspace(0, len - 1, n)
  with Python's round (halves to even), as the release; all of them for None."""
  if num_views is None:
    return list(rest)
  if not 1 <= num_views <= len(rest):
    raise DatasetError(f'asked for {num_views} LLFF train views but only {len(rest)} '
                       f'non-test images exist; use 1 <= num_train_views <= {len(rest)}')
  return [rest[int(round(float(x)))] for x in np.linspace(0, len(rest) - 1, num_views)]


def split_ids(split, num_images, num_train_views=None, train_ids=None, test_ids=None,
              llff_hold=None, splits_file=views_lib.SPLITS_FILE):
  """Image ids of `split` (see the module doc); llff_hold None reads "llff.test_every"."""
  if test_ids is None:
    hold = llff_hold or views_lib.load_splits(splits_file)['llff']['test_every']
    test = list(range(0, num_images, int(hold)))
  else:
    test = [int(i) for i in test_ids]
  if split == 'test':
    return test
  if train_ids is None:
    return train_subset([i for i in range(num_images) if i not in test], num_train_views)
  ids = views_lib.first_ids(train_ids, num_train_views, 'the train_ids argument')
  overlap = sorted(set(ids) & set(test))
  if overlap:
    raise DatasetError(f'the train_ids argument: ids {overlap} are test views; choose '
                       'train ids among the others or pass test_ids')
  return ids


def _read_images(folder, files, hwf, factor):
  """Images [n, h, w, 3] float32 of `files` in `folder`, checked against hwf / factor."""
  images = []
  expected = np.asarray(hwf[:2], dtype=np.float64) / factor
  for name in files:
    path = os.path.join(folder, name)
    image = image_io.read_image(path)[..., :3]
    if images and image.shape != images[0].shape:
      raise DatasetError(f'{path}: image is {image.shape} but {files[0]} is '
                         f'{images[0].shape}; all images must have one size')
    if np.any(np.abs(np.asarray(image.shape[:2]) - expected) > 1.0):
      raise DatasetError(f'{path}: image is {image.shape[0]}x{image.shape[1]} but '
                         f'poses_bounds.npy says {hwf[0]:g}x{hwf[1]:g}, i.e. about '
                         f'{expected[0]:g}x{expected[1]:g} at factor {factor}; use '
                         'the folder that matches the factor')
    images.append(image)
  return np.stack(images).astype(np.float32)


def _read_depths(folder, files, shape):
  """z-depths [n, h, w] float64 (files' units) beside the images, or None when there are none."""
  depths = image_io.read_depths([image_io.depth_path(os.path.join(folder, f)) for f in files],
                                shape)
  return None if depths is None else depths.astype(np.float64)


def _ndc_depths(z_depths, c2w, h, w, focal, scale):
  """NDC ray parameters [n, h, w] of the surfaces at z-depths [n, h, w] (files' units)."""
  out = np.zeros(z_depths.shape, dtype=np.float32)
  for k, z in enumerate(z_depths):
    origins, directions = camera.world_rays(c2w[k], h, w, focal)
    points_z = origins[..., 2] + scale * z * directions[..., 2]
    with np.errstate(divide='ignore'):
      out[k] = np.where(z > 0, 1.0 + camera.NDC_NEAR / points_z, 0.0)
  return out


def load_llff(data_dir, split, factor=8, num_train_views=None, train_ids=None, test_ids=None,
              llff_hold=None, splits_file=views_lib.SPLITS_FILE):
  """Loads one split of an LLFF scene folder (see the module doc for layout and conventions).

  Args:
    data_dir: folder with poses_bounds.npy and images/ or images_{factor}/.
    split: 'train' or 'test'.
    factor: integer downsampling factor: which images_{factor}/ folder is read (1: images/).
    num_train_views: train split: n views sampled evenly from the non-test images (None: all).
    train_ids, test_ids: image ids (from 0, sorted file order) overriding the protocol.
    llff_hold: every llff_hold-th image is a test view (None: configs/splits.json, 8).
    splits_file: the JSON file with the view selections.

  Returns:
    `Views` with ray_kind 'ndc' (near 0, far 1), `transform` and the scaled `bounds`.
  """
  if split not in SPLITS:
    raise DatasetError(f'{data_dir}: unknown LLFF split {split!r}; use one of {SPLITS}')
  if not isinstance(factor, (int, np.integer)) or factor < 1:
    raise DatasetError(f'{data_dir}: factor {factor!r} must be a positive integer')
  source = os.path.join(data_dir, 'poses_bounds.npy')
  all_c2w, hwf, all_bounds = read_poses_bounds(source)
  folder = image_folder(data_dir, factor)
  files = list_images(folder, data_dir, factor)
  if len(files) != len(all_c2w):
    raise DatasetError(f'{folder}: holds {len(files)} images but {source} has '
                       f'{len(all_c2w)} poses; the two must match one to one')
  ids = split_ids(split, len(files), num_train_views, train_ids, test_ids, llff_hold, splits_file)
  views_lib.check_ids(ids, len(files), folder, split)
  transform = normalization(all_c2w, all_bounds)
  scale = np.cbrt(np.linalg.det(transform[:3, :3]))
  c2w = poses_lib.transform_poses(transform, all_c2w[ids])
  images = _read_images(folder, [files[i] for i in ids], hwf[0], factor)
  h, w = images.shape[1:3]
  focal = float(hwf[0, 2] / factor)
  depths = _read_depths(folder, [files[i] for i in ids], (h, w))
  if depths is not None:
    depths = _ndc_depths(depths, c2w, h, w, focal, scale)
  return views_lib.Views(
      images=images, c2w=c2w.astype(np.float32), focal=focal, h=h, w=w, near=0.0, far=1.0,
      alphas=None, depths=depths,
      names=tuple(f'{os.path.basename(folder)}/{files[i]}' for i in ids), ids=np.asarray(ids),
      ray_kind='ndc', transform=transform,
      bounds=(all_bounds[ids] * scale).astype(np.float32))
