"""Tests of internal/data/synthetic: analytic primitives, the ray caster, effect flags and writers."""
import dataclasses
import json
import os

import imageio.v3 as iio
import numpy as np
import pytest

from internal.data.synthetic import __main__ as cli
from internal.data.synthetic import raycast
from internal.data.synthetic import rigs
from internal.data.synthetic import scenes
from internal.data.synthetic import writers
from internal.geometry import camera
from internal.geometry import poses as poses_lib


def _rays(origin, direction):
  return np.array([origin], dtype=np.float64), np.array([direction], dtype=np.float64)


def _front_camera(distance=4.0):
  """A hand-built camera at (0, 0, distance) looking down -z: image right = +x, image up = +y."""
  c2w = np.eye(4)
  c2w[2, 3] = distance
  return c2w


def _scene(objects, **effects):
  return scenes.Scene('test', tuple(objects), scenes.Effects(**effects), rigs.HemisphereRig())


# Analytic primitives.


def test_sphere_hits_in_units_of_the_direction():
  sphere = scenes.Sphere((0.0, 0.0, 0.0), 1.0)
  assert sphere.intersect(*_rays((0, 0, 5), (0, 0, -1)))[0] == pytest.approx(4.0)
  assert sphere.intersect(*_rays((0, 0, 5), (0, 0, -2)))[0] == pytest.approx(2.0)
  assert sphere.intersect(*_rays((0, 0, 0), (1, 0, 0)))[0] == pytest.approx(1.0)  # from inside
  assert np.isinf(sphere.intersect(*_rays((0, 2, 5), (0, 0, -1)))[0])
  assert np.isinf(sphere.intersect(*_rays((0, 0, 5), (0, 0, 1)))[0])  # behind the origin


def test_box_hits_and_misses():
  box = scenes.Box((0.0, 0.0, 0.0), (1.0, 0.5, 0.25))
  assert box.intersect(*_rays((0, 0, 5), (0, 0, -1)))[0] == pytest.approx(4.75)
  assert box.intersect(*_rays((3, 0.2, 0), (-1, 0, 0)))[0] == pytest.approx(2.0)
  assert np.isinf(box.intersect(*_rays((0, 0.6, 5), (0, 0, -1)))[0])  # parallel, outside a slab
  normal = box.normal_at(np.array([[0.3, 0.1, 0.25]]))
  np.testing.assert_array_equal(normal, [[0, 0, 1]])


def test_finite_and_infinite_planes():
  infinite = scenes.Plane((0.0, 0.0, -1.0), (0.0, 0.0, 1.0))
  finite = scenes.Plane((0.0, 0.0, -1.0), (0.0, 0.0, 1.0), (1.0, 1.0))
  o, d = _rays((5, 0, 1), (0, 0, -1))
  assert infinite.intersect(o, d)[0] == pytest.approx(2.0)
  assert np.isinf(finite.intersect(o, d)[0])
  assert finite.intersect(*_rays((0.5, -0.5, 1), (0, 0, -1)))[0] == pytest.approx(2.0)
  assert np.isinf(infinite.intersect(*_rays((0, 0, 1), (1, 0, 0)))[0])  # parallel
  assert finite.distance(np.array([[2.0, 0.0, -1.0]]))[0] == pytest.approx(1.0)


def test_checker_texture_alternates_between_cells():
  material = scenes.Material((1, 0, 0), (0, 0, 1), 'checker', frequency=2.0)
  # Cell centres along x: cells are 0.5 wide, shifted by a quarter cell.
  x = (np.arange(6) + 0.5 - 0.25) / 2.0
  albedo = scenes.texture(material, np.stack([x, np.zeros(6), np.zeros(6)], -1))
  np.testing.assert_array_equal(albedo[::2], [[1, 0, 0]] * 3)
  np.testing.assert_array_equal(albedo[1::2], [[0, 0, 1]] * 3)


# The ray caster.


def test_depth_is_z_depth_not_distance():
  scene = _scene([scenes.Plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0))])
  result = raycast.render_view(scene, _front_camera(4.0), 8, 8, 5.0)
  np.testing.assert_allclose(result.depth, 4.0, rtol=1e-6)  # constant z-depth on a facing plane
  origins, directions = camera.world_rays(_front_camera(4.0), 8, 8, 5.0)
  distance = result.depth * np.linalg.norm(directions, axis=-1)
  assert distance.max() > 4.2  # the Euclidean distance to the corners is larger


def test_image_orientation_matches_opengl_axes():
  right = _scene([scenes.Sphere((0.8, 0.0, 0.0), 0.3)])
  up = _scene([scenes.Sphere((0.0, 0.8, 0.0), 0.3)])
  rows, cols = np.nonzero(raycast.render_view(right, _front_camera(), 32, 32, 40.0).object_mask)
  assert cols.min() > 16 and abs(rows.mean() - 15.5) < 1.0
  rows, cols = np.nonzero(raycast.render_view(up, _front_camera(), 32, 32, 40.0).object_mask)
  assert rows.max() < 16 and abs(cols.mean() - 15.5) < 1.0


def _random_view(scene, res=24, seed=0):
  c2w = scene.rig.random_poses(1, seed=seed)[0]
  focal = camera.focal_from_fov(scene.rig.camera_angle_x, res)
  return c2w, focal, raycast.render_view(scene, c2w, res, res, focal)


@pytest.mark.parametrize('name', sorted(scenes.SCENES))
def test_hits_lie_on_surfaces_with_facing_unit_normals(name):
  scene = scenes.get_scene(name)
  c2w, focal, result = _random_view(scene)
  origins, directions = camera.world_rays(c2w, 24, 24, focal)
  hit = result.depth > 0
  assert hit.any()
  points = origins + result.depth[..., None] * directions
  distance = raycast.surface_distance(scene, points[hit])
  assert np.all(distance < 1e-5 * result.depth[hit])
  normals = result.normal[hit]
  np.testing.assert_allclose(np.linalg.norm(normals, axis=-1), 1.0, rtol=1e-6)
  assert np.all(np.sum(normals * directions[hit], -1) < 0)
  np.testing.assert_array_equal(result.normal[~hit], 0.0)
  t = raycast.hit_distance(scene, origins, directions)
  np.testing.assert_allclose(t[hit], result.depth[hit], rtol=1e-6)
  assert np.all(np.isinf(t[~hit]))
  assert np.all((result.rgb >= 0) & (result.rgb <= 1))


def test_alpha_only_for_transparent_backgrounds_and_table_outside_the_object_mask():
  _, _, spheres = _random_view(scenes.get_scene('spheres'))
  np.testing.assert_array_equal(spheres.alpha, spheres.depth > 0)
  np.testing.assert_array_equal(spheres.object_mask, spheres.depth > 0)
  np.testing.assert_array_equal(spheres.rgb[spheres.depth == 0], 0.0)
  _, _, table = _random_view(scenes.get_scene('table'))
  assert table.alpha is None
  table_pixels = (table.depth > 0) & ~table.object_mask
  assert table_pixels.any() and table.object_mask.any()
  background = np.asarray(scenes.get_scene('table').background, np.float32)
  np.testing.assert_allclose(table.rgb[table.depth == 0], np.broadcast_to(background, (
      int((table.depth == 0).sum()), 3)))


def test_table_flag_must_match_the_table():
  plane = scenes.Plane((0.0, 0.0, -1.0), (0.0, 0.0, 1.0))
  with pytest.raises(ValueError, match='table'):
    scenes.Scene('x', (scenes.Sphere((0, 0, 0), 1.0),), scenes.Effects(table_plane=True),
                 rigs.HemisphereRig())
  with pytest.raises(ValueError, match='table'):
    scenes.Scene('x', (scenes.Sphere((0, 0, 0), 1.0),), scenes.Effects(),
                 rigs.HemisphereRig(), table=plane)


def _count_calls(monkeypatch, name):
  calls = []
  original = getattr(raycast, name)

  def counted(*args, **kwargs):
    calls.append(1)
    return original(*args, **kwargs)
  monkeypatch.setattr(raycast, name, counted)
  return calls


@pytest.mark.parametrize('name', sorted(scenes.SCENES))
def test_only_the_declared_effects_are_computed(monkeypatch, name):
  scene = scenes.get_scene(name)
  effects = scene.effects
  specular = _count_calls(monkeypatch, 'blinn_phong')
  shadows = _count_calls(monkeypatch, 'shadow_visibility')
  bounds = _count_calls(monkeypatch, 'depth_bounds')
  _, _, result = _random_view(scene, res=16)
  assert bool(specular) == effects.specular
  assert bool(shadows) == effects.shadows
  assert bool(bounds) == effects.near_camera_content
  assert (result.alpha is not None) == effects.background_alpha
  assert (result.depth_bounds is not None) == effects.near_camera_content
  assert ((result.depth > 0) & ~result.object_mask).any() == effects.table_plane


def test_disabling_an_effect_removes_it():
  shiny = scenes.get_scene('shiny')
  matte = dataclasses.replace(shiny, effects=dataclasses.replace(shiny.effects, specular=False))
  _, _, with_highlights = _random_view(shiny, seed=3)
  _, _, without = _random_view(matte, seed=3)
  assert np.all(with_highlights.rgb >= without.rgb)
  assert np.any(with_highlights.rgb > without.rgb + 0.05)
  table = scenes.get_scene('table')
  unshadowed = dataclasses.replace(table, effects=dataclasses.replace(table.effects, shadows=False))
  _, _, shadowed = _random_view(table, seed=0)
  _, _, lit = _random_view(unshadowed, seed=0)
  assert np.all(shadowed.rgb <= lit.rgb) and np.any(shadowed.rgb < lit.rgb - 0.05)


def test_depth_bounds_cover_the_hits():
  scene = scenes.get_scene('forward')
  _, _, result = _random_view(scene)
  lo, hi = result.depth_bounds
  assert lo == pytest.approx(result.depth[result.depth > 0].min(), rel=1e-6)
  assert hi == pytest.approx(result.depth.max(), rel=1e-6)
  assert lo < 2.0 < 6.0 < hi  # content at several depths, close to the cameras


def test_spheres_scene_fits_the_blender_protocol():
  scene = scenes.get_scene('spheres')
  assert scene.bounding_radius() <= 1.3
  assert len(scene.objects) == 4
  assert scene.effects == scenes.Effects(background_alpha=True)
  rig = scene.rig
  assert (rig.radius, rig.near, rig.far) == (4.0, 2.0, 6.0)
  with pytest.raises(ValueError, match='unknown scene'):
    scenes.get_scene('nope')


def test_rig_poses_are_deterministic_and_look_at_the_target():
  rig = rigs.HemisphereRig()
  poses = rig.random_poses(20, seed=[0, 0])
  np.testing.assert_array_equal(poses, rig.random_poses(20, seed=[0, 0]))
  assert not np.allclose(poses, rig.random_poses(20, seed=[0, 1]))
  positions = poses[:, :3, 3]
  np.testing.assert_allclose(np.linalg.norm(positions, axis=-1), 4.0)
  assert np.all(positions[:, 2] > 0)
  np.testing.assert_allclose(poses[:, :3, :3] @ [0, 0, -1.0], -positions / 4.0, atol=1e-12)
  path = rig.path_poses(8)
  np.testing.assert_allclose(np.degrees(np.arcsin(path[:, 2, 3] / 4.0)), 30.0)


# Writers and the command line.


@pytest.fixture(scope='module')
def written(tmp_path_factory):
  out = str(tmp_path_factory.mktemp('blender'))
  summaries = writers.write_scene(scenes.get_scene('spheres'), out, 16, num_train=3, num_val=1,
                                  num_test=2)
  return out, summaries


def test_blender_writer_layout(written):
  out, summaries = written
  assert [(s.split, s.num_views) for s in summaries] == [('train', 3), ('val', 1), ('test', 2)]
  for split, num in (('train', 3), ('val', 1), ('test', 2)):
    with open(os.path.join(out, f'transforms_{split}.json')) as f:
      meta = json.load(f)
    assert meta['camera_angle_x'] == pytest.approx(0.6911112070083618)
    assert [fr['file_path'] for fr in meta['frames']] == [f'./{split}/r_{i}' for i in range(num)]
    for frame in meta['frames']:
      c2w = np.array(frame['transform_matrix'])
      assert c2w.shape == (4, 4)
      np.testing.assert_allclose(np.linalg.norm(c2w[:3, 3]), 4.0)
      image = iio.imread(os.path.join(out, frame['file_path'] + '.png'))
      depth = np.load(os.path.join(out, frame['file_path'] + '_depth.npy'))
      assert image.shape == (16, 16, 4) and image.dtype == np.uint8
      assert depth.shape == (16, 16) and depth.dtype == np.float32
      np.testing.assert_array_equal(image[..., 3] == 0, depth == 0)
      assert np.all((depth == 0) | ((depth > 2.0) & (depth < 6.0)))
  with open(os.path.join(out, 'synthetic.json')) as f:
    assert json.load(f)['scene'] == 'spheres'


def test_blender_writer_is_deterministic(written, tmp_path):
  out, _ = written
  writers.write_scene(scenes.get_scene('spheres'), str(tmp_path), 16, num_train=3, num_val=1,
                      num_test=2)
  for name in ('transforms_train.json', 'train/r_2.png', 'train/r_2_depth.npy', 'test/r_1.png'):
    with open(os.path.join(out, name), 'rb') as a, open(tmp_path / name, 'rb') as b:
      assert a.read() == b.read(), name


def test_blender_writer_rejects_unsuitable_scenes(tmp_path):
  with pytest.raises(ValueError, match='HemisphereRig'):
    writers.write_scene(scenes.get_scene('forward'), str(tmp_path), 8)
  with pytest.raises(ValueError, match='unknown format'):
    writers.write_scene(scenes.get_scene('spheres'), str(tmp_path), 8, fmt='colmap')
  tight = dataclasses.replace(scenes.get_scene('spheres'), rig=rigs.HemisphereRig(far=3.0))
  with pytest.raises(ValueError, match='rig bounds'):
    writers.write_scene(tight, str(tmp_path), 8, num_train=1, num_val=1, num_test=1)


def test_command_line_prints_one_line_per_split(tmp_path, capsys):
  cli.main(['--out', str(tmp_path), '--scene', 'shiny', '--res', '8', '--num_train', '2',
            '--num_val', '1', '--num_test', '1'])
  lines = capsys.readouterr().out.strip().splitlines()
  assert [line.split(':')[0] for line in lines] == ['train', 'val', 'test']
  assert (tmp_path / 'train' / 'r_1.png').exists()


def test_grid_poses_are_a_serpentine_over_the_patch():
  rig = scenes.get_scene('table').rig
  poses = rig.grid_poses(3, 4)
  assert poses.shape == (12, 4, 4)
  positions = poses[:, :3, 3]
  np.testing.assert_allclose(np.linalg.norm(positions, axis=-1), rig.radius)
  elevations = np.degrees(np.arcsin(positions[:, 2] / rig.radius))
  np.testing.assert_allclose(elevations, np.repeat(np.linspace(*rig.elevation_deg, 3), 4))
  azimuths = np.degrees(np.arctan2(positions[:, 1], positions[:, 0]))
  row = np.linspace(*rig.azimuth_deg, 4)
  np.testing.assert_allclose(azimuths, np.concatenate([row, row[::-1], row]), atol=1e-9)


@pytest.fixture(scope='module')
def dtu_written(tmp_path_factory):
  out = str(tmp_path_factory.mktemp('dtu'))
  summaries = writers.write_scene(scenes.get_scene('table'), out, 32, fmt='dtu', scan=40)
  return out, summaries


def test_dtu_writer_layout(dtu_written):
  out, summaries = dtu_written
  scan_dir = os.path.join(out, 'Rectified', 'scan40')
  assert [(s.split, s.num_views, s.path) for s in summaries] == [('scan40', 49, scan_dir)]
  assert sorted(os.listdir(os.path.join(out, 'Calibration', 'cal18')))[-1] == 'pos_049.txt'
  intrinsics = writers.dtu_intrinsics(scenes.get_scene('table'), 24, 32)
  poses = writers.dtu_poses(scenes.get_scene('table').rig, 49)
  for view_id in (0, 24, 48):
    i = view_id + 1
    image = iio.imread(os.path.join(scan_dir, f'rect_{i:03d}_3_r5000.png'))
    depth = np.load(os.path.join(scan_dir, f'rect_{i:03d}_depth.npy'))
    mask = iio.imread(os.path.join(out, 'idrmasks', 'scan40', 'mask', f'{view_id:03d}.png'))
    assert image.shape == (24, 32, 3) and image.dtype == np.uint8
    assert depth.shape == (24, 32) and depth.dtype == np.float32
    assert mask.shape == (24, 32, 3) and set(np.unique(mask)) == {0, 255}
    assert np.all(depth[mask[..., 0] == 255] > 0)  # objects are hits ...
    assert np.any((depth > 0) & (mask[..., 0] == 0))  # ... and so is the table, not in the mask
    projection = np.loadtxt(os.path.join(out, 'Calibration', 'cal18', f'pos_{i:03d}.txt'))
    assert projection.shape == (3, 4)
    k, rotation, t = poses_lib.decompose_projection(projection)
    np.testing.assert_allclose(k, intrinsics, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(poses_lib.c2w_from_extrinsics(rotation, t), poses[view_id],
                               atol=1e-12)
  with open(os.path.join(out, 'synthetic.json')) as f:
    meta = json.load(f)
  assert (meta['format'], meta['scan'], meta['height']) == ('dtu', 40, 24)


def test_llff_writer_layout(tmp_path):
  summaries = writers.write_scene(scenes.get_scene('forward'), str(tmp_path), 32, fmt='llff',
                                  num_views=5, factors=(2, 4))
  assert [(s.split, s.num_views) for s in summaries] == [('images', 5), ('images_2', 5),
                                                         ('images_4', 5)]
  table = np.load(tmp_path / 'poses_bounds.npy')
  assert table.shape == (5, 17)
  poses = scenes.get_scene('forward').rig.random_poses(5, seed=[0, 0])
  matrix = table[2, :15].reshape(3, 5)
  np.testing.assert_allclose(matrix[:, 0], -poses[2, :3, 1])  # down
  np.testing.assert_allclose(matrix[:, 1], poses[2, :3, 0])  # right
  np.testing.assert_allclose(matrix[:, 2:4], poses[2, :3, 2:4])  # back, position
  np.testing.assert_allclose(matrix[:, 4], [24, 32, camera.focal_from_fov(1.0, 32)])
  for folder, shape in (('images', (24, 32)), ('images_2', (12, 16)), ('images_4', (6, 8))):
    names = sorted(os.listdir(tmp_path / folder))
    assert names[:2] == ['image000.png', 'image000_depth.npy'] and len(names) == 10
    assert iio.imread(tmp_path / folder / 'image004.png').shape == shape + (3,)
    assert np.load(tmp_path / folder / 'image004_depth.npy').shape == shape
  depth = np.load(tmp_path / 'images' / 'image003_depth.npy')
  np.testing.assert_allclose(table[3, 15:], [depth[depth > 0].min(), depth.max()], rtol=1e-6)
  full = iio.imread(tmp_path / 'images' / 'image001.png').astype(np.float64)
  quarter = iio.imread(tmp_path / 'images_4' / 'image001.png').astype(np.float64)
  assert np.abs(quarter - full.reshape(6, 4, 8, 4, 3).mean(axis=(1, 3))).max() <= 1.0


def test_dtu_and_llff_writers_reject_unsuitable_inputs(tmp_path):
  with pytest.raises(ValueError, match='HemisphereRig'):
    writers.write_scene(scenes.get_scene('forward'), str(tmp_path), 16, fmt='dtu')
  with pytest.raises(ValueError, match='ForwardRig'):
    writers.write_scene(scenes.get_scene('table'), str(tmp_path), 16, fmt='llff')
  with pytest.raises(ValueError, match='divisible by 4'):
    writers.write_scene(scenes.get_scene('table'), str(tmp_path), 18, fmt='dtu')
  with pytest.raises(ValueError, match='divisible by 8'):
    writers.write_scene(scenes.get_scene('forward'), str(tmp_path), 20, fmt='llff')
  # Cameras close together: scaled to a unit spread, the object moves far beyond far = 3.5.
  narrow = dataclasses.replace(scenes.get_scene('table'), rig=dataclasses.replace(
      scenes.get_scene('table').rig, elevation_deg=(40.0, 45.0), azimuth_deg=(-95.0, -85.0)))
  with pytest.raises(ValueError, match='normalization'):
    writers.write_scene(narrow, str(tmp_path), 16, fmt='dtu', num_views=4)


@pytest.mark.parametrize('fmt, expected', [('dtu', ['scan8']), ('llff', ['images', 'images_4'])])
def test_command_line_writes_dtu_and_llff(tmp_path, capsys, fmt, expected):
  args = ['--out', str(tmp_path), '--format', fmt, '--res', '16', '--num_views', '9']
  cli.main(args + (['--factors', '4'] if fmt == 'llff' else []))
  lines = capsys.readouterr().out.strip().splitlines()
  assert [line.split(':')[0] for line in lines] == expected
  with open(tmp_path / 'synthetic.json') as f:
    assert json.load(f)['scene'] == {'dtu': 'table', 'llff': 'forward'}[fmt]
