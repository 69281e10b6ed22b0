"""Tests of internal/data/colmap.py, internal/data/colmap_llff.py and scripts/colmap_to_llff.py on a
generated LLFF scene written as a COLMAP model from its true cameras and surface points.

Bounds tolerance: image k's points are its hit pixels, so their depths z_(1) <= ... <= z_(n) are
the values of its depth map, whose min and max are the generator's own near and far. numpy's
linear 0.1 percentile sits at the fractional rank r = 0.001 (n - 1), between z_(floor(r)+1) and
z_(floor(r)+2); so |near - true near| <= z_(floor(r)+2) - z_(1), and likewise for far with the
largest depths. The test computes that bound from the depth maps, not from the converter.
"""
import os
import shutil

import numpy as np
import pytest

from internal.data import colmap
from internal.data import colmap_llff
from internal.data import llff
from internal.data.synthetic import scenes
from internal.data.synthetic import writers
from scripts import colmap_to_llff
from tests.helpers import colmap_writer


@pytest.fixture(scope='module')
def scene(tmp_path_factory):
  """A generated LLFF scene and its COLMAP model in text (sparse/0) and binary (sparse/1)."""
  root = str(tmp_path_factory.mktemp('llff'))
  writers.write_scene(scenes.get_scene('forward'), root, 64, fmt='llff', num_views=10,
                      factors=(8,))
  cameras, images, points, depths = colmap_writer.model_from_llff_scene(root)
  colmap_writer.write_text(os.path.join(root, 'sparse', '0'), cameras, images, points)
  binary_cameras = {1: colmap.Camera(1, 'SIMPLE_PINHOLE', cameras[1].width, cameras[1].height,
                                     np.delete(cameras[1].params, 1))}
  colmap_writer.write_binary(os.path.join(root, 'sparse', '1'), binary_cameras, images, points)
  return root, depths


def _percentile_tolerance(z):
  z = np.sort(z)
  k = int(np.floor(0.001 * (len(z) - 1)))
  return z[k + 1] - z[0], z[-1] - z[-(k + 2)]


@pytest.mark.parametrize('model_dir', ['0', '1'], ids=['text', 'binary'])
@pytest.mark.slow
def test_converted_poses_and_bounds_match_the_generator(scene, model_dir):
  root, depths = scene
  model = colmap.read_model(os.path.join(root, 'sparse', model_dir))
  conversion = colmap_llff.convert(model)
  truth = np.load(os.path.join(root, 'poses_bounds.npy'))
  assert conversion.names == tuple(f'image{k:03d}.png' for k in range(len(truth)))
  np.testing.assert_allclose(conversion.poses_bounds[:, :15], truth[:, :15], atol=1e-9)
  for k, z in enumerate(depths):
    near_tol, far_tol = _percentile_tolerance(z)
    near, far = conversion.poses_bounds[k, 15:]
    assert truth[k, 15] - 1e-6 <= near <= truth[k, 15] + near_tol + 1e-6, k
    assert truth[k, 16] - far_tol - 1e-6 <= far <= truth[k, 16] + 1e-6, k
    assert conversion.num_depths[k] == len(z)
    assert near_tol < 0.05 * (truth[k, 16] - truth[k, 15])  # the tolerance is tight here
  assert conversion.warnings == []


@pytest.mark.slow
def test_text_and_binary_models_read_the_same(scene):
  root, _ = scene
  text = colmap.read_model(os.path.join(root, 'sparse', '0'))
  binary = colmap.read_model(os.path.join(root, 'sparse', '1'))
  assert list(text.images) == list(binary.images)
  for image_id, a in text.images.items():
    b = binary.images[image_id]
    assert (a.name, a.camera_id) == (b.name, b.camera_id)
    np.testing.assert_array_equal(a.qvec, b.qvec)
    np.testing.assert_array_equal(a.point3d_ids, b.point3d_ids)
    np.testing.assert_array_equal(a.xys, b.xys)
  for field in ('ids', 'xyz', 'rgb', 'track_starts', 'track_image_ids', 'track_point2d_idxs'):
    np.testing.assert_array_equal(getattr(text.points, field), getattr(binary.points, field))
  assert text.cameras[1].model == 'PINHOLE' and binary.cameras[1].model == 'SIMPLE_PINHOLE'


def test_quaternion_round_trip():
  rng = np.random.default_rng(0)
  for _ in range(20):
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.linalg.det(q))
    np.testing.assert_allclose(colmap.qvec_to_rotation(colmap.rotation_to_qvec(q)), q,
                               atol=1e-12)


@pytest.mark.slow
def test_truncated_binary_and_missing_parts_are_one_line_errors(scene, tmp_path):
  root, _ = scene
  broken = str(tmp_path / 'broken')
  shutil.copytree(os.path.join(root, 'sparse', '1'), broken)
  path = os.path.join(broken, 'points3D.bin')
  with open(path, 'rb') as f:
    data = f.read()
  with open(path, 'wb') as f:
    f.write(data[:len(data) // 2])
  with pytest.raises(colmap.ColmapError, match='points3D.bin: ends after .* truncated'):
    colmap.read_model(broken)
  os.remove(path)
  with pytest.raises(colmap.ColmapError, match='found: cameras.bin, images.bin'):
    colmap.read_model(broken)


def test_bad_text_line_names_file_and_line(tmp_path):
  folder = tmp_path / 'm'
  folder.mkdir()
  (folder / 'cameras.txt').write_text('# c\n1 PINHOLE 64 48 50 50 32\n')
  (folder / 'images.txt').write_text('')
  (folder / 'points3D.txt').write_text('')
  with pytest.raises(colmap.ColmapError, match=r'cameras.txt:2: 3 values where 4 belong'):
    colmap.read_model(str(folder))


def test_image_without_points_and_distortion(scene, tmp_path):
  root, _ = scene
  cameras, images, points, _ = colmap_writer.model_from_llff_scene(root, stride=4)
  radial = {1: colmap.Camera(1, 'SIMPLE_RADIAL', cameras[1].width, cameras[1].height,
                             np.array([cameras[1].params[0], 40.0, 24.0, 0.01]))}
  folder = str(tmp_path / 'radial')
  colmap_writer.write_text(folder, radial, images, points)
  conversion = colmap_llff.convert(colmap.read_model(folder))
  assert len(conversion.warnings) == 2 and 'distortion [0.01]' in conversion.warnings[0]
  assert 'principal point (40, 24) is off the image centre (32, 24)' in conversion.warnings[1]
  # Drop every track element of one image: it then has no bounds.
  lonely = next(iter(images))
  keep = points.track_image_ids != lonely
  pruned = colmap.Points(points.ids[keep], points.xyz[keep], points.rgb[keep],
                         points.errors[keep], np.arange(keep.sum() + 1),
                         points.track_image_ids[keep], points.track_point2d_idxs[keep])
  folder = str(tmp_path / 'lonely')
  colmap_writer.write_text(folder, cameras, images, pruned)
  with pytest.raises(colmap.ColmapError, match=f'no 3D point is seen by image {lonely}'):
    colmap_llff.convert(colmap.read_model(folder))


@pytest.mark.slow
def test_script_writes_a_file_the_llff_loader_reads(scene, tmp_path, capsys):
  root, _ = scene
  out = str(tmp_path / 'mine')
  shutil.copytree(os.path.join(root, 'images'), os.path.join(out, 'images'))
  shutil.copytree(os.path.join(root, 'images_8'), os.path.join(out, 'images_8'))
  colmap_to_llff.main(['--colmap_dir', os.path.join(root, 'sparse', '1'), '--out', out])
  printed = capsys.readouterr().out
  assert 'wrote' in printed and '10 rows' in printed and 'warning' not in printed
  views = llff.load_llff(out, 'train', factor=8, num_train_views=3)
  reference = llff.load_llff(root, 'train', factor=8, num_train_views=3)
  np.testing.assert_allclose(views.c2w[:, :3, :3], reference.c2w[:, :3, :3], atol=1e-5)
  # The loader scales positions by 1 / (0.75 * the smallest near bound), which is the percentile
  # here and the true minimum there; undo both scales before comparing.
  ours = np.load(os.path.join(out, 'poses_bounds.npy'))[:, 15].min()
  true = np.load(os.path.join(root, 'poses_bounds.npy'))[:, 15].min()
  np.testing.assert_allclose(views.c2w[:, :3, 3] * ours, reference.c2w[:, :3, 3] * true,
                             atol=1e-5)
  with pytest.raises(SystemExit, match='exists; pass --overwrite'):
    colmap_to_llff.main(['--colmap_dir', os.path.join(root, 'sparse', '1'), '--out', out])
  os.remove(os.path.join(out, 'images', 'image003.png'))
  colmap_to_llff.main(['--colmap_dir', os.path.join(root, 'sparse', '0'), '--out', out,
                       '--overwrite'])
  assert 'lacks 1 registered image(s) (image003.png)' in capsys.readouterr().out
