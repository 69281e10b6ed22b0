"""Shared by the random-pose and RegNeRF tests: tiny training views without files, three cameras
in the geometry of each dataset."""
import numpy as np

from internal.data import views as views_lib
from internal.geometry import poses as poses_lib


def for_dataset(kind):
  """Three views of `kind` ('blender', 'dtu' or 'llff'): black images, each dataset's camera
  layout, intrinsics and ray kind."""
  common = dict(alphas=None, depths=None, names=('a', 'b', 'c'), ids=np.arange(3))
  if kind == 'blender':
    eyes = [[4.0, 0.0, 1.0], [0.0, 3.8, 1.8], [-2.0, -3.0, 1.5]]
    c2w = np.stack([poses_lib.look_at(e, [0.0, 0.0, 0.0]) for e in eyes])
    return views_lib.Views(images=np.zeros((3, 16, 16, 3), np.float32), c2w=c2w.astype(np.float32),
                           focal=20.0, h=16, w=16, near=2.0, far=6.0, **common)
  if kind == 'dtu':
    focus = np.array([0.0, 0.0, -1.2])
    eyes = [[-0.3, -0.1, 0.1], [0.6, 0.0, 0.0], [-0.7, 0.3, -0.1]]
    c2w = np.stack([poses_lib.look_at(e, focus, up=(0.0, 1.0, 0.0)) for e in eyes])
    k = np.array([[30.0, 0.2, 15.2], [0.0, 32.0, 11.7], [0.0, 0.0, 1.0]])
    intrinsics = np.stack([k, k * [[1.02], [0.98], [1.0]], k]).astype(np.float32)
    return views_lib.Views(images=np.zeros((3, 24, 32, 3), np.float32), c2w=c2w.astype(np.float32),
                           focal=31.0, h=24, w=32, near=0.5, far=3.5, intrinsics=intrinsics,
                           ray_kind='near_origin', **common)
  focus = np.array([0.0, 0.0, -5.0])
  eyes = [[-0.3, -0.2, 0.0], [0.05, 0.1, 0.01], [0.25, 0.1, -0.02]]
  c2w = np.stack([poses_lib.look_at(e, focus, up=(0.0, 1.0, 0.0)) for e in eyes])
  return views_lib.Views(images=np.zeros((3, 12, 16, 3), np.float32), c2w=c2w.astype(np.float32),
                         focal=14.0, h=12, w=16, near=0.0, far=1.0, ray_kind='ndc',
                         bounds=np.tile(np.float32([[1.3, 7.0]]), (3, 1)), **common)
