"""The benchmark suite (not a test): train-step speed, memory and achieved FLOP/s per setting.

    python -m benchmarks.suite [--quick] [--steps 3] [--settings NAME ...] [--no_bf16_pair]
                               [--no_render] [--merge] [--out_dir benchmarks/results]

Writes suite.json and suite.md. Every measurement runs in its own subprocess, so peak memory
(ru_maxrss) belongs to that setting alone; the machine's limit (dense float32 matmul rates) is
measured in the same run. Step times are medians after a warm-up step. The bfloat16 speed-up is
also measured side by side (float32 and bfloat16 steps alternated in one process,
benchmarks/bf16_speed.py), which is less noisy than the ratio of two settings' processes.
"""
import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time

import numpy as np

from benchmarks import common
from benchmarks import paper_costs
from internal.run import cli


def measure_step(name, steps, quick=False):
  """One setting in this process: step time, the MLP-only time of the same shapes, peak memory.
  `quick` takes the QUICK (tiny) shapes of the setting."""
  import jax
  from internal.run import train_utils
  rays, samples, model_over, config_over = (common.QUICK if quick else common.SETTINGS)[name]
  config, model, batch = common.build(rays, samples, model_over, config_over)
  batch = jax.device_put(batch)
  state = common.initial_state(model, config, batch.rays, step=400)
  step_fn = jax.jit(train_utils.make_train_step(model, config), donate_argnums=0)
  holder = {'state': state}

  def one_step():
    holder['state'], stats = step_fn(holder['state'], batch)
    jax.block_until_ready(stats['loss'])
  one_step()  # compile
  step_s = common.time_calls(one_step, steps)
  peak_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # before the MLP-only run
  mlp = model.mlp
  point_dims, view_dims = len(model.point_band_ids()), len(model.view_band_ids())
  samples_per_step = rays * samples * model.num_levels
  flops = 2 * 3 * common.mlp_macs_per_sample(mlp, point_dims, view_dims) * samples_per_step
  mlp_s = measure_mlp_only(mlp, holder['state'].params['net'], rays, samples, model.num_levels,
                           point_dims, view_dims, steps)
  return {'setting': name, 'rays': rays, 'samples_per_level': samples, 'levels': model.num_levels,
          'ms_per_step': 1e3 * step_s, 'rays_per_s': rays / step_s,
          'samples_per_s': samples_per_step / step_s, 'mlp_tflop_per_step': flops / 1e12,
          'achieved_gflops': flops / step_s / 1e9, 'mlp_only_ms': 1e3 * mlp_s,
          'step_over_mlp_only': step_s / mlp_s, 'peak_rss_gb': peak_gb}


def measure_mlp_only(mlp, params, rays, samples, levels, point_dims, view_dims, steps):
  """Forward + backward (parameter gradients) of the bare MLP on the step's sample shapes."""
  import jax
  import jax.numpy as jnp
  keys = jax.random.split(jax.random.key(0), 2 * levels)
  xs = [jax.random.normal(keys[i], (rays, samples, point_dims)) for i in range(levels)]
  vs = [jax.random.normal(keys[levels + i], (rays, view_dims)) for i in range(levels)]

  def loss(p):
    total = 0.0
    for x, v in zip(xs, vs):
      rgb, density = mlp.apply({'params': p}, x, v)
      total = total + jnp.sum(rgb) + jnp.sum(density)
    return total
  grad_fn = jax.jit(jax.grad(loss))
  jax.block_until_ready(grad_fn(params))
  return common.time_calls(lambda: jax.block_until_ready(grad_fn(params)), steps)


def measure_matmul(repeats=5):
  """The machine's dense float32 limits: a 2048^2 product and a 65536x256 by 256x256 layer."""
  import jax
  import jax.numpy as jnp
  out = {}
  for name, (m, k, n) in {'matmul_2048': (2048, 2048, 2048),
                          'layer_65536x256x256': (65536, 256, 256)}.items():
    a = jax.random.normal(jax.random.key(1), (m, k))
    b = jax.random.normal(jax.random.key(2), (k, n))
    f = jax.jit(jnp.matmul)
    jax.block_until_ready(f(a, b))
    seconds = common.time_calls(lambda: jax.block_until_ready(f(a, b)), repeats)
    out[name + '_gflops'] = 2 * m * k * n / seconds / 1e9
  return out


def measure_render(chunk=4096):
  """Eval rays/s of the paper model (2 x 128 samples) at the chunk size."""
  import jax
  from internal.run import render_utils
  config, model, batch = common.build(chunk, 128, {}, {})
  state = common.initial_state(model, config, batch.rays)
  render = render_utils.make_render_fn(model, config)
  rays = jax.device_put(batch.rays)
  jax.block_until_ready(render(state.params, 1000, rays))
  seconds = common.time_calls(lambda: jax.block_until_ready(render(state.params, 1000, rays)),
                             3)
  return {'render_chunk': chunk, 'render_rays_per_s': chunk / seconds,
          'peak_rss_gb': resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20}


def measure_bf16_pair(steps):
  """float32 and bfloat16 train steps at 1024 x 64, alternated in this process (less noisy than
  the ratio of two settings measured in different processes)."""
  from benchmarks import bf16_speed  # jax and flax in the child process only
  return bf16_speed.run(1024, 64, max(steps, 3), mlp_only=False, with_autodiff=False)


def run_child(args):
  """Runs one measurement in a fresh process and returns its JSON."""
  cmd = [sys.executable, '-m', 'benchmarks.suite'] + args
  result = subprocess.run(cmd, cwd=common.ROOT, capture_output=True, text=True)
  if result.returncode:
    raise RuntimeError(f'{" ".join(args)} failed:\n{result.stderr[-2000:]}')
  return json.loads(result.stdout.strip().splitlines()[-1])


def machine_info():
  import jax
  cpu = platform.processor()
  if os.path.exists('/proc/cpuinfo'):
    with open('/proc/cpuinfo') as f:
      names = [line.split(':', 1)[1].strip() for line in f if line.startswith('model name')]
    cpu = names[0] if names else cpu
  commit = subprocess.run(['git', 'rev-parse', '--short', 'HEAD'], cwd=common.ROOT,
                          capture_output=True, text=True).stdout.strip()
  return {'cpu': cpu, 'cores': os.cpu_count(), 'devices': [str(d) for d in jax.devices()],
          'jax': jax.__version__, 'commit': commit, 'date': time.strftime('%Y-%m-%d %H:%M')}


def markdown(result):
  m = result['machine']
  lines = [f"# Benchmark suite ({m['date']}, commit {m['commit']})", '',
           f"Machine: {m['cpu']}, {m['cores']} cores, devices {', '.join(m['devices'])}, "
           f"JAX {m['jax']}.", '',
           f"Limit measured in the same run: 2048^2 float32 matmul "
           f"{result['limits']['matmul_2048_gflops']:.0f} GFLOP/s; 65536x256 by 256x256 layer "
           f"{result['limits']['layer_65536x256x256_gflops']:.0f} GFLOP/s.", '',
           '| setting | rays x samples x levels | ms/step | rays/s | samples/s | MLP TFLOP/step '
           '| achieved GFLOP/s | step / MLP-only | peak RSS GiB |', '|' + '---|' * 9]
  for r in result['steps']:
    lines.append(f"| {r['setting']} | {r['rays']} x {r['samples_per_level']} x {r['levels']} | "
                 f"{r['ms_per_step']:.0f} | {r['rays_per_s']:.0f} | {r['samples_per_s']:.0f} | "
                 f"{r['mlp_tflop_per_step']:.3f} | {r['achieved_gflops']:.0f} | "
                 f"{r['step_over_mlp_only']:.3f} | {r['peak_rss_gb']:.2f} |")
  others = [r for r in result['steps'] if r.get('run', {}).get('date', m['date']) != m['date']]
  for r in others:
    lim = r['run']['limits']
    lines.append('')
    lines.append(f"Row {r['setting']} is from a later run ({r['run']['date']}, commit "
                 f"{r['run']['commit']}; that run's limits: 2048^2 matmul "
                 f"{lim['matmul_2048_gflops']:.0f} GFLOP/s, 65536x256 layer "
                 f"{lim['layer_65536x256x256_gflops']:.0f} GFLOP/s).")
  lines += [''] + [f'- {k}: {v:.4f}' if isinstance(v, float) else f'- {k}: {v}'
                   for k, v in result['derived'].items()]
  return '\n'.join(lines) + '\n'


def derived(steps, render, bf16_pair=None):
  by = {r['setting']: r for r in steps}
  out = {'render_rays_per_s_chunk4096': render['render_rays_per_s']}
  ref = by.get('release_ref_1024x64')
  if ref and 'release_ref_1024x64_mipnerf' in by:
    out['freenerf_over_mipnerf_step_time'] = (ref['ms_per_step'] /
                                              by['release_ref_1024x64_mipnerf']['ms_per_step'])
  if ref and 'release_ref_1024x64_bf16' in by:
    out['bf16_speedup'] = ref['ms_per_step'] / by['release_ref_1024x64_bf16']['ms_per_step']
  for micro in (4, 8):
    if 'paper_4096x128' in by and f'paper_4096x128_accum{micro}' in by:
      out[f'accum{micro}_time_cost'] = (by[f'paper_4096x128_accum{micro}']['ms_per_step'] /
                                        by['paper_4096x128']['ms_per_step'])
  if bf16_pair:
    out['bf16_speedup_side_by_side'] = bf16_pair['bfloat16']['speedup_vs_float32']
    out['bf16_speedup_side_by_side_per_round_median'] = float(
        np.median(bf16_pair['bfloat16']['per_round_speedups']))
  if ref and 'release_ref_1024x64_remat' in by:
    out['remat_time_cost'] = by['release_ref_1024x64_remat']['ms_per_step'] / ref['ms_per_step']
  return out


def make_parser():
  parser = cli.parser('python -m benchmarks.suite', __doc__)
  parser.add_argument('--quick', action='store_true', help='two tiny settings (smoke check)')
  parser.add_argument('--steps', type=int, default=3, help='timed steps per setting')
  parser.add_argument('--out_dir', default=os.path.join(common.ROOT, 'benchmarks', 'results'),
                      help='where suite.json and suite.md go (default benchmarks/results)')
  parser.add_argument('--settings', nargs='+', choices=list(common.SETTINGS), default=None,
                      help='only these settings (default: all); e.g. the paper setting with '
                           'gradient accumulation: --settings paper_4096x128_accum4 '
                           'paper_4096x128_accum8 --steps 2 --out_dir /tmp/accum')
  parser.add_argument('--no_bf16_pair', action='store_true',
                      help='skip the side-by-side float32 / bfloat16 step timing')
  parser.add_argument('--no_render', action='store_true', help='skip the eval render rate')
  parser.add_argument('--merge', action='store_true',
                      help="merge into out_dir's suite.json: replace its rows of the settings "
                           'measured now (each row keeps the date and limits of its run)')
  parser.add_argument('--projected', action='store_true',
                      help='instead: the train step of every paper config measured here and the '
                           'projected wall time of its whole run (benchmarks/paper_costs.py); '
                           'writes paper_costs.json and paper_costs.md into out_dir')
  parser.add_argument('--configs', nargs='+', default=None,
                      help='with --projected: only these paper configs (default: all)')
  parser.add_argument('--card', choices=list(paper_costs.CARDS), default=paper_costs.DEFAULT_CARD,
                      help="with --projected: the card the GPU columns estimate (default A40, the "
                           "release's card)")
  parser.add_argument('--measured', default=None,
                      help="with --projected: a GPU check's results.json whose step times replace "
                           'the estimates of the configs they cover')
  parser.add_argument('--child', nargs='+', help=argparse.SUPPRESS)  # One measurement, as JSON.
  return parser


def child_measurement(child):
  """The measurement a child process makes: ['step', name, steps(, 'quick')], ['matmul'],
  ['render'] or ['bf16pair', steps]."""
  kind = child[0]
  if kind == 'step':
    return measure_step(child[1], int(child[2]), child[3:] == ['quick'])
  if kind == 'bf16pair':
    return measure_bf16_pair(int(child[1]))
  return {'matmul': measure_matmul, 'render': measure_render}[kind]()


def measure_all(args):
  """Every measurement of this run, each in its own child process: the suite's result dict."""
  names = list(common.QUICK) if args.quick else (args.settings or list(common.SETTINGS))
  steps_arg = '1' if args.quick else str(args.steps)
  result = {'machine': machine_info(), 'limits': run_child(['--child', 'matmul'])}
  if not args.quick and not args.no_bf16_pair:
    print('measuring float32 / bfloat16 side by side ...', flush=True)
    result['bf16_pair'] = run_child(['--child', 'bf16pair', steps_arg])
  result['steps'] = []
  for name in names:
    print(f'measuring {name} ...', flush=True)
    result['steps'].append(run_child(['--child', 'step', name, steps_arg] +
                                     (['quick'] if args.quick else [])))
  for row in result['steps']:
    row['run'] = {'date': result['machine']['date'], 'commit': result['machine']['commit'],
                  'limits': result['limits']}
  result['render'] = run_child(['--child', 'render']) if not skipped_render(args) else {
      'render_rays_per_s': float('nan')}
  return result


def skipped_render(args):
  return args.quick or args.no_render


def merge_into(result, old, keep_render):
  """`result` with its step rows merged into the earlier suite.json `old` (rows of the settings
  measured now replaced, each row keeping the date and limits of its run)."""
  new_rows = {r['setting']: r for r in result['steps']}
  for row in old['steps']:
    row.setdefault('run', {'date': old['machine']['date'], 'commit': old['machine']['commit'],
                           'limits': old['limits']})
  merged = [new_rows.pop(r['setting'], r) for r in old['steps']] + list(new_rows.values())
  if keep_render:
    result['render'] = old['render']
  if 'bf16_pair' not in result and 'bf16_pair' in old:
    result['bf16_pair'] = old['bf16_pair']
  result['merged_into'] = {'machine': old['machine'], 'limits': old['limits']}
  result['machine'], result['limits'], result['steps'] = old['machine'], old['limits'], merged
  return result


def write_projected(args):
  """--projected: the paper configs' cost table, printed and written to out_dir."""
  measured = paper_costs.read_measured(args.measured) if args.measured else None
  rows = paper_costs.projected(args.configs, args.steps, card=args.card, measured=measured,
                               progress=lambda m: print(m, flush=True))
  text = paper_costs.write(args.out_dir, machine_info(), rows, measured, args.measured)
  print(text)


@cli.main
def main(argv=None):
  args = make_parser().parse_args(sys.argv[1:] if argv is None else argv)
  if args.child:
    print(json.dumps(child_measurement(args.child)))
    return
  if args.projected:
    write_projected(args)
    return
  result = measure_all(args)
  if args.merge:
    with open(os.path.join(args.out_dir, 'suite.json')) as f:
      result = merge_into(result, json.load(f), keep_render=skipped_render(args))
  result['derived'] = derived(result['steps'], result['render'], result.get('bf16_pair'))
  os.makedirs(args.out_dir, exist_ok=True)
  with open(os.path.join(args.out_dir, 'suite.json'), 'w') as f:
    json.dump(result, f, indent=2)
  text = markdown(result)
  with open(os.path.join(args.out_dir, 'suite.md'), 'w') as f:
    f.write(text)
  print(text)


if __name__ == '__main__':
  main()
