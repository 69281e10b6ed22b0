"""What the shipped gin files mean: every paper config resolves to the paper's settings for its
dataset, method and view count (the supplement's protocol, not the files' own numbers), and the
settings shared through configs/base.gin are bound there once."""
import dataclasses
import glob
import os
import re

import pytest

from internal.config import configs
from internal.config import gin_setup
from internal.config import saved_config
from internal.core import models
from internal.run import evaluation
from internal.run import experiment

CONFIG_DIR = configs.CONFIG_DIR
GIN_FILES = sorted(glob.glob(os.path.join(CONFIG_DIR, '*.gin')))
BASE = os.path.join(CONFIG_DIR, 'base.gin')
PAPER_CONFIG = re.compile(r'^(dtu|llff|blender)_\d+_[a-z_]+\.gin$')
PAPER_CONFIGS = sorted(os.path.basename(p) for p in GIN_FILES
                       if PAPER_CONFIG.match(os.path.basename(p)))

# Image sizes after downsampling (DTU 1200x1600 / 4, LLFF images_8/) and the 500-epoch schedule.
IMAGE_PIXELS = {'dtu': 300 * 400, 'llff': 378 * 504}
EPOCHS, BATCH = 500, 4096
# T_reg / T of the frequency mask per number of views (DTU and LLFF).
END_RATIO = {3: 0.9, 6: 0.7, 9: 0.5}

# mip-NeRF trained with the RegNeRF codebase (DTU, LLFF and the mip-NeRF Blender rows).
MIPNERF_OPTIMIZATION = {
    'Config.model': 'mipnerf', 'Config.batching': 'single_image', 'Config.batch_size': 4096,
    'Config.lr_schedule': 'log_linear', 'Config.lr_init': 2e-3, 'Config.lr_final': 2e-5,
    'Config.lr_delay_steps': 512, 'Config.lr_delay_mult': 0.01, 'Config.grad_max_val': 0.1,
    'Config.grad_max_norm': 0.1, 'Config.coarse_loss_mult': 0.1,
    'Config.color_loss_reduction': 'sum_channels',
    'MipNerfModel.num_levels': 2, 'MipNerfModel.num_samples': 128,
    'MipNerfModel.max_deg_point': 16, 'MipNerfModel.deg_view': 4,
    'MipNerfModel.append_identity': True, 'MipNerfModel.density_bias': -1.0,
    'MipNerfModel.density_noise': 1.0, 'MipNerfModel.rgb_padding': 0.001,
    'MipNerfModel.resample_padding': 0.01, 'MipNerfModel.stop_level_grad': True,
    'MLP.net_depth': 8, 'MLP.net_width': 256, 'MLP.skip_layer': 4, 'MLP.net_depth_condition': 1,
    'MLP.net_width_condition': 128}
# Plain NeRF with the DietNeRF / NeRF PyTorch settings (the NeRF Blender rows).
NERF_OPTIMIZATION = {
    'Config.model': 'nerf', 'Config.batching': 'single_image', 'Config.batch_size': 1024,
    'Config.lr_schedule': 'exponential', 'Config.lr_init': 5e-4, 'Config.lr_decay_rate': 0.1,
    'Config.lr_decay_steps': 500000, 'Config.lr_delay_steps': 0, 'Config.grad_max_val': 0.0,
    'Config.grad_max_norm': 0.0, 'Config.coarse_loss_mult': 1.0,
    'Config.color_loss_reduction': 'mean', 'Config.precrop_steps': 500,
    'Config.precrop_fraction': 0.5,
    'NerfModel.num_coarse_samples': 64, 'NerfModel.num_fine_samples': 128,
    'NerfModel.max_deg_point': 10, 'NerfModel.deg_view': 4, 'NerfModel.append_identity': True,
    'NerfModel.encoding_layout': 'by_band', 'MLP.net_depth': 8, 'MLP.net_width': 256,
    'MLP.skip_layer': 4, 'MLP.net_depth_condition': 1, 'MLP.net_width_condition': 128}
# The project's logging cadence at paper scale (no paper number: what base.gin sets).
LOGGING = {'Config.checkpoint_every': 5000, 'Config.print_every': 100,
           'Config.visualize_every': 10000}
NO_REGULARIZER = {'Config.freq_reg': False, 'Config.occ_reg_mult': 0.0,
                  'Config.depth_tv_mult': 0.0, 'Config.anneal_near_far_steps': 0}


def _dataset_settings(dataset, views):
  """The data protocol of `dataset` with `views` training views (the release's paper runs)."""
  if dataset == 'blender':
    return {'Config.dataset_loader': 'blender', 'Config.factor': 2,
            'Config.white_background': True, 'Config.num_train_views': 8,
            'Config.train_ids': None, 'Config.max_steps': 200000,
            'MipNerfModel.ray_shape': 'cone'}
  settings = {
      'Config.dataset_loader': dataset, 'Config.factor': 4 if dataset == 'dtu' else 8,
      'Config.white_background': False, 'Config.num_train_views': views,
      'Config.train_ids': None,  # configs/splits.json's first `views` ids
      'Config.max_steps': round(EPOCHS * views * IMAGE_PIXELS[dataset] / BATCH),
      'Config.lpips_input_range': 'released',
      'MipNerfModel.ray_shape': 'cone' if dataset == 'dtu' else 'cylinder'}
  if dataset == 'dtu':
    settings['Config.dtu_resize_mode'] = 'released'  # the release's bilinear resize
  return settings


def _method_settings(dataset, views, method):
  """The regularizers of `method` as the paper's tables (the released code) set them."""
  if method in ('mipnerf', 'nerf'):
    return dict(NO_REGULARIZER)
  if method == 'regnerf':
    llff = dataset == 'llff'
    return {'Config.freq_reg': False, 'Config.occ_reg_mult': 0.0,
            'Config.depth_tv_mult': 400.0, 'Config.depth_tv_mult_final': 0.1,
            'Config.depth_tv_anneal_steps': 512, 'Config.depth_tv_type': 'l2',
            'Config.depth_tv_acc_weight': 0.0 if llff else 1.0, 'Config.patch_size': 8,
            'Config.patch_batch_size': 64, 'Config.anneal_near_far_steps': 512 if llff else 256,
            'Config.anneal_near_far_fraction': 1e-4 if llff else 0.5,
            'Config.anneal_near_far_mid': 1.0 if llff else 0.5}
  freenerf = {'Config.freq_reg': True, 'Config.freq_reg_end_steps': None,
              'Config.occ_reg_mult': 0.01, 'Config.depth_tv_mult': 0.0}
  if dataset == 'blender':  # the released Blender defaults: T_reg 90 %, M = 20
    mode = 'release_torch' if method == 'freenerf_nerf' else 'paper'
    return dict(freenerf, **{'Config.freq_reg_mode': mode, 'Config.freq_reg_end_ratio': 0.9,
                             'Config.occ_reg_range': 20, 'Config.occ_wb_prior': False})
  dtu = dataset == 'dtu'
  return dict(freenerf, **{'Config.freq_reg_mode': 'release_jax',
                           'Config.freq_reg_end_ratio': END_RATIO[views],
                           'Config.occ_reg_range': 10 if dtu else 20, 'Config.occ_wb_prior': dtu,
                           'Config.occ_wb_range': 15})


def expected_settings(name):
  """{'Selector.param': value} the paper needs of configs/`name` (dataset_views_method.gin)."""
  dataset, views, method = re.match(r'^([a-z]+)_(\d+)_([a-z_]+)\.gin$', name).groups()
  views = int(views)
  nerf = method in ('nerf', 'freenerf_nerf')
  expected = dict(NERF_OPTIMIZATION if nerf else MIPNERF_OPTIMIZATION, **LOGGING)
  expected.update(_dataset_settings(dataset, views))
  expected.update(_method_settings(dataset, views, method))
  expected['method'] = method  # the label metrics.json and the tables group runs by
  if nerf:
    expected.pop('MipNerfModel.ray_shape')
  return expected


def resolved(files):
  """{'Selector.param': value} of the Config, the configured model and MLP after `files`, and
  the run's method label ('method')."""
  config = configs.load_config([os.path.join(CONFIG_DIR, f) for f in files])
  out = {'method': evaluation.method_name(config)}
  for obj in (config, experiment.build_model(config), models.MLP()):
    name = type(obj).__name__
    out.update({f'{name}.{f.name}': getattr(obj, f.name) for f in dataclasses.fields(obj)
                if f.name not in ('parent', 'name')})
  return out


def _mismatches(expected, actual):
  return {k: (v, actual.get(k, '<missing>')) for k, v in expected.items()
          if actual.get(k, '<missing>') != v}


@pytest.mark.parametrize('path', GIN_FILES, ids=os.path.basename)
def test_every_gin_file_parses(path):
  config = configs.load_config([path])
  assert config.batch_size > 0 and config.max_steps > 0


def test_the_paper_configs_are_the_papers_tables():
  assert PAPER_CONFIGS == sorted(
      [f'{d}_{v}_{m}.gin' for d in ('dtu', 'llff') for v in (3, 6, 9)
       for m in ('freenerf', 'mipnerf', 'regnerf')] +
      [f'blender_8_{m}.gin' for m in ('freenerf', 'freenerf_nerf', 'mipnerf', 'nerf')])


@pytest.mark.parametrize('name', PAPER_CONFIGS)
def test_paper_config_resolves_to_the_papers_settings(name):
  """Each expected value comes from the protocol (e.g. steps = 500 epochs of the views' pixels
  at 4096 rays), so a wrong binding in any file a paper config includes fails here."""
  assert _mismatches(expected_settings(name), resolved([name])) == {}


# What corrected.gin switches from the release's behaviour to the intended one.
CORRECTED = {'Config.freq_reg_mode': 'paper', 'Config.dtu_resize_mode': 'area',
             'Config.lpips_input_range': 'standard', 'Config.depth_tv_acc_weight': 1.0,
             'MipNerfModel.density_noise_scope': 'sample'}


@pytest.mark.parametrize('name', PAPER_CONFIGS)
def test_corrected_include_switches_only_the_release_behaviours(name):
  release, corrected = resolved([name]), resolved([name, 'corrected.gin'])
  expected = dict(release, **{k: v for k, v in CORRECTED.items() if k in release})
  assert _mismatches(expected, corrected) == {}


def _own_bindings(path):
  with open(path) as f:
    return saved_config.parse_bindings(f.read(), path)


def _includes_base(path):
  """True when `path` includes base.gin, directly or through the files it includes."""
  for name in gin_setup.includes(path):
    found = gin_setup.find_include(name, [CONFIG_DIR])
    if os.path.abspath(found) == os.path.abspath(BASE) or _includes_base(found):
      return True
  return False


def test_each_dataset_file_includes_the_base_first():
  for dataset in ('dtu', 'llff', 'blender'):
    path = os.path.join(CONFIG_DIR, f'{dataset}.gin')
    assert gin_setup.includes(path)[:1] == ['base.gin'], path
  assert all(_includes_base(os.path.join(CONFIG_DIR, name)) for name in PAPER_CONFIGS)


def test_base_bindings_are_what_the_paper_needs():
  """Every binding of base.gin is a setting the paper's mip-NeRF runs need (or the logging
  cadence), with that value."""
  base = _own_bindings(BASE)
  required = dict(MIPNERF_OPTIMIZATION, **LOGGING)
  assert base and {k: v for k, v in base.items() if required.get(k, '<none>') != v} == {}


def test_no_file_repeats_a_base_binding():
  """A file that includes base.gin binds a base setting only to change it."""
  base = _own_bindings(BASE)
  repeats = {}
  for path in GIN_FILES:
    if path != BASE and _includes_base(path):
      same = sorted(k for k, v in _own_bindings(path).items() if k in base and base[k] == v)
      if same:
        repeats[os.path.basename(path)] = same
  assert repeats == {}
