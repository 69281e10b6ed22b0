"""XLA's temporary memory of one compiled train step per suite setting (not a test; no step runs).

    python -m benchmarks.step_memory paper_4096x128 paper_4096x128_accum4

Compiles the step of each named setting of benchmarks/common.py (all of them when none is named)
and prints the temporary buffer size of XLA's memory analysis (the activations and workspaces of
one step).
"""
import argparse
import sys

import jax

from benchmarks import common
from internal import train_utils


def step_temp_gb(name):
  rays, samples, model_over, config_over = common.SETTINGS[name]
  config, model, batch = common.build(rays, samples, model_over, config_over)
  state = common.initial_state(model, config, batch.rays)
  step = jax.jit(train_utils.make_train_step(model, config), donate_argnums=0)
  return step.lower(state, batch).compile().memory_analysis().temp_size_in_bytes / 2**30


def make_parser():
  parser = argparse.ArgumentParser(prog='python -m benchmarks.step_memory', description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument('settings', nargs='*', choices=list(common.SETTINGS), metavar='SETTING',
                      help='suite settings to compile (default: all): ' +
                      ', '.join(common.SETTINGS))
  return parser


def main(argv=None):
  args = make_parser().parse_args(sys.argv[1:] if argv is None else argv)
  for name in args.settings or list(common.SETTINGS):
    print(f'{name}: XLA temp {step_temp_gb(name):.2f} GB', flush=True)


if __name__ == '__main__':
  main()
