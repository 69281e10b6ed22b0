"""XLA's temporary memory of one compiled train step per suite setting (not a test; no step runs).

    python -m benchmarks.step_memory paper_4096x128 paper_4096x128_accum4

Compiles the step of each named setting of benchmarks/suite.py and prints the temporary buffer
size of XLA's memory analysis (the activations and workspaces of one step).
"""
import sys

import jax

from benchmarks import suite
from internal import train_utils


def step_temp_gb(name):
  rays, samples, model_over, config_over = suite.SETTINGS[name]
  config, model, batch = suite.build(rays, samples, model_over, config_over)
  state = train_utils.create_train_state(model, config,
                                         jax.tree_util.tree_map(lambda x: x[:8], batch.rays))
  step = jax.jit(train_utils.make_train_step(model, config), donate_argnums=0)
  return step.lower(state, batch).compile().memory_analysis().temp_size_in_bytes / 2**30


def main(names):
  for name in names or list(suite.SETTINGS):
    print(f'{name}: XLA temp {step_temp_gb(name):.2f} GB', flush=True)


if __name__ == '__main__':
  main(sys.argv[1:])
