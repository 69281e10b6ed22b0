"""Whole images in chunks (internal/run/render_utils.render_image): every pixel once, in order, the
padded tail dropped, and one device-to-host transfer per image."""
import jax
import jax.numpy as jnp
import numpy as np

from internal.geometry.rays import Rays
from internal.run import render_utils


def _rays(height, width):
  rng = np.random.default_rng(0)
  vec = lambda: rng.normal(size=(height, width, 3)).astype(np.float32)
  one = lambda: np.ones((height, width, 1), np.float32)
  return Rays(origins=vec(), directions=vec(), viewdirs=vec(), radii=one(), near=one(),
              far=one(), lossmult=one())


def test_chunks_cover_every_pixel_once_and_come_back_in_one_transfer(monkeypatch):
  @jax.jit
  def render_fn(params, step, rays):
    return {'rgb': rays.origins * params + step, 'acc': jnp.sum(rays.directions, axis=-1)}

  rays = _rays(5, 7)  # 35 rays in chunks of 8: four full chunks and a padded fifth
  transfers = []
  real_get = jax.device_get
  monkeypatch.setattr(render_utils.jax, 'device_get',
                      lambda tree: transfers.append(1) or real_get(tree))
  dispatched = []
  out = render_utils.render_image(render_fn, np.float32(2.0), 3, rays, 8, dispatched.append)
  assert len(transfers) == 1 and dispatched == [8, 8, 8, 8, 3]
  np.testing.assert_allclose(out['rgb'], rays.origins * 2 + 3, rtol=1e-6)
  np.testing.assert_allclose(out['acc'], rays.directions.sum(-1), rtol=1e-5, atol=1e-6)
  assert out['rgb'].shape == (5, 7, 3) and out['acc'].shape == (5, 7)


class _Device:
  """A device's memory report: `memory_stats()` as JAX's GPU devices give it (None: the CPU's)."""

  def __init__(self, limit=None, in_use=0):
    self.stats = None if limit is None else {'bytes_limit': limit, 'bytes_in_use': in_use}

  def memory_stats(self):
    return self.stats


def _tiny_render_fn():
  """(render_fn, params) of a small mip-NeRF, the render function evaluation and render.py use."""
  from internal.config import configs
  from internal.core import models
  config = configs.load_config([], ['Config.render_chunk_size = None'])
  model = models.MipNerfModel(num_samples=8, mlp=models.MLP(net_depth=2, net_width=16,
                                                            net_width_condition=8))
  rays = _rays(2, 4)
  bands = (np.ones(model.point_band_ids().shape, np.float32),
           np.ones(model.view_band_ids().shape, np.float32))
  some = jax.tree_util.tree_map(lambda x: x.reshape(-1, x.shape[-1]), rays)
  params = model.init(jax.random.key(0), jax.random.key(0), some, False, False, *bands)['params']
  return config, render_utils.make_render_fn(model, config), params


def test_fitting_chunk_is_the_largest_power_of_two_in_the_memory_share():
  per_ray = 1000.0
  fits = lambda rays: rays * per_ray / render_utils.MEMORY_SHARE  # free bytes that just fit
  assert render_utils.fitting_chunk(per_ray, fits(8192), 1) == 8192
  assert render_utils.fitting_chunk(per_ray, fits(8192) - 1, 1) == 4096
  assert render_utils.fitting_chunk(per_ray, fits(8192), 4) == 4 * 8192  # per device, times 4
  assert render_utils.fitting_chunk(per_ray, 1e18, 1) == render_utils.MAX_CHUNK
  assert render_utils.fitting_chunk(per_ray, 0, 2) == 2 * render_utils.PROBE_CHUNK  # the floor


def test_chunk_size_is_the_setting_or_the_default_where_no_limit_is_reported():
  """A set Config.render_chunk_size wins, and a device without a memory limit (the CPU) gets
  DEFAULT_CHUNK: in both cases nothing is compiled (render_fn None would fail)."""
  from internal.config import configs
  set_config = configs.load_config([], ['Config.render_chunk_size = 512'])
  assert render_utils.chunk_size(set_config, None, None, 0, None, [_Device(1 << 40)]) == 512
  auto = configs.load_config([], [])
  assert auto.render_chunk_size is None  # the default: sized by the device
  assert render_utils.chunk_size(auto, None, None, 0, None) == render_utils.DEFAULT_CHUNK
  assert render_utils.chunk_size(auto, None, None, 0, None,
                                 [_Device(1 << 40), _Device()]) == render_utils.DEFAULT_CHUNK


def test_chunk_size_follows_the_measured_memory_of_the_render():
  """The bytes per ray come from XLA's compiled memory of a real render function: they scale with
  the chunk (so one probe compile predicts larger chunks), and a device with room for 8192 such
  rays in its share of free memory gets 8192; the least free device decides."""
  config, render_fn, params = _tiny_render_fn()
  rays = _rays(64, 64)
  small = render_utils.bytes_per_ray(render_fn, params, 0, rays, 1024, 1)
  large = render_utils.bytes_per_ray(render_fn, params, 0, rays, 4096, 1)
  assert small > 8 * 4  # at least the sample outputs of a ray
  assert abs(large / small - 1) < 0.1, (small, large)
  room = 8192 * small / render_utils.MEMORY_SHARE + 1
  in_use = 1 << 30
  device = _Device(room + in_use, in_use)
  assert render_utils.chunk_size(config, render_fn, params, 0, rays, [device]) == 8192
  assert render_utils.chunk_size(config, render_fn, params, 0, rays,
                                 [_Device(room / 2)]) == 4096
