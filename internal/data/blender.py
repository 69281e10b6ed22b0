"""Blender-layout loader (NeRF's synthetic scenes, or `python -m internal.data.synthetic`).

Layout: <data_dir>/transforms_{train,val,test}.json with "camera_angle_x" (horizontal field of
view) and "frames", each with "file_path" (relative, '.png' added when it has no extension) and
a 4x4 "transform_matrix" (OpenGL camera-to-world); optional `{frame}_depth.npy` z-depths beside
the images (`image_io`). RGBA images are composited on white (or black).

Split: 'train' is every frame, the first n few-shot ids of configs/splits.json ("blender.train_ids")
or the given ids; 'test' is `num_test_views` frames evenly spaced over the split (25 by default);
'val' is every frame.
"""
import json
import os

import numpy as np

from internal.core import errors
from internal.core.errors import DatasetError
from internal.data import image_io
from internal.data import views as views_lib
from internal.geometry import camera

SPLITS = ('train', 'val', 'test')


def _train_ids(num_frames, num_views, train_ids, splits_file, source):
  """Frame ids of the train split: all, the given ids, or the first `num_views` few-shot ids."""
  if num_views is None and train_ids is None:
    return np.arange(num_frames)
  if train_ids is None:
    ids, origin = views_lib.load_splits(splits_file)['blender']['train_ids'], splits_file
  else:
    ids, origin = train_ids, 'the train_ids argument'
  ids = views_lib.first_ids(ids, num_views, origin)
  views_lib.check_ids(ids, num_frames, source)
  return np.asarray(ids, dtype=int)


def _select_ids(split, num_frames, source, num_train_views, train_ids, num_test_views,
                splits_file):
  """Frame ids [n] of `split` per the few-shot protocol and the overriding arguments."""
  if split == 'val':
    return np.arange(num_frames)
  if split == 'train':
    return _train_ids(num_frames, num_train_views, train_ids, splits_file, source)
  if num_test_views is None:
    num_test_views = views_lib.load_splits(splits_file)['blender'].get('num_test_views')
  return views_lib.evenly_spaced(num_frames, num_test_views)


def _load_json(path):
  with open(path) as f:
    return json.load(f)


def _read_json(path):
  """The parsed transforms file at `path`, checked for camera_angle_x and frames."""
  meta = image_io.read_file(
      path, _load_json, 'file missing; a Blender scene folder needs transforms_{train,val,test}'
      '.json (python -m internal.data.synthetic writes one)', 'not valid JSON', 'regenerate the file')
  if not isinstance(meta, dict) or 'camera_angle_x' not in meta or not meta.get('frames'):
    raise DatasetError(f'{path}: needs "camera_angle_x" and a non-empty "frames" list; '
                       'regenerate the file')
  return meta


def camera_angle(meta, source):
  """The horizontal field of view of a transforms file, checked to lie in (0, pi) radians."""
  angle = meta.get('camera_angle_x')
  if isinstance(angle, bool) or not isinstance(angle, (int, float)) or not (
      np.isfinite(angle) and 0 < angle < np.pi):
    raise DatasetError(f'{source}: camera_angle_x = {angle!r}; it must be a field of view in '
                       '(0, pi) radians; fix the file')
  return float(angle)


def _check_pose(frame, source, k):
  """A frame's transform_matrix as a float64 [4, 4], checked to be finite and non-singular."""
  try:
    matrix = np.asarray(frame['transform_matrix'], dtype=np.float64)
  except (KeyError, TypeError, ValueError) as e:
    raise DatasetError(f'{source}: frame {k} has no numeric transform_matrix '
                       f'({errors.one_line(e)}); fix the frame') from e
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
  views_lib.check_rotation(matrix[:3, :3], source, k, 'transform_matrix')
  return matrix


def _image_path(data_dir, frame, source, k):
  """The image file of a frame (`file_path` plus .png when it has no extension)."""
  if not isinstance(frame.get('file_path'), str):
    raise DatasetError(f'{source}: frame {k} has no "file_path"; fix the frame')
  path = os.path.join(data_dir, frame['file_path'])
  return path if os.path.splitext(path)[1] else path + '.png'


def _read_frames(data_dir, frames, source):
  """Images [N, H, W, C], poses [N, 4, 4] and depths [N, H, W] or None of selected frames."""
  images, poses, paths = [], [], []
  for k, frame in frames:
    poses.append(_check_pose(frame, source, k))
    path = _image_path(data_dir, frame, source, k)
    image = image_io.read_image(path)
    if images and image.shape != images[0].shape:
      raise DatasetError(f'{path}: image is {image.shape} but {paths[0]} is {images[0].shape}; '
                         'all frames of a split must have one size and channel count')
    images.append(image)
    paths.append(path)
  depths = image_io.read_depths([image_io.depth_path(p) for p in paths], images[0].shape[:2])
  return np.stack(images), np.stack(poses), depths, paths[0]


def composite(rgba, white_background=True):
  """RGB [..., 3] of RGBA [..., 4] over a white (or black) background: rgb * a + bg * (1 - a)."""
  rgb, alpha = rgba[..., :3], rgba[..., 3:]
  return rgb * alpha + (1.0 - alpha) if white_background else rgb * alpha


def load_blender(data_dir, split, factor=1, white_background=True, num_train_views=None,
                 train_ids=None, num_test_views=None, near=2.0, far=6.0,
                 splits_file=views_lib.SPLITS_FILE):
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
    `views.Views` of the selected frames, in the order of the selection.
  """
  if split not in SPLITS:
    raise DatasetError(f'{data_dir}: unknown split {split!r}; use one of {SPLITS}')
  if not os.path.isdir(data_dir):
    raise DatasetError(f'{data_dir}: no such folder; pass a Blender scene folder (write one with '
                       'python -m internal.data.synthetic --out DIR)')
  source = os.path.join(data_dir, f'transforms_{split}.json')
  meta = _read_json(source)
  angle = camera_angle(meta, source)
  frames = meta['frames']
  ids = _select_ids(split, len(frames), source, num_train_views, train_ids, num_test_views,
                    splits_file)
  images, poses, depths, first = _read_frames(data_dir, [(k, frames[k]) for k in ids], source)
  image_io.check_factor(factor, images.shape[1:3], first)
  alphas = images[..., 3] if images.shape[-1] == 4 else None
  rgb = composite(images, white_background) if alphas is not None else images
  h, w = images.shape[1] // factor, images.shape[2] // factor
  full_focal = camera.focal_from_fov(angle, images.shape[2])
  return views_lib.Views(
      images=image_io.downsample(rgb, factor).astype(np.float32),
      c2w=poses.astype(np.float32),
      focal=float(full_focal / factor), h=h, w=w, near=float(near), far=float(far),
      alphas=None if alphas is None else image_io.downsample(alphas, factor).astype(np.float32),
      depths=None if depths is None else image_io.downsample_depth(depths, factor),
      names=tuple(frames[k]['file_path'] for k in ids),
      ids=np.asarray(ids))
