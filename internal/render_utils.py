"""Deterministic rendering of whole images in fixed-size chunks (memory bounded by the chunk)."""

import jax
import jax.numpy as jnp
import numpy as np

from internal import train_utils

# Per-ray outputs kept when rendering images; per-sample arrays are dropped inside the jit.
IMAGE_KEYS = ('rgb', 'acc', 'distance', 'distance_median', 'normals')


def make_render_fn(model, config, compute_normals=False):
  """A jitted `(params, step, rays) -> dict` rendering the last level deterministically.

  The frequency masks are those of training step `step` (the checkpoint's), passed as an array
  so a new step does not recompile.
  """
  @jax.jit
  def render(params, step, rays):
    point_mask, view_mask = train_utils.frequency_masks(config, model, step)
    outputs = model.apply({'params': params}, jax.random.key(0), rays, randomized=False,
                          white_background=config.white_background, point_mask=point_mask,
                          view_mask=view_mask, compute_normals=compute_normals)
    return {k: v for k, v in outputs[-1].items() if k in IMAGE_KEYS}
  return render


def _pad_to(tree, size):
  """Pads the leading dim of every leaf to `size` by repeating the last row."""
  def pad(x):
    missing = size - x.shape[0]
    return x if missing == 0 else np.concatenate([x, np.repeat(x[-1:], missing, axis=0)])
  return jax.tree_util.tree_map(pad, tree)


def render_image(render_fn, params, step, rays, chunk_size, progress=None):
  """Renders rays with leading dims [H, W] chunk by chunk; returns numpy [H, W, ...] outputs.

  Every chunk has exactly `chunk_size` rays (the last is padded), so the function compiles once.
  """
  height, width = rays.origins.shape[:2]
  flat = jax.tree_util.tree_map(lambda x: np.asarray(x).reshape((height * width,) + x.shape[2:]),
                                rays)
  num_rays = height * width
  step = jnp.asarray(step, jnp.int32)
  pieces = []
  for start in range(0, num_rays, chunk_size):
    chunk = jax.tree_util.tree_map(lambda x: x[start:start + chunk_size], flat)
    count = chunk.origins.shape[0]
    out = jax.device_get(render_fn(params, step, _pad_to(chunk, chunk_size)))
    pieces.append({k: v[:count] for k, v in out.items()})
    if progress is not None:
      progress(count)
  merged = {k: np.concatenate([p[k] for p in pieces]) for k in pieces[0]}
  return {k: v.reshape((height, width) + v.shape[1:]) for k, v in merged.items()}
