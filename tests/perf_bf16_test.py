"""The bfloat16-operand path of the MLP (models.bf16_operands_dot): what its products compute, how
close its outputs and gradients stay to float32, and that float32 is untouched by it."""
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from internal.core import models

pytestmark = pytest.mark.slow

BF16 = jnp.bfloat16


def _round_bf16(a):
  """float64 copy of `a` rounded to bfloat16 (the operand the product sees)."""
  return np.asarray(jnp.asarray(a, jnp.float32).astype(BF16).astype(jnp.float32), np.float64)


def _random(shape, seed):
  return jnp.asarray(np.random.default_rng(seed).normal(size=shape), jnp.float32)


@pytest.mark.parametrize('backend', ['cpu', 'gpu'])
def test_bf16_dot_forward_and_both_gradients_are_the_stated_products(monkeypatch, backend):
  """Forward bf16(x) @ bf16(W), input gradient bf16(g) @ bf16(W)^T, kernel gradient
  bf16(x)^T @ g (float32 g on the CPU, bf16(g) where the backend is a GPU); all accumulated in
  float32 (checked against float64 sums). The 'gpu' trace runs here, on the CPU."""
  monkeypatch.setattr(jax, 'default_backend', lambda: backend)
  x, w, g = _random((5, 7, 33), 0), _random((33, 17), 1), _random((5, 7, 17), 2)
  y, vjp = jax.vjp(models.bf16_operands_dot, x, w)
  dx, dw = vjp(g)
  assert y.dtype == dx.dtype == dw.dtype == jnp.float32
  xr, wr, gr = _round_bf16(x), _round_bf16(w), _round_bf16(g)
  g64 = np.asarray(g, np.float64)
  np.testing.assert_allclose(np.asarray(y), xr @ wr, rtol=1e-5, atol=1e-5)
  np.testing.assert_allclose(np.asarray(dx), gr @ wr.T, rtol=1e-5, atol=1e-5)
  np.testing.assert_allclose(np.asarray(dw), np.einsum('abk,abn->kn', xr, g64 if backend == 'cpu' else gr), rtol=1e-5,
                             atol=1e-4)
  # and bf16 operands are really used: the float32 product differs
  assert not np.allclose(np.asarray(y), np.asarray(x) @ np.asarray(w), rtol=1e-6, atol=1e-6)


def test_bf16_dot_keeps_a_bf16_input_bf16_in_its_gradient():
  x, w = _random((4, 8), 3).astype(BF16), _random((8, 3), 4)
  _, vjp = jax.vjp(models.bf16_operands_dot, x, w)
  dx, dw = vjp(jnp.ones((4, 3), jnp.float32))
  assert dx.dtype == BF16 and dw.dtype == jnp.float32


def _mlp_gradient_products(monkeypatch, backend):
  """(kernel-gradient, other) StableHLO dot_general lines of the bf16 MLP's gradient, traced as
  if `backend` were JAX's default backend (lowering only: nothing runs there)."""
  monkeypatch.setattr(jax, 'default_backend', lambda: backend)
  mlp = models.MLP(net_depth=4, net_width=32, skip_layer=2, net_width_condition=16,
                   matmul_dtype='bfloat16')
  x, v = _random((64, 8, 15), 5), _random((64, 9), 6)
  params = mlp.init(jax.random.key(0), x, v)['params']
  loss = lambda p: sum(jnp.sum(o) for o in mlp.apply({'params': p}, x, v))
  hlo = jax.jit(jax.grad(loss)).lower(params).as_text()  # StableHLO, before XLA's rewrites
  dots = [line for line in hlo.splitlines() if 'stablehlo.dot_general' in line]
  # The MLP runs on rows [N, K]: a kernel gradient contracts the rows of both operands.
  kernel_grads = [d for d in dots if 'contracting_dims = [0] x [0]' in d]
  others = [d for d in dots if d not in kernel_grads]
  input_grads = [d for d in others if 'contracting_dims = [1] x [1]' in d]
  # 8 layers have a kernel gradient; 7 an input gradient (not the first, whose input is data).
  assert len(kernel_grads) == 8 and len(input_grads) == 7, '\n'.join(dots)
  return kernel_grads, others


def _operands(dot_line):
  return dot_line.split(' : ')[-1].split('->')[0]


@pytest.mark.parametrize('backend', ['cpu', 'gpu', 'tpu'])
def test_backward_products_get_bf16_operands_in_the_compiled_mlp(monkeypatch, backend):
  """Every forward and input-gradient product of the bf16 MLP has bf16 operands (the autodiff of a
  bf16-operand dot_general would give them float32 operands); the kernel gradients have bf16
  operands on GPUs and TPUs, float32 on the CPU (bf16 is slower there on XLA:CPU)."""
  kernel_grads, others = _mlp_gradient_products(monkeypatch, backend)
  for d in others:
    assert _operands(d).count('xbf16>') == 2 and d.endswith('xf32>'), d
  kernel_operand = 'xf32>' if backend == 'cpu' else 'xbf16>'
  for d in kernel_grads:
    assert _operands(d).count(kernel_operand) == 2 and d.endswith('xf32>'), d


def _mlp_pair(width=64, depth=8, kernel_init='he_uniform'):
  # He-uniform: the stated error tolerances were measured at its (larger) activations; with the
  # default Glorot-uniform the first layer's gradient error is larger for bf16 and float32-backward
  # bf16 alike (0.12 relative).
  common = dict(net_depth=depth, net_width=width, skip_layer=4, net_width_condition=width // 2,
                kernel_init=kernel_init)
  return models.MLP(**common), models.MLP(matmul_dtype='bfloat16', **common)


def test_bf16_parameters_are_float32_ones_same_names_shapes_and_init():
  mlp32, mlp16 = _mlp_pair()
  x, v = _random((3, 5, 99), 7), _random((3, 27), 8)
  p32 = mlp32.init(jax.random.key(0), x, v)['params']
  p16 = mlp16.init(jax.random.key(0), x, v)['params']
  assert jax.tree_util.tree_structure(p32) == jax.tree_util.tree_structure(p16)
  for a, b in zip(jax.tree_util.tree_leaves(p32), jax.tree_util.tree_leaves(p16)):
    assert a.dtype == b.dtype == jnp.float32 and a.shape == b.shape
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def _forward_only_bf16_dense(features, matmul_dtype, kernel_init):
  """The previous bf16 layer: forward operands cast, the backward products left to autodiff
  (which runs them with float32 operands)."""
  def dot_general(lhs, rhs, dims, precision=None, preferred_element_type=None):
    del preferred_element_type
    return jax.lax.dot_general(lhs.astype(BF16), rhs.astype(BF16), dims, precision=precision,
                               preferred_element_type=jnp.float32)
  return nn.Dense(features, kernel_init=kernel_init, dot_general=dot_general)


def test_bf16_outputs_and_gradients_stay_close_to_float32(monkeypatch):
  """Stated tolerance, for an 8-layer, 64-wide trunk on unit-scale inputs, relative 2-norm
  errors vs float32: raw outputs <= 2e-2 (measured 5.0e-3 rgb, 1.1e-2 density); every
  parameter's gradient <= 3e-2 (measured <= 1.7e-2), except the first trunk layer's kernel
  <= 1e-1 (measured 7.0e-2: its gradient sums many cancelling terms, and the forward pass's bf16
  rounding alone gives the same 7.0e-2). The bf16 backward products add almost nothing: every
  gradient's error is within 1.1x + 1e-3 of that of forward-only bf16 (float32 backward)."""
  mlp32, mlp16 = _mlp_pair()
  x, v = _random((32, 16, 99), 9) * 0.5, _random((32, 27), 10) * 0.5
  params = mlp32.init(jax.random.key(1), x, v)['params']
  target = _random((32, 16, 3), 11)

  def value_and_grads(mlp):
    def loss(p):
      rgb, density = mlp.apply({'params': p}, x, v)
      return jnp.mean((rgb - target)**2) + jnp.mean(jax.nn.softplus(density)), (rgb, density)
    return jax.jit(jax.value_and_grad(loss, has_aux=True))(params)

  (l32, out32), g32 = value_and_grads(mlp32)
  (l16, out16), g16 = value_and_grads(mlp16)
  monkeypatch.setattr(models, '_dense', _forward_only_bf16_dense)
  _, g_fwd_only = value_and_grads(_mlp_pair()[1])
  rel = lambda a, b: float(np.linalg.norm(np.asarray(a, np.float64) - np.asarray(b, np.float64))
                           / max(np.linalg.norm(np.asarray(b, np.float64)), 1e-12))
  for a, b in zip(out16, out32):
    assert a.dtype == jnp.float32
    assert rel(a, b) <= 2e-2, rel(a, b)
  assert abs(float(l16) - float(l32)) <= 2e-2 * abs(float(l32))
  flat32 = dict(jax.tree_util.tree_leaves_with_path(g32))
  flat_fwd_only = dict(jax.tree_util.tree_leaves_with_path(g_fwd_only))
  for path, a in jax.tree_util.tree_leaves_with_path(g16):
    name = jax.tree_util.keystr(path)
    err = rel(a, flat32[path])
    assert err <= (1e-1 if name == "['trunk_layers_0']['kernel']" else 3e-2), (name, err)
    assert err <= 1.1 * rel(flat_fwd_only[path], flat32[path]) + 1e-3, (name, err)
  # and they do differ (bf16 is really used)
  assert not np.array_equal(np.asarray(out16[0]), np.asarray(out32[0]))


def _unmodified_dense(features, matmul_dtype, kernel_init):
  """The float32 layer as it was before the bf16 custom VJP (flax's nn.Dense)."""
  assert matmul_dtype == 'float32'
  return nn.Dense(features, kernel_init=kernel_init)


def test_float32_is_bit_identical_to_the_unmodified_layer(monkeypatch):
  mlp32, _ = _mlp_pair(width=32, depth=4)
  x, v = _random((8, 4, 99), 12), _random((8, 27), 13)

  def grads_and_outputs(mlp):
    params = mlp.init(jax.random.key(2), x, v)['params']
    f = lambda p: sum(jnp.sum(o**2) for o in mlp.apply({'params': p}, x, v))
    return params, jax.jit(jax.value_and_grad(f))(params)

  new = grads_and_outputs(mlp32)
  monkeypatch.setattr(models, '_dense', _unmodified_dense)
  old = grads_and_outputs(models.MLP(net_depth=4, net_width=32, skip_layer=4,
                                     net_width_condition=16, kernel_init='he_uniform'))
  for a, b in zip(jax.tree_util.tree_leaves(new), jax.tree_util.tree_leaves(old)):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize('remat', [False, True])
def test_bf16_model_gradients_under_jit_and_remat(remat):
  """The custom VJP composes with nn.remat (the MipNerfModel option) and gives the same
  gradients with and without it."""
  def grads(use_remat):
    mlp = models.MLP(net_depth=4, net_width=32, skip_layer=2, net_width_condition=16,
                     matmul_dtype='bfloat16')
    mlp = (nn.remat(models.MLP) if use_remat else models.MLP)(
        **{k: getattr(mlp, k) for k in ('net_depth', 'net_width', 'skip_layer',
                                        'net_width_condition', 'matmul_dtype')})
    x, v = _random((8, 4, 15), 14), _random((8, 9), 15)
    params = mlp.init(jax.random.key(3), x, v)['params']
    f = lambda p: sum(jnp.sum(o**2) for o in mlp.apply({'params': p}, x, v))
    return jax.jit(jax.grad(f))(params)

  for a, b in zip(jax.tree_util.tree_leaves(grads(remat)), jax.tree_util.tree_leaves(grads(False))):
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-6)
