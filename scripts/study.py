"""What accuracy costs in time: trains a grid of settings on generated few-shot scenes, scores the
test views at fixed training times, and writes points.csv, PNG plots and a Markdown report.

    python -m scripts.study [--out runs/study] [--tier quick|default|long] [--only PART ...]
        [--background]
    python -m scripts.study --tier long --out runs/long --background   # ~18 min a run
    python -m scripts.study --out runs/study --status
    python -m scripts.study --only baselines   # mip-NeRF, RegNeRF, FreeNeRF on the DTU-like scene

Every run trains for the same training time with its schedules on the clock (their length in
steps from a short pilot run of its speed class: internal/experiments/study/run.py). Resumable: a finished
run is skipped, an interrupted one resumes from its last timed evaluation, and nothing a run
wrote is deleted. `--only` trains the
runs of the named parts (comparisons) only; points.csv and the report always hold every finished
run of the grid. Part 'baselines' trains mip-NeRF, RegNeRF and FreeNeRF on the DTU-like scene at
3 views and prints their table (full-image and object PSNR / SSIM, depth MAE). Tier 'long'
trains at the scale where few-shot training fails (208 x 156 DTU-like scene, 8 x 128 MLP, 48
samples, 512 rays per step, the paper's schedule shapes): mip-NeRF, FreeNeRF and RegNeRF, two seeds
each, on the DTU-like scene, then FreeNeRF with one knob changed (part long_knobs: 96 samples,
width 256, bfloat16) and the paper's Fig. 2 (part long_fixed_ratio), then the three methods on the
forward-facing and object scenes; its report plots test PSNR, object PSNR and object depth error
against training time with the seed spread as a band, and tables what each knob buys.
`--background` detaches the study and logs to OUT/study.log; `--status` prints how far it is. Run
it alone on the machine: the time axis is wall time.
"""
import os
import subprocess
import sys

from internal.experiments.study import plan
from internal.experiments.study import run as study_run
from internal.run import cli


def make_parser():
  parser = cli.parser('python -m scripts.study', __doc__)
  parser.add_argument('--out', default='runs/study', help='runs, scenes and points.csv')
  parser.add_argument('--report_dir', default=None,
                      help='plots and results.md (default: OUT/report)')
  parser.add_argument('--tier', default='default', choices=plan.TIERS,
                      help="the study's size: quick (tiny runs on tiny scenes, seconds), default "
                      '(50 s runs on 48 x 36 scenes) or long (16 min runs on 208 x 156 scenes)')
  parser.add_argument('--quick', action='store_true', help='the same as --tier quick')
  parser.add_argument('--only', nargs='+', default=None, choices=plan.PARTS, metavar='PART',
                      help='train only the runs of these study parts: ' + ', '.join(plan.PARTS))
  parser.add_argument('--background', action='store_true', help='detach; log to OUT/study.log')
  parser.add_argument('--status', action='store_true', help='print progress and exit')
  return parser


def start_in_background(args, argv):
  """Starts this command again, detached, without --background; its output goes to the log."""
  os.makedirs(args.out, exist_ok=True)
  log = os.path.join(args.out, 'study.log')
  command = [sys.executable, '-m', 'scripts.study'] + [a for a in argv if a != '--background']
  with open(log, 'a') as f:
    process = subprocess.Popen(command, stdout=f, stderr=subprocess.STDOUT,
                               start_new_session=True)
  print(f'Study running in the background (pid {process.pid}); log: {log}; progress: '
        f'python -m scripts.study --out {args.out} --status')


def print_baselines(rows):
  from internal.experiments.study import report_data
  from internal.experiments.study import report_text
  runs = report_data.group_runs([report_data.parse_row(r) for r in rows])
  print('\n'.join(report_text.baselines_section(runs, report_data.infer_base(runs)[0])))


@cli.main
def main(argv=None):
  argv = sys.argv[1:] if argv is None else argv
  args = make_parser().parse_args(argv)
  if args.status:
    print(study_run.progress_text(args.out))
  elif args.background:
    start_in_background(args, argv)
  else:
    tier = 'quick' if args.quick else args.tier
    rows = study_run.study(args.out, tier,
                           args.report_dir or os.path.join(args.out, 'report'), args.only)
    if args.only and 'baselines' in args.only:
      print_baselines(rows)


if __name__ == '__main__':
  main()
