"""Reader of COLMAP sparse models (cameras, images, points3D) in the text and binary formats.

Written from COLMAP's format description (doc/format.rst, "Output Format"); no pycolmap needed.
A model folder (e.g. `sparse/0`) holds cameras, images and points3D, all three as `.bin` or all
three as `.txt` (`.bin` is read when both exist). Conventions, as COLMAP's:
  - an image's pose maps world to camera: x_cam = R(q) x_world + t, q = (qw, qx, qy, qz) a unit
    quaternion, camera axes x right, y down, z forward (OpenCV);
  - camera params per model (`CAMERA_MODELS`), the first one the focal length f (or f_x);
  - image and point ids are arbitrary positive integers (not necessarily 1..N or sorted).
Binary files are little-endian:
  cameras.bin   uint64 n, then per camera: int32 id, int32 model_id, uint64 width, uint64 height,
                float64 params[num_params(model)]
  images.bin    uint64 n, then per image: int32 id, float64 qvec[4], float64 tvec[3],
                int32 camera_id, name (bytes up to a NUL), uint64 num_points2D, then per 2D
                point float64 x, float64 y, int64 point3D_id (-1: none)
  points3D.bin  uint64 n, then per point: uint64 id, float64 xyz[3], uint8 rgb[3], float64 error,
                uint64 track_length, then per track element int32 image_id, int32 point2D_idx
Text files have '#' comment lines; cameras.txt `ID MODEL WIDTH HEIGHT PARAMS...`; images.txt two
lines per image, `ID QW QX QY QZ TX TY TZ CAMERA_ID NAME` and `X Y POINT3D_ID ...` (may be
empty); points3D.txt `ID X Y Z R G B ERROR IMAGE_ID POINT2D_IDX ...`.
"""
import dataclasses
import os
import struct
from typing import Dict, Tuple

import numpy as np

# model name -> (COLMAP's model id, number of params).
CAMERA_MODELS = {
    'SIMPLE_PINHOLE': (0, 3), 'PINHOLE': (1, 4), 'SIMPLE_RADIAL': (2, 4), 'RADIAL': (3, 5),
    'OPENCV': (4, 8), 'OPENCV_FISHEYE': (5, 8), 'FULL_OPENCV': (6, 12), 'FOV': (7, 5),
    'SIMPLE_RADIAL_FISHEYE': (8, 4), 'RADIAL_FISHEYE': (9, 5), 'THIN_PRISM_FISHEYE': (10, 12),
}
MODEL_NAMES = {model_id: name for name, (model_id, _) in CAMERA_MODELS.items()}
PART_NAMES = ('cameras', 'images', 'points3D')


class ColmapError(ValueError):
  """A COLMAP model cannot be read; the message names the file and the problem."""


@dataclasses.dataclass(frozen=True)
class Camera:
  """One camera: `model` a CAMERA_MODELS name, `params` [num_params] float64."""
  id: int
  model: str
  width: int
  height: int
  params: np.ndarray


@dataclasses.dataclass(frozen=True)
class Image:
  """One registered image: world-to-camera `qvec` [4] (w, x, y, z) and `tvec` [3], its camera,
  file `name`, 2D points `xys` [P, 2] and their `point3d_ids` [P] (-1: not triangulated)."""
  id: int
  qvec: np.ndarray
  tvec: np.ndarray
  camera_id: int
  name: str
  xys: np.ndarray
  point3d_ids: np.ndarray

  def rotation(self):
    """R [3, 3] of x_cam = R x_world + t."""
    return qvec_to_rotation(self.qvec)


@dataclasses.dataclass(frozen=True)
class Points:
  """All 3D points: `ids` [M], `xyz` [M, 3] float64, `rgb` [M, 3] uint8, `errors` [M], and the
  tracks as flat arrays: point k is seen by `track_image_ids[track_starts[k]:track_starts[k+1]]`
  (`track_starts` [M + 1]) at 2D point `track_point2d_idxs` of the same slice."""
  ids: np.ndarray
  xyz: np.ndarray
  rgb: np.ndarray
  errors: np.ndarray
  track_starts: np.ndarray
  track_image_ids: np.ndarray
  track_point2d_idxs: np.ndarray

  def __len__(self):
    return len(self.ids)

  def track_point_index(self):
    """The point index [T] (into ids / xyz) of every track element."""
    return np.repeat(np.arange(len(self.ids)), np.diff(self.track_starts))


@dataclasses.dataclass(frozen=True)
class Model:
  """A sparse model: cameras and images by id, the points, and the files they came from."""
  cameras: Dict[int, Camera]
  images: Dict[int, Image]
  points: Points
  paths: Tuple[str, str, str]


def qvec_to_rotation(qvec):
  """The rotation [3, 3] of a quaternion (w, x, y, z) (normalized first)."""
  w, x, y, z = np.asarray(qvec, dtype=np.float64) / np.linalg.norm(qvec)
  return np.array([
      [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
      [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
      [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def rotation_to_qvec(rotation):
  """A unit quaternion (w, x, y, z), w >= 0, of a rotation [3, 3] (largest-component method)."""
  m = np.asarray(rotation, dtype=np.float64)
  trace = np.trace(m)
  candidates = [trace, m[0, 0], m[1, 1], m[2, 2]]
  k = int(np.argmax(candidates))
  if k == 0:
    s = 2.0 * np.sqrt(1.0 + trace)
    q = [s / 4, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
  elif k == 1:
    s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
    q = [(m[2, 1] - m[1, 2]) / s, s / 4, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
  elif k == 2:
    s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
    q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, s / 4, (m[1, 2] + m[2, 1]) / s]
  else:
    s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
    q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, s / 4]
  q = np.asarray(q)
  return q if q[0] >= 0 else -q


# Text format.


def _data_lines(path):
  """(line number, stripped text) of the non-comment lines; images.txt keeps empty lines (an
  image without 2D points has an empty second line)."""
  with open(path) as f:
    lines = [(n, line.strip()) for n, line in enumerate(f, 1) if not line.startswith('#')]
  if os.path.basename(path) != 'images.txt':
    lines = [(n, text) for n, text in lines if text]
  while lines and not lines[-1][1]:
    lines.pop()
  return lines


def _numbers(path, n, text, kind, count=None):
  try:
    values = [kind(v) for v in text.split()]
  except ValueError:
    raise ColmapError(f'{path}:{n}: not numbers: {text[:60]!r}') from None
  if count is not None and len(values) != count:
    raise ColmapError(f'{path}:{n}: {len(values)} values where {count} belong')
  return values


def read_cameras_text(path):
  cameras = {}
  for n, text in _data_lines(path):
    parts = text.split()
    if len(parts) < 4 or parts[1] not in CAMERA_MODELS:
      raise ColmapError(f'{path}:{n}: expected "ID MODEL WIDTH HEIGHT PARAMS..." with a known '
                        f'model ({", ".join(CAMERA_MODELS)}), got {text[:60]!r}')
    camera_id, width, height = _numbers(path, n, ' '.join([parts[0]] + parts[2:4]), int)
    params = _numbers(path, n, ' '.join(parts[4:]), float, CAMERA_MODELS[parts[1]][1])
    cameras[camera_id] = Camera(camera_id, parts[1], width, height, np.asarray(params))
  return cameras


def read_images_text(path):
  images = {}
  lines = _data_lines(path)
  if len(lines) % 2:
    lines.append((lines[-1][0] + 1, ''))  # the last image's empty points line was cut off
  for (n, head), (m, points) in zip(lines[::2], lines[1::2]):
    parts = head.split()
    if len(parts) < 10:
      raise ColmapError(f'{path}:{n}: expected "ID QW QX QY QZ TX TY TZ CAMERA_ID NAME", got '
                        f'{head[:60]!r}')
    values = _numbers(path, n, ' '.join(parts[1:8]), float)
    image_id, camera_id = _numbers(path, n, f'{parts[0]} {parts[8]}', int)
    xyp = _numbers(path, m, points, float)
    if len(xyp) % 3:
      raise ColmapError(f'{path}:{m}: 2D points line holds {len(xyp)} numbers, not triples of '
                        'X Y POINT3D_ID')
    xyp = np.asarray(xyp, dtype=np.float64).reshape(-1, 3)
    images[image_id] = Image(image_id, np.asarray(values[:4]), np.asarray(values[4:7]), camera_id,
                             ' '.join(parts[9:]), xyp[:, :2], xyp[:, 2].astype(np.int64))
  return images


def read_points_text(path):
  ids, xyz, rgb, errors, starts, track = [], [], [], [], [0], []
  for n, text in _data_lines(path):
    values = text.split()
    if len(values) < 8 or (len(values) - 8) % 2:
      raise ColmapError(f'{path}:{n}: expected "ID X Y Z R G B ERROR (IMAGE_ID POINT2D_IDX)...", '
                        f'got {text[:60]!r}')
    ids.append(_numbers(path, n, values[0], int)[0])
    xyz.append(_numbers(path, n, ' '.join(values[1:4]), float))
    rgb.append(_numbers(path, n, ' '.join(values[4:7]), int))
    errors.append(_numbers(path, n, values[7], float)[0])
    track += _numbers(path, n, ' '.join(values[8:]), int)
    starts.append(len(track) // 2)
  track = np.asarray(track, dtype=np.int64).reshape(-1, 2)
  return Points(np.asarray(ids, np.int64), np.asarray(xyz, np.float64).reshape(-1, 3),
                np.asarray(rgb, np.uint8).reshape(-1, 3), np.asarray(errors, np.float64),
                np.asarray(starts, np.int64), track[:, 0], track[:, 1])


# Binary format.


class _Reader:
  """Little-endian values from a bytes buffer; a short read is a ColmapError naming the file."""

  def __init__(self, path):
    self.path = path
    with open(path, 'rb') as f:
      self.data = f.read()
    self.offset = 0

  def take(self, fmt):
    size = struct.calcsize('<' + fmt)
    if self.offset + size > len(self.data):
      raise ColmapError(f'{self.path}: ends after {len(self.data)} bytes, inside a record; the '
                        'file is truncated, export the model again')
    values = struct.unpack_from('<' + fmt, self.data, self.offset)
    self.offset += size
    return values

  def array(self, dtype, count):
    dtype = np.dtype(dtype)
    size = dtype.itemsize * count
    if self.offset + size > len(self.data):
      raise ColmapError(f'{self.path}: ends after {len(self.data)} bytes, inside a record; the '
                        'file is truncated, export the model again')
    values = np.frombuffer(self.data, dtype, count, self.offset)
    self.offset += size
    return values

  def name(self):
    end = self.data.find(b'\x00', self.offset)
    if end < 0:
      raise ColmapError(f'{self.path}: an image name has no terminating NUL; the file is '
                        'truncated, export the model again')
    text = self.data[self.offset:end].decode('utf-8', errors='replace')
    self.offset = end + 1
    return text

  def finish(self):
    if self.offset != len(self.data):
      raise ColmapError(f'{self.path}: {len(self.data) - self.offset} bytes after the last '
                        'record; not a COLMAP model file of this kind')


def read_cameras_binary(path):
  reader, cameras = _Reader(path), {}
  for _ in range(reader.take('Q')[0]):
    camera_id, model_id, width, height = reader.take('iiQQ')
    if model_id not in MODEL_NAMES:
      raise ColmapError(f'{path}: camera {camera_id} has unknown model id {model_id}')
    name = MODEL_NAMES[model_id]
    params = reader.array('<f8', CAMERA_MODELS[name][1]).astype(np.float64)
    cameras[camera_id] = Camera(camera_id, name, width, height, params)
  reader.finish()
  return cameras


def read_images_binary(path):
  reader, images = _Reader(path), {}
  point_dtype = np.dtype([('x', '<f8'), ('y', '<f8'), ('id', '<i8')])
  for _ in range(reader.take('Q')[0]):
    values = reader.take('idddddddi')
    name = reader.name()
    points = reader.array(point_dtype, reader.take('Q')[0])
    images[values[0]] = Image(values[0], np.asarray(values[1:5]), np.asarray(values[5:8]),
                              values[8], name, np.stack([points['x'], points['y']], axis=-1),
                              points['id'].astype(np.int64))
  reader.finish()
  return images


def read_points_binary(path):
  reader = _Reader(path)
  count = reader.take('Q')[0]
  ids, xyz, rgb, errors, starts, tracks = [], [], [], [], [0], []
  for _ in range(count):
    values = reader.take('QdddBBBd')
    ids.append(values[0])
    xyz.append(values[1:4])
    rgb.append(values[4:7])
    errors.append(values[7])
    track = reader.array('<i4', 2 * reader.take('Q')[0])
    tracks.append(track)
    starts.append(starts[-1] + len(track) // 2)
  reader.finish()
  track = (np.concatenate(tracks) if tracks else np.zeros(0, np.int32)).astype(np.int64)
  track = track.reshape(-1, 2)
  return Points(np.asarray(ids, np.int64), np.asarray(xyz, np.float64).reshape(-1, 3),
                np.asarray(rgb, np.uint8).reshape(-1, 3), np.asarray(errors, np.float64),
                np.asarray(starts, np.int64), track[:, 0], track[:, 1])


_READERS = {'.txt': (read_cameras_text, read_images_text, read_points_text),
            '.bin': (read_cameras_binary, read_images_binary, read_points_binary)}


def model_paths(folder):
  """The (cameras, images, points3D) files of a model folder: all .bin, else all .txt."""
  if not os.path.isdir(folder):
    raise ColmapError(f'{folder}: no such folder; pass the COLMAP model folder (e.g. '
                      'DIR/sparse/0, which holds cameras, images and points3D)')
  for ext in ('.bin', '.txt'):
    paths = tuple(os.path.join(folder, name + ext) for name in PART_NAMES)
    if all(os.path.isfile(p) for p in paths):
      return paths
  present = sorted(f for f in os.listdir(folder) if os.path.splitext(f)[0] in PART_NAMES)
  raise ColmapError(f'{folder}: needs cameras, images and points3D all as .bin or all as .txt '
                    f'(found: {", ".join(present) or "none"}); export the model with COLMAP\'s '
                    'model_converter')


def read_model(folder):
  """The `Model` of a COLMAP model folder; every image's camera and every track's image must
  exist (ColmapError otherwise)."""
  paths = model_paths(folder)
  readers = _READERS[os.path.splitext(paths[0])[1]]
  try:
    cameras, images, points = (read(path) for read, path in zip(readers, paths))
  except (OSError, UnicodeDecodeError) as e:
    raise ColmapError(f'{folder}: cannot read the model ({e})') from e
  for image in images.values():
    if image.camera_id not in cameras:
      raise ColmapError(f'{paths[1]}: image {image.id} ({image.name}) uses camera '
                        f'{image.camera_id}, which {paths[0]} does not define')
  unknown = sorted(set(points.track_image_ids.tolist()) - set(images))
  if unknown:
    raise ColmapError(f'{paths[2]}: tracks name images {unknown[:5]} that {paths[1]} does not '
                      'define')
  return Model(cameras, images, points, paths)
