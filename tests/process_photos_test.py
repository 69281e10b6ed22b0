"""Tests of internal/data/photos.py and scripts/process_photos.py.

Quick: the matcher choice, the checks that need no COLMAP (folder, photo count, corrupt or
mixed-size photos, outputs of an earlier run, pycolmap missing), the split rule, moving
unregistered photos, the crop and the downsampled images. Slow (need pycolmap): a generated
forward-facing scene's photos through the whole command, the recovered cameras fitted to the true
ones by a similarity (Umeyama, float64) and trained a few steps; the default camera model through
undistortion and the crop, with a stray photo moved aside; unrelated photos that must fail with
one line.
"""
import dataclasses
import os
import shutil
import sys

import imageio.v3 as iio
import numpy as np
import pytest

from internal.core import errors
from internal.data import colmap
from internal.data import llff
from internal.data import photos
from internal.data.synthetic import scenes
from internal.data.synthetic import writers
from scripts import process_photos
from tests.helpers import script_runs
from tests.helpers import tiny_runs

# The pose test's photos of the generator's 'forward' scene: 25 of 1024x768.
NUM_PHOTOS, PHOTO_WIDTH = 25, 1024
CENTRE_TOL, ROTATION_TOL_DEG = 0.01, 0.5  # rms, of the rig's extent; rms, degrees


def _write_photos(folder, names, size=(24, 32), seed=0):
  os.makedirs(folder, exist_ok=True)
  rng = np.random.default_rng(seed)
  for name in names:
    iio.imwrite(os.path.join(folder, name), rng.integers(0, 256, size + (3,), dtype=np.uint8))


def _pycolmap():
  try:
    import pycolmap  # pylint: disable=import-outside-toplevel
  except ImportError:
    pytest.skip('needs pycolmap (pip install -r requirements-colmap.txt -c constraints.txt)')
  return pycolmap


# Quick tests.


def test_matcher_is_exhaustive_up_to_the_limit_then_sequential():
  assert photos.choose_matcher(photos.EXHAUSTIVE_MAX) == 'exhaustive'
  assert photos.choose_matcher(photos.EXHAUSTIVE_MAX + 1) == 'sequential'
  assert photos.choose_matcher(5, 'sequential') == 'sequential'
  assert photos.choose_matcher(500, 'exhaustive') == 'exhaustive'
  with pytest.raises(errors.ConfigError, match='vocab'):
    photos.choose_matcher(5, 'vocab')


def test_missing_or_too_few_photos_fail_with_one_line_naming_the_folder(tmp_path):
  scene = str(tmp_path / 'mine')
  message = script_runs.fails(process_photos, [scene])
  assert f'{scene}/images: no such folder' in message
  _write_photos(os.path.join(scene, 'images'), ['a.png', 'b.jpg'])
  with open(os.path.join(scene, 'images', 'notes.txt'), 'w') as f:
    f.write('not a photo')
  message = script_runs.fails(process_photos, [scene])
  assert f'{scene}/images: 2 photo(s)' in message and 'at least 3' in message


def test_photos_sharing_a_stem_are_refused(tmp_path):
  folder = str(tmp_path / 'images')
  _write_photos(folder, ['a.png', 'a.jpg', 'b.png'])
  with pytest.raises(errors.DatasetError, match='photos a exist with two extensions'):
    photos.list_photos(folder)


def test_missing_pycolmap_names_the_install_command(tmp_path, monkeypatch):
  scene = str(tmp_path / 'mine')
  _write_photos(os.path.join(scene, 'images'), ['a.png', 'b.png', 'c.png'])
  monkeypatch.setitem(sys.modules, 'pycolmap', None)  # import pycolmap raises ImportError
  message = script_runs.fails(process_photos, [scene])
  assert scene in message and 'pip install -r requirements-colmap.txt' in message
  assert not os.path.exists(os.path.join(scene, 'colmap'))


def test_corrupt_and_mixed_size_photos_are_named(tmp_path):
  folder = str(tmp_path / 'images')
  _write_photos(folder, ['a.png', 'b.png', 'c.png'])
  assert photos.check_photos(folder, ['a.png', 'b.png', 'c.png'], progress=False) == (24, 32)
  _write_photos(folder, ['b.png'], size=(32, 24))
  with pytest.raises(errors.DatasetError, match='a.png is 32x24 but b.png is 24x32'):
    photos.check_photos(folder, ['a.png', 'b.png', 'c.png'], progress=False)
  with open(os.path.join(folder, 'c.png'), 'wb') as f:
    f.write(b'\x89PNG\r\n\x1a\n truncated')
  with pytest.raises(errors.DatasetError, match=f'{folder}/c.png: cannot read image'):
    photos.check_photos(folder, ['a.png', 'c.png'], progress=False)


def test_factor_one_is_refused_as_it_would_overwrite_the_photos(tmp_path):
  with pytest.raises(errors.ConfigError, match='>= 2'):
    photos.process(str(tmp_path), factors=(1, 8))


def test_outputs_of_an_earlier_run_need_overwrite(tmp_path):
  scene = str(tmp_path)
  os.makedirs(os.path.join(scene, 'colmap', 'sparse'))
  os.makedirs(os.path.join(scene, 'images_8'))
  np.save(os.path.join(scene, 'poses_bounds.npy'), np.zeros((3, 17)))
  os.makedirs(os.path.join(scene, 'images'))
  with pytest.raises(errors.DatasetError, match='holds colmap, poses_bounds.npy, images_8 of an '
                     'earlier run; pass --overwrite'):
    photos.clear_outputs(scene, (4, 8), overwrite=False)
  photos.clear_outputs(scene, (4, 8), overwrite=True)
  assert sorted(os.listdir(scene)) == ['images']


def test_the_largest_model_is_kept_unless_the_photos_split():
  a = frozenset(f'{k}.png' for k in range(10))
  # Models inside the largest one but for fewer than 3 photos (COLMAP's failed starts) are no
  # split: those photos stay unregistered.
  starts = {0: frozenset(['1.png', '2.png', '3.png']), 1: a,
            2: frozenset(['1.png', 'x.png', 'y.png'])}
  assert photos.main_model(starts, 'D') == 1
  split = {0: a, 1: frozenset(['x.png', 'y.png', 'z.png', '1.png']), 2: frozenset(['2.png'])}
  with pytest.raises(errors.DatasetError, match='D: the photos split into 2 separate '
                     'reconstructions of 10, 4 images'):
    photos.main_model(split, 'D')
  with pytest.raises(errors.DatasetError, match='D: COLMAP registered only 2 photo'):
    photos.main_model({0: frozenset(['a.png', 'b.png'])}, 'D')
  with pytest.raises(errors.DatasetError, match='D: COLMAP registered none'):
    photos.main_model({}, 'D')


def test_unregistered_photos_are_moved_aside(tmp_path):
  folder, target = str(tmp_path / 'images'), str(tmp_path / 'unregistered')
  _write_photos(folder, ['a.png', 'b.png', 'c.png', 'd.jpg'])
  moved = photos.move_unregistered(folder, ['a.png', 'b.png', 'c.png', 'd.jpg'],
                                   frozenset(['a.png', 'c.png']), target)
  assert moved == ('b.png', 'd.jpg')
  assert sorted(os.listdir(folder)) == ['a.png', 'c.png']
  assert sorted(os.listdir(target)) == ['b.png', 'd.jpg']
  assert photos.move_unregistered(folder, ['a.png', 'c.png'], frozenset(['a.png', 'c.png']),
                                  str(tmp_path / 'none')) == ()
  assert not os.path.exists(str(tmp_path / 'none'))


def test_the_crop_keeps_every_pixel_on_its_ray():
  camera = colmap.Camera(1, 'PINHOLE', 1035, 772, np.array([1000.0, 1001.0, 517.5, 386.0]))
  top, left, cropped = photos.cropped_camera(camera, 8)
  assert (cropped.width, cropped.height, top, left) == (1032, 768, 2, 1)
  point = np.array([0.3, -0.2, 2.0])  # camera frame: a pixel (u, v) of the original ...
  u, v = camera.params[:2] * point[:2] / point[2] + camera.params[2:]
  u2, v2 = cropped.params[:2] * point[:2] / point[2] + cropped.params[2:]
  assert (u2, v2) == pytest.approx((u - left, v - top))  # ... is (u - left, v - top) cropped
  simple = colmap.Camera(1, 'SIMPLE_PINHOLE', 1035, 772, np.array([1000.0, 517.5, 386.0]))
  _, _, from_simple = photos.cropped_camera(simple, 8)
  assert from_simple.model == 'PINHOLE'
  np.testing.assert_array_equal(from_simple.params, [1000.0, 1000.0, 516.5, 384.0])
  with pytest.raises(errors.DatasetError, match='OPENCV'):
    photos.cropped_camera(dataclasses.replace(camera, model='OPENCV'), 8)


def test_the_model_gets_the_cropped_camera_and_one_camera_is_required():
  camera = colmap.Camera(3, 'PINHOLE', 1035, 772, np.array([1000.0, 1000.0, 517.5, 386.0]))
  model = colmap.Model({3: camera}, {}, None, ('c.bin', 'i.bin', 'p.bin'))
  cropped, crop = photos.cropped_model(model, 8)
  assert crop == (2, 1, 768, 1032)
  assert (cropped.cameras[3].width, cropped.cameras[3].height) == (1032, 768)
  np.testing.assert_array_equal(cropped.cameras[3].params, [1000.0, 1000.0, 516.5, 384.0])
  with pytest.raises(errors.DatasetError, match='c.bin: 2 cameras'):
    photos.cropped_model(dataclasses.replace(model, cameras={1: camera, 2: camera}), 8)


def test_downsampled_images_are_block_means_of_the_crop(tmp_path):
  source = str(tmp_path / 'undistorted')
  os.makedirs(source)
  image = np.random.default_rng(1).integers(0, 256, (19, 21, 3), dtype=np.uint8)
  iio.imwrite(os.path.join(source, 'IMG_1.jpg.png'), image)
  folders = photos.write_downsampled(source, ['IMG_1.jpg.png'], str(tmp_path), (1, 2, 16, 16),
                                     (4, 8), progress=False)
  assert folders == (str(tmp_path / 'images_4'), str(tmp_path / 'images_8'))
  crop = image[1:17, 2:18].astype(np.float64) / 255
  for factor, folder in zip((4, 8), folders):
    assert os.listdir(folder) == ['IMG_1.jpg.png']
    written = iio.imread(os.path.join(folder, 'IMG_1.jpg.png'))
    expected = crop.reshape(16 // factor, factor, 16 // factor, factor, 3).mean(axis=(1, 3))
    # Rounded to the nearest level (float32 ties may go either way).
    assert np.max(np.abs(written - expected * 255)) <= 0.5 + 1e-4


def test_train_command_binds_the_scene_folder():
  command = photos.train_command('data/mine/')
  assert "\"Config.data_dir = 'data/mine/'\"" in command
  assert 'configs/llff_3_freenerf.gin' in command and "'runs/mine_3_freenerf'" in command


def _umeyama(x, y):
  """(s, R, t) minimizing sum |y - (s R x + t)|^2 over points x, y [N, 3] (float64)."""
  x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
  mx, my = x.mean(0), y.mean(0)
  u, d, vt = np.linalg.svd((y - my).T @ (x - mx) / len(x))
  sign = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
  rotation = u @ sign @ vt
  scale = np.trace(np.diag(d) @ sign) / np.mean(np.sum((x - mx) ** 2, axis=1))
  return scale, rotation, my - scale * rotation @ mx


def test_umeyama_recovers_a_known_similarity():
  rng = np.random.default_rng(3)
  q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
  q *= np.sign(np.linalg.det(q))
  x = rng.normal(size=(10, 3))
  scale, rotation, shift = _umeyama(x, 2.5 * x @ q.T + [1.0, -2.0, 0.5])
  assert scale == pytest.approx(2.5) and shift == pytest.approx([1.0, -2.0, 0.5])
  np.testing.assert_allclose(rotation, q, atol=1e-12)


# Slow tests (pycolmap).


def _photos_scene(root, num_photos, width):
  """The generator's 'forward' scene; returns (DIR with only the photos in images/, the true
  poses_bounds.npy rows)."""
  truth = os.path.join(root, 'truth')
  writers.write_scene(scenes.get_scene('forward'), truth, width, fmt='llff',
                      num_views=num_photos, factors=(8,))
  scene = os.path.join(root, 'mine')
  os.makedirs(os.path.join(scene, 'images'))
  for name in llff.list_images(os.path.join(truth, 'images'), truth, 1):
    shutil.copy(os.path.join(truth, 'images', name), os.path.join(scene, 'images', name))
  return scene, np.load(os.path.join(truth, 'poses_bounds.npy'))


def _image_size(folder):
  return iio.imread(os.path.join(folder, sorted(os.listdir(folder))[0])).shape[:2]


def _pose_errors(estimated, truth):
  """Root-mean-square centre error (a fraction of the rig's extent) and rotation error (degrees),
  each with its maximum, after the similarity that best maps the estimated camera centres onto
  the true ones (LLFF rows [N, 17] of the same cameras in order)."""
  est, true = estimated[:, :15].reshape(-1, 3, 5), truth[:, :15].reshape(-1, 3, 5)
  scale, rotation, shift = _umeyama(est[:, :, 3], true[:, :, 3])
  centres = scale * est[:, :, 3] @ rotation.T + shift
  extent = np.max(np.ptp(true[:, :, 3], axis=0))
  centre = np.linalg.norm(centres - true[:, :, 3], axis=1) / extent
  cosines = [(np.trace((rotation @ e[:, :3]).T @ t[:, :3]) - 1) / 2 for e, t in zip(est, true)]
  angle = np.degrees(np.arccos(np.clip(cosines, -1.0, 1.0)))
  return [(np.sqrt(np.mean(x ** 2)), np.max(x)) for x in (centre, angle)]


@pytest.mark.slow
def test_generated_photos_give_the_true_cameras_and_a_trainable_scene(tmp_path, capsys):
  """The generator's cameras are exact pinholes: a fitted distortion coefficient would trade
  against the focal length on this forward-facing capture (focal up to 17 % off, rotations up to
  0.49 degrees rms in our runs, docs/data.md), so the pinhole model is fitted here; the next test
  runs the default SIMPLE_RADIAL through undistortion and the crop."""
  _pycolmap()
  scene, truth = _photos_scene(str(tmp_path), NUM_PHOTOS, PHOTO_WIDTH)
  process_photos.main([scene, '--camera_model', 'SIMPLE_PINHOLE'])
  out = capsys.readouterr().out
  for stage in ('photos:', 'features:', 'matching (exhaustive):', 'mapping:', 'registered:',
                'undistortion:', 'downsampling:', 'poses:'):
    assert stage in out, (stage, out)
  assert f'registered: {NUM_PHOTOS} of {NUM_PHOTOS} photos\n' in out
  assert '[ok] LLFF 9 views: 1 of 1 scenes' in out and '[--]' not in out, out
  assert "next: python train.py --gin_configs configs/llff_3_freenerf.gin" in out
  estimated = np.load(os.path.join(scene, 'poses_bounds.npy'))
  assert estimated.shape == truth.shape
  (centre_rms, centre_max), (rotation_rms, rotation_max) = _pose_errors(estimated, truth)
  with capsys.disabled():
    print(f'\ncentres {centre_rms:.2%} of the rig rms ({centre_max:.2%} max), rotations '
          f'{rotation_rms:.3f} deg rms ({rotation_max:.3f} max), focal {estimated[0, 14]:.1f} '
          f'px (true {truth[0, 14]:.1f})')
  assert centre_rms < CENTRE_TOL and rotation_rms < ROTATION_TOL_DEG
  assert abs(estimated[0, 14] / truth[0, 14] - 1) < 0.1
  for factor in (4, 8):
    assert len(os.listdir(os.path.join(scene, f'images_{factor}'))) == NUM_PHOTOS
  state, _, log = tiny_runs.train_tiny(['llff_3_freenerf'], [
      f"Config.data_dir = '{scene}'", f"Config.checkpoint_dir = '{tmp_path}/run'"])
  assert int(state.step) == 6 and int(state.skipped_updates) == 0
  log.assert_finite(['loss', 'psnr_level1'])


@pytest.mark.slow
def test_distortion_is_undistorted_and_cropped_and_a_stray_photo_moved_aside(tmp_path, capsys):
  _pycolmap()
  scene, _ = _photos_scene(str(tmp_path), 10, 512)
  _write_photos(os.path.join(scene, 'images'), ['noise.png'], size=(384, 512))
  process_photos.main([scene])
  out = capsys.readouterr().out
  unregistered = os.path.join(scene, 'unregistered')
  assert f'registered: 10 of 11 photos; moved the other 1 to {unregistered}: noise.png' in out
  assert os.listdir(unregistered) == ['noise.png'] and len(os.listdir(
      os.path.join(scene, 'images'))) == 10
  assert '1 shared SIMPLE_RADIAL camera' in out and '[ok] LLFF 3 views: 1 of 1 scenes' in out
  (camera,) = colmap.read_model(os.path.join(scene, 'colmap', 'undistorted', 'sparse')
                                ).cameras.values()
  assert camera.model == 'PINHOLE'
  estimated = np.load(os.path.join(scene, 'poses_bounds.npy'))
  assert len(estimated) == 10
  height, width = estimated[0, 4], estimated[0, 9]  # the crop, in hwf ...
  assert (height, width) == (camera.height - camera.height % 8, camera.width - camera.width % 8)
  for factor in (4, 8):  # ... and in the images
    assert _image_size(os.path.join(scene, f'images_{factor}')) == (height // factor,
                                                                    width // factor)


@pytest.mark.slow
def test_unrelated_photos_fail_with_one_line(tmp_path):
  _pycolmap()
  scene = str(tmp_path / 'noise')
  _write_photos(os.path.join(scene, 'images'), ['a.png', 'b.png', 'c.png'], size=(192, 256))
  message = script_runs.fails(process_photos, [scene])
  assert message.startswith(f'error: {scene}/images: COLMAP registered '), message
  assert 'take more photos' in message or 'more overlap' in message, message
