"""XLA's temporary memory of one compiled train step per suite setting (not a test; no step runs).

    python -m benchmarks.step_memory paper_4096x128 paper_4096x128_accum4 \
        [--out benchmarks/results/step_memory.json]

Compiles the step of each named setting of benchmarks/common.py (all of them when none is named)
and prints the temporary buffer size of XLA's memory analysis in GiB (the activations and
workspaces of one step). README.md and docs/troubleshooting.md quote the JSON it writes
(tests/docs_numbers_test.py checks them).
"""
import sys

import jax

from benchmarks import common
from internal.run import cli
from internal.run import train_utils


def step_temp_gib(name):
  rays, samples, model_over, config_over = common.SETTINGS[name]
  config, model, batch = common.build(rays, samples, model_over, config_over)
  state = common.initial_state(model, config, batch.rays)
  step = jax.jit(train_utils.make_train_step(model, config), donate_argnums=0)
  return step.lower(state, batch).compile().memory_analysis().temp_size_in_bytes / 2**30


def make_parser():
  parser = cli.parser('python -m benchmarks.step_memory', __doc__)
  parser.add_argument('settings', nargs='*', choices=list(common.SETTINGS), metavar='SETTING',
                      help='suite settings to compile (default: all): ' +
                      ', '.join(common.SETTINGS))
  parser.add_argument('--out', default=None,
                      help='also write {"temp_gib": {setting: GiB}, "machine": ...} to this file')
  return parser


@cli.main
def main(argv=None):
  args = make_parser().parse_args(sys.argv[1:] if argv is None else argv)
  temps = {}
  for name in args.settings or list(common.SETTINGS):
    temps[name] = step_temp_gib(name)
    print(f'{name}: XLA temp {temps[name]:.2f} GiB', flush=True)
  from benchmarks import suite  # pylint: disable=g-import-not-at-top
  common.save_json({'temp_gib': temps, 'machine': suite.machine_info()}, args.out)


if __name__ == '__main__':
  main()
