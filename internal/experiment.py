"""The one setup path shared by train.py, eval.py and render.py.

Flags -> Config -> dataset views -> model -> TrainState (fresh or restored) -> jitted functions.
"""
import argparse
import os
import sys

import jax

from internal import checkpoints
from internal import configs
from internal import datasets
from internal import dtu
from internal import llff
from internal import models
from internal import nerf_model
from internal import random_poses
from internal import train_utils
from internal.synthetic import scenes as synthetic_scenes
from internal.synthetic import writers as synthetic_writers



def _blender(config, split):
  kwargs = dict(factor=config.factor, white_background=config.white_background)
  if split == 'train':
    kwargs.update(num_train_views=config.num_train_views, train_ids=config.train_ids)
  elif split == 'test':
    kwargs.update(num_test_views=config.num_test_views)
  return datasets.load_blender(config.data_dir, split, **kwargs)


def _dtu(config, split):
  if config.dtu_scan is None:
    raise datasets.DatasetError('Config.dtu_scan is not set; bind it to a scan number such as 8.')
  return dtu.load_dtu(config.data_dir, split, config.dtu_scan, factor=config.factor,
                      num_train_views=config.num_train_views, train_ids=config.train_ids,
                      test_ids=config.test_ids, light=config.dtu_light,
                      resize_mode=config.dtu_resize_mode, mask_dir=config.dtu_mask_dir)


def _llff(config, split):
  return llff.load_llff(config.data_dir, split, factor=config.factor,
                        num_train_views=config.num_train_views, train_ids=config.train_ids,
                        test_ids=config.test_ids, llff_hold=config.llff_hold)


# Config.dataset_loader -> (config, split) -> Views.
LOADERS = {'blender': _blender, 'dtu': _dtu, 'llff': _llff}


def parse_flags(description, argv=None, extra_flags=None, require_checkpoint_dir=True):
  """Parses --gin_configs / --gin_bindings (plus script flags) and loads the Config.

  Exits with one line naming the problem when the configuration is bad (or, when
  `require_checkpoint_dir`, when Config.checkpoint_dir is unset).
  """
  parser = argparse.ArgumentParser(description=description)
  parser.add_argument('--gin_configs', nargs='+', action='extend', default=[],
                      help='gin files, applied in order')
  parser.add_argument('--gin_bindings', nargs='+', action='extend', default=[],
                      help="extra bindings such as \"Config.max_steps = 100\"")
  if extra_flags:
    extra_flags(parser)
  args = parser.parse_args(argv)
  try:
    config = configs.load_config(args.gin_configs, args.gin_bindings)
  except configs.ConfigError as e:
    sys.exit(f'error: {e}')
  if config.checkpoint_dir is None and require_checkpoint_dir:
    sys.exit('error: Config.checkpoint_dir is not set; bind it in a gin file or with '
             '--gin_bindings "Config.checkpoint_dir = \'DIR\'".')
  return args, config


def load_run_config(run_dir, gin_bindings=()):
  """The Config of a finished run: its saved `config.gin`, then `gin_bindings`, in `run_dir`.

  Config.checkpoint_dir becomes `run_dir`. Exits with one line when the file is missing or bad.
  """
  path = os.path.join(run_dir, 'config.gin')
  if not os.path.isfile(path):
    sys.exit(f'error: {path} is missing; train.py writes it next to the checkpoints of a run.')
  bindings = list(gin_bindings) + [f'Config.checkpoint_dir = {os.path.abspath(run_dir)!r}']
  try:
    return configs.load_config([path], bindings)
  except configs.ConfigError as e:
    sys.exit(f'error: {path}: {e}')


def load_views(config, split):
  """Loads `split` of the configured dataset; a DatasetError exits with its one line."""
  if config.dataset_loader not in LOADERS:
    sys.exit(f'error: Config.dataset_loader = {config.dataset_loader!r} is unknown; use one of '
             f'{sorted(LOADERS)}.')
  if config.data_dir is None:
    sys.exit('error: Config.data_dir is not set; bind it to a scene folder.')
  ensure_synthetic_scene(config)
  try:
    return LOADERS[config.dataset_loader](config, split)
  except datasets.DatasetError as e:
    sys.exit(f'error: {e}')


def ensure_synthetic_scene(config):
  """Generates config.synthetic_scene into an empty or missing data_dir (the demo's first run)."""
  if config.synthetic_scene is None:
    return
  if os.path.isdir(config.data_dir) and os.listdir(config.data_dir):
    return
  # The DTU layout puts scans under <root>/Rectified, cameras under <root>/Calibration.
  root = config.data_dir
  kwargs = {}
  if config.dataset_loader == 'dtu':
    root = os.path.dirname(os.path.normpath(config.data_dir))
    kwargs = {'scan': config.dtu_scan}
  elif config.dataset_loader == 'llff':
    kwargs = {'factors': (config.factor,)}
  print(f'Generating synthetic scene {config.synthetic_scene!r} at {config.synthetic_res}px '
        f'into {root} ...')
  synthetic_writers.write_scene(synthetic_scenes.get_scene(config.synthetic_scene), root,
                                config.synthetic_res, fmt=config.dataset_loader, **kwargs)


# Config.model -> the gin-configurable model class.
MODELS = {'mipnerf': models.MipNerfModel, 'nerf': nerf_model.NerfModel}


def build_model(config=None):
  """The gin-configured model of Config.model (MipNerfModel when no config is given)."""
  name = 'mipnerf' if config is None else config.model
  if name not in MODELS:
    sys.exit(f'error: Config.model = {name!r} is unknown; use one of {sorted(MODELS)}.')
  return MODELS[name]()


def patch_setup(config, train_views):
  """(PatchCamera, pose pool [M, 4, 4] float32) for RegNeRF's patches, or (None, None) when
  Config.depth_tv_mult is 0. The pool is drawn once, seeded by Config.seed."""
  if config.depth_tv_mult <= 0:
    return None, None
  try:
    pool = random_poses.pose_pool(config.dataset_loader, train_views,
                                  config.random_pose_pool_size, config.seed)
  except ValueError as e:
    sys.exit(f'error: {e}')
  return random_poses.PatchCamera.from_views(train_views), pool


def example_rays(views):
  """A handful of rays of view 0, for parameter initialization."""
  rays = datasets.image_rays(views, 0)
  return jax.tree_util.tree_map(lambda x: x.reshape(-1, x.shape[-1])[:8], rays)


def fresh_state(model, config, views):
  """A fresh TrainState, initialized under jit (eager init compiles every small op: ~5x slower)."""
  create = jax.jit(lambda rays: train_utils.create_train_state(model, config, rays))
  return create(example_rays(views))


def restore_state(config, model, views, require=True):
  """The latest checkpoint of config.checkpoint_dir; exits (or returns None) when there is none."""
  checkpointer = checkpoints.Checkpointer(config.checkpoint_dir, config.max_checkpoints)
  state = checkpointer.restore_latest(fresh_state(model, config, views))
  checkpointer.close()
  if state is None and require:
    sys.exit(f'error: no checkpoint in {os.path.join(config.checkpoint_dir, "checkpoints")}; '
             'train first with train.py and the same --gin_configs.')
  return state
