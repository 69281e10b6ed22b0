"""What the benchmarks share: the suite's settings, building a setting's config, model and batch,
its initial train state, a random Blender-like batch, median timing and the JSON result file.

The jax and project imports sit inside the functions: the suite's parent process only starts one
child process per measurement and stays light.
"""
import json
import os
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# name: (rays, samples per level, model overrides, config overrides)
SETTINGS = {
    'paper_4096x128': (4096, 128, {}, {}),
    'paper_4096x128_accum4': (4096, 128, {}, {'grad_accum_steps': 4}),
    'paper_4096x128_accum8': (4096, 128, {}, {'grad_accum_steps': 8}),
    'ablation_1024x128': (1024, 128, {}, {}),
    'release_ref_1024x64': (1024, 64, {}, {}),
    'release_ref_1024x64_mipnerf': (1024, 64, {}, {'freq_reg': False, 'occ_reg_mult': 0.0}),
    'release_ref_1024x64_bf16': (1024, 64, {'matmul_dtype': 'bfloat16'}, {}),
    'release_ref_1024x64_remat': (1024, 64, {'remat': True}, {}),
    'demo_cpu': (1024, 32, {'net_depth': 4, 'net_width': 128, 'skip_layer': 2,
                            'net_width_condition': 64, 'max_deg_point': 10}, {}),
}
# The tiny shapes of two settings (the suite's --quick smoke check).
QUICK = {'release_ref_1024x64': (256, 16, {}, {}),
         'release_ref_1024x64_mipnerf': (256, 16, {}, {'freq_reg': False, 'occ_reg_mult': 0.0})}
MODEL_KEYS = ('max_deg_point', 'remat')  # overrides that belong to MipNerfModel, not MLP


def mlp_layers(mlp, point_dims, view_dims):
  """(inputs, outputs) of every dense layer of one MLP evaluation: the trunk (the input
  concatenated after every skip_layer-th layer), the density head, the bottleneck, the view
  branch and the colour head."""
  layers, width_in = [], point_dims
  for i in range(mlp.net_depth):
    layers.append((width_in, mlp.net_width))
    width_in = mlp.net_width + (point_dims if i % mlp.skip_layer == 0 and i > 0 else 0)
  layers += [(width_in, 1), (width_in, mlp.net_width)]  # density head, bottleneck
  width_in = mlp.net_width + view_dims
  for _ in range(mlp.net_depth_condition):
    layers.append((width_in, mlp.net_width_condition))
    width_in = mlp.net_width_condition
  return layers + [(width_in, mlp.num_rgb_channels)]


def mlp_macs_per_sample(mlp, point_dims, view_dims):
  """Multiply-adds of one MLP evaluation: the sum over `mlp_layers` of inputs x outputs."""
  return sum(i * o for i, o in mlp_layers(mlp, point_dims, view_dims))


def random_batch(num_rays, seed=0):
  """Rays through a unit-scale scene from a sphere of radius 4 (Blender-like), random colours."""
  from internal.geometry.rays import Batch, Rays
  rng = np.random.default_rng(seed)
  target = rng.normal(size=(num_rays, 3)) * 0.3
  origins = rng.normal(size=(num_rays, 3))
  origins = 4 * origins / np.linalg.norm(origins, axis=-1, keepdims=True)
  directions = target - origins
  directions /= np.linalg.norm(directions, axis=-1, keepdims=True)
  ones = np.ones((num_rays, 1), np.float32)
  rays = Rays(origins=origins.astype(np.float32), directions=directions.astype(np.float32),
              viewdirs=directions.astype(np.float32), radii=ones * 0.002, near=ones * 2.0,
              far=ones * 6.0, lossmult=ones)
  return Batch(rays=rays, rgb=rng.uniform(size=(num_rays, 3)).astype(np.float32))


def build(rays, samples, model_overrides, config_overrides):
  """(config, model, batch) of one setting; FreeNeRF ('paper' mask mid-schedule) by default."""
  from internal.config import configs
  from internal.core import models
  bindings = ['Config.max_steps = 1000', "Config.freq_reg_mode = 'paper'"]
  bindings += [f'Config.{k} = {v!r}' for k, v in config_overrides.items()]
  config = configs.load_config([], bindings)
  mlp_kwargs = {k: v for k, v in model_overrides.items() if k not in MODEL_KEYS}
  model_kwargs = {k: v for k, v in model_overrides.items() if k in MODEL_KEYS}
  model = models.MipNerfModel(num_samples=samples, mlp=models.MLP(**mlp_kwargs), **model_kwargs)
  return config, model, random_batch(rays)


def initial_state(model, config, rays, step=None):
  """The model's train state, initialized on the first 8 of `rays` (any leading shape); at
  `step` when given (400: mid-schedule, the frequency mask partly open)."""
  import jax
  import jax.numpy as jnp
  from internal.run import train_utils
  some = jax.tree_util.tree_map(lambda x: x.reshape(-1, x.shape[-1])[:8], rays)
  state = train_utils.create_train_state(model, config, some)
  return state if step is None else state.replace(step=jnp.asarray(step, jnp.int32))


def time_calls(fn, num_calls):
  """Median seconds of `num_calls` calls of fn."""
  times = []
  for _ in range(num_calls):
    start = time.perf_counter()
    fn()
    times.append(time.perf_counter() - start)
  return float(np.median(times))


def add_step_flags(parser, steps_help):
  """The flags of the train-step timings: --batch, --samples, --steps and --out."""
  parser.add_argument('--batch', type=int, default=1024, help='rays per step')
  parser.add_argument('--samples', type=int, default=64, help='samples per level')
  parser.add_argument('--steps', type=int, default=5, help=steps_help)
  parser.add_argument('--out', default=None, help='also write the result to this JSON file')
  return parser


def save_json(result, path):
  """Writes `result` to path as indented JSON (nothing when path is None)."""
  if path:
    with open(path, 'w') as f:
      json.dump(result, f, indent=2)
