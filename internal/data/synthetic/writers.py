"""Writers that store rendered procedural scenes in the layouts the dataset loaders read.

Each writer has the signature `writer(scene, out_dir, res, seed=0, **options) -> [SplitSummary]`
and is registered in `WRITERS` under its format name ('blender', 'dtu', 'llff'); `res` is the image
width (and height for Blender; DTU and LLFF default to a 3:4 height like the real sets).

Blender layout (what `internal.data.blender.load_blender` reads):
  transforms_{train,val,test}.json   camera_angle_x and frames [{file_path, transform_matrix}],
                                     4x4 camera-to-world matrices in OpenGL camera axes
  {split}/r_{i}.png                  8-bit RGBA (alpha 0 on the background); RGB for scenes without
                                     a transparent background
  {split}/r_{i}_depth.npy            float32 [res, res] z-depth, 0 where the background is seen
  synthetic.json                     how the scene was made (scene, resolution, seed, conventions)

DTU layout (what `internal.data.dtu.load_dtu` reads with data_dir = OUT/Rectified; `write_dtu`),
RegNeRF's tree; with layout='release' the released FreeNeRF configs' (`dtu_layout.LAYOUTS`): the
scans in Rectified/images/, the cameras in Rectified/Calibration/cal18/, the masks in
Rectified/mask/:
  Rectified/scan{N}/rect_{i:03d}_3_r5000.png   8-bit RGB, i = view id + 1 (`_r7000` from i = 50)
  Rectified/scan{N}/rect_{i:03d}_depth.npy     float32 z-depth, 0 where the background is seen
  Calibration/cal18/pos_{i:03d}.txt            P = K [R | t] as 3 rows of 4 numbers (OpenCV axes,
                                               K in continuous pixel coordinates, see camera.py)
  idrmasks/scan{N}/{id:03d}.png                8-bit RGB object masks (255 = object, not the
                                               table), id from 0; in scan{N}/mask/ for scans 40,
                                               55, 63, 110, 114
  synthetic.json
  Cameras sit on a serpentine elevation x azimuth grid over the scene's HemisphereRig patch (49 =
  7 x 7 for DTU); the writer checks that every hit lies in the loader's near..far after its
  re-centring and scaling.

LLFF layout (what `internal.data.llff.load_llff` reads; `write_llff`):
  poses_bounds.npy                   float64 [N, 17]: per view the 3x5 matrix [down, right, back,
                                     position, (h, w, focal)] (row-major) and (near, far), the
                                     true z-depth range of the view's hits
  images/image{k:03d}.png            8-bit RGB at full resolution, plus image{k:03d}_depth.npy
  images_{f}/image{k:03d}.png        block-mean downsampled by f, depth as the mean of the valid
                                     depths of each block
  synthetic.json
"""
import dataclasses
import json
import os

import imageio.v3 as iio
import numpy as np

from internal.data import dtu
from internal.data import dtu_layout
from internal.data import image_io
from internal.data.synthetic import raycast
from internal.data.synthetic import rigs
from internal.geometry import camera
from internal.geometry import poses as poses_lib

DEPTH_CONVENTION = 'float32 z-depth along the optical axis; 0 where the ray hits the background'


@dataclasses.dataclass(frozen=True)
class SplitSummary:
  """One written split: its name, number of views and transforms file."""
  split: str
  num_views: int
  path: str

  def __str__(self):
    return f'{self.split}: {self.num_views} views -> {self.path}'


def _check_bounds(result, rig, name):
  """Raises ValueError if a hit lies outside the rig's [near, far] (would break the protocol)."""
  hits = result.depth[result.depth > 0]
  if hits.size and (hits.min() < rig.near or hits.max() > rig.far):
    raise ValueError(f'{name}: depth range [{hits.min():.3f}, {hits.max():.3f}] leaves the rig '
                     f'bounds [{rig.near}, {rig.far}]; move the content or widen near/far')


def _write_frame(scene, c2w, res, focal, out_dir, file_path):
  """Renders one view and writes its image and depth; `file_path` has no extension."""
  result = raycast.render_view(scene, c2w, res, res, focal)
  _check_bounds(result, scene.rig, os.path.join(out_dir, file_path))
  rgb = result.rgb if result.alpha is None else np.concatenate(
      [result.rgb, result.alpha[..., None]], axis=-1)
  iio.imwrite(os.path.join(out_dir, file_path + '.png'), image_io.to_uint8(rgb))
  np.save(os.path.join(out_dir, file_path + '_depth.npy'), result.depth.astype(np.float32))


def _split_poses(rig, split, num, seed):
  """[num, 4, 4] poses: random on the rig for train/val (own seed each), the path for test."""
  if split == 'test':
    return rig.path_poses(num)
  return rig.random_poses(num, seed=[seed, 0 if split == 'train' else 1])


def write_blender(scene, out_dir, res, seed=0, num_train=100, num_val=4, num_test=25):
  """Writes `scene` at res x res in the Blender layout (see the module docstring).

  The default of 100 train views covers the few-shot ids (up to 93). Returns one `SplitSummary`
  per split.
  """
  if not isinstance(scene.rig, rigs.HemisphereRig):
    raise ValueError(f'scene {scene.name!r} has a {type(scene.rig).__name__}; the Blender layout '
                     'needs a HemisphereRig')
  focal = camera.focal_from_fov(scene.rig.camera_angle_x, res)
  summaries = []
  for split, num in (('train', num_train), ('val', num_val), ('test', num_test)):
    os.makedirs(os.path.join(out_dir, split), exist_ok=True)
    frames = []
    for i, c2w in enumerate(_split_poses(scene.rig, split, num, seed)):
      file_path = f'./{split}/r_{i}'
      _write_frame(scene, c2w, res, focal, out_dir, file_path)
      frames.append({'file_path': file_path, 'transform_matrix': c2w.tolist()})
    path = os.path.join(out_dir, f'transforms_{split}.json')
    with open(path, 'w') as f:
      json.dump({'camera_angle_x': scene.rig.camera_angle_x, 'frames': frames}, f, indent=2)
    summaries.append(SplitSummary(split, num, path))
  _write_metadata(scene, out_dir, res, seed, 'blender')
  return summaries


def _write_metadata(scene, out_dir, res, seed, fmt, **extra):
  """Writes synthetic.json: how the scene was generated and the stored conventions."""
  meta = {'scene': scene.name, 'format': fmt, 'resolution': res, 'seed': seed,
          'near': scene.rig.near, 'far': scene.rig.far, 'depth': DEPTH_CONVENTION,
          'effects': dataclasses.asdict(scene.effects), **extra}
  with open(os.path.join(out_dir, 'synthetic.json'), 'w') as f:
    json.dump(meta, f, indent=2)


def _check_rig(scene, rig_type, fmt):
  if not isinstance(scene.rig, rig_type):
    raise ValueError(f'scene {scene.name!r} has a {type(scene.rig).__name__}; the {fmt} layout '
                     f'needs a {rig_type.__name__}')


def _image_size(res, height, factors):
  """(h, w): w = res, h = height or 3/4 of res; ValueError unless every factor divides both."""
  h = res * 3 // 4 if height is None else height
  for factor in factors:
    if h % factor or res % factor:
      raise ValueError(f'image size {h}x{res} is not divisible by {factor}; pick a res (and '
                       'height) divisible by every downsampling factor')
  return h, res


# DTU.

# Principal point as a fraction of the image size: off centre, like DTU's (about 0.514, 0.516).
DTU_PRINCIPAL_POINT = (0.515, 0.515)


def dtu_intrinsics(scene, h, w):
  """K [3, 3] of the synthetic DTU cameras (square pixels, off-centre principal point)."""
  focal = camera.focal_from_fov(scene.rig.camera_angle_x, w)
  cx, cy = DTU_PRINCIPAL_POINT
  return np.array([[focal, 0.0, cx * w], [0.0, focal, cy * h], [0.0, 0.0, 1.0]])


def dtu_poses(rig, num_views):
  """[num_views, 4, 4] poses: the first num_views of a near-square serpentine grid over the rig."""
  rows = int(np.ceil(np.sqrt(num_views)))
  return rig.grid_poses(rows, int(np.ceil(num_views / rows)))[:num_views]


def _check_dtu_depths(result, c2w, intrinsics, h, w, transform, name):
  """Raises ValueError if a hit leaves dtu.NEAR..dtu.FAR along the loader's near_origin rays."""
  hit = result.depth > 0
  if not hit.any():
    return
  origins, directions = camera.world_rays_k(poses_lib.transform_poses(transform, c2w[None])[0],
                                            intrinsics, h, w)
  _, start = camera.shift_origins(origins, directions, 0.0)
  t = (np.cbrt(np.linalg.det(transform[:3, :3])) * result.depth - start)[hit]
  if t.min() < dtu.NEAR or t.max() > dtu.FAR:
    raise ValueError(f'{name}: depth range [{t.min():.3f}, {t.max():.3f}] after the DTU loader\'s '
                     f'normalization leaves [{dtu.NEAR}, {dtu.FAR}]; move the content or cameras')


def _write_dtu_view(scene, c2w, intrinsics, h, w, transform, paths):
  """Renders one DTU view; writes image, depth, mask and projection matrix to `paths` (4 files)."""
  origins, directions = camera.world_rays_k(c2w, intrinsics, h, w)
  result = raycast.render(scene, origins, directions)
  _check_dtu_depths(result, c2w, intrinsics, h, w, transform, paths[0])
  image_path, depth_path, mask_path, calibration_path = paths
  iio.imwrite(image_path, image_io.to_uint8(result.rgb))
  np.save(depth_path, result.depth.astype(np.float32))
  mask = np.where(result.object_mask, 255, 0).astype(np.uint8)
  iio.imwrite(mask_path, np.repeat(mask[..., None], 3, axis=-1))
  np.savetxt(calibration_path, poses_lib.projection_matrix(intrinsics, c2w), fmt='%.17g')


def write_dtu(scene, out_dir, res, seed=0, scan=8, num_views=dtu.NUM_VIEWS, height=None,
              layout='regnerf'):
  """Writes `scene` (a HemisphereRig scene such as 'table') in the DTU layout (module docstring)
  of `layout`, a key of dtu_layout.LAYOUTS ('regnerf' or 'release').

  Images are res wide and `height` (default 3/4 of res) high, both divisible by 4. The poses are
  deterministic (`seed` is only recorded). Returns one `SplitSummary` for the scan.
  """
  _check_rig(scene, rigs.HemisphereRig, 'DTU')
  if layout not in dtu_layout.LAYOUTS:
    raise ValueError(f'DTU layout {layout!r}; use one of {", ".join(dtu_layout.LAYOUTS)}')
  h, w = _image_size(res, height, (4,))
  tree = dtu_layout.layout_at(out_dir, layout)
  scan_dir = os.path.join(tree.data_dir, f'scan{scan}')
  mask_dir = os.path.dirname(dtu.mask_path(tree.mask_dir, scan, 0))
  for folder in (scan_dir, tree.calibration_dir, mask_dir):
    os.makedirs(folder, exist_ok=True)
  intrinsics, poses = dtu_intrinsics(scene, h, w), dtu_poses(scene.rig, num_views)
  transform = dtu.normalization(poses)
  for view_id, c2w in enumerate(poses):
    paths = (os.path.join(scan_dir, dtu.image_file(view_id)),
             os.path.join(scan_dir, dtu.depth_file(view_id)),
             dtu.mask_path(tree.mask_dir, scan, view_id),
             dtu.calibration_path(tree.data_dir, view_id))
    _write_dtu_view(scene, c2w, intrinsics, h, w, transform, paths)
  _write_metadata(scene, out_dir, res, seed, 'dtu', height=h, scan=scan, layout=layout,
                  data_dir=dtu_layout.LAYOUTS[layout].scans,
                  mask_dir=dtu_layout.LAYOUTS[layout].masks)
  return [SplitSummary(f'scan{scan}', num_views, scan_dir)]


# LLFF.


def llff_matrix(c2w, h, w, focal):
  """LLFF's 3x5 [down, right, back, position, (h, w, focal)] of an OpenGL camera-to-world."""
  c2w = np.asarray(c2w, dtype=np.float64)
  columns = [-c2w[:3, 1], c2w[:3, 0], c2w[:3, 2], c2w[:3, 3], np.array([h, w, focal], float)]
  return np.stack(columns, axis=1)


def _write_llff_folder(folder, rgb, depths, factor):
  """Writes images [N, H, W, 3] and z-depths [N, H, W] downsampled by `factor` into `folder`."""
  os.makedirs(folder, exist_ok=True)
  rgb, depths = image_io.downsample(rgb, factor), image_io.downsample_depth(depths, factor)
  for k in range(len(rgb)):
    iio.imwrite(os.path.join(folder, f'image{k:03d}.png'), image_io.to_uint8(rgb[k]))
    np.save(os.path.join(folder, f'image{k:03d}_depth.npy'), depths[k].astype(np.float32))


def write_llff(scene, out_dir, res, seed=0, num_views=24, factors=(8,), height=None):
  """Writes `scene` (a ForwardRig scene such as 'forward') in the LLFF layout (module docstring).

  Full-resolution images are res wide and `height` (default 3/4 of res) high; `images_{f}/` is
  written for every factor f (each must divide both sides). Camera offsets are random (seeded).
  Returns one `SplitSummary` per image folder.
  """
  _check_rig(scene, rigs.ForwardRig, 'LLFF')
  factors = tuple(int(f) for f in factors if int(f) != 1)
  h, w = _image_size(res, height, factors)
  focal = camera.focal_from_fov(scene.rig.camera_angle_x, w)
  poses = scene.rig.random_poses(num_views, seed=[seed, 0])
  rgb, depths, rows = [], [], []
  for k, c2w in enumerate(poses):
    result = raycast.render_view(scene, c2w, h, w, focal)
    _check_bounds(result, scene.rig, os.path.join(out_dir, 'images', f'image{k:03d}.png'))
    hit = result.depth > 0
    if not hit.any():
      raise ValueError(f'scene {scene.name!r}: view {k} sees no surface; LLFF needs depth bounds')
    bounds = [result.depth[hit].min(), result.depth[hit].max()]
    rows.append(np.concatenate([llff_matrix(c2w, h, w, focal).ravel(), bounds]))
    rgb.append(result.rgb)
    depths.append(result.depth)
  os.makedirs(out_dir, exist_ok=True)
  np.save(os.path.join(out_dir, 'poses_bounds.npy'), np.stack(rows))
  summaries = []
  for factor in (1,) + factors:
    folder = os.path.join(out_dir, 'images' if factor == 1 else f'images_{factor}')
    _write_llff_folder(folder, np.stack(rgb), np.stack(depths), factor)
    summaries.append(SplitSummary(os.path.basename(folder), num_views, folder))
  _write_metadata(scene, out_dir, res, seed, 'llff', height=h, factors=list(factors))
  return summaries


# format name -> writer.
WRITERS = {'blender': write_blender, 'dtu': write_dtu, 'llff': write_llff}


def write_scene(scene, out_dir, res, fmt='blender', **kwargs):
  """Writes `scene` with the writer registered for `fmt`; returns its split summaries."""
  if fmt not in WRITERS:
    raise ValueError(f'unknown format {fmt!r}; known formats: {", ".join(sorted(WRITERS))}')
  return WRITERS[fmt](scene, out_dir, res, **kwargs)
