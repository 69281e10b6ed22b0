"""DTU loader at the RegNeRF / pixelNeRF protocol of FreeNeRF's DTU numbers.

Layout (`data_dir` is the folder of the scans; `dtu_layout.find_layout` finds it in either
tree: RegNeRF's data preparation, ROOT/Rectified/ with ROOT/Calibration/cal18/ and
ROOT/idrmasks/, or the released FreeNeRF configs', ROOT/Rectified/images/ with
ROOT/Rectified/Calibration/cal18/ and ROOT/Rectified/mask/; the files are the same in both):
  <data_dir>/scan{N}/rect_{i:03d}_{light}_r5000.png  view id + 1 = i (`_r7000` for i >= 50,
                                                     `rect_{i:03d}_max.png` for light 'max')
  <data_dir>/scan{N}/rect_{i:03d}_depth.npy          optional z-depth (0 = none), as written by
                                                     `internal.data.synthetic` (real DTU has none)
  <data_dir>/../Calibration/cal18/pos_{i:03d}.txt    3x4 projection matrix P = K [R | t]
  <mask_dir>/scan{N}/{id:03d}.png                    object masks ("idrmasks"), id from 0; scans
  <mask_dir>/scan{N}/mask/{id:03d}.png               40, 55, 63, 110 and 114 keep them in mask/

Cameras, as the release: the P of every one of the scan's 49 views is decomposed into K, R, t
(`poses_lib.decompose_projection`), poses go to OpenGL camera axes, and all 49 are re-centred with
their average pose (`poses_lib.average_pose`: mean position, mean backward axis, mean up axis; its
inverse is applied) and then scaled by 1 / (the largest |x|, |y| or |z| of the re-centred
positions), so the farthest camera coordinate is exactly 1 (the release's "maximum x/y/z value";
the largest Euclidean norm of a position may be up to sqrt(3)). `Views.transform` is this
similarity. (The release re-centres in OpenCV axes; that frame is ours turned by 180 degrees about
x, with the same plane z = 0 and the same scale.) Rays start where they cross the plane z = 0 of
this frame (the release's `near_origin`); near 0.5 and far 3.5 are measured from there along the
unnormalized directions (camera z = -1). Radii come from the row gaps of the directions
(2 / sqrt(12) / f_y for zero skew), one value per image. Downsampling by f scales K by
diag(1/f, 1/f, 1) in continuous pixel coordinates (pixel (i, j)'s centre is (j + 0.5, i + 0.5));
in OpenCV's integer-centre pixel coordinates that is f_x / f and c -> (c + 0.5) / f - 0.5. The
release does the same.

Resize modes (`RESIZE_MODES`), for images, masks and depths alike:
  'area'      block means of each f x f block (the correct downsampling; default).
  'released'  the release's resize (docs/release_differences.md, 'DTU downsampling'): bilinear
              sampling at each block's centre. For even f that is the mean of the block's central
              2 x 2 pixels; for odd f the centre is a pixel centre, so it is that single pixel;
              f = 2 equals 'area'.

Masks: a mask pixel is object where its value is >= `mask_threshold` on the 8-bit scale (255, the
default, is the release's `== 255`; 128 suits anti-aliased masks; colour masks need it in every
colour channel, an alpha channel is ignored). They are binarized BEFORE downsampling and, after
it, a pixel is object only where the downsampled mask equals 1 (the whole block for 'area', the
central pixels for 'released').

Depths (`Views.depths`): the valid-pixel mean (see `resize_depth`), converted to the ray parameter
t along `image_rays`: t = s * z - t0 with the scale s and t0 the parameter of the ray's start on
z = 0.
"""
import dataclasses
import os

import imageio.v3 as iio
import numpy as np

from internal.core import errors
from internal.core.errors import DatasetError
from internal.data import image_io
from internal.data import views as views_lib
from internal.geometry import camera
from internal.geometry import poses as poses_lib

NUM_VIEWS = 49  # camera positions per scan; all of them set the re-centring
NEAR, FAR = 0.5, 3.5
LIGHTS = ('0', '1', '2', '3', '4', '5', '6', 'max')
MASK_SUBFOLDER_SCANS = (40, 55, 63, 110, 114)  # idrmasks scans whose masks sit in scanN/mask/
RESIZE_MODES = ('area', 'released')
SPLITS = ('train', 'test')


def scan_number(scan):
  """The scan number of 8 or 'scan8'."""
  text = str(scan)
  text = text[4:] if text.startswith('scan') else text
  if not text.isdigit():
    raise DatasetError(f'scan {scan!r}: pass a DTU scan number such as 8 or "scan8"')
  return int(text)


def image_file(view_id, light='3'):
  """The image file name of view `view_id` (from 0) under `light` ('0'..'6' or 'max')."""
  i = view_id + 1
  if light == 'max':
    return f'rect_{i:03d}_max.png'
  return f'rect_{i:03d}_{light}_r{5000 if i < 50 else 7000}.png'


def depth_file(view_id):
  """The (synthetic) depth file name of view `view_id` (from 0); it does not depend on the light."""
  return f'rect_{view_id + 1:03d}_depth.npy'


def calibration_path(data_dir, view_id):
  """<data_dir>/../Calibration/cal18/pos_{view_id + 1:03d}.txt, normalized."""
  return os.path.normpath(os.path.join(data_dir, os.pardir, 'Calibration', 'cal18',
                                       f'pos_{view_id + 1:03d}.txt'))


def mask_path(mask_dir, scan, view_id):
  """The idrmasks file of view `view_id` (from 0) of scan number `scan`."""
  folder = os.path.join(mask_dir, f'scan{scan}')
  if scan in MASK_SUBFOLDER_SCANS:
    folder = os.path.join(folder, 'mask')
  return os.path.join(folder, f'{view_id:03d}.png')


def _read_numbers(path):
  with open(path) as f:
    return [float(x) for x in f.read().split()]


def read_projection(path):
  """The projection matrix [3, 4] float64 of a calibration file (12 numbers, any whitespace)."""
  numbers = image_io.read_file(
      path, _read_numbers, 'calibration file missing; put DTU\'s Calibration/cal18 folder beside '
      'the scans folder (data_dir/../Calibration/cal18)', 'not a projection matrix',
      'restore the file: 3 rows of 4 numbers')
  if len(numbers) != 12:
    raise DatasetError(f'{path}: holds {len(numbers)} numbers but a projection matrix '
                       'needs 12 (3 rows of 4); restore the file')
  projection = np.asarray(numbers).reshape(3, 4)
  if not np.all(np.isfinite(projection)):
    raise DatasetError(f'{path}: projection matrix is not finite; restore the file')
  return projection


def read_cameras(data_dir, num_views=NUM_VIEWS):
  """K [n, 3, 3] and OpenGL camera-to-world [n, 4, 4] (files' frame) of views 0..n-1."""
  intrinsics, c2w = [], []
  for view_id in range(num_views):
    path = calibration_path(data_dir, view_id)
    projection = read_projection(path)
    try:
      k, rotation, t = poses_lib.decompose_projection(projection)
    except ValueError as e:
      raise DatasetError(f'{path}: degenerate projection matrix ({e}); restore the file') from e
    for what, focal in (('focal length f_x', k[0, 0]), ('focal length f_y', k[1, 1])):
      views_lib.check_focal(focal, path, view_id, what)
    views_lib.check_rotation(rotation, path, view_id)
    intrinsics.append(k)
    c2w.append(poses_lib.c2w_from_extrinsics(rotation, t))
  return np.stack(intrinsics), np.stack(c2w)


def normalization(c2w):
  """The similarity [4, 4] that re-centres and scales poses [N, 4, 4] (see the module doc)."""
  recentre = np.linalg.inv(poses_lib.average_pose(c2w))
  positions = c2w[:, :3, 3] @ recentre[:3, :3].T + recentre[:3, 3]
  scale = np.diag([1.0, 1.0, 1.0, 0.0]) / np.abs(positions).max()
  scale[3, 3] = 1.0
  return scale @ recentre


def downsample_released(x, factor):
  """The release's bilinear resize at an integer factor: x [N, H, W, ...] -> [N, H/f, W/f, ...].

  Each output pixel is the mean of the central 2 x 2 pixels of its f x f block (even f), or the
  block's centre pixel (odd f): bilinear interpolation at the block centre.
  """
  if factor == 1:
    return x
  n, h, w = x.shape[:3]
  blocks = x.reshape((n, h // factor, factor, w // factor, factor) + x.shape[3:])
  lo, hi = (factor - 1) // 2, factor // 2 + 1
  return blocks[:, :, lo:hi, :, lo:hi].mean(axis=(2, 4))


def resize(x, factor, mode='area'):
  """x [N, H, W, ...] downsampled by `factor` in one of RESIZE_MODES (see the module doc)."""
  if mode == 'area':
    return image_io.downsample(x, factor)
  if mode == 'released':
    return downsample_released(x, factor)
  raise ValueError(f'resize mode {mode!r}; use one of {RESIZE_MODES}')


def resize_depth(depths, factor, mode='area'):
  """Means [N, H/f, W/f] of the valid (> 0) depths [N, H, W] among the pixels `mode` averages."""
  valid = (depths > 0).astype(np.float64)
  total = resize(np.where(depths > 0, depths, 0.0).astype(np.float64), factor, mode)
  count = resize(valid, factor, mode)
  with np.errstate(invalid='ignore', divide='ignore'):
    return np.where(count > 0, total / np.maximum(count, 1e-12), 0.0)


def read_mask(path, threshold=255):
  """The binarized object mask [H, W] bool of a mask image (see the module doc)."""
  if not os.path.isfile(path):
    scans = ', '.join(map(str, MASK_SUBFOLDER_SCANS))
    raise DatasetError(f'{path}: mask missing; pass the mask folder (idrmasks/, or the '
                       f'release\'s Rectified/mask/) as mask_dir (scans {scans} keep theirs in '
                       'scanN/mask/) or leave mask_dir unset')
  try:
    raw = iio.imread(path, plugin='pillow')
  except Exception as e:  # imageio raises many types for corrupt files.
    raise DatasetError(f'{path}: cannot read mask ({errors.one_line(e)}); restore it') from e
  if raw.dtype not in (np.uint8, np.uint16) or raw.ndim not in (2, 3):
    raise DatasetError(f'{path}: mask of dtype {raw.dtype} and shape {raw.shape}; '
                       'expected an 8- or 16-bit grey or colour PNG')
  values = raw.astype(np.float64) / np.iinfo(raw.dtype).max
  if values.ndim == 3:
    channels = values.shape[-1]
    values = values[..., :channels - 1] if channels in (2, 4) else values
    values = values.min(axis=-1)
  return values >= threshold / 255.0 - 1e-9


def excluded_ids(splits_file=views_lib.SPLITS_FILE, num_views=NUM_VIEWS):
  """The view ids in neither the train nor the test list of configs/splits.json ("dtu")."""
  splits = views_lib.load_splits(splits_file)['dtu']
  used = set(splits['train_ids']) | set(splits['test_ids'])
  return [i for i in range(num_views) if i not in used]


def split_ids(split, num_train_views=None, train_ids=None, test_ids=None,
              splits_file=views_lib.SPLITS_FILE):
  """View ids (from 0) of `split`: the first n train ids or the test ids (arguments override the
  "dtu" entry of configs/splits.json; num_train_views None keeps all listed train ids)."""
  if split == 'train':
    if train_ids is None:
      return views_lib.first_ids(views_lib.load_splits(splits_file)['dtu']['train_ids'],
                                 num_train_views, splits_file)
    return views_lib.first_ids(train_ids, num_train_views, 'the train_ids argument')
  if test_ids is None:
    return [int(i) for i in views_lib.load_splits(splits_file)['dtu']['test_ids']]
  return [int(i) for i in test_ids]


def _read_images(scan_dir, ids, light, factor, mode):
  """Downsampled images [n, H/f, W/f, 3] float32 and the full-resolution size (H, W)."""
  images, first = [], None
  for view_id in ids:
    path = os.path.join(scan_dir, image_file(view_id, light))
    if not os.path.isfile(path):
      raise DatasetError(f'{path}: image missing; restore it from the DTU Rectified set '
                         'or choose other view ids or light')
    image = image_io.read_image(path)[..., :3]
    if first is None:
      first = (path, image.shape)
      image_io.check_factor(factor, image.shape, path)
    elif image.shape != first[1]:
      raise DatasetError(f'{path}: image is {image.shape} but {first[0]} is {first[1]}; '
                         'all views of a scan must have one size')
    images.append(resize(image[None], factor, mode)[0])
  return np.stack(images).astype(np.float32), first[1][:2]


def _read_depths(scan_dir, ids, shape, factor, mode):
  """Downsampled z-depths [n, H/f, W/f] float64 (files' units), or None when there are none."""
  depths = image_io.read_depths([os.path.join(scan_dir, depth_file(i)) for i in ids], shape)
  return None if depths is None else resize_depth(depths, factor, mode)


def _read_masks(mask_dir, scan, ids, shape, factor, mode, threshold):
  """Downsampled object masks [n, H/f, W/f] bool (1 only where the whole averaged area is)."""
  masks = []
  for view_id in ids:
    path = mask_path(mask_dir, scan, view_id)
    mask = read_mask(path, threshold)
    if mask.shape != tuple(shape):
      raise DatasetError(f'{path}: mask is {mask.shape} but the images are '
                         f'{tuple(shape)}; use the masks of this scan')
    masks.append(resize(mask[None].astype(np.float64), factor, mode)[0] == 1.0)
  return np.stack(masks)


def _ray_depths(z_depths, c2w, intrinsics, h, w, scale):
  """Ray parameters t [n, h, w] along the near_origin rays of z-depths [n, h, w] (files' units)."""
  out = np.zeros(z_depths.shape, dtype=np.float32)
  for k, z in enumerate(z_depths):
    origins, directions = camera.world_rays_k(c2w[k], intrinsics[k], h, w)
    _, start = camera.shift_origins(origins, directions, 0.0)
    out[k] = np.where(z > 0, scale * z - start, 0.0)
  return out


def _check_args(split, light, resize_mode, factor, data_dir, scan_dir):
  """Raises DatasetError for unknown options or a missing scan folder."""
  if not isinstance(factor, (int, np.integer)) or factor < 1:
    raise DatasetError(f'{data_dir}: factor {factor!r} must be a positive integer')
  if split not in SPLITS:
    raise DatasetError(f'{data_dir}: unknown DTU split {split!r}; use one of {SPLITS}')
  if str(light) not in LIGHTS:
    raise DatasetError(f'{data_dir}: unknown DTU light {light!r}; use one of {LIGHTS}')
  if resize_mode not in RESIZE_MODES:
    raise DatasetError(f'{data_dir}: unknown resize_mode {resize_mode!r}; use one of '
                       f'{RESIZE_MODES}')
  if not os.path.isdir(scan_dir):
    raise DatasetError(f'{scan_dir}: scan folder missing; pass as data_dir the folder '
                       'that holds the scanN/ folders (DTU\'s Rectified/, or the release\'s '
                       'Rectified/images/; python -m internal.data.synthetic --format dtu --out DIR '
                       'writes DIR/Rectified)')


def load_dtu(data_dir, split, scan, factor=4, num_train_views=None, train_ids=None,
             test_ids=None, light='3', resize_mode='area', mask_dir=None, mask_threshold=255,
             near=NEAR, far=FAR, num_scan_views=NUM_VIEWS, splits_file=views_lib.SPLITS_FILE):
  """Loads one split of a DTU scan (see the module doc for the layout and conventions).

  Args:
    data_dir: the folder with scanN/ (Rectified/, or the release's Rectified/images/; see
      `dtu_layout.find_layout`); cameras come from ../Calibration/cal18.
    split: 'train' or 'test'.
    scan: scan number (8 or 'scan8').
    factor: integer downsampling factor (4 -> 300x400 from 1200x1600).
    num_train_views: train split: the first n train ids (None: all listed).
    train_ids, test_ids: view ids (from 0) overriding configs/splits.json ("dtu").
    light: '0'..'6' or 'max' (the brightest).
    resize_mode: 'area' or 'released' (see the module doc).
    mask_dir: the mask folder (idrmasks/ or Rectified/mask/): fills `Views.masks` of the loaded
      views; None for no masks.
    mask_threshold: 8-bit level at and above which a mask pixel is object.
    near, far: ray bounds from the plane z = 0 (near_origin).
    num_scan_views: camera files pos_001.. that set the re-centring (DTU: 49).
    splits_file: the JSON file with the view selections.

  Returns:
    `Views` with ray_kind 'near_origin', per-view `intrinsics`, `transform`, `masks` and
    `rig_c2w` (all num_scan_views cameras).
  """
  scan = scan_number(scan)
  scan_dir = os.path.join(data_dir, f'scan{scan}')
  _check_args(split, light, resize_mode, factor, data_dir, scan_dir)
  light = str(light)
  ids = split_ids(split, num_train_views, train_ids, test_ids, splits_file)
  views_lib.check_ids(ids, num_scan_views, scan_dir, split)
  all_k, all_c2w = read_cameras(data_dir, num_scan_views)
  transform = normalization(all_c2w)
  c2w = poses_lib.transform_poses(transform, all_c2w[ids])
  intrinsics = np.diag([1.0 / factor, 1.0 / factor, 1.0]) @ all_k[ids]
  images, full_shape = _read_images(scan_dir, ids, light, factor, resize_mode)
  h, w = images.shape[1:3]
  depths = _read_depths(scan_dir, ids, full_shape, factor, resize_mode)
  if depths is not None:
    depths = _ray_depths(depths, c2w, intrinsics, h, w, np.cbrt(np.linalg.det(transform[:3, :3])))
  masks = None if mask_dir is None else _read_masks(mask_dir, scan, ids, full_shape, factor,
                                                    resize_mode, mask_threshold)
  return views_lib.Views(
      images=images, c2w=c2w.astype(np.float32),
      focal=float(np.mean(intrinsics[:, [0, 1], [0, 1]])), h=h, w=w, near=float(near),
      far=float(far), alphas=None, depths=depths,
      names=tuple(f'scan{scan}/{image_file(i, light)}' for i in ids),
      ids=np.asarray(ids), masks=masks, intrinsics=intrinsics.astype(np.float32),
      ray_kind='near_origin', transform=transform,
      rig_c2w=poses_lib.transform_poses(transform, all_c2w).astype(np.float32))
