"""The state of one run folder of scripts/reproduce.py, read from what train.py, eval.py and the
runner leave there, and the status table of many.

A run folder (Config.checkpoint_dir) may hold:
  metrics.json          eval.py's results (also written by train.py's timed evaluations)
  checkpoints/<step>/   train.py's checkpoints (only complete ones have a plain number)
  train/                TensorBoard events: train/psnr_level1, train/seconds_per_step, ...
  reproduce.running     {"pid", "host", "gpu", "stage", "started", "child_pid"} while the runner
                        (pid) or its train.py / eval.py (child_pid) works on it
  reproduce.failed      {"stage", "returncode", "message"} after a failed train.py or eval.py
  reproduce.done        written once eval.py has finished
Status: 'done' (reproduce.done, or metrics.json of the last step), 'running' (a live runner
process on this host), 'failed', else 'waiting' (never started, or interrupted: train.py resumes
from its last checkpoint).
"""
import dataclasses
import json
import os
import socket
from typing import Optional

from internal.run import logging_utils

RUNNING, FAILED, DONE = 'reproduce.running', 'reproduce.failed', 'reproduce.done'
LOG = 'reproduce.log'
STATUSES = ('done', 'running', 'waiting', 'failed')
NOTE_WIDTH = 90  # characters of a note in the status table (the full text: reproduce.failed)


@dataclasses.dataclass(frozen=True)
class RunState:
  """What a run folder says: status, step (latest logged or checkpointed) of max_steps, PSNR so
  far ('test' from metrics.json or 'train' from the logs), the last logged seconds per step, and
  a note (the failure message, the GPU of a running run)."""
  status: str
  step: int
  max_steps: Optional[int]
  psnr: Optional[float]
  psnr_source: Optional[str]
  seconds_per_step: Optional[float]
  note: str = ''

  def eta_seconds(self, seconds_per_step=None):
    """Training seconds left at `seconds_per_step` (default: the run's own), or None."""
    rate = seconds_per_step or self.seconds_per_step
    if self.status == 'done' or rate is None or self.max_steps is None:
      return None
    return max(self.max_steps - self.step, 0) * rate


def read_json(path):
  """The parsed JSON file, or None when it is missing or unreadable (e.g. being written)."""
  try:
    with open(path) as f:
      return json.load(f)
  except (OSError, ValueError):
    return None


def write_text(path, text):
  """Writes `text` to `path` through a temporary file in the same folder, fsynced, then
  os.replace: a reader (another runner, --status, a Slurm task) sees the old file or the new one,
  never part of one, and a failed write (a full disk) leaves the old file as it was.

  The fsync makes the new content durable before the rename: without it a crash soon after could
  leave an empty file under the real name (delayed allocation), which the study reads strictly
  and the Slurm tasks read their plan from; the files written here are small and written a few
  times per run, never per step.
  """
  tmp = f'{path}.tmp{os.getpid()}'
  try:
    with open(tmp, 'w') as f:
      f.write(text)
      f.flush()
      os.fsync(f.fileno())
    os.replace(tmp, path)
  except BaseException:
    if os.path.exists(tmp):
      os.remove(tmp)
    raise


def write_json(path, data, indent=1):
  """Writes `data` as JSON with `write_text`; a value JSON cannot hold raises (TypeError,
  ValueError) before anything is written."""
  write_text(path, json.dumps(data, indent=indent))


def pid_alive(pid):
  try:
    os.kill(int(pid), 0)
  except ProcessLookupError:
    return False
  except PermissionError:
    return True
  except (TypeError, ValueError, OverflowError):
    return False
  return True


def running_marker(run_dir):
  """The reproduce.running record if its runner or its train.py / eval.py subprocess is alive on
  this host, else None."""
  marker = read_json(os.path.join(run_dir, RUNNING))
  if not marker or marker.get('host') != socket.gethostname():
    return None
  if not (pid_alive(marker.get('pid')) or
          (marker.get('child_pid') is not None and pid_alive(marker['child_pid']))):
    return None
  return marker


def checkpoint_step(run_dir):
  folder = os.path.join(run_dir, 'checkpoints')
  steps = [int(n) for n in os.listdir(folder) if n.isdigit()] if os.path.isdir(folder) else []
  return max(steps, default=0)


def _last(values):
  """(step, value) of the largest step of {step: value}, or (0, None)."""
  if not values:
    return 0, None
  step = max(values)
  return step, values[step]


def logged(run_dir):
  """(last step, its train PSNR, last seconds_per_step) from the TensorBoard events."""
  folder = os.path.join(run_dir, 'train')
  if not os.path.isdir(folder):
    return 0, None, None
  step, psnr = _last(logging_utils.read_scalars(folder, 'train/psnr_level1'))
  _, rate = _last(logging_utils.read_scalars(folder, 'train/seconds_per_step'))
  return step, psnr, rate


def read_state(run_dir, max_steps=None):
  """The `RunState` of a run folder (see the module doc); max_steps from the plan."""
  metrics = read_json(os.path.join(run_dir, 'metrics.json'))
  info = (metrics or {}).get('run_info') or {}
  step_logged, train_psnr, rate = logged(run_dir)
  step = max(step_logged, checkpoint_step(run_dir))
  max_steps = max_steps or info.get('max_steps')
  test_psnr = (metrics or {}).get('mean', {}).get('psnr')
  evaluated_step = info.get('step') or (metrics or {}).get('mean', {}).get('step')
  done = os.path.isfile(os.path.join(run_dir, DONE)) or (
      metrics is not None and max_steps and evaluated_step and evaluated_step >= max_steps)
  if done:
    return RunState('done', evaluated_step or step, max_steps, test_psnr, 'test', rate)
  psnr, source = (train_psnr, 'train') if train_psnr is not None else (
      (test_psnr, 'test') if test_psnr is not None else (None, None))
  marker = running_marker(run_dir)
  if marker:
    gpu = marker.get('gpu')
    note = f"{marker.get('stage', '')}" + (f' on GPU {gpu}' if gpu is not None else '')
    return RunState('running', step, max_steps, psnr, source, rate, note.strip())
  failed = read_json(os.path.join(run_dir, FAILED))
  if failed:
    note = f"{failed.get('stage')} exit {failed.get('returncode')}: {failed.get('message', '')}"
    return RunState('failed', step, max_steps, psnr, source, rate, note)
  return RunState('waiting', step, max_steps, psnr, source, rate,
                  'interrupted; resumes from its checkpoint' if step else '')


def duration(seconds):
  """'3h05m', '12m30s' or '40s'."""
  seconds = int(round(seconds))
  if seconds >= 3600:
    return f'{seconds // 3600}h{seconds % 3600 // 60:02d}m'
  if seconds >= 60:
    return f'{seconds // 60}m{seconds % 60:02d}s'
  return f'{seconds}s'


def status_table(rows, workers=1):
  """The status text of [(name, RunState, config key)]: one line per run, then totals.

  A run without a speed of its own is estimated with the last seconds_per_step of a run of the
  same config key; the total divides by `workers` (runs at a time). Times are training only.
  """
  rates = {}
  for _, state, key in rows:
    if state.seconds_per_step:
      rates[key] = state.seconds_per_step
  width = max([len(name) for name, _, _ in rows] + [3])
  lines = [f'{"run":<{width}}  {"status":<8} {"step":>15}  {"PSNR":<13} {"ETA":>10}  note']
  counts = dict.fromkeys(STATUSES, 0)
  remaining, unknown = 0.0, 0
  for name, state, key in rows:
    counts[state.status] += 1
    of = f'/{state.max_steps}' if state.max_steps else ''
    psnr = f'{state.psnr:.2f} ({state.psnr_source})' if state.psnr is not None else '–'
    own = state.eta_seconds()
    estimate = state.eta_seconds(rates.get(key))
    eta = duration(own) if own is not None else (
        f'~{duration(estimate)}' if estimate is not None else '–')
    if state.status != 'done':
      if estimate is None:
        unknown += 1
      else:
        remaining += estimate
    note = state.note if len(state.note) <= NOTE_WIDTH else state.note[:NOTE_WIDTH - 3] + '...'
    lines.append(f'{name:<{width}}  {state.status:<8} {f"{state.step}{of}":>15}  {psnr:<13} '
                 f'{eta:>10}  {note}'.rstrip())
  summary = ', '.join(f'{counts[s]} {s}' for s in STATUSES)
  lines.append(f'{len(rows)} runs: {summary}')
  if remaining or unknown:
    text = f'training left: ~{duration(remaining / max(workers, 1))}'
    if workers > 1:
      text += f' on {workers} GPUs'
    if unknown:
      text += f' + {unknown} run(s) of configs without a logged speed yet'
    lines.append(text + ' (evaluation not included)')
  return '\n'.join(lines)
