"""Writers that store rendered procedural scenes in the layouts the dataset loaders read.

Each writer has the signature `writer(scene, out_dir, res, seed=0, **view_counts) -> [SplitSummary]`
and is registered in `WRITERS` under its format name (DTU- and LLFF-layout writers can be added the
same way).

Blender layout (what `internal.datasets.load_blender` reads):
  transforms_{train,val,test}.json   camera_angle_x and frames [{file_path, transform_matrix}],
                                     4x4 camera-to-world matrices in OpenGL camera axes
  {split}/r_{i}.png                  8-bit RGBA (alpha 0 on the background); RGB for scenes without
                                     a transparent background
  {split}/r_{i}_depth.npy            float32 [res, res] z-depth, 0 where the background is seen
  synthetic.json                     how the scene was made (scene, resolution, seed, conventions)
"""
import dataclasses
import json
import os

import imageio.v3 as iio
import numpy as np

from internal import camera
from internal.synthetic import raycast
from internal.synthetic import scenes

DEPTH_CONVENTION = 'float32 z-depth along the optical axis; 0 where the ray hits the background'


@dataclasses.dataclass(frozen=True)
class SplitSummary:
  """One written split: its name, number of views and transforms file."""
  split: str
  num_views: int
  path: str

  def __str__(self):
    return f'{self.split}: {self.num_views} views -> {self.path}'


def _to_uint8(x):
  """[...] floats in [0, 1] -> uint8 (rounded)."""
  return np.round(np.clip(x, 0.0, 1.0) * 255.0).astype(np.uint8)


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
  iio.imwrite(os.path.join(out_dir, file_path + '.png'), _to_uint8(rgb))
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
  if not isinstance(scene.rig, scenes.HemisphereRig):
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


def _write_metadata(scene, out_dir, res, seed, fmt):
  """Writes synthetic.json: how the scene was generated and the stored conventions."""
  meta = {'scene': scene.name, 'format': fmt, 'resolution': res, 'seed': seed,
          'near': scene.rig.near, 'far': scene.rig.far, 'depth': DEPTH_CONVENTION,
          'effects': dataclasses.asdict(scene.effects)}
  with open(os.path.join(out_dir, 'synthetic.json'), 'w') as f:
    json.dump(meta, f, indent=2)


# format name -> writer.
WRITERS = {'blender': write_blender}


def write_scene(scene, out_dir, res, fmt='blender', **kwargs):
  """Writes `scene` with the writer registered for `fmt`; returns its split summaries."""
  if fmt not in WRITERS:
    raise ValueError(f'unknown format {fmt!r}; known formats: {", ".join(sorted(WRITERS))}')
  return WRITERS[fmt](scene, out_dir, res, **kwargs)
