"""The GPU tier, prepared for a machine with a GPU: measures every paper config's train step, then
trains mip-NeRF, FreeNeRF and RegNeRF on the long tier's DTU-like scene for MINUTES each (their
schedules on the clock) and writes the long tier's report of them.

    python -m benchmarks.gpu_tier --out runs/gpu_tier [--minutes 10] [--steps 5]
    python -m benchmarks.gpu_tier --out /tmp/t --tiny --allow_cpu   # a smoke check, any machine

OUT gets step_times.md / step_times.json (seconds per step of each paper config on this machine,
one real jitted step per group of configs that do the same work: benchmarks/paper_costs.py),
machine.txt (the card and JAX), and the study's data/, runs/, points.csv and report/ (test
PSNR, depth error, floater share and the object metrics against training time:
internal/study/report_long.py).
Resumable like the study: a finished run is not trained again. Nothing else depends on it; it
refuses to run without a GPU unless --allow_cpu.
"""
import argparse
import dataclasses
import os
import sys

from benchmarks import paper_costs
from internal.study import plan
from internal.study import run as study_run

GPU_PLATFORMS = ('gpu', 'cuda', 'rocm')
TINY_CONFIGS = ('dtu_3_freenerf',)
# --tiny: the timed step shrunk to seconds on a CPU.
TINY_BINDINGS = ('Config.batch_size = 64', 'MipNerfModel.num_samples = 8', 'MLP.net_depth = 2',
                 'MLP.net_width = 32', 'MLP.skip_layer = 1', 'MLP.net_width_condition = 16')


def make_parser():
  parser = argparse.ArgumentParser(prog='python -m benchmarks.gpu_tier', description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument('--out', default='runs/gpu_tier', help='where results and runs go')
  parser.add_argument('--minutes', type=float, default=10.0,
                      help='training time of each method on the DTU-like scene')
  parser.add_argument('--steps', type=int, default=5, help='timed steps per paper config')
  parser.add_argument('--configs', nargs='+', default=None,
                      help='paper configs to time (default: all 22)')
  parser.add_argument('--tiny', action='store_true',
                      help="smoke check: the quick study's tiny runs and one config, 2 s each")
  parser.add_argument('--allow_cpu', action='store_true', help='run without a GPU (for checks)')
  return parser


def scale_and_grid(minutes, tiny):
  """The long tier's scale with a MINUTES budget and its three DTU-like seed-0 runs (tiny: the
  quick scale and knobs)."""
  base_scale, base_knobs = (plan.QUICK_SCALE, plan.QUICK_BASE) if tiny else (plan.LONG_SCALE,
                                                                            plan.LONG_BASE)
  scale = dataclasses.replace(base_scale, budget_seconds=60.0 * minutes,
                              eval_fractions=plan.LONG_SCALE.eval_fractions)
  grid = [r for r in plan.long_grid(base_knobs) if r.kind == 'dtu' and r.knobs.seed == 0
          and 'long' in r.parts]
  return scale, grid


def write_step_times(out, configs, steps, machine, extra_bindings=()):
  rows = paper_costs.projected(configs, steps, extra_bindings=extra_bindings)
  study_run.write_json(os.path.join(out, 'step_times.json'), {'machine': machine, 'rows': rows})
  with open(os.path.join(out, 'step_times.md'), 'w') as f:
    f.write(paper_costs.markdown(rows, machine))
  return rows


def main(argv=None):
  args = make_parser().parse_args(argv)
  import jax  # pylint: disable=g-import-not-at-top
  platform = jax.devices()[0].platform
  if platform not in GPU_PLATFORMS and not args.allow_cpu:
    print(f'error: no GPU here (JAX sees {platform}); install jax[cuda12] (README) or pass '
          '--allow_cpu.', file=sys.stderr)
    return 2
  os.makedirs(args.out, exist_ok=True)
  machine = f'{jax.devices()[0].device_kind} ({platform}), JAX {jax.__version__}'
  with open(os.path.join(args.out, 'machine.txt'), 'w') as f:
    f.write(machine + '\n')
  minutes = 2 / 60 if args.tiny else args.minutes
  configs = list(TINY_CONFIGS) if args.tiny else args.configs
  rows = write_step_times(args.out, configs, 1 if args.tiny else args.steps, machine,
                          TINY_BINDINGS if args.tiny else ())
  print(paper_costs.markdown(rows, machine))
  study_run.study(args.out, 'long', os.path.join(args.out, 'report'),
                  scale_and_grid=scale_and_grid(minutes, args.tiny))
  print(f'wrote {args.out}/step_times.md and {args.out}/report/results.md')
  return 0


if __name__ == '__main__':
  sys.exit(main())
