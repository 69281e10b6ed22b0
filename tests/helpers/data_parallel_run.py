"""Run by tests/parallel_test.py in a subprocess (the device count is fixed at JAX start-up).

    python -m tests.helpers.data_parallel_run compare OUT_DIR   # 1 device vs all devices
    python -m tests.helpers.data_parallel_run restore OUT_DIR   # restore OUT_DIR's checkpoint

`compare` trains a tiny model for a few steps unsharded on one device and data-parallel on all
devices, writes both runs' losses and parameters to OUT_DIR/compare.npz and saves the sharded
run's state as an orbax checkpoint; `restore` loads that checkpoint on this process's devices and
writes its parameters to OUT_DIR/restored.npz.
"""
import os
import sys

import jax
import numpy as np

from internal.config import configs
from internal.core import models
from internal.core import parallel
from internal.run import checkpoints
from internal.run import train_utils
from tests.helpers import train_states

NUM_STEPS = 4
BINDINGS = ['Config.max_steps = 100', 'Config.lr_delay_steps = 0', 'Config.seed = 3']


def setup():
  config = configs.load_config([], BINDINGS)
  model = models.MipNerfModel(num_samples=8, mlp=models.MLP(net_depth=2, net_width=32,
                                                            net_width_condition=16))
  batch = train_states.sphere_batch(seed=1, n=64)
  state = train_utils.create_train_state(model, config,
                                         jax.tree_util.tree_map(lambda x: x[:4], batch.rays))
  return config, model, batch, state


def flat_params(state):
  leaves = jax.tree_util.tree_leaves_with_path(jax.device_get(state.params))
  return {jax.tree_util.keystr(path): np.asarray(leaf) for path, leaf in leaves}


def train(step_fn, state, batch):
  losses = []
  for _ in range(NUM_STEPS):
    state, stats = step_fn(state, batch)
    losses.append(float(stats['loss']))
  return state, np.asarray(losses)


def compare(out_dir):
  config, model, batch, state = setup()
  step = train_utils.make_train_step(model, config)
  single_state, single_losses = train(jax.jit(step), jax.device_put(state, jax.devices()[0]),
                                      jax.device_put(batch, jax.devices()[0]))
  mesh = parallel.make_mesh()
  sharded_state, sharded_losses = train(parallel.jit_train_step(step, mesh),
                                        parallel.replicate(state, mesh),
                                        parallel.shard_batch(batch, mesh))
  single, sharded = flat_params(single_state), flat_params(sharded_state)
  np.savez(os.path.join(out_dir, 'compare.npz'), single_losses=single_losses,
           sharded_losses=sharded_losses, num_devices=len(jax.devices()),
           **{'single' + k: v for k, v in single.items()},
           **{'sharded' + k: v for k, v in sharded.items()})
  with checkpoints.Checkpointer(out_dir) as ckpt:
    ckpt.save(sharded_state)


def restore(out_dir):
  _, _, _, template = setup()
  with checkpoints.Checkpointer(out_dir) as ckpt:
    state = ckpt.restore_latest(template)
  np.savez(os.path.join(out_dir, 'restored.npz'), step=int(state.step),
           num_devices=len(jax.devices()), **flat_params(state))


if __name__ == '__main__':
  {'compare': compare, 'restore': restore}[sys.argv[1]](sys.argv[2])
