"""Data parallelism on 4 simulated CPU devices matches one device; its checkpoints restore on one."""
import os
import subprocess
import sys

import numpy as np
import pytest

from internal.core import parallel

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def run_helper(mode, out_dir, num_devices):
  env = dict(os.environ, PYTHONPATH=ROOT, JAX_PLATFORMS='cpu',
             XLA_FLAGS=f'--xla_force_host_platform_device_count={num_devices}')
  result = subprocess.run([sys.executable, '-m', 'tests.helpers.data_parallel_run', mode,
                           str(out_dir)], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=300)
  assert result.returncode == 0, result.stderr[-3000:]


@pytest.fixture(scope='module')
def runs(tmp_path_factory):
  out = tmp_path_factory.mktemp('parallel')
  run_helper('compare', out, 4)
  run_helper('restore', out, 1)
  return np.load(out / 'compare.npz'), np.load(out / 'restored.npz')


@pytest.mark.slow
def test_four_devices_match_one_device(runs):
  compare, _ = runs
  assert int(compare['num_devices']) == 4
  np.testing.assert_allclose(compare['sharded_losses'], compare['single_losses'], rtol=1e-5,
                             atol=1e-7)
  names = [k[len('single'):] for k in compare.files if k.startswith('single[')]
  assert names
  for name in names:
    np.testing.assert_allclose(compare['sharded' + name], compare['single' + name], rtol=1e-5,
                               atol=1e-6, err_msg=name)
  # The parameters moved: the comparison is not between two untouched initializations.
  assert compare['single_losses'][-1] != compare['single_losses'][0]


@pytest.mark.slow
def test_checkpoint_of_a_four_device_run_restores_on_one_device(runs):
  compare, restored = runs
  assert int(restored['num_devices']) == 1 and int(restored['step']) == 4
  for name in [k for k in restored.files if k.startswith('[')]:
    np.testing.assert_array_equal(restored[name], compare['sharded' + name])


def test_batch_that_does_not_divide_is_a_clear_error():
  import jax
  mesh = parallel.make_mesh(jax.devices()[:1])
  parallel.check_divisible(8, mesh)
  fake = type('Mesh', (), {'devices': np.zeros(3)})()
  with pytest.raises(ValueError, match='Config.batch_size = 8 does not divide over 3 devices'):
    parallel.check_divisible(8, fake)


def scripts_env(num_devices):
  return dict(os.environ, PYTHONPATH=ROOT, JAX_PLATFORMS='cpu',
              XLA_FLAGS=f'--xla_force_host_platform_device_count={num_devices}')


def script(name, scene, run_dir, *extra):
  bindings = [f"Config.data_dir = '{scene}'", f"Config.checkpoint_dir = '{run_dir}'",
              'Config.synthetic_scene = None', 'Config.num_test_views = 2', 'Config.max_steps = 4',
              'Config.batch_size = 64', 'Config.print_every = 2', 'Config.checkpoint_every = 4',
              'Config.visualize_every = 0', 'Config.compute_lpips = False',
              'Config.render_chunk_size = 128', 'MipNerfModel.num_samples = 8', 'MLP.net_depth = 2',
              'MLP.net_width = 16', 'MLP.net_width_condition = 8'] + list(extra)
  return [sys.executable, os.path.join(ROOT, name), '--gin_configs',
          os.path.join(ROOT, 'configs', 'demo.gin'), '--gin_bindings'] + bindings


@pytest.mark.slow
def test_train_and_eval_scripts_on_four_devices(tmp_path):
  from internal.data.synthetic import scenes
  from internal.data.synthetic import writers
  scene = str(tmp_path / 'scene')
  writers.write_scene(scenes.get_scene('spheres'), scene, 16, num_train=100, num_val=1, num_test=2)
  run_dir = str(tmp_path / 'run')
  for name in ('train.py', 'eval.py'):
    result = subprocess.run(script(name, scene, run_dir), cwd=ROOT, env=scripts_env(4),
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
  assert os.path.isdir(os.path.join(run_dir, 'checkpoints', '4'))
  assert os.path.isfile(os.path.join(run_dir, 'metrics.json'))
  bad = subprocess.run(script('train.py', scene, str(tmp_path / 'bad'), 'Config.batch_size = 66'),
                       cwd=ROOT, env=scripts_env(4), capture_output=True, text=True, timeout=300)
  assert bad.returncode != 0
  assert bad.stderr.strip().splitlines()[-1] == (
      'error: Config.batch_size = 66 does not divide over 4 devices; pick a multiple of 4.')
