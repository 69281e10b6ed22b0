"""What each paper config costs: its train step measured on this machine, the whole run projected
from it, and an estimate (not a measurement) of its GPU step on a named card.

    python -m benchmarks.suite --projected [--steps 2] [--configs dtu_3_freenerf ...]
    python -m benchmarks.paper_costs [--card A40|A100|H100] [--measured results.json]

The first measures and writes benchmarks/results/paper_costs.{json,md}; the second recomputes the
GPU columns of those stored rows for another card or with GPU-measured step times, measuring
nothing.

Every paper config (configs/{dtu,llff}_{3,6,9}_{freenerf,mipnerf,regnerf}.gin and
configs/blender_8_*.gin) is parsed with the project's own gin files; configs whose steps do the
same work (same model, rays per step, samples, RegNeRF patches and gradient accumulation) share
one measurement: FreeNeRF's frequency mask and occlusion loss add no measurable work to a
mip-NeRF step (benchmarks/train_step.py times the two side by side). Each measurement runs the
real jitted train step of the config, in its own process, on a tiny generated scene in the
config's dataset layout (the step's cost depends on the rays per step and samples, not on the
image size), after one compiling step. The whole-run time is max_steps x the median step time.

The GPU estimate is a roofline of the step's MLP on one card of CARDS (published peaks; default
the A40, the card of the release): compute = the MLP's FLOPs (forward + backward, 6 FLOPs per
multiply-add) at the peak of the matmul precision (Config.matmul_precision 'default' runs float32
matmuls as TF32 on tensor cores, 'highest' as FP32), memory = the MLP's bytes (the model of
`mlp_bytes_per_step`) at the card's bandwidth, the estimate = the larger of the two, and 'bound'
says which. Both are lower bounds on the time at 100 % utilisation of the card, for the MLP
alone (encoding, sampling, compositing, losses and the optimizer are left out): a real step
takes longer, by a factor only a measurement tells. `--measured FILE` puts such measurements in
(a results.json: {"device": ..., "steps": {CONFIG: {"default": {"median_s": ...},
"highest": {...}}}}): they replace the estimates of the configs they cover and of the configs
that share their step, marked "measured on DEVICE".
"""
import argparse
import dataclasses
import json
import os
import subprocess
import sys
import tempfile

from benchmarks import common
from internal.run import cli

DATASETS = ('dtu', 'llff', 'blender')
# Generated-scene size per dataset layout: divisible by the paper configs' factor (DTU 4, LLFF 8).
SCENE_RES = {'dtu': 160, 'llff': 160, 'blender': 64}
SCENE = {'dtu': 'table', 'llff': 'forward', 'blender': 'spheres'}
RESULTS = os.path.join(common.ROOT, 'benchmarks', 'results', 'paper_costs.json')
BYTES_PER_FLOAT = 4  # float32 activations, weights and gradients (the paper configs' MLP).
# Config.matmul_precision -> the peak its float32 matmuls run at on an NVIDIA card ('high',
# bf16_3x, is not modelled).
PRECISIONS = {'default': 'TF32', 'highest': 'FP32'}


@dataclasses.dataclass(frozen=True)
class Card:
  """One GPU's published peaks (dense, no sparsity): what the estimate divides by."""
  name: str
  tf32_tflops: float  # TF32 tensor cores: float32 matmuls at 'default' precision.
  fp32_tflops: float  # FP32 (CUDA cores): float32 matmuls at 'highest' precision.
  memory_tb_s: float  # Peak memory bandwidth.
  memory: str  # Memory kind, for the table's header.

  def tflops(self, precision):
    return self.tf32_tflops if precision == 'default' else self.fp32_tflops

  def label(self):
    return (f'{self.name} ({self.tf32_tflops:g} TFLOP/s TF32 tensor dense, {self.fp32_tflops:g} '
            f'TFLOP/s FP32, {self.memory_tb_s:g} TB/s {self.memory})')


# NVIDIA's data-sheet peaks, checked 2026-12 against copies of the sheets' figures (the pages
# below, not the PDFs themselves); TF32 is the dense figure, half the sheets' "with sparsity" one.
CARDS = {
    # A40 sheet: FP32 37.4, TF32 tensor 74.8 (149.6 with sparsity), 48 GB GDDR6 at 696 GB/s
    # (https://hmc-tech.com/gpu/nvidia-a100-vs-nvidia-a40: 74.83 / 37.42 TFLOP/s;
    # http://www.relationship-nepal.org/900-2g133-0000-000.html: 696 GB/s).
    'A40': Card('NVIDIA A40', 74.8, 37.4, 0.696, 'GDDR6'),
    # A100 sheet (nvidia-a100-datasheet-us-nvidia-1758950-r4-web.pdf as quoted at
    # https://glennklockwood.com/garden/processors/A100): FP32 19.5, TF32 tensor 156 (312 with
    # sparsity); the 80GB SXM's HBM2e at 2,039 GB/s (same page, and
    # https://www.thundercompute.com/blog/nvidia-a100-specs-full-guide).
    'A100': Card('NVIDIA A100 80GB SXM', 156.0, 19.5, 2.039, 'HBM2e'),
    # H100 SXM sheet: FP32 67, TF32 tensor 989 with sparsity, HBM3 at 3,350 GB/s
    # (https://archive-lib.hpctech.co.jp/gpuproduct/nvidia-h100.html); 494.7 dense TF32 as in
    # the Hopper whitepaper (https://glennklockwood.com/garden/processors/h100).
    'H100': Card('NVIDIA H100 SXM', 494.7, 67.0, 3.35, 'HBM3'),
}
DEFAULT_CARD = 'A40'  # The release's card.


def paper_configs():
  """Names of the paper-table configs (configs/NAME.gin), in table order."""
  names = [f[:-4] for f in os.listdir(os.path.join(common.ROOT, 'configs'))
           if f.endswith('.gin') and f.split('_')[0] in DATASETS and f.count('_') >= 2
           and f.split('_')[1].isdigit()]
  return sorted(names, key=lambda n: (DATASETS.index(n.split('_')[0]), n))


def _bindings(name, data_dir):
  dataset = name.split('_')[0]
  bindings = [f"Config.data_dir = '{data_dir}'", f"Config.synthetic_scene = '{SCENE[dataset]}'",
              f'Config.synthetic_res = {SCENE_RES[dataset]}', "Config.checkpoint_dir = '/tmp'"]
  if dataset == 'dtu':
    bindings += ["Config.dtu_scan = 8"]
  return bindings


def load(name, data_dir, extra_bindings=()):
  """(config, model) of configs/NAME.gin with a generated scene under data_dir (and any
  `extra_bindings` after the config's own: the tests shrink the step with them)."""
  from internal.config import configs
  from internal.run import experiment
  path = os.path.join(common.ROOT, 'configs', f'{name}.gin')
  config = configs.load_config([path], _bindings(name, data_dir) + list(extra_bindings))
  return config, experiment.build_model(config)


def samples_per_ray(model):
  """MLP evaluations per ray of one step: (levels x samples) for mip-NeRF, coarse + (coarse +
  fine) for NeRF (the fine MLP sees the coarse samples again)."""
  if hasattr(model, 'num_coarse_samples'):
    return model.num_coarse_samples * 2 + model.num_fine_samples
  return model.num_levels * model.num_samples


def signature(config, model):
  """What decides a step's work: equal signatures share one measurement."""
  fields = (type(model).__name__, config.batch_size, samples_per_ray(model),
            config.grad_accum_steps, config.depth_tv_mult > 0,
            config.patch_batch_size if config.depth_tv_mult > 0 else 0, config.patch_size)
  return repr(fields + (repr(model), repr(configured_mlp(model))))


def configured_mlp(model):
  """The model's MLP: its own field, else the gin-configured MLP() it builds (call while the
  config's gin bindings are in force)."""
  from internal.core import models
  for field in ('mlp', 'coarse_mlp'):
    mlp = getattr(model, field, None) if field in type(model).__dataclass_fields__ else None
    if mlp is not None:
      return mlp
  return models.MLP()


def mlp_bytes_per_step(mlp, point_dims, view_dims, rays, samples_per_ray, mlp_calls):
  """Bytes the MLP moves to and from GPU memory in one train step: a model, not a measurement.

  Per sample (every sample of every ray of every level) and dense layer of `common.mlp_layers`:
  the
  forward pass reads the layer's input and writes its output (inputs + outputs floats); the
  backward pass moves about twice that (it reads the output's gradient and the saved input for
  the kernel's gradient, and writes the input's gradient), so 3 x (inputs + outputs) floats in
  all. Per MLP call (`mlp_calls`: one per level and micro-batch; mip-NeRF's levels share one
  MLP): the weights (kernels and biases) read in the forward and in the backward pass and their
  gradients written, 3 x parameters floats. Every float is a float32 (4 bytes).

  Assumptions, each of which makes it a lower bound: elementwise work (activations, the skip
  concatenation, the view broadcast) is fused into the neighbouring matmul and moves nothing of
  its own; nothing stays in cache between layers or passes; no activation is recomputed (remat);
  nothing outside the MLP (encoding, sampling, compositing, losses, the optimizer) is counted.
  """
  layers = common.mlp_layers(mlp, point_dims, view_dims)
  activations = 3 * sum(i + o for i, o in layers) * rays * samples_per_ray
  weights = 3 * sum(i * o + o for i, o in layers) * mlp_calls
  return BYTES_PER_FLOAT * (activations + weights)


def step_rays(config):
  """Rays one step renders: the batch, plus RegNeRF's patch rays (rendered in the same call)."""
  rays = config.batch_size
  if config.depth_tv_mult > 0:
    rays += config.patch_batch_size * config.patch_size ** 2
  return rays


def mlp_calls_per_step(config, model):
  """MLP applications of one step: one per level (NeRF: coarse, fine) and micro-batch."""
  levels = 2 if hasattr(model, 'num_coarse_samples') else model.num_levels
  return levels * config.grad_accum_steps


def step_bytes(config, model):
  """`mlp_bytes_per_step` of the config's step (call while its gin bindings are in force)."""
  return mlp_bytes_per_step(configured_mlp(model), len(model.point_band_ids()),
                            len(model.view_band_ids()), step_rays(config), samples_per_ray(model),
                            mlp_calls_per_step(config, model))


def mlp_flops_per_step(config, model):
  """FLOPs of the MLP evaluations of one train step (forward + backward = 3 x forward)."""
  mlp = configured_mlp(model)
  macs = common.mlp_macs_per_sample(mlp, len(model.point_band_ids()), len(model.view_band_ids()))
  return 2 * 3 * macs * step_rays(config) * samples_per_ray(model)


def measure(name, steps, extra_bindings=()):
  """The median step time of configs/NAME.gin on this machine (run in a child process)."""
  import jax
  from internal.run import experiment
  from internal.run import train_utils
  with tempfile.TemporaryDirectory() as tmp:
    dataset = name.split('_')[0]
    data_dir = os.path.join(tmp, 'Rectified') if dataset == 'dtu' else tmp
    config, model = load(name, data_dir, extra_bindings)
    experiment.ensure_synthetic_scene(config)
    views = experiment.load_views(config, 'train')
  state = experiment.fresh_state(model, config, views)
  patch_camera, pool = experiment.patch_setup(config, views)
  step = jax.jit(train_utils.make_train_step(model, config, patch_camera), donate_argnums=0)
  batch = jax.device_put(common.random_batch(config.batch_size))
  holder = {'state': state}

  def one_step():
    holder['state'], stats = step(holder['state'], batch, pool)
    jax.block_until_ready(stats['loss'])
  one_step()  # compiles
  return {'config': name, 'step_s': common.time_calls(one_step, steps),
          'mlp_tflop_per_step': mlp_flops_per_step(config, model) / 1e12}


def _child(name, steps, extra_bindings=(), timeout=None):
  """`measure` of NAME in a child process; past `timeout` seconds the child is killed and
  subprocess.TimeoutExpired raised."""
  out = subprocess.run([sys.executable, '-m', 'benchmarks.paper_costs', '--child', name,
                        str(steps)]
                       + list(extra_bindings),
                       cwd=common.ROOT, capture_output=True, text=True, check=False,
                       timeout=timeout)
  if out.returncode != 0:
    raise RuntimeError(f'measuring {name} failed: {out.stderr.strip().splitlines()[-1:]}')
  return json.loads(out.stdout.strip().splitlines()[-1])


def plan(names):
  """[(name, config facts, signature)] of the named configs, parsed in this process."""
  rows = []
  with tempfile.TemporaryDirectory() as tmp:
    for name in names:
      config, model = load(name, tmp)
      facts = {'steps': config.max_steps, 'rays': config.batch_size,
               'samples_per_ray': samples_per_ray(model),
               'patch_rays': (config.patch_batch_size * config.patch_size ** 2
                              if config.depth_tv_mult > 0 else 0),
               'mlp_tflop_per_step': mlp_flops_per_step(config, model) / 1e12,
               'mlp_gb_per_step': step_bytes(config, model) / 1e9}
      rows.append((name, facts, signature(config, model)))
  return rows


def projected(names=None, steps=2, *, card=DEFAULT_CARD, measured=None, progress=print,
              extra_bindings=(), measure=None):
  """Measures one config per signature and projects every named config's run; `extra_bindings`
  change the measured step only (smoke checks), not the projected facts. `measure(name,
  signature)`, when given, replaces the measurement of the first config of each signature (it
  returns `measure`'s dict, at least config and step_s): benchmarks/gpu_tier.py caches with it.

  Returns a list of dicts: config, steps, rays, samples_per_ray, patch_rays, mlp_tflop_per_step,
  mlp_gb_per_step, step_s (measured here), measured_as (the config whose measurement it shares),
  run_h (projected on this machine), and the GPU columns of `gpu_columns` for `card` and
  `measured`.
  """
  if measure is None:
    def measure(name, sig):  # pylint: disable=unused-argument
      progress(f'measuring {name} ({steps} timed steps after a compiling one) ...')
      return _child(name, steps, extra_bindings)
  here = {}
  rows = []
  for name, facts, sig in plan(names or paper_configs()):
    if sig not in here:
      here[sig] = measure(name, sig)
    m = here[sig]
    rows.append(dict(facts, config=name, step_s=m['step_s'], measured_as=m['config'],
                     run_h=facts['steps'] * m['step_s'] / 3600))
  return gpu_columns(rows, card, measured)


def as_card(card):
  """A Card from a CARDS key (or a Card, kept)."""
  return CARDS[card] if isinstance(card, str) else card


def gpu_estimate(tflop, gb, card, precision):
  """One step's roofline on `card` (a CARDS key or Card) at a matmul precision:
  {compute_s, memory_s, estimate_s (the larger), bound ('compute' or 'memory')}."""
  card = as_card(card)
  compute = tflop / card.tflops(precision)
  memory = gb / 1e3 / card.memory_tb_s
  return {'compute_s': compute, 'memory_s': memory, 'estimate_s': max(compute, memory),
          'bound': 'compute' if compute >= memory else 'memory'}


def read_measured(path):
  """(device, {config: {precision: seconds}}) of a GPU check's results.json; a ValueError that
  names the file when it is not one."""
  with open(path) as f:
    data = json.load(f)
  try:
    device = str(data['device'])
    times = {name: {precision: float(entry['median_s']) for precision, entry in by.items()}
             for name, by in data['steps'].items()}
  except (KeyError, TypeError, AttributeError, ValueError) as e:
    raise ValueError(f'{path}: expected {{"device": ..., "steps": {{CONFIG: {{PRECISION: '
                     f'{{"median_s": SECONDS}}}}}}}} ({type(e).__name__}: {e})') from None
  for name, by in times.items():
    if set(by) - set(PRECISIONS):
      raise ValueError(f'{path}: {name}: precisions {sorted(set(by) - set(PRECISIONS))} are not '
                       f'{list(PRECISIONS)}')
  return device, times


# GPU columns of earlier versions of the rows, dropped when they are recomputed.
_GPU_KEYS = ('gpu_step_s', 'gpu_run_h', 'gpu_tflops', 'gpu_card', 'gpu')


def gpu_columns(rows, card=DEFAULT_CARD, measured=None):
  """`rows` with their GPU columns (re)computed; their facts and CPU times are kept.

  Each row needs config, steps, measured_as, mlp_tflop_per_step and mlp_gb_per_step; it gets
  gpu_card (the Card's fields) and gpu: {precision: {compute_s, memory_s, estimate_s, bound,
  step_s, run_h, source}} for 'default' (TF32) and 'highest' (FP32). step_s is the estimate
  (source 'estimate') unless `measured` = (device, {config: {precision: seconds}}) times the
  row's config, or a config that shares its step (the same measured_as): then it is that time,
  source 'measured on DEVICE' (+ ' (as CONFIG)' when shared).
  """
  card = as_card(card)
  device, times = measured or ('', {})
  unknown = sorted(set(times) - set(paper_configs()))
  if unknown:
    raise ValueError(f'measured step times of {unknown}, which are not paper configs')
  timed_step = {}  # measured_as -> a config of that step with measured times
  for row in rows:
    if row['config'] in times:
      timed_step.setdefault(row['measured_as'], row['config'])
  out = []
  for row in rows:
    source = row['config'] if row['config'] in times else timed_step.get(row['measured_as'])
    gpu = {}
    for precision in PRECISIONS:
      column = gpu_estimate(row['mlp_tflop_per_step'], row['mlp_gb_per_step'], card, precision)
      seconds = times.get(source, {}).get(precision)
      column['step_s'] = column['estimate_s'] if seconds is None else seconds
      column['source'] = 'estimate' if seconds is None else f'measured on {device}' + (
          '' if source == row['config'] else f' (as {source})')
      column['run_h'] = row['steps'] * column['step_s'] / 3600
      gpu[precision] = column
    kept = {k: v for k, v in row.items() if k not in _GPU_KEYS}
    out.append(dict(kept, gpu_card=dataclasses.asdict(card), gpu=gpu))
  return out


def _duration(hours):
  if hours >= 48:
    return f'{hours / 24:.1f} d'
  return f'{hours:.1f} h' if hours >= 1 else f'{hours * 60:.0f} min'


def _ms(seconds):
  return f'{seconds * 1e3:.1f}'


def _bound(column):
  return column['bound'] if column['source'] == 'estimate' else column['source']


def markdown(rows, machine):
  """The cost table (one row per paper config), then the first row's step on every card."""
  card = Card(**rows[0]['gpu_card'])
  lines = [f'Measured on: {machine} (s/step here, run here).', '',
           f'GPU columns: an estimate, not a measurement, for one {card.label()}: compute = the '
           "step's MLP FLOPs (forward + backward, 6 per multiply-add) at the peak of the matmul "
           "precision (TF32: Config.matmul_precision 'default', FP32: 'highest'); memory = the "
           "step's MLP bytes (float32 activations of every layer and sample read and written, "
           'once forward and twice backward, plus the weights and their gradients: '
           'benchmarks/paper_costs.py, mlp_bytes_per_step) at the bandwidth. The estimate is the '
           'larger of the two and "bound" names it. Both are lower bounds on time at 100 % '
           'utilisation, for the MLP alone: a real step takes longer.']
  if any(c['source'] != 'estimate' for r in rows for c in r['gpu'].values()):
    lines += ['', 'A bound cell "measured on DEVICE" marks a step time measured there; it '
              "replaces that row's estimate (its compute and memory columns stay the estimate's)."]
  lines += ['', '| config | steps | rays/step | samples/ray | patch rays | MLP TFLOP/step | '
            'MLP GB/step | s/step here | run here | compute ms TF32 | compute ms FP32 | '
            'memory ms | GPU ms/step TF32 | bound TF32 | GPU run TF32 | GPU ms/step FP32 | '
            'bound FP32 | GPU run FP32 |', '|' + '---|' * 18]
  for r in rows:
    shared = '' if r['measured_as'] == r['config'] else f' (as {r["measured_as"]})'
    tf32, fp32 = r['gpu']['default'], r['gpu']['highest']
    lines.append(
        f'| {r["config"]} | {r["steps"]} | {r["rays"]} | {r["samples_per_ray"]} | '
        f'{r["patch_rays"]} | {r["mlp_tflop_per_step"]:.2f} | {r["mlp_gb_per_step"]:.1f} | '
        f'{r["step_s"]:.2f}{shared} | {_duration(r["run_h"])} | {_ms(tf32["compute_s"])} | '
        f'{_ms(fp32["compute_s"])} | {_ms(tf32["memory_s"])} | '
        + ' | '.join(f'{_ms(c["step_s"])} | {_bound(c)} | {_duration(c["run_h"])}'
                     for c in (tf32, fp32)) + ' |')
  return '\n'.join(lines) + '\n\n' + cards_markdown(rows[0]) + '\n'


def cards_markdown(row):
  """One row's step estimated on every card of CARDS at both precisions (estimates only)."""
  lines = [f'{row["config"]} (and the configs that share its step) on each card, estimated as '
           'above (published dense peaks):', '',
           '| card | precision | peak TFLOP/s | TB/s | compute ms | memory ms | estimate ms/step | '
           'bound | run |', '|' + '---|' * 9]
  for card in CARDS.values():
    for precision, name in PRECISIONS.items():
      e = gpu_estimate(row['mlp_tflop_per_step'], row['mlp_gb_per_step'], card, precision)
      lines.append(f'| {card.name} | {name} (\'{precision}\') | {card.tflops(precision):g} | '
                   f'{card.memory_tb_s:g} | {_ms(e["compute_s"])} | {_ms(e["memory_s"])} | '
                   f'{_ms(e["estimate_s"])} | {e["bound"]} | '
                   f'{_duration(row["steps"] * e["estimate_s"] / 3600)} |')
  return '\n'.join(lines)


def machine_line(machine):
  """The measuring machine in words: suite.machine_info()'s dict, or a string kept."""
  if isinstance(machine, str):
    return machine
  return (f"{machine['cpu']}, {machine['cores']} CPU cores, {', '.join(machine['devices'])}, "
          f"JAX {machine['jax']}, {machine['date']}")


def regenerate(path=RESULTS, card=DEFAULT_CARD, measured_path=None, out_dir=None):
  """Recomputes the GPU columns of the stored rows at `path` (measuring nothing) and writes
  paper_costs.json and paper_costs.md into out_dir (default: path's folder); returns the
  Markdown. Each row's facts are parsed from its config again and must equal the stored ones (a
  ValueError says to measure again when a config changed since)."""
  with open(path) as f:
    stored = json.load(f)
  rows = [dict(r) for r in stored['rows']]
  now = {name: facts for name, facts, _ in plan([r['config'] for r in rows])}
  for row in rows:
    facts = now[row['config']]
    stale = sorted(k for k, v in facts.items() if k in row and k != 'mlp_gb_per_step'
                   and abs(row[k] - v) > 1e-9 * max(abs(v), 1))  # bytes: the model's, recomputed
    if stale:
      raise ValueError(f'{path}: {row["config"]}: stored {stale} differ from the config now; '
                       'measure again (python -m benchmarks.suite --projected)')
    row.update(facts)
  measured = read_measured(measured_path) if measured_path else None
  rows = gpu_columns(rows, card, measured)
  return write(out_dir or os.path.dirname(os.path.abspath(path)), stored['machine'], rows,
               measured, measured_path)


def write(out_dir, machine, rows, measured=None, measured_path=None):
  """Writes paper_costs.json ({machine, rows[, gpu_measured]}) and paper_costs.md into out_dir;
  returns the Markdown."""
  result = {'machine': machine, 'rows': rows}
  if measured:
    result['gpu_measured'] = {'device': measured[0], 'file': measured_path}
  text = markdown(rows, machine_line(machine))
  os.makedirs(out_dir, exist_ok=True)
  with open(os.path.join(out_dir, 'paper_costs.json'), 'w') as f:
    json.dump(result, f, indent=2)
  with open(os.path.join(out_dir, 'paper_costs.md'), 'w') as f:
    f.write(text)
  return text


def make_parser():
  parser = cli.parser('python -m benchmarks.paper_costs', __doc__)
  parser.add_argument('--card', choices=list(CARDS), default=DEFAULT_CARD,
                      help="the card the GPU columns estimate (default A40, the release's card)")
  parser.add_argument('--measured', default=None,
                      help="a GPU check's results.json: its step times replace the estimates of "
                           'the configs they cover')
  parser.add_argument('--rows', default=RESULTS,
                      help='the stored measurement whose GPU columns are recomputed (default '
                           'benchmarks/results/paper_costs.json)')
  parser.add_argument('--out_dir', default=None,
                      help="where paper_costs.json and .md go (default: --rows' folder)")
  parser.add_argument('--child', nargs='+', help=argparse.SUPPRESS)  # NAME STEPS [BINDING ...]
  return parser


@cli.main
def main(argv=None):
  args = make_parser().parse_args(argv)
  if args.child:  # One measurement, as one JSON line (projected's child process).
    print(json.dumps(measure(args.child[0], int(args.child[1]), args.child[2:])))
    return 0
  try:
    text = regenerate(args.rows, args.card, args.measured, args.out_dir)
  except (OSError, ValueError) as e:
    print(f'error: {" ".join(str(e).split())}', file=sys.stderr)
    return 2
  print(text)
  return 0


if __name__ == '__main__':
  sys.exit(main())
