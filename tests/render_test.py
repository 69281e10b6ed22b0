"""render.py end to end: a tiny checkpoint (16x16 scene, tiny MLP, 50 steps), then its videos."""
import os
import shutil
import subprocess
import sys

import imageio.v3 as iio
import jax
import numpy as np
import pytest

import render
from internal.config import render_config
from internal.data import dtu
from internal.data import llff
from internal.data.synthetic import scenes
from internal.data.synthetic import writers
from internal.data import views as views_lib
from internal.geometry import camera_paths
from internal.geometry import poses as poses_lib
from internal.run import video

# ffmpeg is started (fork + exec) from a process that runs JAX's threads: harmless here.
pytestmark = pytest.mark.filterwarnings('ignore:os.fork:RuntimeWarning')

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
STEPS = 50


def bindings(data_dir, run_dir):
  return [
      f"Config.data_dir = '{data_dir}'", f"Config.checkpoint_dir = '{run_dir}'",
      'Config.synthetic_scene = None', 'Config.num_train_views = None',
      'Config.train_ids = (0, 1, 2, 3)', 'Config.num_test_views = 2', f'Config.max_steps = {STEPS}',
      'Config.batch_size = 128', 'Config.batching = "all_images"',
      f'Config.checkpoint_every = {STEPS}',
      'Config.print_every = 25', 'Config.visualize_every = 0', 'Config.render_chunk_size = 128',
      'Config.lr_delay_steps = 5', 'MipNerfModel.num_samples = 8', 'MipNerfModel.max_deg_point = 4',
      'MLP.net_depth = 2', 'MLP.net_width = 32', 'MLP.skip_layer = 2',
      'MLP.net_width_condition = 16',
  ]


def flags(data_dir, run_dir, *extra):
  return (['--gin_configs', os.path.join(ROOT, 'configs', 'demo.gin'), '--gin_bindings']
          + bindings(data_dir, run_dir) + list(extra))


@pytest.fixture(scope='module')
def run(tmp_path_factory):
  """(scene dir, run dir) of a 50-step tiny training run."""
  scene = str(tmp_path_factory.mktemp('scene'))
  writers.write_scene(scenes.get_scene('spheres'), scene, 16, num_train=4, num_val=1, num_test=2)
  run_dir = str(tmp_path_factory.mktemp('run'))
  result = subprocess.run([sys.executable, os.path.join(ROOT, 'train.py')]
                          + flags(scene, run_dir), cwd=ROOT, capture_output=True, text=True,
                          timeout=600)
  assert result.returncode == 0, result.stdout + result.stderr
  return scene, run_dir


def decoded(path):
  return iio.imread(path, index=None, plugin='FFMPEG')


@pytest.mark.slow
def test_orbit_preview_with_normals(run):
  scene, run_dir = run
  rate = render.main(flags(scene, run_dir, '--num_frames', '4', '--factor', '2', '--normals'))
  assert rate > 0
  folder = os.path.join(run_dir, f'render_step_{STEPS}', 'path_factor2')
  for quantity in ('rgb', 'depth', 'acc', 'normals'):
    assert decoded(os.path.join(folder, quantity + '.mp4')).shape == (4, 8, 8, 3)
    assert sorted(os.listdir(os.path.join(folder, quantity))) == [f'{i:04d}.png' for i in range(4)]
  poses = np.load(os.path.join(folder, 'poses.npy'))
  radius, elevation = camera_paths.orbit_parameters(poses)
  assert radius == pytest.approx(4.0, rel=1e-5)  # The synthetic rig's radius.
  assert 5.0 < elevation < 85.0


@pytest.mark.slow
def test_test_views_and_a_poses_file(run, tmp_path):
  scene, run_dir = run
  render.main(flags(scene, run_dir, '--path', 'test'))
  folder = os.path.join(run_dir, f'render_step_{STEPS}', 'test')
  assert decoded(os.path.join(folder, 'rgb.mp4')).shape == (2, 16, 16, 3)
  assert not os.path.exists(os.path.join(folder, 'normals.mp4'))
  poses_file = str(tmp_path / 'mine.npy')
  np.save(poses_file, camera_paths.orbit_path(4.0, 20.0, 3)[:, :3])  # [N, 3, 4] is accepted.
  render.main(flags(scene, run_dir, '--poses', poses_file, '--factor', '4'))
  folder = os.path.join(run_dir, f'render_step_{STEPS}', 'poses_mine_factor4')
  assert decoded(os.path.join(folder, 'depth.mp4')).shape == (3, 4, 4, 3)


@pytest.mark.slow
def test_bad_flags_exit_with_one_line(run, tmp_path):
  scene, run_dir = run
  np.save(tmp_path / 'flat.npy', np.zeros((4, 4)))
  with pytest.raises(SystemExit, match='flat.npy'):
    render.main(flags(scene, run_dir, '--poses', str(tmp_path / 'flat.npy')))
  with pytest.raises(SystemExit, match='--factor'):
    render.main(flags(scene, run_dir, '--factor', '0'))
  with pytest.raises(SystemExit, match='not --gin_configs'):
    render.main(flags(scene, run_dir, '--compare_checkpoint_dirs', run_dir, run_dir))


@pytest.mark.slow
def test_compare_reads_each_runs_config(run, tmp_path):
  """Ground truth | run A | run B, where run A's config.gin narrows its frequency mask."""
  scene, run_dir = run
  baseline = str(tmp_path / 'narrow')
  shutil.copytree(run_dir, baseline)
  with open(os.path.join(baseline, 'config.gin'), 'a') as f:
    # Masks opening over 5000 steps: at step 50 most bands are still hidden.
    f.write('\nConfig.freq_reg_end_ratio = None\nConfig.freq_reg_end_steps = 5000\n')
  render.main(['--compare_checkpoint_dirs', baseline, run_dir, '--gin_bindings',
               f"Config.data_dir = '{scene}'"])
  folder = os.path.join(run_dir, f'render_step_{STEPS}', f'compare_narrow_step_{STEPS}')
  assert decoded(os.path.join(folder, 'rgb.mp4')).shape == (2, 16, 48, 3)
  assert decoded(os.path.join(folder, 'depth.mp4')).shape == (2, 16, 48, 3)  # With true depth.
  assert decoded(os.path.join(folder, 'acc.mp4')).shape == (2, 16, 48, 3)
  rgb = iio.imread(os.path.join(folder, 'rgb', '0001.png')).astype(int)
  truth = iio.imread(os.path.join(scene, 'test', 'r_1.png'))
  alpha = truth[..., 3:] / 255.0
  # 8-bit frames: one step of rounding in each image, so within 1.5 of 255.
  np.testing.assert_allclose(rgb[:, :16], truth[..., :3] * alpha + 255 * (1 - alpha), atol=1.5)
  assert np.abs(rgb[:, 16:32] - rgb[:, 32:]).mean() > 1.0  # The two runs' configs differ.


@pytest.mark.slow
def test_unencodable_video_keeps_the_pngs(run):
  scene, run_dir = run
  env = dict(os.environ, IMAGEIO_FFMPEG_EXE='/nonexistent/ffmpeg')
  result = subprocess.run([sys.executable, os.path.join(ROOT, 'render.py')]
                          + flags(scene, run_dir, '--num_frames', '2', '--factor', '4'),
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
  assert result.returncode == 1
  assert 'Traceback' not in result.stderr
  last = result.stderr.strip().splitlines()[-1]
  assert last.startswith('error: could not encode rgb.mp4') and '/nonexistent/ffmpeg' in last
  folder = os.path.join(run_dir, f'render_step_{STEPS}', 'path_factor4')
  for quantity in ('rgb', 'depth', 'acc'):
    assert len(os.listdir(os.path.join(folder, quantity))) == 2


def axis_miss(c2w, point):
  forward = -c2w[:, :3, 2] / np.linalg.norm(c2w[:, :3, 2], axis=-1, keepdims=True)
  rel = point - c2w[:, :3, 3]
  return np.linalg.norm(rel - np.sum(rel * forward, -1, keepdims=True) * forward, axis=-1)


def path_rays(views, loader):
  """The path of `views` as rendered: (poses [N, 4, 4], rays of frame 0)."""
  poses = camera_paths.build_path(loader, views.c2w, *render.scene_bounds(views),
                                  render_config.RenderConfig(num_frames=5))
  frames = views_lib.views_with_cameras(views, poses)
  assert frames.num_images == 5
  rays = views_lib.image_rays(frames, 0)
  assert rays.origins.shape == (views.h, views.w, 3)
  assert all(np.all(np.isfinite(x)) for x in jax.tree_util.tree_leaves(rays))
  return poses, rays


def test_llff_spiral_uses_the_scene_bounds_not_ndc(tmp_path):
  writers.write_scene(scenes.get_scene('forward'), str(tmp_path), 32, fmt='llff', num_views=8,
                      factors=(2,))
  views = llff.load_llff(str(tmp_path), 'train', factor=2)
  assert (views.near, views.far) == (0.0, 1.0)  # NDC rays: the path needs views.bounds.
  poses, _ = path_rays(views, 'llff')
  centre = poses_lib.average_pose(views.c2w)
  near, far = float(views.bounds.min()), float(views.bounds.max())
  focus = centre[:3, 3] - camera_paths.focus_depth(near, far) * centre[:3, 2]
  np.testing.assert_allclose(axis_miss(poses, focus), 0.0, atol=1e-5)
  assert video.display_values(np.array([0.25]), 'disparity', ndc=True) == pytest.approx(0.75)


def test_dtu_spiral_with_per_view_intrinsics(tmp_path):
  writers.write_scene(scenes.get_scene('table'), str(tmp_path), 32, fmt='dtu', num_views=10)
  views = dtu.load_dtu(str(tmp_path / 'Rectified'), 'train', 8, factor=4, train_ids=[0, 3, 6, 9],
                       num_scan_views=10)
  poses, _ = path_rays(views, 'dtu')
  focus = camera_paths.closest_point_to_axes(views.c2w)
  np.testing.assert_allclose(axis_miss(poses, focus), 0.0, atol=1e-5)
  small = views_lib.downscale_views(views, 2)
  np.testing.assert_allclose(small.intrinsics[:, :2], views.intrinsics[:, :2] / 2)
  assert small.images.shape[1:3] == (views.h // 2, views.w // 2) == (small.h, small.w)
