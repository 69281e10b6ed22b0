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
from internal import models
from internal import train_utils
from internal.synthetic import scenes as synthetic_scenes
from internal.synthetic import writers as synthetic_writers

LOADERS = {'blender': datasets.load_blender}


def parse_flags(description, argv=None, extra_flags=None):
  """Parses --gin_configs / --gin_bindings (plus script flags) and loads the Config.

  Exits with one line naming the problem when the configuration is bad.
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
  if config.checkpoint_dir is None:
    sys.exit('error: Config.checkpoint_dir is not set; bind it in a gin file or with '
             '--gin_bindings "Config.checkpoint_dir = \'DIR\'".')
  return args, config


def load_views(config, split):
  """Loads `split` of the configured dataset; a DatasetError exits with its one line."""
  if config.dataset_loader not in LOADERS:
    sys.exit(f'error: Config.dataset_loader = {config.dataset_loader!r} is unknown; use one of '
             f'{sorted(LOADERS)}.')
  if config.data_dir is None:
    sys.exit('error: Config.data_dir is not set; bind it to a scene folder.')
  ensure_synthetic_scene(config)
  kwargs = dict(factor=config.factor, white_background=config.white_background)
  if split == 'train':
    kwargs.update(num_train_views=config.num_train_views, train_ids=config.train_ids)
  elif split == 'test':
    kwargs.update(num_test_views=config.num_test_views)
  try:
    return LOADERS[config.dataset_loader](config.data_dir, split, **kwargs)
  except datasets.DatasetError as e:
    sys.exit(f'error: {e}')


def ensure_synthetic_scene(config):
  """Generates config.synthetic_scene into an empty or missing data_dir (the demo's first run)."""
  if config.synthetic_scene is None:
    return
  if os.path.isdir(config.data_dir) and os.listdir(config.data_dir):
    return
  print(f'Generating synthetic scene {config.synthetic_scene!r} at {config.synthetic_res}px '
        f'into {config.data_dir} ...')
  synthetic_writers.write_scene(synthetic_scenes.get_scene(config.synthetic_scene),
                                config.data_dir, config.synthetic_res, fmt=config.dataset_loader)


def build_model():
  """The gin-configured model."""
  return models.MipNerfModel()


def example_rays(views):
  """A handful of rays of view 0, for parameter initialization."""
  rays = datasets.image_rays(views, 0)
  return jax.tree_util.tree_map(lambda x: x.reshape(-1, x.shape[-1])[:8], rays)


def fresh_state(model, config, views):
  return train_utils.create_train_state(model, config, example_rays(views))


def restore_state(config, model, views, require=True):
  """The latest checkpoint of config.checkpoint_dir; exits (or returns None) when there is none."""
  checkpointer = checkpoints.Checkpointer(config.checkpoint_dir, config.max_checkpoints)
  state = checkpointer.restore_latest(fresh_state(model, config, views))
  checkpointer.close()
  if state is None and require:
    sys.exit(f'error: no checkpoint in {os.path.join(config.checkpoint_dir, "checkpoints")}; '
             'train first with train.py and the same --gin_configs.')
  return state
