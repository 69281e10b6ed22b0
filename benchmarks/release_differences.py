"""Measures the size of each numerical difference docs/release_differences.md lists (not a test).

    python -m benchmarks.release_differences [--scene_dir DIR]

Each line: the difference, the measure and its value. The release's formulas are written here
from their description in the doc (float32, as the release runs them); ours are the project's
functions. `--scene_dir` (a generated DTU-layout scene, `python -m internal.data.synthetic --format
dtu`) adds the DTU resize and LPIPS input-range rows; without it a 64-wide scene is generated in
a temporary folder.
"""
import os
import sys
import tempfile

import imageio.v3 as iio
import jax
import jax.numpy as jnp
import numpy as np

from internal.core import encoding
from internal.core import image_metrics
from internal.core import lpips
from internal.core import ray_sampling
from internal.core import rendering
from internal.data import dtu
from internal.geometry import camera
from internal.run import cli


def _row(name, measure, value):
  print(f'{name:<44} {measure:<52} {value}')


def alpha_rows():
  x = np.float32([1e-7, 1e-6, 1e-4])
  exact = -np.expm1(-x.astype(np.float64))
  release = 1 - np.exp(-x)  # float32
  ours = np.asarray(rendering.compute_alpha_weights(jnp.asarray(x)[:, None],
                                                    jnp.float32([[0.0, 1.0]] * 3),
                                                    jnp.float32([[0.0, 0.0, 1.0]] * 3))[1])[:, 0]
  for xi, r, o, e in zip(x, release, ours, exact):
    _row('alpha of a thin interval', f'relative error at sigma delta = {xi:g} (release / ours)',
         f'{abs(r - e) / e:.2e} / {abs(o - e) / e:.2e}')


def range_reduction_rows():
  for x in (1e3, 1e5, 1e7):
    x32 = np.float32(x)
    exact = np.sin(np.float64(x32))
    t = np.float32(100 * np.pi)
    release = np.sin(np.float32(np.fmod(x32, t)))  # the release's safe_sin: x % (100 pi)
    ours = float(encoding.pos_enc(jnp.float32([[x32]]), 0, 1, False)[0, 0])
    _row('sin of a huge coordinate', f'abs error at x = {x:g} (release / ours)',
         f'{abs(release - exact):.2e} / {abs(ours - exact):.2e}')


def frustum_rows():
  t0, t1 = np.float32(0.0), np.float32(1e-7)
  mu, hw = (t0 + t1) / 2, (t1 - t0) / 2
  eps = np.finfo(np.float32).eps
  release = mu + (2 * mu * hw**2) / np.maximum(eps, 3 * mu**2 + hw**2)
  exact = 0.75 * (1e-7**4) / (1e-7**3)  # 3/4 (t1^4 - t0^4) / (t1^3 - t0^3) with t0 = 0
  ours = float(ray_sampling.conical_frustum_to_gaussian(jnp.float32(t0), jnp.float32(t1),
                                                        jnp.float32(1.0))[0])
  _row('frustum mean of [0, 1e-7]', 'relative error (release / ours)',
       f'{abs(release - exact) / exact:.2e} / {abs(ours - exact) / exact:.2e}')


def ndc_rows():
  origins = np.zeros((1, 3))
  directions = np.array([[1.0, 0.0, 0.0]])  # parallel to the image plane
  with np.errstate(divide='ignore', invalid='ignore'):
    oz = origins[..., 2]
    t = -(1.0 + oz) / directions[..., 2]  # the release: no guard
    release = origins + t[..., None] * directions
  ours, _ = camera.convert_to_ndc(origins, directions, 100.0, 64, 48)
  _row('NDC of a ray with zero z-direction', 'finite (release / ours)',
       f'{bool(np.all(np.isfinite(release)))} / {bool(np.all(np.isfinite(ours)))}')


def sampler_rows():
  bins, weights = jnp.float32([[0.0, 1.0]]), jnp.float32([[1.0]])
  last = float(ray_sampling.sample_pdf(jax.random.key(0), bins, weights, 8, False)[0, -1])
  _row('inverse-CDF u grid', 'last u (release: 1 - 2^-23 = 0.99999988)', f'{last:.8f}')


def percentile_rows():
  mids = jnp.float32([[1.0, 2.0, 3.0, 4.0]])
  weights = jnp.float32([[0.1, 0.2, 0.3, 0.4]])
  median = float(rendering.weighted_percentiles(mids, weights, (50,))[0, 0])
  cdf = np.cumsum([0.1, 0.2, 0.3, 0.4])
  step = float(mids[0, int(np.argmax(cdf >= 0.5))])
  _row('distance median', 'interpolated (release, ours) vs step median, w = .1 .2 .3 .4',
       f'{median:.4f} vs {step:.4f}')


def scene_rows(scene_dir):
  path = os.path.join(scene_dir, 'Rectified', 'scan8', dtu.image_file(1))
  image = iio.imread(path).astype(np.float32) / 255
  area = dtu.resize(image[None], 4, 'area')[0]
  released = dtu.resize(image[None], 4, 'released')[0]
  _row('DTU 4x downsampling', 'PSNR of released (bilinear) against area',
       f'{image_metrics.psnr(released, area):.2f} dB')
  # A degraded prediction: the factor-2 view at half its resolution, blown up by repetition.
  target = dtu.resize(image[None], 2, 'area')[0]
  blocky = np.repeat(np.repeat(area, 2, axis=0), 2, axis=1)
  scores = {r: float(lpips.lpips(blocky, target, r)) for r in lpips.INPUT_RANGES}
  _row('LPIPS input range', 'a half-resolution view: standard / released',
       f"{scores['standard']:.4f} / {scores['released']:.4f}")


def make_parser():
  parser = cli.parser('python -m benchmarks.release_differences', __doc__)
  parser.add_argument('--scene_dir', default=None,
                      help='a generated DTU-layout scene (default: a 64-wide one in a temporary '
                      'folder)')
  return parser


@cli.main
def main(argv=None):
  args = make_parser().parse_args(sys.argv[1:] if argv is None else argv)
  alpha_rows()
  range_reduction_rows()
  frustum_rows()
  ndc_rows()
  sampler_rows()
  percentile_rows()
  scene_dir = args.scene_dir
  if scene_dir is None:
    from internal.data.synthetic import scenes, writers
    scene_dir = tempfile.mkdtemp()
    writers.write_scene(scenes.get_scene('table'), scene_dir, 64, fmt='dtu', scan=8)
  scene_rows(scene_dir)


if __name__ == '__main__':
  main()
