"""mip-NeRF (two levels sharing one MLP) with FreeNeRF's masked integrated positional encoding.

The frequency masks enter `__call__` as arrays, so a step-dependent mask never retraces.
"""
import dataclasses
from typing import Callable, Optional

import flax.linen as nn
import gin
import jax
import jax.numpy as jnp
import numpy as np

from internal.core import encoding
from internal.core import ray_sampling
from internal.core import rendering

gin.external_configurable(jax.nn.softplus, module='jax.nn')
gin.external_configurable(jax.nn.relu, module='jax.nn')

MATMUL_DTYPES = {'float32': jnp.float32, 'bfloat16': jnp.bfloat16}
DENSITY_NOISE_SCOPES = ('level', 'sample')
# Backends whose kernel-gradient products take bf16 operands (see _bf16_operands_product).
BF16_KERNEL_GRAD_BACKENDS = ('gpu', 'cuda', 'rocm', 'tpu')


def _bf16_operands_product():
  """x [..., K] @ kernel [K, N] -> float32 [..., N] with bfloat16 operands, float32 accumulation.

  A custom VJP, because autodiff's transpose of a bf16-operand product runs the backward pass's
  products with float32 operands (JAX upcasts), so only the forward third of the work got faster.
  Here the input-gradient product g @ kernel^T gets bf16 operands too, and the backward pass keeps
  x rounded to bf16 (half the memory of float32). The kernel-gradient product x^T @ g takes those
  bf16 values of x with g: as bf16 operands on GPUs and TPUs (their matrix units run bf16 at
  twice the float32/TF32 rate or more), as float32 operands on the CPU, where a bf16 product that
  contracts the long (samples) axis runs slower than float32 (measured 87 vs 54 ms at 65536x256 by
  65536x256 on a 2-core AVX-512 Xeon) while the other two run ~1.5x faster. The platform is
  `jax.default_backend()` when the gradient is traced. Every product accumulates in float32.
  """
  bf16 = jnp.bfloat16

  def product(x, kernel):
    return jax.lax.dot_general(x.astype(bf16), kernel.astype(bf16),
                               (((x.ndim - 1,), (0,)), ((), ())),
                               preferred_element_type=jnp.float32)

  @jax.custom_vjp
  def dot(x, kernel):
    return product(x, kernel)

  def fwd(x, kernel):
    # The zero-size array carries x's dtype to the backward pass (residuals must be arrays).
    return product(x, kernel), (x.astype(bf16), kernel.astype(bf16), jnp.zeros((0,), x.dtype))

  def bwd(res, g):
    x16, kernel16, x_dtype = res
    dx = jax.lax.dot_general(g.astype(bf16), kernel16, (((g.ndim - 1,), (1,)), ((), ())),
                             preferred_element_type=jnp.float32)
    lead = tuple(range(g.ndim - 1))
    operand = bf16 if jax.default_backend() in BF16_KERNEL_GRAD_BACKENDS else jnp.float32
    dkernel = jax.lax.dot_general(x16.astype(operand), g.astype(operand), ((lead, lead), ((), ())),
                                  preferred_element_type=jnp.float32)
    return dx.astype(x_dtype.dtype), dkernel

  dot.defvjp(fwd, bwd)
  return dot


bf16_operands_dot = _bf16_operands_product()


KERNEL_INITS = {'glorot_uniform': jax.nn.initializers.glorot_uniform(),
                'he_uniform': jax.nn.initializers.he_uniform()}


class _Bf16Dense(nn.Module):
  """nn.Dense's parameters (same names, shapes, init, float32) with `bf16_operands_dot`."""
  features: int
  kernel_init: Callable = jax.nn.initializers.glorot_uniform()

  @nn.compact
  def __call__(self, x):
    kernel = self.param('kernel', self.kernel_init, (x.shape[-1], self.features), jnp.float32)
    bias = self.param('bias', nn.initializers.zeros_init(), (self.features,), jnp.float32)
    return bf16_operands_dot(x, kernel) + bias


def _dense(features, matmul_dtype, kernel_init):
  """A Dense layer (zero biases) whose matmul operands are `matmul_dtype` (float32 accumulation).

  'float32' is flax's nn.Dense, unchanged; 'bfloat16' is `_Bf16Dense` (same parameters).
  """
  if matmul_dtype == 'float32':
    return nn.Dense(features, kernel_init=kernel_init)
  return _Bf16Dense(features, kernel_init)


@gin.configurable
class MLP(nn.Module):
  """The NeRF MLP: a trunk with one skip connection, a density head, and a view-dependent branch."""
  net_depth: int = 8  # Layers of the trunk.
  net_width: int = 256  # Width of the trunk.
  net_depth_condition: int = 1  # Layers of the view branch.
  net_width_condition: int = 128  # Width of the view branch.
  skip_layer: int = 4  # The input is concatenated after every skip_layer-th trunk layer.
  num_rgb_channels: int = 3  # Outputs of the colour head, one per image channel: the loaders,
  #   losses and metrics are RGB, so 3.
  activation: Callable = jax.nn.relu  # Nonlinearity after each layer of the trunk and of the
  #   view branch (the density and colour heads stay linear): @jax.nn.relu or @jax.nn.softplus,
  #   the two functions internal/core/models.py registers with gin.
  matmul_dtype: str = 'float32'  # 'float32' or 'bfloat16' operands (float32 accumulation).
  kernel_init: str = 'glorot_uniform'  # Dense kernels: 'glorot_uniform' (the release) or
  #   'he_uniform' (twice the variance at equal fan-in and fan-out); biases start at zero.

  def setup(self):
    if self.matmul_dtype not in MATMUL_DTYPES:
      raise ValueError(f'MLP.matmul_dtype must be one of {list(MATMUL_DTYPES)}, '
                       f'got {self.matmul_dtype!r}.')
    if self.kernel_init not in KERNEL_INITS:
      raise ValueError(f'MLP.kernel_init must be one of {list(KERNEL_INITS)}, '
                       f'got {self.kernel_init!r}.')
    dense = lambda features: _dense(features, self.matmul_dtype, KERNEL_INITS[self.kernel_init])
    self.trunk_layers = [dense(self.net_width) for _ in range(self.net_depth)]
    self.density_layer = dense(1)
    self.bottleneck_layer = dense(self.net_width)
    self.view_layers = [dense(self.net_width_condition) for _ in range(self.net_depth_condition)]
    self.rgb_layer = dense(self.num_rgb_channels)

  def _trunk_rows(self, x):
    """[N, D_point] encoded points -> features [N, W], raw density [N]."""
    inputs = x
    for i, layer in enumerate(self.trunk_layers):
      x = self.activation(layer(x))
      if i % self.skip_layer == 0 and i > 0:
        x = jnp.concatenate([x, inputs], axis=-1)
    return x, self.density_layer(x)[..., 0]

  def trunk(self, x):
    """[..., D_point] encoded points -> features [..., W], raw density [...]."""
    lead = x.shape[:-1]
    features, raw_density = self._trunk_rows(x.reshape(-1, x.shape[-1]))
    return features.reshape(lead + features.shape[-1:]), raw_density.reshape(lead)

  def __call__(self, x, view_enc):
    """Raw outputs for samples.

    The layers run on rows [N, D] (N = all samples): on XLA:CPU, products of [..., S, D] operands
    get a transpose per layer in the backward pass, 30 % of a step at 512 rays x 48 samples
    (benchmarks/results/release_step.md).

    Args:
      x: [..., S, D_point] masked encoded samples.
      view_enc: [..., D_view] masked encoded view directions (one per ray), or None.

    Returns:
      raw_rgb [..., S, C], raw_density [..., S].
    """
    lead = x.shape[:-1]
    features, raw_density = self._trunk_rows(x.reshape(-1, x.shape[-1]))
    if view_enc is not None:
      h = self.bottleneck_layer(features)
      view = jnp.broadcast_to(view_enc[..., None, :], lead + view_enc.shape[-1:])
      h = jnp.concatenate([h, view.reshape(-1, view.shape[-1])], axis=-1)
      for layer in self.view_layers:
        h = self.activation(layer(h))
    else:
      h = features
    raw_rgb = self.rgb_layer(h)
    return raw_rgb.reshape(lead + raw_rgb.shape[-1:]), raw_density.reshape(lead)


class EncodingBandsMixin:
  """Band layout of a model's point and view encodings, read by the frequency masks. Needs the
  fields min_deg_point, max_deg_point, deg_view, append_identity and encoding_layout."""

  def point_band_ids(self):
    """Band of every dimension of the point encoding (for the frequency mask); [D_point]."""
    return encoding.band_ids(3, self.min_deg_point, self.max_deg_point, self.append_identity,
                             self.encoding_layout)

  def view_band_ids(self):
    """Band of every dimension of the view encoding; [D_view]."""
    return encoding.band_ids(3, 0, self.deg_view, self.append_identity, self.encoding_layout)


@gin.configurable
class MipNerfModel(EncodingBandsMixin, nn.Module):
  """mip-NeRF: coarse-to-fine levels that share one MLP, cone-traced Gaussians, IPE."""
  num_levels: int = 2  # Sampling levels (coarse, fine).
  num_samples: int = 128  # Intervals per level.
  ray_shape: str = 'cone'  # 'cone' (frustums) or 'cylinder' (NDC / LLFF).
  lindisp: bool = False  # Space the first level linearly in disparity.
  single_jitter: bool = False  # One stratified jitter per ray instead of per interval.
  resample_padding: float = 0.01  # Added to the blurred weight histogram before resampling.
  stop_level_grad: bool = True  # No gradient between levels through the resampled positions.
  use_viewdirs: bool = True  # Condition colour on view directions.
  min_deg_point: int = 0  # Lowest band of the point IPE.
  max_deg_point: int = 16  # One past the highest band of the point IPE (L = 16).
  deg_view: int = 4  # Bands of the view-direction encoding.
  append_identity: bool = True  # Concatenate the raw input in front of each encoding.
  encoding_layout: str = 'sin_then_cos'  # See encoding.LAYOUTS.
  density_activation: Callable = jax.nn.softplus  # Maps raw density (plus noise while training,
  #   plus density_bias) to density >= 0: @jax.nn.softplus (mip-NeRF) or @jax.nn.relu (NeRF).
  density_bias: float = -1.0  # Added to raw density before the activation.
  density_noise: float = 1.0  # Std of Gaussian noise on raw density while training.
  density_noise_scope: str = 'level'  # 'level': one draw per level and step, shared by every
  #   sample of every ray (what the release computes: its noise is drawn inside a vmap over
  #   samples with one key); 'sample': an independent draw per sample (what mip-NeRF means).
  rgb_padding: float = 0.001  # Sigmoid colour is stretched to [-pad, 1 + pad].
  remat: bool = False  # Recompute the MLP's activations in the backward pass (less memory).
  mlp: Optional[MLP] = None  # None builds a gin-configured MLP().

  def setup(self):
    # The MLP is always rebuilt here from resolved fields, so its parameters are named 'net'
    # whether it came from gin or from the `mlp` argument, and remat (a lifted transform, which
    # would drop gin bindings) sees explicit values.
    template = self.mlp if self.mlp is not None else MLP()
    fields = {f.name: getattr(template, f.name) for f in dataclasses.fields(MLP)
              if f.init and f.name not in ('parent', 'name')}
    self.net = (nn.remat(MLP) if self.remat else MLP)(**fields)

  def _noise(self, key, shape):
    """Standard normal density noise of `shape`, per `density_noise_scope`."""
    if self.density_noise_scope == 'sample':
      return jax.random.normal(key, shape)
    if self.density_noise_scope == 'level':
      return jnp.broadcast_to(jax.random.normal(key, ()), shape)
    raise ValueError(f'MipNerfModel.density_noise_scope must be one of {DENSITY_NOISE_SCOPES}, '
                     f'got {self.density_noise_scope!r}.')

  def _encode_points(self, means, covs, point_mask):
    enc = encoding.integrated_pos_enc(means, covs, self.min_deg_point, self.max_deg_point,
                                      self.append_identity, self.encoding_layout)
    return enc * point_mask

  def _normals(self, means, covs, point_mask):
    """Unit normals -grad(density)/|grad| at the sample means; [..., S, 3] (one backward pass)."""
    def density_of_means(net, m):
      return net.trunk(self._encode_points(m, covs, point_mask))[1]
    raw_density, vjp_fn = nn.vjp(density_of_means, self.net, means)
    grad_means = vjp_fn(jnp.ones_like(raw_density))[1]
    norm = jnp.sqrt(jnp.maximum(jnp.sum(grad_means**2, axis=-1, keepdims=True), 1e-20))
    return -grad_means / norm

  def __call__(self, rng, rays, randomized, white_background, point_mask, view_mask,
               compute_normals=False):
    """Renders rays level by level.

    Args:
      rng: PRNG key (used only when randomized).
      rays: a `Rays` bundle with batch dims [...].
      randomized: stratified sampling and density noise (training).
      white_background: composite over white.
      point_mask: [D_point] frequency mask for the point encoding.
      view_mask: [D_view] frequency mask for the view encoding.
      compute_normals: also render normals from the density gradient.

    Returns:
      A list with one dict per level: the outputs of `rendering.volumetric_rendering`, plus
      t_vals [..., S + 1], density [..., S] and sample_rgb [..., S, 3].
    """
    view_enc = None
    if self.use_viewdirs:
      view_enc = encoding.pos_enc(rays.viewdirs, 0, self.deg_view, self.append_identity,
                                  self.encoding_layout) * view_mask
    outputs = []
    for level in range(self.num_levels):
      rng, sample_key, noise_key = jax.random.split(rng, 3)
      if level == 0:
        t_vals = ray_sampling.stratified_t_vals(sample_key, rays.near, rays.far, self.num_samples,
                                                randomized, self.lindisp, self.single_jitter)
      else:
        t_vals = ray_sampling.resample_t_vals(sample_key, t_vals, outputs[-1]['weights'],
                                              randomized, self.resample_padding,
                                              self.stop_level_grad, self.single_jitter)
      means, covs = ray_sampling.cast_rays(t_vals, rays.origins, rays.directions, rays.radii,
                                           self.ray_shape)
      raw_rgb, raw_density = self.net(self._encode_points(means, covs, point_mask), view_enc)
      if randomized and self.density_noise > 0:
        raw_density = raw_density + self.density_noise * self._noise(noise_key, raw_density.shape)
      density = self.density_activation(raw_density + self.density_bias)
      rgb = jax.nn.sigmoid(raw_rgb) * (1 + 2 * self.rgb_padding) - self.rgb_padding
      normals = self._normals(means, covs, point_mask) if compute_normals else None
      out = rendering.volumetric_rendering(rgb, density, t_vals, rays.directions,
                                           white_background, normals)
      out.update(t_vals=t_vals, density=density, sample_rgb=rgb)
      outputs.append(out)
    return outputs


def point_and_view_band_ids(model):
  """(point band ids [D_point], view band ids [D_view]) of a model, numpy int arrays."""
  return np.asarray(model.point_band_ids()), np.asarray(model.view_band_ids())
