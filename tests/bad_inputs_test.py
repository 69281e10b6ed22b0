"""Bad inputs through the real entry points (train.py, eval.py, render.py) on tiny generated scenes.

Every case must end with exit status 1 and one `error: ...` line naming the setting or file, and
must leave the run folder as it was (a fresh run's folder is not even created). Most cases fail
before JAX compiles anything, so they call the scripts' `main(argv)` in this process (the same
code path as the command line, which only adds the interpreter's printing of the SystemExit
message); a handful run as real subprocesses to check the whole stderr. The Blender scene
`scene` and the 4-step run `trained` are fixtures of conftest.py.
"""
import hashlib
import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

import eval as eval_script
import render
import train
from internal.data.synthetic import scenes
from internal.data.synthetic import writers
from internal.run import run_lock
from tests.helpers.script_runs import DEMO, ROOT, argv, fails


def snapshot(folder):
  """{relative path: sha256} of every file under `folder` (None when it does not exist)."""
  if not os.path.exists(folder):
    return None
  out = {}
  for root, _, files in os.walk(folder):
    for name in files:
      path = os.path.join(root, name)
      with open(path, 'rb') as f:
        out[os.path.relpath(path, folder)] = hashlib.sha256(f.read()).hexdigest()
  return out


@pytest.fixture(scope='module')
def llff_scene(tmp_path_factory):
  folder = str(tmp_path_factory.mktemp('llff'))
  writers.write_scene(scenes.get_scene('forward'), folder, 32, fmt='llff', num_views=10,
                      factors=(2,))
  return folder


@pytest.fixture(scope='module')
def dtu_root(tmp_path_factory):
  folder = str(tmp_path_factory.mktemp('dtu'))
  writers.write_scene(scenes.get_scene('table'), folder, 16, fmt='dtu')
  return folder


# (case id, bindings, words the message must contain). Each fails before anything is written.
SETTING_CASES = [
    ('checkpoint_every_0', ['Config.checkpoint_every = 0'],
     ['Config.checkpoint_every = 0', '>= 1']),
    ('print_every_0', ['Config.print_every = 0'], ['Config.print_every = 0', '>= 1']),
    ('batch_size_0', ['Config.batch_size = 0'], ['Config.batch_size = 0', '>= 1']),
    ('batch_size_negative', ['Config.batch_size = -8'], ['Config.batch_size = -8']),
    ('batching_misspelled', ["Config.batching = 'al_images'"],
     ["Config.batching = 'al_images'", "'single_image'", "'all_images'"]),
    ('grad_accum_not_dividing', ['Config.grad_accum_steps = 3'],
     ['Config.grad_accum_steps = 3', 'divisor', '32']),
    ('grad_accum_0', ['Config.grad_accum_steps = 0'], ['Config.grad_accum_steps = 0']),
    ('lr_schedule_unknown', ["Config.lr_schedule = 'cosine'"],
     ["Config.lr_schedule = 'cosine'", "'log_linear'", "'exponential'"]),
    ('freq_reg_mode_misspelled', ["Config.freq_reg_mode = 'papr'"],
     ["Config.freq_reg_mode = 'papr'", "'paper'"]),
    ('num_samples_0', ['MipNerfModel.num_samples = 0'], ['MipNerfModel.num_samples = 0', '>= 1']),
    ('negative_learning_rate', ['Config.lr_init = -0.001'], ['Config.lr_init = -0.001', '> 0']),
    ('lr_final_0', ['Config.lr_final = 0.0'], ['Config.lr_final = 0.0', '> 0']),
    ('lr_init_beyond_float32', ['Config.lr_init = 1e39'], ['Config.lr_init = 1e+39', '< 3.4e+38']),
    ('num_test_views_0', ['Config.num_test_views = 0'], ['Config.num_test_views = 0']),
    ('empty_test_ids', ['Config.test_ids = ()'], ['Config.test_ids = ()', 'at least one']),
    ('empty_train_ids', ['Config.train_ids = []'], ['Config.train_ids = []', 'at least one']),
    ('num_train_views_0', ['Config.num_train_views = 0'], ['Config.num_train_views = 0']),
    ('render_chunk_size_0', ['Config.render_chunk_size = 0'], ['Config.render_chunk_size = 0']),
    ('max_steps_text', ["Config.max_steps = 'ten'"],
     ["Config.max_steps = 'ten'", 'wrong type', 'an integer']),
    ('max_steps_fraction', ['Config.max_steps = 5.5'], ['Config.max_steps = 5.5', 'an integer']),
    ('max_steps_0', ['Config.max_steps = 0'], ['Config.max_steps = 0', '>= 1']),
    ('max_steps_negative', ['Config.max_steps = -3'], ['Config.max_steps = -3']),
    ('max_checkpoints_0', ['Config.max_checkpoints = 0'], ['Config.max_checkpoints = 0', '>= 1']),
    ('max_consecutive_skips_0', ['Config.max_consecutive_skipped_updates = 0'],
     ['Config.max_consecutive_skipped_updates = 0']),
    ('net_width_0', ['MLP.net_width = 0'], ['MLP.net_width = 0']),
    ('matmul_dtype_unknown', ["MLP.matmul_dtype = 'float16'"],
     ["MLP.matmul_dtype = 'float16'", "'bfloat16'"]),
    ('ray_shape_unknown', ["MipNerfModel.ray_shape = 'sphere'"],
     ["MipNerfModel.ray_shape = 'sphere'", "'cone'"]),
    ('color_loss_reduction_unknown', ["Config.color_loss_reduction = 'median'"],
     ["Config.color_loss_reduction = 'median'", "'sum_channels'", "'mean'"]),
    ('density_noise_scope_unknown', ["MipNerfModel.density_noise_scope = 'ray'"],
     ["MipNerfModel.density_noise_scope = 'ray'", "'level'", "'sample'"]),
    ('kernel_init_unknown', ["MLP.kernel_init = 'xavier'"],
     ["MLP.kernel_init = 'xavier'", "'glorot_uniform'"]),
    ('depth_tv_type_unknown', ["Config.depth_tv_type = 'l3'"],
     ["Config.depth_tv_type = 'l3'", "'l1'"]),
    ('loader_unknown', ["Config.dataset_loader = 'colmap'"],
     ["Config.dataset_loader = 'colmap'", "'llff'"]),
    ('model_unknown', ["Config.model = 'nerfacto'"], ["Config.model = 'nerfacto'", "'mipnerf'"]),
    ('adam_beta2_above_1', ['Config.adam_beta2 = 1.5'], ['Config.adam_beta2 = 1.5']),
    ('freq_reg_end_ratio_above_1', ['Config.freq_reg_end_ratio = 1.5'],
     ['Config.freq_reg_end_ratio = 1.5', '[0, 1]']),
    ('freq_reg_end_both_set', ['Config.freq_reg_end_steps = 100'],
     ['Config.freq_reg_end_ratio', 'Config.freq_reg_end_steps', 'exactly one']),
    ('factor_0', ['Config.factor = 0'], ['Config.factor = 0']),
    ('bool_as_text', ["Config.white_background = 'yes'"],
     ["Config.white_background = 'yes'", 'True or False']),
    ('eval_times_negative', ['Config.eval_at_train_seconds = (-1.0,)'],
     ['Config.eval_at_train_seconds = (-1.0,)']),
    ('seed_negative', ['Config.seed = -1'], ['Config.seed = -1']),
    ('precrop_fraction_0', ['Config.precrop_fraction = 0.0'], ['Config.precrop_fraction = 0.0']),
    ('ssim_window_unknown', ["Config.ssim_window = 'box'"], ["Config.ssim_window = 'box'"]),
    ('lpips_range_unknown', ["Config.lpips_input_range = 'unit'"],
     ["Config.lpips_input_range = 'unit'"]),
    ('dtu_without_scan', ["Config.dataset_loader = 'dtu'"], ['Config.dtu_scan is not set']),
    ('checkpoint_dir_empty', ["Config.checkpoint_dir = ''"], ["Config.checkpoint_dir = ''"]),
    ('unknown_binding', ['Config.max_stepz = 3'], ['max_stepz']),
]


@pytest.mark.parametrize('bindings, words', [c[1:] for c in SETTING_CASES],
                         ids=[c[0] for c in SETTING_CASES])
def test_bad_settings_fail_before_anything_is_written(scene, tmp_path, bindings, words):
  run_dir = str(tmp_path / 'run')
  message = fails(train, argv(scene, run_dir, *bindings))
  for word in words:
    assert word in message, message
  assert not os.path.exists(run_dir)


@pytest.mark.slow
@pytest.mark.parametrize('script', [eval_script, render])
def test_eval_and_render_validate_the_same_settings(script, trained, scene):
  before = snapshot(trained)
  for bindings, words in (['Config.render_chunk_size = 0'], ['Config.render_chunk_size = 0']), (
      ["Config.max_steps = 'ten'"], ["Config.max_steps = 'ten'"]):
    message = fails(script, argv(scene, trained, *bindings))
    assert all(w in message for w in words), message
  assert snapshot(trained) == before


def test_gin_files_that_are_missing_or_include_a_missing_file(scene, tmp_path):
  run_dir = str(tmp_path / 'run')
  message = fails(train, argv(scene, run_dir, gin_configs=[str(tmp_path / 'nope.gin')]))
  assert 'nope.gin' in message
  including = tmp_path / 'including.gin'
  including.write_text("include 'not_there.gin'\nConfig.max_steps = 3\n")
  message = fails(train, argv(scene, run_dir, gin_configs=[DEMO, str(including)]))
  assert 'not_there.gin' in message and 'including.gin' in message
  assert not os.path.exists(run_dir)


def edit_json(path, edit):
  with open(path) as f:
    meta = json.load(f)
  edit(meta)
  with open(path, 'w') as f:
    json.dump(meta, f)


@pytest.fixture
def scene_copy(scene, tmp_path):
  folder = str(tmp_path / 'scene')
  shutil.copytree(scene, folder)
  return folder


def _scale_rotation(meta):
  meta['frames'][1]['transform_matrix'] = (
      np.asarray(meta['frames'][1]['transform_matrix']) @ np.diag([2.0, 1, 1, 1])).tolist()


BLENDER_BREAKS = [
    ('camera_angle_0', lambda m: m.update(camera_angle_x=0.0), ['camera_angle_x = 0.0', '(0, pi)']),
    ('camera_angle_negative', lambda m: m.update(camera_angle_x=-0.5), ['camera_angle_x = -0.5']),
    ('camera_angle_text', lambda m: m.update(camera_angle_x='wide'), ["camera_angle_x = 'wide'"]),
    ('rotation_scaled', _scale_rotation, ['frame 1', 'not a rotation']),
    ('pose_nan', lambda m: m['frames'][0].update(transform_matrix=[[float('nan')] * 4] * 4),
     ['frame 0', 'not finite']),
]


@pytest.mark.parametrize('edit, words', [b[1:] for b in BLENDER_BREAKS],
                         ids=[b[0] for b in BLENDER_BREAKS])
def test_degenerate_blender_cameras_name_the_file_and_frame(scene_copy, tmp_path, edit, words):
  source = os.path.join(scene_copy, 'transforms_train.json')
  edit_json(source, edit)
  run_dir = str(tmp_path / 'run')
  message = fails(train, argv(scene_copy, run_dir))
  assert source in message and all(w in message for w in words), message
  assert not os.path.exists(run_dir)


def test_a_depth_file_with_nan_names_itself(scene_copy, tmp_path):
  path = os.path.join(scene_copy, 'train', 'r_2_depth.npy')
  depth = np.load(path)
  depth[3, 3] = np.nan
  np.save(path, depth)
  message = fails(train, argv(scene_copy, str(tmp_path / 'run')))
  assert os.path.normpath(message.split()[1].rstrip(':')) == path and 'NaN' in message, message
  assert not os.path.exists(tmp_path / 'run')


def _zero_rotation(table):
  table[3, [0, 1, 2, 5, 6, 7, 10, 11, 12]] = 0.0


def _skewed_rotation(table):
  table[3, [0, 5, 10]] *= 1.5


def _zero_focal(table):
  table[2, 14] = 0.0


LLFF_BREAKS = [('focal_0', _zero_focal, ['frame 2', 'focal length 0.0']),
               ('rotation_zero', _zero_rotation, ['frame 3', 'not a rotation']),
               ('rotation_skewed', _skewed_rotation, ['frame 3', 'not a rotation'])]


@pytest.mark.parametrize('edit, words', [b[1:] for b in LLFF_BREAKS],
                         ids=[b[0] for b in LLFF_BREAKS])
def test_degenerate_llff_cameras_name_the_file_and_frame(llff_scene, tmp_path, edit, words):
  folder = str(tmp_path / 'llff')
  shutil.copytree(llff_scene, folder)
  path = os.path.join(folder, 'poses_bounds.npy')
  table = np.load(path)
  edit(table)
  np.save(path, table)
  run_dir = str(tmp_path / 'run')
  message = fails(train, argv(folder, run_dir, "Config.dataset_loader = 'llff'",
                              'Config.factor = 2'))
  assert path in message and all(w in message for w in words), message
  assert not os.path.exists(run_dir)


def test_a_degenerate_dtu_projection_names_its_file(dtu_root, tmp_path):
  folder = str(tmp_path / 'dtu')
  shutil.copytree(dtu_root, folder)
  path = os.path.join(folder, 'Calibration', 'cal18', 'pos_004.txt')
  with open(path, 'w') as f:
    f.write('0 0 0 0\n0 0 0 0\n0 0 0 0\n')
  run_dir = str(tmp_path / 'run')
  message = fails(train, argv(os.path.join(folder, 'Rectified'), run_dir,
                              "Config.dataset_loader = 'dtu'", 'Config.dtu_scan = 8',
                              'Config.factor = 4'))
  assert path in message and 'degenerate' in message, message
  assert not os.path.exists(run_dir)


@pytest.mark.slow
@pytest.mark.parametrize('script', [eval_script, render])
def test_a_mistyped_checkpoint_folder_is_not_created(script, scene, trained):
  typo = trained + '_typo'
  message = fails(script, argv(scene, typo))
  assert typo in message and 'no such folder' in message
  assert not os.path.exists(typo)


@pytest.mark.slow
def test_compare_checks_every_folder_before_rendering(scene, trained):
  before = snapshot(trained)
  typo = trained + '_typo'
  message = fails(render, ['--compare_checkpoint_dirs', trained, typo, '--gin_bindings',
                           f"Config.data_dir = '{scene}'"])
  assert typo in message
  assert snapshot(trained) == before and not os.path.exists(typo)  # run A was not rendered


@pytest.mark.slow
def test_eval_refuses_a_run_of_other_data(scene, trained, llff_scene, tmp_path):
  before = snapshot(trained)
  message = fails(eval_script, argv(llff_scene, trained, "Config.dataset_loader = 'llff'",
                                    'Config.factor = 2'))
  assert "trained on blender scene" in message and 'llff scene' in message, message
  assert '--force' in message
  other = str(tmp_path / 'other_scene')
  shutil.copytree(scene, other)
  message = fails(eval_script, argv(other, trained))
  assert repr(os.path.basename(scene)) in message and "'other_scene'" in message, message
  assert snapshot(trained) == before


@pytest.mark.slow
@pytest.mark.parametrize('script', [train, eval_script])
def test_another_model_shape_names_the_setting(script, scene, trained):
  before = snapshot(trained)
  message = fails(script, argv(scene, trained, 'MLP.net_width = 32', 'Config.max_steps = 6'))
  assert 'MLP.net_width = 16 in' in message and 'config.gin but 32 now' in message, message
  assert snapshot(trained) == before


@pytest.mark.slow
def test_a_second_train_on_a_locked_folder_names_the_holder(scene, trained):
  before = snapshot(trained)
  with run_lock.RunLock(trained):  # Another holder (a second open file description).
    message = fails(train, argv(scene, trained, 'Config.max_steps = 6'))
  assert 'in use by another train.py' in message and f'pid {os.getpid()}' in message, message
  assert snapshot(trained) == before


@pytest.mark.slow
def test_a_corrupt_clock_file_names_itself(scene, trained, tmp_path):
  run_dir = str(tmp_path / 'run')
  shutil.copytree(trained, run_dir)
  clock = os.path.join(run_dir, 'train_clock.json')
  with open(clock, 'w') as f:
    f.write('{"steps": [1, 2')
  before = snapshot(run_dir)
  message = fails(train, argv(scene, run_dir, 'Config.max_steps = 6'))
  assert clock in message and 'delete it' in message
  assert snapshot(run_dir) == before


@pytest.mark.slow
def test_a_finished_run_is_left_alone(scene, trained, capsys):
  before = snapshot(trained)
  train.main(argv(scene, trained))  # max_steps 4: already reached.
  assert 'nothing to train' in capsys.readouterr().out
  assert snapshot(trained) == before


# Real processes: the whole stderr is the one line (no traceback, no other output but tqdm's).
SUBPROCESS_CASES = [
    ('train.py', ['Config.checkpoint_every = 0'], 'Config.checkpoint_every = 0'),
    ('train.py', ["Config.max_steps = 'ten'"], "Config.max_steps = 'ten'"),
    ('train.py', ['Config.max_checkpoints = 0'], 'Config.max_checkpoints = 0'),
    ('eval.py', ["Config.batching = 'x'"], "Config.batching = 'x'"),
    ('render.py', ['MipNerfModel.num_samples = 0'], 'MipNerfModel.num_samples = 0'),
]


@pytest.mark.slow
def test_the_scripts_print_one_line_and_exit_1(scene, tmp_path):
  env = dict(os.environ, PYTHONUNBUFFERED='1')
  procs = []
  for k, (script, bindings, words) in enumerate(SUBPROCESS_CASES):
    run_dir = str(tmp_path / f'run{k}')
    procs.append((subprocess.Popen([sys.executable, os.path.join(ROOT, script)]
                                   + argv(scene, run_dir, *bindings), cwd=ROOT, env=env,
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True),
                  run_dir, words))
  for proc, run_dir, words in procs:
    out, err = proc.communicate(timeout=120)
    lines = [line for line in err.splitlines() if line.strip()]
    assert proc.returncode == 1, err
    assert len(lines) == 1 and lines[0].startswith('error: ') and words in lines[0], err
    assert not out.strip() and not os.path.exists(run_dir)
