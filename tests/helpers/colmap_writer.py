"""Writes COLMAP sparse models (text and binary) for the tests, and builds one from a generated
LLFF scene: its true cameras (poses_bounds.npy) and surface points back-projected from its depth
maps (each point observed by the image it came from)."""
import os
import struct

import numpy as np

from internal.data import colmap
from internal.data import llff

# COLMAP's camera axes (x right, y down, z forward) from OpenGL's (x right, y up, z back).
OPENGL_TO_OPENCV = np.diag([1.0, -1.0, -1.0, 1.0])


def _num(x):
  """A float as text that reads back exactly."""
  return '%.17g' % float(x)


def write_text(folder, cameras, images, points):
  """cameras.txt, images.txt, points3D.txt of `colmap` records (Points as in colmap.Points)."""
  os.makedirs(folder, exist_ok=True)
  with open(os.path.join(folder, 'cameras.txt'), 'w') as f:
    f.write('# Camera list with one line of data per camera:\n')
    for c in cameras.values():
      f.write(f'{c.id} {c.model} {c.width} {c.height} ' + ' '.join(map(_num, c.params)) + '\n')
  with open(os.path.join(folder, 'images.txt'), 'w') as f:
    f.write('# Image list with two lines of data per image:\n#   IMAGE_ID, QW, ...\n')
    for im in images.values():
      f.write(' '.join(map(str, [im.id, *map(_num, im.qvec), *map(_num, im.tvec), im.camera_id,
                                 im.name])) + '\n')
      f.write(' '.join(f'{_num(x)} {_num(y)} {p}' for (x, y), p in zip(im.xys, im.point3d_ids)) + '\n')
  with open(os.path.join(folder, 'points3D.txt'), 'w') as f:
    f.write('# 3D point list with one line of data per point:\n')
    for k in range(len(points)):
      s, e = points.track_starts[k], points.track_starts[k + 1]
      track = ' '.join(f'{i} {j}' for i, j in zip(points.track_image_ids[s:e],
                                                   points.track_point2d_idxs[s:e]))
      f.write(f'{points.ids[k]} ' + ' '.join(map(_num, points.xyz[k])) + ' ' +
              ' '.join(map(str, points.rgb[k])) + f' {_num(points.errors[k])} {track}\n')


def write_binary(folder, cameras, images, points):
  """cameras.bin, images.bin, points3D.bin (little-endian, COLMAP's layout)."""
  os.makedirs(folder, exist_ok=True)
  with open(os.path.join(folder, 'cameras.bin'), 'wb') as f:
    f.write(struct.pack('<Q', len(cameras)))
    for c in cameras.values():
      f.write(struct.pack('<iiQQ', c.id, colmap.CAMERA_MODELS[c.model][0], c.width, c.height))
      f.write(np.asarray(c.params, '<f8').tobytes())
  with open(os.path.join(folder, 'images.bin'), 'wb') as f:
    f.write(struct.pack('<Q', len(images)))
    for im in images.values():
      f.write(struct.pack('<idddddddi', im.id, *im.qvec, *im.tvec, im.camera_id))
      f.write(im.name.encode() + b'\x00')
      f.write(struct.pack('<Q', len(im.point3d_ids)))
      for (x, y), p in zip(im.xys, im.point3d_ids):
        f.write(struct.pack('<ddq', x, y, p))
  with open(os.path.join(folder, 'points3D.bin'), 'wb') as f:
    f.write(struct.pack('<Q', len(points)))
    for k in range(len(points)):
      s, e = points.track_starts[k], points.track_starts[k + 1]
      f.write(struct.pack('<QdddBBBd', points.ids[k], *points.xyz[k], *points.rgb[k],
                          points.errors[k]))
      f.write(struct.pack('<Q', e - s))
      track = np.stack([points.track_image_ids[s:e], points.track_point2d_idxs[s:e]], axis=-1)
      f.write(track.astype('<i4').tobytes())


def image_ids(num_images):
  """Non-sequential image ids whose order is not the name order (catches index-based code)."""
  return [100 + (7 * k) % num_images * 3 for k in range(num_images)]


def model_from_llff_scene(scene_dir, model='PINHOLE', stride=1):
  """(cameras, images, points, depths) of a generated LLFF scene: one camera, the true poses,
  and a point per hit pixel (every `stride`-th row and column) of each full-resolution depth map;
  `depths[k]` are image k's hit depths (the ground truth of its bounds)."""
  c2w, hwf, _ = llff.read_poses_bounds(os.path.join(scene_dir, 'poses_bounds.npy'))
  h, w, focal = (float(v) for v in hwf[0])
  params = [focal, w / 2, h / 2] if model == 'SIMPLE_PINHOLE' else [focal, focal, w / 2, h / 2]
  cameras = {1: colmap.Camera(1, model, int(w), int(h), np.asarray(params))}
  folder = os.path.join(scene_dir, 'images')
  names = sorted(f for f in os.listdir(folder) if f.endswith('.png'))
  ids = image_ids(len(names))
  images, xyz, track_images, track_idxs, depths = {}, [], [], [], []
  next_point = 1
  for k, name in enumerate(names):
    cv = c2w[k] @ OPENGL_TO_OPENCV
    rotation, tvec = cv[:3, :3].T, -cv[:3, :3].T @ cv[:3, 3]
    z = np.load(os.path.join(folder, name[:-4] + '_depth.npy')).astype(np.float64)
    rows, cols = np.nonzero(z[::stride, ::stride] > 0)
    rows, cols = rows * stride, cols * stride
    zk = z[rows, cols]
    u, v = cols + 0.5, rows + 0.5
    cam = np.stack([(u - w / 2) / focal * zk, (v - h / 2) / focal * zk, zk], axis=-1)
    world = cam @ cv[:3, :3].T + cv[:3, 3]
    point_ids = np.arange(next_point, next_point + len(zk)) * 2  # not 1..M either
    next_point += len(zk)
    images[ids[k]] = colmap.Image(ids[k], colmap.rotation_to_qvec(rotation), tvec, 1, name,
                                  np.stack([u, v], axis=-1), point_ids)
    xyz.append(world)
    track_images.append(np.full(len(zk), ids[k]))
    track_idxs.append(np.arange(len(zk)))
    depths.append(zk)
  xyz = np.concatenate(xyz)
  count = len(xyz)
  all_ids = np.concatenate([im.point3d_ids for im in images.values()])
  points = colmap.Points(all_ids, xyz, np.full((count, 3), 128, np.uint8), np.zeros(count),
                         np.arange(count + 1), np.concatenate(track_images),
                         np.concatenate(track_idxs))
  images = dict(sorted(images.items()))  # file order by id: not the name order
  return cameras, images, points, depths
