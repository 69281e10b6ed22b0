"""Deterministic rendering of whole images in fixed-size chunks (memory bounded by the chunk), and
the chunk size that fits a device's memory."""
import jax
import jax.numpy as jnp
import numpy as np
import tqdm

from internal.core import freq_reg
from internal.core import models
from internal.core import parallel
from internal.core import rendering
from internal.data import views as views_lib
from internal.run import train_settings

# Per-ray outputs kept when rendering images; per-sample arrays are dropped inside the jit.
IMAGE_KEYS = ('rgb', 'acc', 'distance', 'distance_median', 'normals')

# Config.render_chunk_size = None: the chunk is sized by the device's memory.
DEFAULT_CHUNK = 4096  # rays per chunk on devices that report no memory limit (the CPU)
PROBE_CHUNK = 1024  # rays per device of the compile that measures a chunk's memory
MAX_CHUNK = 65536  # rays per device at most: more buys no speed once the device is busy
MEMORY_SHARE = 0.5  # of a device's free memory a chunk may take (the rest: XLA's own buffers,
#   fragmentation, and a train state when rendering during training)


def make_render_fn(model, config, compute_normals=False, mesh=None, near_fraction=None):
  """A jitted `(params, step, rays) -> dict` rendering the last level deterministically.

  The frequency masks are those of training step `step` (the checkpoint's), passed as an array
  so a new step does not recompile. With a device `mesh` each chunk of rays is split over its
  data axis (the chunk size must divide by the device count). With `near_fraction` f (models
  whose levels output t_vals) the outputs add 'near_weight': the last level's weight in the
  first fraction f of the coarse level's [near, far] (see rendering.near_weight).
  """
  mask_schedule = train_settings.mask_schedule(config)
  band_ids = models.point_and_view_band_ids(model)

  def render(params, step, rays):
    point_mask, view_mask = freq_reg.frequency_masks(step, *band_ids, mask_schedule)
    outputs = model.apply({'params': params}, jax.random.key(0), rays, randomized=False,
                          white_background=config.white_background, point_mask=point_mask,
                          view_mask=view_mask, compute_normals=compute_normals)
    kept = {k: v for k, v in outputs[-1].items() if k in IMAGE_KEYS}
    if near_fraction is not None and 't_vals' in outputs[0]:
      coarse_t = outputs[0]['t_vals']
      kept['near_weight'] = rendering.near_weight(outputs[-1]['weights'], outputs[-1]['t_vals'],
                                                  coarse_t[..., 0], coarse_t[..., -1],
                                                  near_fraction)
    return kept
  if mesh is None:
    return jax.jit(render)
  if config.render_chunk_size is not None:
    parallel.check_divisible(config.render_chunk_size, mesh, 'Config.render_chunk_size')
  return parallel.jit_render_fn(render, mesh)


def _pad_to(tree, size):
  """Pads the leading dim of every leaf to `size` by repeating the last row."""
  def pad(x):
    missing = size - x.shape[0]
    return x if missing == 0 else np.concatenate([x, np.repeat(x[-1:], missing, axis=0)])
  return jax.tree_util.tree_map(pad, tree)


def render_image(render_fn, params, step, rays, chunk_size, progress=None):
  """Renders rays with leading dims [H, W] chunk by chunk; returns numpy [H, W, ...] outputs.

  Every chunk has exactly `chunk_size` rays (the last is padded), so the function compiles once.
  The chunks' outputs stay on the device until the image is done and come back in one transfer:
  a copy per chunk would make the host wait for every chunk before dispatching the next.
  `progress(count)` is called as each chunk is dispatched.
  """
  height, width = rays.origins.shape[:2]
  flat = jax.tree_util.tree_map(lambda x: np.asarray(x).reshape((height * width,) + x.shape[2:]),
                                rays)
  num_rays = height * width
  step = jnp.asarray(step, jnp.int32)
  pieces = []
  for start in range(0, num_rays, chunk_size):
    chunk = jax.tree_util.tree_map(lambda x: x[start:start + chunk_size], flat)
    pieces.append(render_fn(params, step, _pad_to(chunk, chunk_size)))
    if progress is not None:
      progress(chunk.origins.shape[0])
  pieces = jax.device_get(pieces)
  merged = {k: np.concatenate([p[k] for p in pieces])[:num_rays] for k in pieces[0]}
  return {k: v.reshape((height, width) + v.shape[1:]) for k, v in merged.items()}


def render_views(render_fn, params, step, views, chunk_size, desc='render'):
  """Yields the outputs of `render_image` for every view, with a progress bar in frames (ETA).

  Chunks are at most one frame (rounded up to a multiple of the device count, for a sharded
  `render_fn`), so small previews are not padded to a full chunk.
  """
  pixels = views.h * views.w
  devices = jax.device_count()
  chunk_size = min(chunk_size, -(-pixels // devices) * devices)
  bar_format = '{l_bar}{bar}| {n:.1f}/{total_fmt} frames [{elapsed}<{remaining}, {rate_fmt}]'
  with tqdm.tqdm(total=views.num_images, desc=desc, unit='frame', dynamic_ncols=True,
                 bar_format=bar_format) as bar:
    for i in range(views.num_images):
      yield render_image(render_fn, params, step, views_lib.image_rays(views, i), chunk_size,
                         progress=lambda count: bar.update(count / pixels))


def free_device_bytes(device):
  """Bytes `device` can still allocate (its limit minus what is in use), or None where it reports
  no limit (the CPU)."""
  stats = device.memory_stats()
  if not stats or 'bytes_limit' not in stats:
    return None
  return int(stats['bytes_limit']) - int(stats.get('bytes_in_use', 0))


def bytes_per_ray(render_fn, params, step, rays, rays_per_device, num_devices):
  """Device bytes per ray of one compiled chunk (XLA's temporaries and the outputs, per device),
  measured by compiling `render_fn` for `rays_per_device * num_devices` rays of `rays` (leading
  dims [H, W] or [N])."""
  size = rays_per_device * num_devices
  flat = jax.tree_util.tree_map(lambda x: np.asarray(x).reshape((-1,) + x.shape[-1:])[:size],
                                rays)
  compiled = render_fn.lower(params, jnp.asarray(step, jnp.int32), _pad_to(flat, size)).compile()
  memory = compiled.memory_analysis()
  return (memory.temp_size_in_bytes + memory.output_size_in_bytes) / rays_per_device


def fitting_chunk(per_ray, free_bytes, num_devices):
  """The largest power of two of rays per device, from PROBE_CHUNK to MAX_CHUNK, whose `per_ray`
  bytes fit MEMORY_SHARE of `free_bytes` (the least free device), times `num_devices`."""
  rays_per_device = PROBE_CHUNK
  while rays_per_device < MAX_CHUNK and 2 * rays_per_device * per_ray <= MEMORY_SHARE * free_bytes:
    rays_per_device *= 2
  return rays_per_device * num_devices


def chunk_size(config, render_fn, params, step, rays, devices=None):
  """Rays per chunk for rendering: Config.render_chunk_size when set; else `fitting_chunk` of the
  bytes per ray measured by one compile at PROBE_CHUNK rays per device; DEFAULT_CHUNK where a
  device reports no memory limit (nothing is compiled then).

  Args:
    config: the Config (render_chunk_size: an int, or None for the device's memory).
    render_fn: from `make_render_fn` (its mesh spans `devices`).
    params, step: what the chunks will be rendered with.
    rays: any rays of the scene, leading dims [H, W] or [N].
    devices: the render's devices (default: all).
  """
  if config.render_chunk_size is not None:
    return config.render_chunk_size
  devices = jax.devices() if devices is None else devices
  free = [free_device_bytes(d) for d in devices]
  if any(f is None for f in free):
    return DEFAULT_CHUNK
  per_ray = bytes_per_ray(render_fn, params, step, rays, PROBE_CHUNK, len(devices))
  return fitting_chunk(per_ray, min(free), len(devices))
