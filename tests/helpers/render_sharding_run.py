"""Run by tests/training_test.py in a subprocess with several simulated devices:

    python -m tests.helpers.render_sharding_run

Builds the test-render function of a training run (`training.evaluation_setup`, no timed
evaluation) on all devices, renders one chunk and prints, as JSON, the device count and how many
devices the rendered colours are spread over.
"""
import json

import jax
import numpy as np

from internal.config import configs
from internal.core import models
from internal.core import parallel
from internal.run import train_clock
from internal.run import train_utils
from internal.run import training
from tests.helpers import train_states


def main():
  config = configs.load_config([], ['Config.visualize_every = 1', 'Config.render_chunk_size = 8'])
  model = models.MipNerfModel(num_samples=4, mlp=models.MLP(net_depth=2, net_width=16,
                                                              net_width_condition=8))
  rays = train_states.sphere_batch(n=8).rays
  params = train_utils.create_train_state(model, config, rays).params
  inputs = training.Inputs(config, parallel.make_mesh(), 8, None, None, model)
  _, render_fn, _ = training.evaluation_setup(inputs, train_clock.WallClock())
  out = render_fn(params, np.int32(1), rays)  # numpy chunks, as render_utils.render_image passes
  print(json.dumps({'devices': jax.device_count(),
                    'rgb_devices': len(out['rgb'].sharding.device_set)}))


if __name__ == '__main__':
  main()
