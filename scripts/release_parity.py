"""Our paper configs at the release-comparison scale: the runs that check our numbers against the
released code's (docs/release_differences.md), one after another, resumable.

    python -m scripts.release_parity --out runs/parity [--seeds 0 1] [--background]
    python -m scripts.release_parity --out runs/parity --status
    python -m scripts.release_parity --out runs/parity --release_results REL.jsonl   # table only

The scene is the generator's DTU layout (table scene, scan 8, 400 x 300, evaluated at factor 2);
each run is configs/dtu_3_{mipnerf,freenerf}.gin with the bindings of `SCALE` (1500 steps,
batch 512, 48 samples per level, an 8 x 128 MLP with a 64-wide view branch, the release's NaN
poisoning) and is scored on the first five test views. Every finished run appends a line to
OUT/results.jsonl; OUT/results.md is the table (mean of the five views, seeds side by side), with
the released code's rows when `--release_results` names a JSON-lines file of the same fields.
(~16 minutes per run on 2 CPU cores.)
"""
import json
import os
import subprocess
import sys

import numpy as np

from internal.run import cli

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
METHODS = ('mipnerf', 'freenerf')
FIELDS = ('psnr', 'object_psnr', 'object_depth_median_rel')
TEST_IDS = (1, 2, 9, 10, 11)  # the first five of the pixelNeRF test list
SCALE = [
    'Config.factor = 2', 'Config.batch_size = 512', 'Config.max_steps = 1500',
    'Config.checkpoint_every = 1500', 'Config.print_every = 100', 'Config.visualize_every = 0',
    'Config.compute_lpips = False', f'Config.test_ids = {TEST_IDS}',
    'Config.skip_nonfinite_updates = False', 'MipNerfModel.num_samples = 48',
    'MLP.net_width = 128', 'MLP.net_width_condition = 64',
]


def make_parser():
  parser = cli.parser('python -m scripts.release_parity', __doc__)
  parser.add_argument('--out', default='runs/parity', help='output folder (runs, results)')
  parser.add_argument('--scene_dir', default=None,
                      help='the generated DTU-layout scene (default OUT/scene; made if missing)')
  parser.add_argument('--methods', nargs='+', default=list(METHODS), choices=METHODS,
                      help='methods to run')
  parser.add_argument('--seeds', nargs='+', type=int, default=[0, 1], help='Config.seed values')
  parser.add_argument('--release_results', default=None,
                      help="JSON lines of the released code's runs ('run', " +
                      ', '.join(repr(f) for f in FIELDS) + ') to tabulate beside ours')
  parser.add_argument('--status', action='store_true', help='print the table and exit')
  parser.add_argument('--background', action='store_true',
                      help='run detached, logging to OUT/parity.log')
  return parser


def run_bindings(scene_dir, run_dir, seed):
  """The gin bindings of one run (besides its method's config file)."""
  return SCALE + [f"Config.data_dir = '{scene_dir}/Rectified'", 'Config.dtu_scan = 8',
                  f"Config.dtu_mask_dir = '{scene_dir}/idrmasks'", f'Config.seed = {seed}',
                  f"Config.checkpoint_dir = '{run_dir}'"]


def commands(method, scene_dir, run_dir, seed):
  """The train.py and eval.py command lines of one run."""
  flags = ['--gin_configs', os.path.join(ROOT, 'configs', f'dtu_3_{method}.gin'),
           '--gin_bindings'] + run_bindings(scene_dir, run_dir, seed)
  return ([sys.executable, os.path.join(ROOT, 'train.py')] + flags,
          [sys.executable, os.path.join(ROOT, 'eval.py')] + flags)


def read_results(path):
  """The JSON lines of `path` (none when it does not exist)."""
  if not os.path.isfile(path):
    return []
  with open(path) as f:
    return [json.loads(line) for line in f if line.strip()]


def make_scene(scene_dir):
  if os.path.isdir(os.path.join(scene_dir, 'Rectified')):
    return
  from internal.data.synthetic import scenes, writers  # only the first start needs the generator
  writers.write_scene(scenes.get_scene('table'), scene_dir, 400, fmt='dtu', scan=8)


def _final_metrics(run_dir):
  """The mean metrics of the run's evaluation at its last step, or None before there is one."""
  path = os.path.join(run_dir, 'metrics.json')
  if not os.path.isfile(path):
    return None
  with open(path) as f:
    metrics = json.load(f)
  done = metrics['run_info']['step'] == metrics['run_info']['max_steps']
  return metrics['mean'] if done else None


def run_one(method, seed, scene_dir, out):
  """Trains and evaluates one run (train.py resumes an interrupted one); returns its row."""
  run_dir = os.path.join(out, f'{method}_seed{seed}')
  os.makedirs(run_dir, exist_ok=True)
  train_cmd, eval_cmd = commands(method, scene_dir, run_dir, seed)
  if _final_metrics(run_dir) is None:
    with open(os.path.join(run_dir, 'log.txt'), 'a') as log:
      for cmd in (train_cmd, eval_cmd):
        log.write(' '.join(cmd) + '\n')
        log.flush()
        subprocess.run(cmd, check=True, stdout=log, stderr=subprocess.STDOUT, cwd=ROOT)
  summary = _final_metrics(run_dir)
  row = {'run': f'{method}_seed{seed}', 'code': 'ours', 'method': method, 'seed': seed}
  row.update({k: summary[k] for k in FIELDS})
  row['train_seconds'] = summary.get('train_seconds')
  return row


def table(ours, release):
  """Markdown: per code and method, each seed's PSNR / object PSNR / depth error and the mean."""
  lines = ['| code | method | seeds | full PSNR | object PSNR | object depth, median rel. error |',
           '|---|---|---|---|---|---|']
  for code, rows in (('release', release), ('ours', ours)):
    for method in METHODS:
      mine = [r for r in rows if r['run'].startswith(method)]
      if not mine:
        continue
      cells = [' / '.join(f'{r[k]:.2f}' for r in mine) for k in FIELDS]
      means = [np.mean([r[k] for r in mine]) for k in FIELDS]
      cells = [f'{c} (mean {m:.2f})' if len(mine) > 1 else c for c, m in zip(cells, means)]
      lines.append(f"| {code} | {method} | {len(mine)} | " + ' | '.join(cells) + ' |')
  return '\n'.join(lines) + '\n'


def write_table(out, release_path):
  ours = read_results(os.path.join(out, 'results.jsonl'))
  release = read_results(release_path) if release_path else []
  text = table(ours, release)
  with open(os.path.join(out, 'results.md'), 'w') as f:
    f.write(text)
  return text


@cli.main
def main(argv=None):
  args = make_parser().parse_args(sys.argv[1:] if argv is None else argv)
  out = os.path.abspath(args.out)
  os.makedirs(out, exist_ok=True)
  if args.status:
    print(write_table(out, args.release_results))
    return
  if args.background:
    argv = [a for a in (sys.argv[1:] if argv is None else argv) if a != '--background']
    with open(os.path.join(out, 'parity.log'), 'a') as log:
      subprocess.Popen([sys.executable, '-m', 'scripts.release_parity'] + argv, cwd=ROOT,
                       stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    print(f'started in the background; log: {out}/parity.log')
    return
  scene_dir = os.path.abspath(args.scene_dir or os.path.join(out, 'scene'))
  make_scene(scene_dir)
  results = os.path.join(out, 'results.jsonl')
  for seed in args.seeds:
    for method in args.methods:
      if any(r['run'] == f'{method}_seed{seed}' for r in read_results(results)):
        continue
      print(f'{method} seed {seed} ...', flush=True)
      row = run_one(method, seed, scene_dir, out)
      with open(results, 'a') as f:
        f.write(json.dumps(row) + '\n')
      print(json.dumps(row), flush=True)
  print(write_table(out, args.release_results))


if __name__ == '__main__':
  main()
