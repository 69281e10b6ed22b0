"""Times rendering and scoring ONE test image at the paper's model size (not a test).

    python -m benchmarks.eval_image --dataset dtu    # 300 x 400, cone rays
    python -m benchmarks.eval_image --dataset llff   # 378 x 504, NDC cylinder rays

Uses a freshly initialized paper-size mip-NeRF (2 levels x 128 samples, 8 x 256 MLP) on camera
rays of the dataset's test-image size, renders in chunks of --chunk rays and scores PSNR, SSIM and
LPIPS against a random target. Prints seconds and the process's peak resident memory.
"""
import json
import resource
import sys
import time

import numpy as np

from benchmarks import common
from internal.config import configs
from internal.core import image_metrics
from internal.core import lpips
from internal.core import models
from internal.geometry import camera
from internal.geometry import poses as poses_lib
from internal.run import cli
from internal.run import render_utils

SIZES = {'dtu': (300, 400, 'cone'), 'llff': (378, 504, 'cylinder')}


def test_rays(dataset):
  """Rays of one test camera of the dataset's size (world pinhole rays; NDC for LLFF)."""
  h, w, _ = SIZES[dataset]
  focal = 1.2 * w
  # LLFF works in the average-camera frame, looking down -z; DTU-like cameras face the origin.
  c2w = np.eye(4) if dataset == 'llff' else poses_lib.look_at(eye=(0.0, -3.0, 0.5),
                                                           target=(0.0, 0.0, 0.0))
  rays = camera.rays_from_camera(c2w, h, w, focal, near=0.5, far=3.5)
  if dataset == 'llff':
    origins, directions = camera.convert_to_ndc(rays.origins, rays.directions, focal, w, h)
    rays = rays.replace(origins=origins.astype(np.float32),
                        directions=directions.astype(np.float32),
                        near=np.zeros_like(rays.near), far=np.ones_like(rays.far))
  return rays


def make_parser():
  parser = cli.parser('python -m benchmarks.eval_image', __doc__)
  parser.add_argument('--dataset', choices=sorted(SIZES), default='dtu',
                      help="the test image's size and ray shape: dtu or llff")
  parser.add_argument('--chunk', type=int, default=4096, help='rays rendered at a time')
  parser.add_argument('--out', default=None, help='also write the result to this JSON file')
  return parser


@cli.main
def main(argv=None):
  args = make_parser().parse_args(sys.argv[1:] if argv is None else argv)
  h, w, ray_shape = SIZES[args.dataset]
  config = configs.load_config([], ['Config.max_steps = 44000', 'Config.white_background = False'])
  model = models.MipNerfModel(num_samples=128, ray_shape=ray_shape)
  rays = test_rays(args.dataset)
  state = common.initial_state(model, config, rays)
  render_fn = render_utils.make_render_fn(model, config)
  start = time.perf_counter()
  out = render_utils.render_image(render_fn, state.params, 44000, rays, args.chunk)
  render_s = time.perf_counter() - start
  target = np.random.default_rng(0).uniform(size=(h, w, 3)).astype(np.float32)
  start = time.perf_counter()
  metrics = image_metrics.image_metrics_for_view(out['rgb'], target,
                                                 lpips_fn=lpips.make_lpips_fn('standard'))
  score_s = time.perf_counter() - start
  result = {'dataset': args.dataset, 'size': [h, w], 'chunk': args.chunk,
            'render_seconds_incl_compile': render_s, 'score_seconds_incl_lpips_compile': score_s,
            'peak_rss_gb': resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
            'finite': bool(np.isfinite(out['rgb']).all()), 'lpips': metrics['lpips']}
  print(json.dumps(result, indent=2))
  common.save_json(result, args.out)


if __name__ == '__main__':
  main()
