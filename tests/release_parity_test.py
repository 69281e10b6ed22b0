"""Tests of the release-parity settings: the paper configs' release behaviours, corrected.gin,
scripts/release_parity.py's runs, and that docs/release_differences.md names only real switches."""
import dataclasses
import os
import re

import pytest

from internal.config import configs
from internal.core import models
from scripts import release_parity

DOC = os.path.join(os.path.dirname(configs.CONFIG_DIR), 'docs', 'release_differences.md')


def _config_file(name):
  return os.path.join(configs.CONFIG_DIR, name)


def _model_field(config_files, name):
  """A MipNerfModel / MLP field after parsing `config_files` (as gin resolves it)."""
  configs.load_config([_config_file(f) for f in config_files])
  return getattr(models.MipNerfModel(), name) if name != 'kernel_init' else models.MLP().kernel_init


@pytest.mark.parametrize('name', ['dtu_3_freenerf.gin', 'llff_9_mipnerf.gin', 'dtu_6_regnerf.gin'])
def test_paper_configs_train_as_the_release(name):
  config = configs.load_config([_config_file(name)])
  assert config.color_loss_reduction == 'sum_channels'
  assert config.grad_max_val == 0.1 and config.grad_max_norm == 0.1
  assert _model_field([name], 'density_noise_scope') == 'level'
  assert _model_field([name], 'kernel_init') == 'glorot_uniform'
  corrected = [name, 'corrected.gin']
  assert _model_field(corrected, 'density_noise_scope') == 'sample'
  assert configs.load_config([_config_file(f) for f in corrected]).freq_reg_mode == 'paper'


def test_regnerf_llff_keeps_the_releases_zeroed_depth_smoothness_and_far_anneal():
  llff = configs.load_config([_config_file('llff_3_regnerf.gin')])
  assert llff.depth_tv_acc_weight == 0.0 and llff.anneal_near_far_mid == 1.0
  assert llff.anneal_near_far_steps == 512 and llff.anneal_near_far_fraction == 0.0001
  dtu = configs.load_config([_config_file('dtu_3_regnerf.gin')])
  assert dtu.depth_tv_acc_weight == 1.0 and dtu.anneal_near_far_mid == 0.5
  fixed = configs.load_config([_config_file('llff_3_regnerf.gin'), _config_file('corrected.gin')])
  assert fixed.depth_tv_acc_weight == 1.0


def test_blender_nerf_uses_the_per_channel_mse():
  assert configs.load_config([_config_file('blender_8_nerf.gin')]).color_loss_reduction == 'mean'


@pytest.mark.parametrize('method', release_parity.METHODS)
def test_parity_runs_are_the_paper_configs_at_the_issue_scale(method, tmp_path):
  train_cmd, eval_cmd = release_parity.commands(method, '/data/scene', str(tmp_path / 'run'), 1)
  assert train_cmd[1].endswith('train.py') and eval_cmd[1].endswith('eval.py')
  files = train_cmd[train_cmd.index('--gin_configs') + 1:train_cmd.index('--gin_bindings')]
  bindings = train_cmd[train_cmd.index('--gin_bindings') + 1:]
  config = configs.load_config(files, bindings)
  assert files == [_config_file(f'dtu_3_{method}.gin')]
  assert (config.max_steps, config.batch_size, config.factor, config.seed) == (1500, 512, 2, 1)
  assert config.test_ids == (1, 2, 9, 10, 11) and not config.skip_nonfinite_updates
  assert config.data_dir == '/data/scene/Rectified' and config.dtu_scan == 8
  model = models.MipNerfModel()
  assert model.num_samples == 48 and model.density_noise_scope == 'level'
  mlp = models.MLP()
  assert (mlp.net_depth, mlp.net_width, mlp.net_width_condition) == (8, 128, 64)
  assert config.freq_reg == (method == 'freenerf')
  if method == 'freenerf':
    assert config.freq_reg_mode == 'release_jax' and config.occ_wb_prior


def test_parity_table_lists_seeds_and_means():
  rows = [{'run': f'freenerf_seed{s}', 'psnr': p, 'object_psnr': o, 'object_depth_median_rel': d}
          for s, p, o, d in ((0, 17.0, 14.0, 0.10), (1, 18.0, 15.0, 0.20))]
  release = [{'run': 'mipnerf_seed0', 'psnr': 7.83, 'object_psnr': 9.2,
              'object_depth_median_rel': 0.52}]
  text = release_parity.table(rows, release)
  assert '| release | mipnerf | 1 | 7.83 | 9.20 | 0.52 |' in text
  assert '| ours | freenerf | 2 | 17.00 / 18.00 (mean 17.50) | 14.00 / 15.00 (mean 14.50) |' in text
  assert 'ours | mipnerf' not in text


def test_release_differences_doc_names_only_real_settings():
  """Every `Config.x`, `MipNerfModel.x` and `MLP.x` the doc names is a field, and every binding
  of corrected.gin is explained in it."""
  with open(DOC) as f:
    doc = f.read()
  fields = {'Config': {f.name for f in dataclasses.fields(configs.Config)},
            'MipNerfModel': {f.name for f in dataclasses.fields(models.MipNerfModel)},
            'MLP': {f.name for f in dataclasses.fields(models.MLP)}}
  named = re.findall(r'\b(Config|MipNerfModel|MLP)\.([a-z_]+)', doc)
  assert len(named) > 10
  for owner, name in named:
    assert name in fields[owner], f'{owner}.{name}'
  with open(_config_file('corrected.gin')) as f:
    bindings = re.findall(r'^(\w+\.\w+) =', f.read(), flags=re.M)
  assert len(bindings) >= 5
  for binding in bindings:
    assert binding.split('.')[1] in doc, binding


def test_a_run_counts_as_done_only_with_metrics_of_its_last_step(tmp_path):
  import json
  assert release_parity._final_metrics(str(tmp_path)) is None
  metrics = {'run_info': {'step': 1000, 'max_steps': 1500}, 'mean': {'psnr': 12.0}}
  (tmp_path / 'metrics.json').write_text(json.dumps(metrics))
  assert release_parity._final_metrics(str(tmp_path)) is None  # a timed evaluation mid-run
  metrics['run_info']['step'] = 1500
  (tmp_path / 'metrics.json').write_text(json.dumps(metrics))
  assert release_parity._final_metrics(str(tmp_path)) == {'psnr': 12.0}
