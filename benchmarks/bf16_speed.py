"""bfloat16 matmul operands vs float32, timed side by side in one process (not a test).

    python -m benchmarks.bf16_speed [--batch 1024] [--samples 64] [--steps 5] [--mlp_only]
                                    [--with_autodiff] [--out FILE.json]

Variants (alternated step by step, so machine noise hits all alike):
  float32         MLP.matmul_dtype = 'float32' (the default);
  bfloat16        MLP.matmul_dtype = 'bfloat16' (models.bf16_operands_dot: bf16 operands in the
                  forward and input-gradient products, float32 accumulation everywhere);
  bf16_autodiff   (--with_autodiff) bf16 operands in the forward product only, the backward
                  products left to autodiff (which upcasts them to float32).
With --mlp_only the bare MLP's forward + backward on the step's sample shapes is timed instead
of the whole train step.
"""
import sys
import time

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from benchmarks import common
from internal.core import models
from internal.run import cli
from internal.run import train_utils


def _autodiff_bf16_dense(features, matmul_dtype):
  """A bfloat16 layer without models.bf16_operands_dot's custom VJP (forward operands cast;
  autodiff does the rest)."""
  def dot_general(lhs, rhs, dims, precision=None, preferred_element_type=None):
    del preferred_element_type
    return jax.lax.dot_general(lhs.astype(jnp.bfloat16), rhs.astype(jnp.bfloat16), dims,
                               precision=precision, preferred_element_type=jnp.float32)
  kwargs = {} if matmul_dtype == 'float32' else {'dot_general': dot_general}
  return nn.Dense(features, kernel_init=jax.nn.initializers.he_uniform(), **kwargs)


def _build(variant, rays, samples, mlp_only):
  dtype = 'float32' if variant == 'float32' else 'bfloat16'
  original = models._dense
  if variant == 'bf16_autodiff':
    models._dense = _autodiff_bf16_dense
  try:
    config, model, batch = common.build(rays, samples, {'matmul_dtype': dtype}, {})
    batch = jax.device_put(batch)
    state = common.initial_state(model, config, batch.rays, step=400)
    if mlp_only:
      mlp = model.mlp
      point_dims, view_dims = len(model.point_band_ids()), len(model.view_band_ids())
      keys = jax.random.split(jax.random.key(0), 2)
      x = jax.random.normal(keys[0], (rays, samples, point_dims))
      v = jax.random.normal(keys[1], (rays, view_dims))

      def loss(p):
        rgb, density = mlp.apply({'params': p}, x, v)
        return jnp.sum(rgb) + jnp.sum(density)
      grad_fn = jax.jit(jax.grad(loss))
      params = state.params['net']
      # Trace now, while models._dense is the variant's.
      grad_fn = grad_fn.lower(params).compile()
      run = lambda: jax.block_until_ready(grad_fn(params))
    else:
      step_fn = jax.jit(train_utils.make_train_step(model, config), donate_argnums=0)
      step_fn = step_fn.lower(state, batch).compile()
      holder = {'state': state}

      def run():
        holder['state'], stats = step_fn(holder['state'], batch)
        jax.block_until_ready(stats['loss'])
  finally:
    models._dense = original
  run()  # warm-up
  return run


def run(batch, samples, steps, mlp_only=False, with_autodiff=False):
  """Times the variants alternately; returns the result dict (and prints a summary)."""
  variants = ['float32', 'bfloat16'] + (['bf16_autodiff'] if with_autodiff else [])
  runs = {v: _build(v, batch, samples, mlp_only) for v in variants}
  times = {v: [] for v in variants}
  for _ in range(steps):
    for v in variants:
      start = time.perf_counter()
      runs[v]()
      times[v].append(time.perf_counter() - start)
  result = {'batch': batch, 'samples_per_level': samples, 'timed': steps,
            'what': 'mlp_only' if mlp_only else 'train_step', 'jax': jax.__version__}
  base = float(np.median(times['float32']))
  for v in variants:
    median = float(np.median(times[v]))
    result[v] = {'ms': 1e3 * median, 'speedup_vs_float32': base / median,
                 'min_ms': 1e3 * min(times[v]), 'max_ms': 1e3 * max(times[v])}
    print(f'{v:14s} {1e3 * median:9.1f} ms  speedup vs float32 {base / median:.3f}  '
          f'(min {1e3 * min(times[v]):.1f}, max {1e3 * max(times[v]):.1f})', flush=True)
  # Per-round ratios (each round times every variant back to back): their median is less noisy.
  for v in variants[1:]:
    ratios = [a / b for a, b in zip(times['float32'], times[v])]
    result[v]['per_round_speedups'] = ratios
    print(f'{v:14s} per-round speedups {", ".join(f"{r:.3f}" for r in ratios)}  '
          f'(median {np.median(ratios):.3f})', flush=True)
  return result


def make_parser():
  parser = cli.parser('python -m benchmarks.bf16_speed', __doc__)
  common.add_step_flags(parser, 'timed rounds (each times every variant once)')
  parser.add_argument('--mlp_only', action='store_true',
                      help="time the bare MLP's forward + backward instead of the train step")
  parser.add_argument('--with_autodiff', action='store_true',
                      help='also time the bf16_autodiff variant')
  return parser


@cli.main
def main(argv=None):
  args = make_parser().parse_args(sys.argv[1:] if argv is None else argv)
  result = run(args.batch, args.samples, args.steps, args.mlp_only, args.with_autodiff)
  common.save_json(result, args.out)


if __name__ == '__main__':
  main()
