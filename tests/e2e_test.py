"""End to end on a tiny generated scene: train.py, a kill mid-run and resume, then eval.py."""
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from internal.data import blender
from internal.data.synthetic import scenes
from internal.data.synthetic import writers
from internal.run import logging_utils

pytestmark = pytest.mark.slow

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MAX_STEPS = 300


def bindings(data_dir, run_dir):
  return [
      f"Config.data_dir = '{data_dir}'", f"Config.checkpoint_dir = '{run_dir}'",
      'Config.synthetic_scene = None', 'Config.num_train_views = 8', 'Config.num_test_views = 4',
      f'Config.max_steps = {MAX_STEPS}', 'Config.batch_size = 256', 'Config.batching = "all_images"',
      'Config.checkpoint_every = 25', 'Config.print_every = 25', 'Config.visualize_every = 100',
      'Config.render_chunk_size = 1024', 'Config.lr_delay_steps = 20', 'Config.lr_final = 2e-4',
      'MipNerfModel.num_samples = 16', 'MipNerfModel.max_deg_point = 8', 'MLP.net_depth = 3',
      'MLP.net_width = 64', 'MLP.skip_layer = 2', 'MLP.net_width_condition = 32',
  ]


def command(script, data_dir, run_dir):
  return [sys.executable, os.path.join(ROOT, script), '--gin_configs',
          os.path.join(ROOT, 'configs', 'demo.gin'), '--gin_bindings'] + bindings(data_dir, run_dir)


def latest_checkpoint(run_dir):
  folder = os.path.join(run_dir, 'checkpoints')
  steps = [int(n) for n in os.listdir(folder) if n.isdigit()] if os.path.isdir(folder) else []
  return max(steps, default=0)


@pytest.fixture(scope='module')
def scene_dir(tmp_path_factory):
  out = str(tmp_path_factory.mktemp('scene'))
  writers.write_scene(scenes.get_scene('spheres'), out, 32, num_train=100, num_val=1, num_test=8)
  return out


@pytest.fixture(scope='module')
def trained_run(scene_dir, tmp_path_factory):
  """Starts training, kills it with SIGKILL after a checkpoint, resumes it to the end."""
  run_dir = str(tmp_path_factory.mktemp('run'))
  env = dict(os.environ, PYTHONUNBUFFERED='1')
  first = subprocess.Popen(command('train.py', scene_dir, run_dir), cwd=ROOT, env=env,
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
  deadline = time.time() + 300
  while latest_checkpoint(run_dir) < 50 and first.poll() is None and time.time() < deadline:
    time.sleep(0.2)
  killed_at = latest_checkpoint(run_dir)
  first.send_signal(signal.SIGKILL)
  first_log = first.communicate()[0]
  assert 0 < killed_at < MAX_STEPS, first_log
  second = subprocess.run(command('train.py', scene_dir, run_dir), cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=600)
  assert second.returncode == 0, second.stdout + second.stderr
  return run_dir, killed_at, first_log, second.stdout + second.stderr


def test_resume_continues_the_step_counter(trained_run):
  run_dir, killed_at, _, second_log = trained_run
  assert 'Resuming from step' in second_log
  resumed = int(second_log.split('Resuming from step ')[1].split()[0])
  assert resumed >= killed_at  # a save may have completed between the check and the kill
  assert latest_checkpoint(run_dir) == MAX_STEPS
  assert os.path.isfile(os.path.join(run_dir, 'config.gin'))


def test_training_writes_tensorboard_events(trained_run):
  run_dir = trained_run[0]
  events = [n for n in os.listdir(os.path.join(run_dir, 'train')) if 'tfevents' in n]
  assert events


def test_training_lowers_the_loss(trained_run):
  """The first logged loss (step 25) is well above the last (step MAX_STEPS)."""
  scalars = logging_utils.read_scalars(os.path.join(trained_run[0], 'train'), 'train/loss')
  steps = sorted(scalars)
  assert steps[0] == 25 and steps[-1] == MAX_STEPS
  assert scalars[steps[-1]] < 0.6 * scalars[steps[0]]


def test_eval_beats_a_constant_colour(trained_run, scene_dir):
  run_dir = trained_run[0]
  result = subprocess.run(command('eval.py', scene_dir, run_dir), cwd=ROOT, capture_output=True,
                          text=True, timeout=600)
  assert result.returncode == 0, result.stdout + result.stderr
  with open(os.path.join(run_dir, 'metrics.json')) as f:
    metrics = json.load(f)
  assert metrics['mean']['step'] == MAX_STEPS
  assert len(metrics['per_image']) == 4
  test = blender.load_blender(scene_dir, 'test', num_test_views=4)
  train = blender.load_blender(scene_dir, 'train', num_train_views=8)
  constant = train.images.reshape(-1, 3).mean(0)
  constant_psnr = np.mean([-10 * np.log10(np.mean((img - constant)**2)) for img in test.images])
  assert metrics['mean']['psnr'] > constant_psnr + 3.0, (metrics['mean'], constant_psnr)
  assert np.isfinite(metrics['mean']['depth_mae'])
  assert os.path.isfile(os.path.join(run_dir, f'eval_step_{MAX_STEPS}', '000_rgb.png'))
