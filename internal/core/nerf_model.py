"""Plain NeRF (the model of the Blender experiments, DietNeRF / NeRF PyTorch codebase settings).

Differences from mip-NeRF (internal/core/models.py):
  - points, not frustums: samples are positions z along the ray, encoded with NeRF's positional
    encoding [x, sin(2^k x), cos(2^k x)] for k < max_deg_point (10: frequencies 2^0..2^9), laid
    out band by band ('by_band', as the released PyTorch code) so FreeNeRF's mask reaches it
    through the same band ids;
  - two SEPARATE MLPs (coarse and fine; parameter subtrees 'coarse_net' and 'fine_net');
  - hierarchical sampling: 64 stratified coarse samples; the fine level draws 128 samples from the
    coarse weights (inverse CDF over the bins between coarse mid-points, weights + 1e-5, no
    gradient through the positions) and evaluates the sorted union of the coarse and the fine
    samples (192);
  - NeRF's quadrature: sample i at z_i has the interval z_{i+1} - z_i (times |d|), the last one
    `last_delta` (NeRF: 1e10, so the last sample absorbs what is left of the ray);
  - density = ReLU(raw + density_bias) (NeRF's activation; `density_noise` is NeRF's
    raw_noise_std, 0 in its Blender configs), colour = sigmoid (no padding).

The call interface and the per-level outputs are those of `MipNerfModel`, so training,
rendering and evaluation use either model unchanged.
"""
from typing import Callable, Optional

import flax.linen as nn
import gin
import jax
import jax.numpy as jnp

from internal.core import encoding
from internal.core.models import EncodingBandsMixin
from internal.core.models import MLP
from internal.core import ray_sampling
from internal.core import rendering


def _composite(rgb, density, z_vals, directions, far, white_background, last_delta):
  """NeRF's compositing of point samples.

  Args:
    rgb: [..., S, 3]; density: [..., S]; z_vals: [..., S] sorted sample positions.
    directions: [..., 3]; far: [..., 1] the ray's far bound.
    last_delta: interval of the last sample (None: up to `far`).

  Returns:
    the dict of `rendering.composite` (rgb, acc, distance = expected depth sum(w z) /
    acc clipped to [z_0, far] (near for zero weight), distance_median, weights) plus
    t_vals [..., S + 1] = (z, far): the intervals the weights belong to (last one cut at far).
  """
  last = z_vals[..., -1:] + last_delta if last_delta is not None else jnp.maximum(
      far, z_vals[..., -1:])
  edges = jnp.concatenate([z_vals, last], axis=-1)
  weights = rendering.compute_alpha_weights(density, edges, directions)[0]
  out = rendering.composite(weights, rgb, z_vals, z_vals[..., 0], far[..., 0], white_background)
  out['t_vals'] = jnp.concatenate([z_vals, jnp.maximum(far, z_vals[..., -1:])], axis=-1)
  return out


@gin.configurable
class NerfModel(EncodingBandsMixin, nn.Module):
  """NeRF: separate coarse and fine MLPs over positionally encoded points."""
  num_coarse_samples: int = 64  # Stratified samples of the coarse level.
  num_fine_samples: int = 128  # Importance samples added for the fine level.
  lindisp: bool = False  # Space the coarse samples linearly in disparity.
  use_viewdirs: bool = True  # Condition colour on view directions.
  min_deg_point: int = 0  # Lowest band of the point encoding.
  max_deg_point: int = 10  # One past the highest band (10: frequencies 2^0 .. 2^9).
  deg_view: int = 4  # Bands of the view-direction encoding.
  append_identity: bool = True  # Concatenate the raw input in front of each encoding.
  encoding_layout: str = 'by_band'  # See encoding.LAYOUTS ('by_band' as NeRF's PyTorch code).
  density_activation: Callable = jax.nn.relu  # Maps raw density (plus noise while training,
  #   plus density_bias) to density >= 0: @jax.nn.relu (NeRF) or @jax.nn.softplus (mip-NeRF).
  density_bias: float = 0.0  # Added to raw density before the activation.
  density_noise: float = 0.0  # Std of noise on raw density while training (raw_noise_std).
  last_delta: Optional[float] = 1e10  # Interval of the last sample (None: up to far).
  pdf_padding: float = 1e-5  # Added to the coarse weights before importance sampling.
  coarse_mlp: Optional[MLP] = None  # None builds a gin-configured MLP().
  fine_mlp: Optional[MLP] = None  # None builds a gin-configured MLP() (separate parameters).

  def setup(self):
    # Copies of given MLPs, so the parameter subtrees are 'coarse_net' and 'fine_net' either way.
    make = lambda mlp: MLP() if mlp is None else mlp.clone(parent=None)
    self.coarse_net = make(self.coarse_mlp)
    self.fine_net = make(self.fine_mlp)

  def _encode_points(self, points, point_mask):
    enc = encoding.pos_enc(points, self.min_deg_point, self.max_deg_point, self.append_identity,
                           self.encoding_layout)
    return enc * point_mask

  def _normals(self, net, points, point_mask):
    """Unit normals -grad(density)/|grad| at the samples; [..., S, 3]."""
    def density_of_points(mlp, p):
      return mlp.trunk(self._encode_points(p, point_mask))[1]
    raw_density, vjp_fn = nn.vjp(density_of_points, net, points)
    grad = vjp_fn(jnp.ones_like(raw_density))[1]
    norm = jnp.sqrt(jnp.maximum(jnp.sum(grad**2, axis=-1, keepdims=True), 1e-20))
    return -grad / norm

  def _fine_z_vals(self, rng, z_vals, weights, randomized):
    """The sorted union of the coarse samples and importance samples from their weights."""
    mids = 0.5 * (z_vals[..., 1:] + z_vals[..., :-1])
    new = ray_sampling.sample_pdf(rng, mids, weights[..., 1:-1] + self.pdf_padding,
                                  self.num_fine_samples, randomized)
    new = jax.lax.stop_gradient(new)
    return jnp.sort(jnp.concatenate([z_vals, new], axis=-1), axis=-1)

  def __call__(self, rng, rays, randomized, white_background, point_mask, view_mask,
               compute_normals=False):
    """Renders rays at the coarse and the fine level (as `MipNerfModel.__call__`).

    Returns:
      [coarse, fine] dicts: rgb [..., 3], acc, distance, distance_median [...], weights [..., S],
      t_vals [..., S + 1] (see `_composite`), density [..., S], sample_rgb [..., S, 3], and
      normals [..., 3] when asked; S = num_coarse_samples, then + num_fine_samples.
    """
    view_enc = None
    if self.use_viewdirs:
      view_enc = encoding.pos_enc(rays.viewdirs, 0, self.deg_view, self.append_identity,
                                  self.encoding_layout) * view_mask
    outputs = []
    for level, net in enumerate((self.coarse_net, self.fine_net)):
      rng, sample_key, noise_key = jax.random.split(rng, 3)
      if level == 0:
        z_vals = ray_sampling.stratified_t_vals(sample_key, rays.near, rays.far,
                                                self.num_coarse_samples - 1, randomized,
                                                self.lindisp)
      else:
        z_vals = self._fine_z_vals(sample_key, z_vals, outputs[-1]['weights'], randomized)
      points = rays.origins[..., None, :] + z_vals[..., None] * rays.directions[..., None, :]
      raw_rgb, raw_density = net(self._encode_points(points, point_mask), view_enc)
      if randomized and self.density_noise > 0:
        raw_density = raw_density + self.density_noise * jax.random.normal(
            noise_key, raw_density.shape)
      density = self.density_activation(raw_density + self.density_bias)
      rgb = jax.nn.sigmoid(raw_rgb)
      out = _composite(rgb, density, z_vals, rays.directions, rays.far, white_background,
                       self.last_delta)
      if compute_normals:
        normals = self._normals(net, points, point_mask)
        out['normals'] = jnp.sum(out['weights'][..., None] * normals, axis=-2)
      out.update(density=density, sample_rgb=rgb)
      outputs.append(out)
    return outputs
