"""Shared by the pipeline tests of the comparison configs: training.train a gin config for a few
steps with a tiny model on a generated scene, and read back its TensorBoard scalars."""
import os

import numpy as np

from internal.config import configs
from internal.run import logging_utils
from internal.run import training

TINY = ['Config.max_steps = 6', 'Config.batch_size = 32', 'Config.print_every = 1',
        'Config.checkpoint_every = 6', 'Config.visualize_every = 0', 'Config.compute_lpips = False',
        'Config.render_chunk_size = 256', 'Config.patch_batch_size = 2',
        'Config.random_pose_pool_size = 16', 'MipNerfModel.num_samples = 4',
        'NerfModel.num_coarse_samples = 4', 'NerfModel.num_fine_samples = 4', 'MLP.net_depth = 1',
        'MLP.net_width = 8', 'MLP.net_width_condition = 8']


def train_tiny(gin_names, bindings):
  """Trains `gin_names` (configs/NAME.gin, applied in order), then TINY, then `bindings` (which
  win); returns (final state, config, a `ScalarLog` of the run's train/ scalars)."""
  files = [os.path.join(configs.CONFIG_DIR, f'{name}.gin') for name in gin_names]
  config = configs.load_config(files, TINY + list(bindings))
  state = training.train(config)
  log_dir = os.path.join(config.checkpoint_dir, 'train')
  return state, config, ScalarLog(log_dir)


class ScalarLog:
  """Lazy reader of the train/ scalars of a run."""

  def __init__(self, log_dir):
    self.log_dir = log_dir

  def __getitem__(self, tag):
    return logging_utils.read_scalars(self.log_dir, 'train/' + tag)

  def assert_finite(self, tags):
    for tag in tags:
      values = self[tag]
      assert values, f'{tag} was not logged'
      assert all(np.isfinite(v) for v in values.values()), (tag, values)
