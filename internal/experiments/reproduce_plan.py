"""The plan of scripts/reproduce.py: one `Run` per (scene, views, method) of a paper table, its
train.py and eval.py command lines, the plan file beside the runs, and the status table.

Every run is configs/{dataset}_{views}_{method}.gin with the data bindings of its scene,
Config.checkpoint_dir = OUT/{scene}_{views}_{method} and then the user's bindings (last, so they
win); DTU's mask folder goes to eval.py only. OUT/reproduce.json holds the plan (PLAN_FIELDS), so
that `--status --out OUT` and the Slurm tasks need no other flag.
"""
import dataclasses
import glob
import json
import os
import sys
from typing import Optional, Tuple

import internal
from internal.core import errors
from internal.data import data_check
from internal.data import dtu_layout
from internal.experiments import run_status
from internal.experiments import slurm

ROOT = internal.PROJECT_ROOT
CONFIG_DIR = os.path.join(ROOT, 'configs')
PLAN_FILE = 'reproduce.json'
# The plan beside the runs, so `--status --out OUT` needs no other flag.
PLAN_FIELDS = ('dataset', 'views', 'methods', 'scenes', 'data_dir', 'mask_dir', 'no_masks',
               'gin_bindings', 'gpus', 'runs_per_gpu')
# Saved plan fields that a value on the command line overrides (the others come from the file).
MACHINE_FIELDS = {'gpus': 0, 'runs_per_gpu': 1}


@dataclasses.dataclass(frozen=True)
class Run:
  """One (scene, views, method) of a table.

  Its gin file, its folder (Config.checkpoint_dir) and the argv of its train.py and eval.py.
  """
  name: str
  dataset: str
  scene: str
  views: int
  method: str
  config: str
  run_dir: str
  train_cmd: Tuple[str, ...]
  eval_cmd: Tuple[str, ...]
  max_steps: Optional[int] = None  # Config.max_steps with the bindings: train.py is skipped once
  #   a checkpoint of this step exists (it would only load the data and stop)


def scene_name(dataset, scene):
  """DTU scans as 'scanN' (from 8 or 'scan8'); other scene names unchanged."""
  if dataset == 'dtu':
    text = str(scene)
    number = text[4:] if text.startswith('scan') else text
    if not number.isdigit():
      raise errors.ConfigError(f'DTU scene {scene!r}: pass a scan number such as 8 or scan8')
    return f'scan{int(number)}'
  return str(scene)


def available_configs(dataset):
  """The {views}_{method} names of configs/{dataset}_*_*.gin."""
  names = []
  for path in sorted(glob.glob(os.path.join(CONFIG_DIR, f'{dataset}_*_*.gin'))):
    rest = os.path.basename(path)[len(dataset) + 1:-4]
    if rest.split('_', 1)[0].isdigit():
      names.append(rest)
  return names


def config_path(dataset, views, method):
  """configs/{dataset}_{views}_{method}.gin; ConfigError naming the available ones if absent."""
  path = os.path.join(CONFIG_DIR, f'{dataset}_{views}_{method}.gin')
  if not os.path.isfile(path):
    raise errors.ConfigError(f'{os.path.relpath(path, ROOT)} does not exist; {dataset} has '
                             f'{", ".join(available_configs(dataset))} ({{views}}_{{method}})')
  return path


def _quote(text):
  """A gin (Python) string literal in double quotes, so shell quoting stays readable."""
  return json.dumps(text)


def data_bindings(dataset, data_dir, scene):
  """The bindings that point a run at its scene (see scripts/reproduce.py's doc)."""
  if dataset == 'dtu':  # RegNeRF's tree where none is there yet: check_inputs stops a real run.
    return [f"Config.data_dir = {_quote(dtu_layout.find_layout(data_dir, 'regnerf').data_dir)}",
            f'Config.dtu_scan = {int(scene[4:])}']
  return [f'Config.data_dir = {_quote(os.path.join(data_dir, scene))}']


def make_run(dataset, scene, views, method, data_dir, out, mask_dir=None, extra=()):
  """The `Run` of one (scene, views, method); mask_dir (DTU) goes to eval.py only."""
  config = config_path(dataset, views, method)
  name = f'{scene}_{views}_{method}'
  run_dir = os.path.join(out, name)
  common = data_bindings(dataset, data_dir, scene) + [
      f'Config.checkpoint_dir = {_quote(run_dir)}']
  masks = [f'Config.dtu_mask_dir = {_quote(mask_dir)}'] if mask_dir else []
  def command(script, bindings):
    return (sys.executable, os.path.join(ROOT, script), '--gin_configs', config,
            '--gin_bindings', *bindings)
  return Run(name, dataset, scene, views, method, config, run_dir,
             command('train.py', common + list(extra)),
             command('eval.py', common + masks + list(extra)))


def table_defaults(dataset, views=None, methods=None, scenes=None):
  """(views, methods, scenes) of the dataset's table where not given (scenes as `scene_name`)."""
  views = views or list(data_check.PAPER_VIEWS[dataset])
  methods = methods or (['freenerf', 'mipnerf'] if dataset == 'blender' else
                        ['freenerf', 'mipnerf', 'regnerf'])
  scenes = [scene_name(dataset, s) for s in (scenes or data_check.PAPER_SCENES[dataset])]
  return views, methods, scenes


def mask_dir_of(dataset, data_dir, mask_dir=None, no_masks=False):
  """DTU: the mask folder eval.py gets, `mask_dir` or the tree's (None with `no_masks` or for
  other datasets)."""
  if dataset != 'dtu' or no_masks:
    return None
  return os.path.abspath(mask_dir or dtu_layout.find_layout(data_dir, 'regnerf').mask_dir)


def plan(dataset, data_dir, out, views=None, methods=None, scenes=None, mask_dir=None,
         no_masks=False, gin_bindings=()):
  """[Run] in table order: views, then method, then scene (whole cells finish first)."""
  views, methods, scenes = table_defaults(dataset, views, methods, scenes)
  masks = mask_dir_of(dataset, data_dir, mask_dir, no_masks)
  data_dir, out = os.path.abspath(data_dir), os.path.abspath(out)
  return [make_run(dataset, scene, v, method, data_dir, out, masks, gin_bindings)
          for v in views for method in methods for scene in scenes]


def save_plan(out, record):
  """Writes OUT/reproduce.json: `record` ({PLAN_FIELDS}) with data_dir made absolute."""
  os.makedirs(out, exist_ok=True)
  record = dict(record, data_dir=os.path.abspath(record['data_dir']))
  run_status.write_json(os.path.join(out, PLAN_FILE), record)


def load_plan(out):
  """The plan OUT/reproduce.json holds, or None."""
  return run_status.read_json(os.path.join(out, PLAN_FILE))


def max_steps_of(runs, bindings):
  """{config path: Config.max_steps} with the extra bindings applied (parses each file once);
  ConfigError on a bad binding."""
  from internal.config import configs  # parses gin files; only --status needs it
  steps = {}
  for run in runs:
    if run.config not in steps:
      steps[run.config] = configs.load_config([run.config], bindings).max_steps
  return steps


def status_text(runs, bindings, workers, queue=None):
  """The status table; `queue` ({name: slurm.Task}) says which runs Slurm runs or holds."""
  steps = max_steps_of(runs, bindings)
  rows = [(run.name, slurm.queued_state(run_status.read_state(run.run_dir, steps[run.config]),
                                        (queue or {}).get(run.name), run.run_dir), run.config)
          for run in runs]
  return run_status.status_table(rows, workers)


def is_done(run, max_steps=None):
  return run_status.read_state(run.run_dir, max_steps).status == 'done'
