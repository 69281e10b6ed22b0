"""A COLMAP sparse model -> LLFF's poses_bounds.npy, as LLFF's imgs2poses.py computes it.

Per registered image, in sorted name order (the order `internal.data.llff` pairs rows with the
sorted image files):
  - the camera-to-world pose c2w = [R^T | -R^T t] of COLMAP's world-to-camera (R, t), its columns
    reordered from COLMAP's camera axes (right, down, forward) to LLFF's [down, right, back]:
    [c2w_1, c2w_0, -c2w_2, position], then the column [h, w, focal] (focal = the camera's first
    parameter, f or f_x);
  - bounds (near, far): the 0.1 and 99.9 percentiles (numpy's linear interpolation, as LLFF) of
    the depths z = (R x + t)_z of the 3D points whose track includes the image.
The row is the 3x5 matrix flattened row-major, then the two bounds: [N, 17] float64.

LLFF assumes one pinhole camera: the loader uses the first row's focal for every image and a
centred principal point, and ignores distortion. `convert` therefore refuses images whose
cameras differ in size or focal, and returns warnings for distortion, f_x != f_y and an
off-centre principal point (undistort with COLMAP's image_undistorter first).

Unlike imgs2poses.py, tracks are matched to images by id (it assumes ids 1..N in file order).
"""
import dataclasses
from typing import List, Tuple

import numpy as np

from internal.data import colmap

NEAR_PERCENTILE, FAR_PERCENTILE = 0.1, 99.9
# Camera params after the focal length(s) and principal point: distortion coefficients.
_PINHOLE_PARAMS = {'SIMPLE_PINHOLE': 3, 'PINHOLE': 4, 'SIMPLE_RADIAL': 3, 'RADIAL': 3,
                   'OPENCV': 4, 'OPENCV_FISHEYE': 4, 'FULL_OPENCV': 4, 'FOV': 4,
                   'SIMPLE_RADIAL_FISHEYE': 3, 'RADIAL_FISHEYE': 3, 'THIN_PRISM_FISHEYE': 4}
# Relative tolerance of "same focal" (between cameras, and f_x vs f_y) and of a centred
# principal point (as a fraction of the image side).
FOCAL_RTOL, CENTRE_TOL = 1e-3, 0.01


@dataclasses.dataclass(frozen=True)
class Conversion:
  """poses_bounds [N, 17] float64, the image `names` [N] of its rows, the number of depths each
  row's bounds come from `num_depths` [N], and `warnings` (one line each)."""
  poses_bounds: np.ndarray
  names: Tuple[str, ...]
  num_depths: np.ndarray
  warnings: List[str]


def llff_matrix(rotation, tvec, h, w, focal):
  """LLFF's 3x5 [down, right, back, position, (h, w, focal)] of a world-to-camera (R, t)."""
  c2w_rotation = rotation.T
  position = -rotation.T @ tvec
  return np.stack([c2w_rotation[:, 1], c2w_rotation[:, 0], -c2w_rotation[:, 2], position,
                   np.array([h, w, focal], dtype=np.float64)], axis=1)


def _focal_and_centre(camera):
  """(f_x, f_y, c_x, c_y, distortion params) of a COLMAP camera."""
  p = camera.params
  if camera.model.startswith('SIMPLE') or camera.model in ('RADIAL', 'RADIAL_FISHEYE'):
    fx = fy = p[0]
    cx, cy = p[1], p[2]
  else:
    fx, fy, cx, cy = p[:4]
  return fx, fy, cx, cy, p[_PINHOLE_PARAMS[camera.model]:]


def camera_warnings(camera):
  """Lines on what LLFF's single pinhole model drops from `camera` (empty when nothing)."""
  fx, fy, cx, cy, distortion = _focal_and_centre(camera)
  out, label = [], f'camera {camera.id} ({camera.model})'
  if camera.model == 'FOV' or 'FISHEYE' in camera.model or np.any(distortion != 0):
    out.append(f'{label} has distortion {np.round(distortion, 6).tolist()}; LLFF ignores it: '
               'undistort the images with COLMAP\'s image_undistorter and convert its model')
  if abs(fx - fy) > FOCAL_RTOL * fx:
    out.append(f'{label}: f_x {fx:g} != f_y {fy:g}; LLFF uses f_x for both')
  if (abs(cx - camera.width / 2) > CENTRE_TOL * camera.width or
      abs(cy - camera.height / 2) > CENTRE_TOL * camera.height):
    out.append(f'{label}: principal point ({cx:g}, {cy:g}) is off the image centre '
               f'({camera.width / 2:g}, {camera.height / 2:g}); LLFF assumes the centre')
  return out


def _check_one_camera(model, images):
  """Raises ColmapError unless every image's camera has the same size and focal."""
  first = model.cameras[images[0].camera_id]
  for image in images[1:]:
    camera = model.cameras[image.camera_id]
    if (camera.width, camera.height) != (first.width, first.height) or abs(
        camera.params[0] - first.params[0]) > FOCAL_RTOL * first.params[0]:
      raise colmap.ColmapError(
          f'{model.paths[1]}: images {images[0].name} and {image.name} have cameras of different '
          f'size or focal ({first.width}x{first.height} f {first.params[0]:g} vs '
          f'{camera.width}x{camera.height} f {camera.params[0]:g}); LLFF assumes one camera: run '
          'COLMAP with --ImageReader.single_camera 1')


def image_depths(model, image):
  """Depths z [k] in `image`'s camera of the 3D points whose track includes it."""
  points = model.points
  seen = np.unique(points.track_point_index()[points.track_image_ids == image.id])
  cam = points.xyz[seen] @ image.rotation().T + image.tvec
  return cam[:, 2]


def convert(model):
  """The `Conversion` of a `colmap.Model` (see the module doc); ColmapError when an image sees
  no points, its near bound is not positive, or the cameras differ."""
  images = sorted(model.images.values(), key=lambda im: im.name)
  if not images:
    raise colmap.ColmapError(f'{model.paths[1]}: no registered images')
  _check_one_camera(model, images)
  warnings = []
  for camera_id in sorted({im.camera_id for im in images}):
    warnings += camera_warnings(model.cameras[camera_id])
  rows, counts = [], []
  for image in images:
    camera = model.cameras[image.camera_id]
    depths = image_depths(model, image)
    if depths.size == 0:
      raise colmap.ColmapError(f'{model.paths[2]}: no 3D point is seen by image {image.id} '
                               f'({image.name}), so it has no depth bounds; remove the image '
                               'from the model or re-run the reconstruction')
    near, far = np.percentile(depths, NEAR_PERCENTILE), np.percentile(depths, FAR_PERCENTILE)
    if near <= 0:
      raise colmap.ColmapError(f'{model.paths[2]}: image {image.id} ({image.name}) has its near '
                               f'bound at depth {near:g} (points behind the camera); clean the '
                               'model (COLMAP point_filtering) and convert again')
    matrix = llff_matrix(image.rotation(), image.tvec, camera.height, camera.width,
                         camera.params[0])
    rows.append(np.concatenate([matrix.ravel(), [near, far]]))
    counts.append(depths.size)
  return Conversion(np.stack(rows), tuple(im.name for im in images), np.asarray(counts),
                    warnings)
