"""eval.py's scoring and bookkeeping (no rendering): object metrics, run_info, options."""
import dataclasses
import json
import os
import types

import numpy as np
import pytest

from internal.config import configs
from internal.core import errors
from internal.run import evaluation
from internal.run import experiment
from tests.helpers import lpips_fixture
from tests.helpers import script_runs


def fake_views(masks):
  rng = np.random.default_rng(0)
  images = rng.random((2, 20, 24, 3))
  return types.SimpleNamespace(images=images, names=('a', 'b'), depths=None, masks=masks)


def test_score_adds_object_metrics_only_with_masks():
  out = {'rgb': np.clip(fake_views(None).images[1] + 0.1, 0, 1)}
  plain = evaluation.score(out, fake_views(None), 1, lpips_fn=lambda a, b: 0.25)
  assert plain['name'] == 'b' and plain['lpips'] == 0.25 and plain['average'] > 0
  assert not any(k.startswith('object_') for k in plain)
  masks = np.zeros((2, 20, 24), bool)
  masks[1, 5:15, 4:20] = True
  masked = evaluation.score(out, fake_views(masks), 1, lpips_fn=lambda a, b: 0.25)
  assert {'object_psnr', 'object_ssim', 'object_lpips', 'object_average'} <= set(masked)
  assert masked['psnr'] == plain['psnr']


@pytest.mark.parametrize('bindings, method', [
    ({}, 'freenerf'), ({'freq_reg': False}, 'freenerf'),
    ({'freq_reg': False, 'occ_reg_mult': 0.0}, 'mipnerf'),
    ({'freq_reg': False, 'occ_reg_mult': 0.0, 'method_name': 'regnerf'}, 'regnerf')])
def test_method_name(bindings, method):
  config = dataclasses.replace(configs.Config(), data_dir='/data/dtu/scan8/', **bindings)
  assert evaluation.run_info(config, 7)['method'] == method


def test_run_info_and_options_are_json_ready():
  config = dataclasses.replace(configs.Config(), data_dir='/data/dtu/scan8/', train_ids=(25, 22),
                               lpips_input_range='released', ssim_window='gaussian')
  info, options = evaluation.run_info(config, 7), evaluation.eval_options(config)
  assert info['scene'] == 'scan8' and info['num_train_views'] == 2 and info['step'] == 7
  assert options['lpips_input_range'] == 'released' and options['ssim_window'] == 'gaussian'
  assert 'dtu_resize_mode' in options
  json.dumps({'run_info': info, 'options': options})


def test_bad_metric_options_raise_before_rendering():
  config = dataclasses.replace(configs.Config(), ssim_window='box')
  with pytest.raises(configs.ConfigError, match='ssim_window'):
    evaluation.make_lpips_fn(config)
  config = dataclasses.replace(configs.Config(), lpips_input_range='unit')
  with pytest.raises(configs.ConfigError, match='lpips_input_range'):
    evaluation.make_lpips_fn(config)
  config = dataclasses.replace(configs.Config(), compute_lpips=False, lpips_input_range='unit')
  assert evaluation.make_lpips_fn(config) is None  # not checked when LPIPS is off


@pytest.mark.parametrize('input_range', ['standard', 'released'])
def test_the_lpips_of_the_evaluation_follows_the_configs_input_range(input_range):
  """Config.lpips_input_range reaches the network: the fixture pairs score as the reference
  PyTorch lpips 0.1.4 did in that range (tests/helpers/lpips_fixture.py)."""
  reference = lpips_fixture.load()
  config = dataclasses.replace(configs.Config(), lpips_input_range=input_range)
  scores = evaluation.make_lpips_fn(config)(reference['x0'], reference['x1'])
  np.testing.assert_allclose(scores, reference['scores']['float32'][input_range], rtol=1e-5)


def test_mean_metrics_skip_images_without_a_metric():
  per_image = [{'name': 'a', 'psnr': 10.0, 'depth_mae': 0.5}, {'name': 'b', 'psnr': 20.0},
               {'name': 'c', 'psnr': 30.0, 'depth_mae': 1.5, 'lpips': None}]
  assert evaluation.mean_metrics(per_image) == {'psnr': 20.0, 'depth_mae': 1.0}


def test_cost_metrics_state_the_checkpoints_training_time():
  record = {'train_seconds': 12.5, 'compile_seconds': 3.0, 'eval_seconds': 1.0}
  assert evaluation.cost_metrics(record, 40) == {
      'train_steps': 40, 'train_seconds': 12.5, 'compile_seconds': 3.0, 'train_eval_seconds': 1.0}
  assert evaluation.cost_metrics(None, 40)['train_seconds'] is None


def test_non_finite_renders_are_refused_before_any_metric_is_written():
  out = {'rgb': np.zeros((2, 2, 3)), 'acc': np.ones((2, 2)), 'distance': np.ones((2, 2))}
  evaluation.check_finite(out, 'r_0', 7)
  out['rgb'][1, 1, 2] = np.nan
  with pytest.raises(errors.EvaluationError, match='step 7 renders non-finite rgb for test view '
                                                   'r_0'):
    evaluation.check_finite(out, 'r_0', 7)


def test_undefined_metrics_are_skipped_in_means_and_written_as_null(tmp_path):
  per_image = [{'name': 'a', 'psnr': 10.0, 'depth_mae': float('nan')},
               {'name': 'b', 'psnr': 20.0, 'depth_mae': 2.0}]
  summary = evaluation.mean_metrics(per_image)
  assert summary == {'psnr': 15.0, 'depth_mae': 2.0}
  evaluation.write_results(per_image, summary, str(tmp_path))
  text = (tmp_path / 'metrics.json').read_text()
  assert 'NaN' not in text and json.loads(text)['per_image'][0]['depth_mae'] is None
  assert sorted(os.listdir(tmp_path)) == ['metrics.csv', 'metrics.json']  # no temporary file


def test_eval_factor_scores_test_views_at_a_lower_resolution(scene):
  bindings = [f"Config.data_dir = '{scene}'", *script_runs.TINY]
  full = experiment.load_views(configs.load_config([script_runs.DEMO], bindings), 'test')
  half = experiment.load_views(
      configs.load_config([script_runs.DEMO], bindings + ['Config.eval_factor = 2']), 'test')
  assert (half.h, half.w, half.focal) == (full.h // 2, full.w // 2, full.focal / 2)
  np.testing.assert_allclose(half.images[0, 0, 0],
                             full.images[0, :2, :2].reshape(-1, 3).mean(0), rtol=1e-6)
  train = experiment.load_views(
      configs.load_config([script_runs.DEMO], bindings + ['Config.eval_factor = 2']), 'train')
  assert train.w == full.w  # Training views keep their resolution.
  with pytest.raises(errors.ConfigError, match='Config.eval_factor = 32'):
    experiment.load_views(
        configs.load_config([script_runs.DEMO], bindings + ['Config.eval_factor = 32']), 'test')
