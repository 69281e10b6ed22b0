"""The GPU tier, prepared for a machine with a GPU: measures every paper config's train step, then
trains mip-NeRF, FreeNeRF and RegNeRF on the long tier's DTU-like scene for MINUTES each (their
schedules on the clock) and writes the long tier's report of them.

    python -m benchmarks.gpu_tier --out runs/gpu_tier [--minutes 10] [--steps 5] [--budget_s 540]
    python -m benchmarks.gpu_tier --out /tmp/t --tiny --allow_cpu   # a smoke check, any machine

It runs in commands of at most BUDGET seconds (--budget_s, default 540: under a 10-minute limit
per command), each going on where the one before stopped: run the same command until it exits 0.
MARGIN seconds (--margin_s, default 30) before the budget's end the command sends itself SIGTERM:
a training run checkpoints and stops (it resumes from that checkpoint with its training clock),
a step-time measurement in flight is abandoned (measured again next time). A step-time group
starts only while the time left covers the longest group measurement seen so far. A SIGTERM
from outside (a scheduler) stops it the same way. Exit status: 0 = finished (step times and the
report written), 2 = no GPU here (nothing done), 3 = stopped at the budget or by SIGTERM, with
one line on what is done: run the same command again.

OUT gets step_times/CONFIG.json (the cache of each group's measurement, named by its first
config: the measurement, its seconds, and the steps, extra bindings and step signature it was
measured with; any of them changing measures it again), step_times.md / step_times.json (once
every group is measured: seconds per step of each paper config on this machine, one real jitted
step per group of configs that do the same work: benchmarks/paper_costs.py), machine.txt (the
card and JAX), and the study's data/, runs/, pilots.json, progress.json, points.csv and report/
(test PSNR, depth error, floater share and the object metrics against training time:
internal/experiments/study/report_long.py).
Resumable like the study: a finished run is not trained again, a cached group not measured
again. Nothing else depends on it; it refuses to run without a GPU unless --allow_cpu.
"""
import dataclasses
import os
import signal
import subprocess
import sys
import threading
import time

from benchmarks import paper_costs
from internal.core import errors
from internal.experiments import run_status
from internal.experiments.study import plan
from internal.experiments.study import run as study_run
from internal.run import cli
from internal.run import stop_signals

GPU_PLATFORMS = ('gpu', 'cuda', 'rocm')
TINY_CONFIGS = ('dtu_3_freenerf',)
# --tiny: the timed step shrunk to seconds on a CPU.
TINY_BINDINGS = ('Config.batch_size = 64', 'MipNerfModel.num_samples = 8', 'MLP.net_depth = 2',
                 'MLP.net_width = 32', 'MLP.skip_layer = 1', 'MLP.net_width_condition = 16')
FINISHED, NO_GPU, STOPPED = 0, 2, 3  # Exit statuses.
_clock = time.monotonic  # The clock the budget is read on (the tests fake it).


def make_parser():
  parser = cli.parser('python -m benchmarks.gpu_tier', __doc__)
  parser.add_argument('--out', default='runs/gpu_tier', help='where results and runs go')
  parser.add_argument('--minutes', type=float, default=10.0,
                      help='training time of each method on the DTU-like scene')
  parser.add_argument('--steps', type=int, default=5, help='timed steps per paper config')
  parser.add_argument('--configs', nargs='+', default=None,
                      help='paper configs to time (default: all 22)')
  parser.add_argument('--budget_s', type=float, default=540.0,
                      help="this command's wall-clock seconds; it stops (exit status 3) and the "
                           'same command goes on')
  parser.add_argument('--margin_s', type=float, default=30.0,
                      help="seconds before the budget's end at which the work stops (SIGTERM to "
                           'itself), left for the checkpoint and the exit')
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


class Stop(Exception):
  """The budget cannot cover the next step-time group: the command stops there."""


@dataclasses.dataclass
class Progress:
  """What this command has done, for the line it prints when it stops."""
  groups: int = None  # Step-time groups of the configs (None: not planned yet).
  cached: int = 0  # Groups found in OUT/step_times.
  measured: int = 0  # Groups measured by this command.
  study_started: bool = False
  measuring: str = None  # The config whose measurement is in flight.

  def line(self, out):
    if self.groups is None:
      return 'nothing'
    done = self.cached + self.measured
    text = (f'step times of {done}/{self.groups} groups ({self.measured} measured now, '
            f'{self.cached} cached)')
    if self.measuring:
      text += f' (the measurement of {self.measuring} is abandoned: measured again next time)'
    if not self.study_started:
      return text + ', the study not started'
    progress = study_run.read_json(os.path.join(out, 'progress.json'), {})
    text += (f", the study: {progress.get('runs_done', 0)}/{progress.get('runs_total', '?')} "
             'runs done')
    if progress.get('current_run'):
      text += f" ({progress['current_run']} goes on from its last checkpoint)"
    return text


class Deadline:
  """The command's budget: `left()` seconds until it stops its work (budget_s - margin_s after
  `started`, on `_clock`); entered in the main thread, it sends the process SIGTERM then (a
  daemon threading.Timer) and turns SIGTERM into errors.Interrupted until it exits (training's
  StopSignals takes SIGTERM over while it runs: checkpoint, then errors.Interrupted)."""

  def __init__(self, budget_s, margin_s, started):
    self.budget_s, self.margin_s = budget_s, margin_s
    self.at = started + budget_s - margin_s
    self.fired = False  # The timer sent the SIGTERM.
    self._closing = False
    self._lock = threading.Lock()
    self._timer = None
    self._installed = False
    self._previous = None

  def left(self):
    return self.at - _clock()

  def _fire(self):
    with self._lock:
      if self._closing:
        return
      self.fired = True
      os.kill(os.getpid(), signal.SIGTERM)

  def _handle(self, signum, frame):  # pylint: disable=unused-argument
    if self._closing:  # The work is over: a late signal changes nothing.
      return
    raise errors.Interrupted(stop_signals.name(signum), signum)

  def __enter__(self):
    """Raises Stop when no time is left at all (nothing installed then)."""
    if self.left() <= 0:
      raise Stop(f'{max(self.left(), 0):.0f} s left: nothing started')
    if threading.current_thread() is threading.main_thread():
      self._previous = signal.signal(signal.SIGTERM, self._handle)
      self._installed = True
      try:
        self._timer = threading.Timer(max(self.left(), 0.0), self._fire)
        self._timer.daemon = True
        self._timer.start()
      except BaseException:  # A SIGTERM already.
        self.__exit__()
        raise
    return self

  def __exit__(self, *exc):
    self._closing = True
    if not self._installed:
      return
    if self._timer is not None:
      self._timer.cancel()
    with self._lock:  # A SIGTERM the timer is sending is sent.
      fired = self.fired
    if fired:
      time.sleep(0.1)  # Lets a SIGTERM still on its way meet this (ignoring) handler.
    # None: a handler not installed from Python, which cannot be put back.
    signal.signal(signal.SIGTERM, signal.SIG_DFL if self._previous is None else self._previous)
    self._installed = False
    self._timer = self._previous = None


def cached_measure(out, steps, extra_bindings, deadline, progress):
  """paper_costs.projected's `measure`: each group's measurement cached in OUT/step_times/
  CONFIG.json (written atomically; reused only for the same steps, extra bindings and
  signature). Raises Stop before a group the time left cannot cover (less than the longest
  measurement seen, cached ones included) and when a measurement runs past the deadline."""
  folder = os.path.join(out, 'step_times')
  os.makedirs(folder, exist_ok=True)
  same = {'steps': steps, 'extra_bindings': list(extra_bindings)}
  entries = [study_run.read_json(os.path.join(folder, f), {}) for f in sorted(os.listdir(folder))
             if f.endswith('.json')]
  longest = max([e['seconds'] for e in entries
                 if {k: e.get(k) for k in same} == same and 'seconds' in e], default=0.0)

  def measure(name, sig):
    nonlocal longest
    path = os.path.join(folder, f'{name}.json')
    key = dict(same, config=name, signature=sig)
    entry = study_run.read_json(path, {})
    if {k: entry.get(k) for k in key} == key and 'measurement' in entry:
      progress.cached += 1
      print(f'step time of {name}: cached in {path} ({entry["seconds"]:.0f} s to measure)')
      return entry['measurement']
    left = deadline.left()
    if left <= 0 or left < longest:
      raise Stop(f'{max(left, 0):.0f} s left cannot cover measuring {name} (the longest group '
                 f'took {longest:.0f} s)')
    print(f'measuring {name} ({steps} timed steps after a compiling one; {left:.0f} s left) ...',
          flush=True)
    began = _clock()
    progress.measuring = name
    try:  # The child is looked up here, so the tests can replace it.
      # pylint: disable-next=protected-access
      measurement = paper_costs._child(name, steps, extra_bindings, timeout=left)
    except subprocess.TimeoutExpired:
      raise Stop(f'measuring {name} ran past the {left:.0f} s left') from None
    seconds = _clock() - began
    progress.measuring = None
    run_status.write_json(path, dict(key, measurement=measurement, seconds=seconds))
    longest = max(longest, seconds)
    progress.measured += 1
    return measurement
  return measure


def write_step_times(out, configs, steps, machine, extra_bindings, deadline, progress):
  """Measures (or takes from OUT/step_times) every group's step within `deadline` and, once all
  are there, writes step_times.json and step_times.md; the rows."""
  names = configs or paper_costs.paper_configs()
  progress.groups = len({sig for _, _, sig in paper_costs.plan(names)})
  rows = paper_costs.projected(names, steps, extra_bindings=extra_bindings,
                               measure=cached_measure(out, steps, extra_bindings, deadline,
                                                      progress))
  run_status.write_json(os.path.join(out, 'step_times.json'), {'machine': machine, 'rows': rows})
  with open(os.path.join(out, 'step_times.md'), 'w') as f:
    f.write(paper_costs.markdown(rows, machine))
  return rows


def tier(args, deadline, progress):
  """The tier's work (main's, inside the deadline): FINISHED or NO_GPU."""
  import jax  # pylint: disable=g-import-not-at-top
  platform = jax.devices()[0].platform
  if platform not in GPU_PLATFORMS and not args.allow_cpu:
    print(f'error: no GPU here (JAX sees {platform}); install jax[cuda12] (README) or pass '
          '--allow_cpu.', file=sys.stderr)
    return NO_GPU
  os.makedirs(args.out, exist_ok=True)
  machine = f'{jax.devices()[0].device_kind} ({platform}), JAX {jax.__version__}'
  with open(os.path.join(args.out, 'machine.txt'), 'w') as f:
    f.write(machine + '\n')
  minutes = 2 / 60 if args.tiny else args.minutes
  configs = list(TINY_CONFIGS) if args.tiny else args.configs
  rows = write_step_times(args.out, configs, 1 if args.tiny else args.steps, machine,
                          TINY_BINDINGS if args.tiny else (), deadline, progress)
  print(paper_costs.markdown(rows, machine))
  progress.study_started = True
  study_run.study(args.out, 'long', os.path.join(args.out, 'report'),
                  scale_and_grid=scale_and_grid(minutes, args.tiny))
  print(f'wrote {args.out}/step_times.md and {args.out}/report/results.md')
  return FINISHED


@cli.main
def main(argv=None):
  started = _clock()
  args = make_parser().parse_args(argv)
  progress = Progress()
  deadline = Deadline(args.budget_s, args.margin_s, started)
  try:
    with deadline:
      return tier(args, deadline, progress)
  except (Stop, errors.Interrupted) as e:
    cause = (f'at the budget (--budget_s {args.budget_s:g} less --margin_s {args.margin_s:g})'
             if isinstance(e, Stop) or deadline.fired else 'by a signal')
    print(f'stopped {cause}: {errors.one_line(e)}; done: {progress.line(args.out)}; run the '
          'same command again to continue (exit status 3).', file=sys.stderr, flush=True)
    return STOPPED


if __name__ == '__main__':
  sys.exit(main())
