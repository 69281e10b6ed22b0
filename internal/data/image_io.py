"""Image files: what the Blender, DTU and LLFF loaders share (images, depth maps, the files a
scene needs), image downsampling, and float images as the 8-bit pixels that files store.

Depth maps (`{frame}_depth.npy` beside an image, e.g. from `internal.data.synthetic`) are z-depth
along the optical axis with 0 where there is no depth (background). Downsampling averages the valid
(> 0) depths of each block; a block without any valid depth stays 0. Every problem with a file
raises `DatasetError` with one line that names the file and the fix.
"""
import os

import imageio.v3 as iio
import numpy as np

from internal.core import errors
from internal.core.errors import DatasetError


def read_file(path, parse, missing, unreadable, fix, exceptions=(OSError, ValueError)):
  """parse(path) of a file a scene needs; DatasetError '{path}: {missing}' when it does not
  exist, '{path}: {unreadable} (reason); {fix}' when `parse` raises one of `exceptions`."""
  if not os.path.isfile(path):
    raise DatasetError(f'{path}: {missing}')
  try:
    return parse(path)
  except exceptions as e:
    raise DatasetError(f'{path}: {unreadable} ({errors.one_line(e)}); {fix}') from e


def read_image(path):
  """An image file (read with pillow: 8-bit RGB or RGBA PNG) as float32 [H, W, 3 or 4] in [0, 1]."""
  if not os.path.isfile(path):
    raise DatasetError(f'{path}: image missing; restore it or remove its frame from the json')
  try:
    image = iio.imread(path, plugin='pillow')
  except Exception as e:  # imageio raises many types for corrupt files.
    raise DatasetError(f'{path}: cannot read image ({errors.one_line(e)}); re-export or '
                       'regenerate it') from e
  if image.ndim != 3 or image.shape[-1] not in (3, 4):
    raise DatasetError(f'{path}: image of shape {image.shape}; expected RGB or RGBA')
  if image.dtype not in (np.uint8, np.uint16):
    raise DatasetError(f'{path}: image of dtype {image.dtype}; expected 8- or 16-bit PNG')
  return image.astype(np.float32) / np.iinfo(image.dtype).max


def depth_path(image_path):
  """The depth file beside an image: its path without extension plus '_depth.npy'."""
  return os.path.splitext(image_path)[0] + '_depth.npy'


def read_depth(path, shape):
  """A depth file as float32 [H, W], checked against the image shape [H, W]."""
  try:
    depth = np.load(path).astype(np.float32)
  except Exception as e:  # np.load raises many types for corrupt files.
    raise DatasetError(f'{path}: cannot read depth ({errors.one_line(e)}); regenerate it') from e
  if depth.shape != tuple(shape):
    raise DatasetError(f'{path}: depth of shape {depth.shape} but its image is {tuple(shape)}; '
                       'regenerate it')
  if not np.all(np.isfinite(depth)):
    raise DatasetError(f'{path}: depth holds NaN or inf (use 0 where there is none); '
                       'regenerate it')
  return depth


def read_depths(paths, shape):
  """Depths [N, H, W] float32 of the files `paths` (`read_depth`), or None when none exists.

  A scene has a depth file for every view or for none: some but not all raise DatasetError.
  """
  present = [os.path.isfile(p) for p in paths]
  if not any(present):
    return None
  if not all(present):
    raise DatasetError(f'{paths[present.index(False)]}: depth missing while other views have '
                       'one; regenerate the scene or delete all depth files')
  return np.stack([read_depth(p, shape) for p in paths])


def check_factor(factor, shape, path):
  """Raises DatasetError unless the integer `factor` divides both image sides."""
  if not isinstance(factor, (int, np.integer)) or factor < 1:
    raise DatasetError(f'{path}: factor {factor!r} must be a positive integer')
  if shape[0] % factor or shape[1] % factor:
    raise DatasetError(f'{path}: image size {shape[0]}x{shape[1]} is not divisible by factor '
                       f'{factor}; pick a factor that divides both sides')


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


def to_uint8(image):
  """uint8 [...] of a float image [...] in [0, 1]: clipped, NaN -> 0, rounded half up (in float32,
  plenty for 256 levels)."""
  image = np.nan_to_num(np.asarray(image, np.float32))
  return (np.clip(image, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
