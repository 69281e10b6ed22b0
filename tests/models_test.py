"""Tests of internal/core/models.py: a tiny mip-NeRF against a float64 numpy forward pass, masks as
arrays (no retracing), the skip concat, colour padding, normals vs finite differences, bf16."""
import jax
import jax.extend
import jax.numpy as jnp
import numpy as np
import pytest

from internal.core import models
from internal.geometry.rays import Rays
from tests.helpers import float64_reference as ref

NUM_RAYS, NUM_SAMPLES = 8, 16
RGB_PAD = 0.001


def _rays(seed=0, n=NUM_RAYS):
  rng = np.random.default_rng(seed)
  origins = rng.normal(size=(n, 3)) * 0.3
  directions = rng.normal(size=(n, 3)) * rng.uniform(0.7, 1.3, (n, 1))  # non-unit
  viewdirs = directions / np.linalg.norm(directions, axis=-1, keepdims=True)
  ones = np.ones((n, 1))
  f = lambda a: np.asarray(a, np.float32)
  return Rays(origins=f(origins), directions=f(directions), viewdirs=f(viewdirs),
              radii=f(ones * 0.01), near=f(ones * 0.5), far=f(ones * 3.0), lossmult=f(ones))


def _model(max_deg_point=16, activation=jax.nn.relu, matmul_dtype='float32', net_depth=4,
           skip_layer=2, kernel_init='glorot_uniform'):
  mlp = models.MLP(net_depth=net_depth, net_width=32, net_depth_condition=1,
                   net_width_condition=16, skip_layer=skip_layer, activation=activation,
                   matmul_dtype=matmul_dtype, kernel_init=kernel_init)
  return models.MipNerfModel(num_samples=NUM_SAMPLES, max_deg_point=max_deg_point,
                             rgb_padding=RGB_PAD, mlp=mlp)


def _init(model, rays, point_mask, view_mask, seed=0):
  """Jitted init (much faster than eager on CPU)."""
  init = lambda key: model.init(key, jax.random.key(1), rays, False, True, point_mask, view_mask)
  return jax.jit(init)(jax.random.key(seed))['params']


def _masks(model, seed=1):
  """Non-trivial masks (random in [1e-8, 1]), so the test sees that they are applied."""
  p_ids, v_ids = models.point_and_view_band_ids(model)
  rng = np.random.default_rng(seed)
  return (jnp.asarray(rng.uniform(1e-8, 1, len(p_ids)), jnp.float32),
          jnp.asarray(rng.uniform(1e-8, 1, len(v_ids)), jnp.float32))


@pytest.fixture(scope='module')
def tiny():
  """A tiny model, its params and a jitted deterministic apply (shared by the tests)."""
  model = _model()
  rays = _rays()
  point_mask, view_mask = _masks(model)
  params = _init(model, rays, point_mask, view_mask)
  traces = []

  def apply(params, rays, point_mask, view_mask, randomized=False):
    traces.append(1)  # a Python side effect: runs once per trace
    return model.apply({'params': params}, jax.random.key(2), rays, randomized, True,
                       point_mask, view_mask)

  return dict(model=model, rays=rays, params=params, masks=(point_mask, view_mask),
              apply=jax.jit(apply, static_argnums=4), traces=traces)


def _np_mlp(p, x, view_enc, skip_layer, activation):
  """The NeRF MLP in float64 from its description (skip concat [h, input] after layer i where
  i % skip_layer == 0, i > 0; linear bottleneck; view branch; linear heads)."""
  dense = lambda name, h: h @ np.asarray(p[name]['kernel'], np.float64) + np.asarray(
      p[name]['bias'], np.float64)
  inputs, h = x, x
  depth = len([k for k in p if k.startswith('trunk_layers_')])
  for i in range(depth):
    h = activation(dense(f'trunk_layers_{i}', h))
    if i % skip_layer == 0 and i > 0:
      h = np.concatenate([h, inputs], axis=-1)
  raw_density = dense('density_layer', h)[..., 0]
  b = dense('bottleneck_layer', h)
  v = np.broadcast_to(view_enc[..., None, :], b.shape[:-1] + view_enc.shape[-1:])
  g = np.concatenate([b, v], axis=-1)
  g = activation(dense('view_layers_0', g))
  return dense('rgb_layer', g), raw_density


_relu64 = lambda a: np.maximum(a, 0.0)
_softplus64 = lambda a: np.logaddexp(a, 0.0)
_sigmoid64 = lambda a: 1 / (1 + np.exp(-a))


def _np_forward(params, rays, point_mask, view_mask, max_deg_point=16, skip_layer=2,
                activation=_relu64):
  """Deterministic two-level mip-NeRF in float64: returns a list of per-level dicts."""
  p = params[next(iter(params))]
  pm = np.asarray(point_mask, np.float64)
  vm = np.asarray(view_mask, np.float64)
  o, d = (np.asarray(a, np.float64) for a in (rays.origins, rays.directions))
  near, far = np.asarray(rays.near, np.float64), np.asarray(rays.far, np.float64)
  view_enc = ref.ipe(np.asarray(rays.viewdirs), np.zeros(rays.viewdirs.shape), 0, 4) * vm
  u = np.linspace(0, 1, NUM_SAMPLES + 1)
  t_vals = near * (1 - u) + far * u
  outs = []
  for level in range(2):
    if level == 1:
      blurred = ref.blur(outs[-1]['weights'], 0.01)
      t_vals = ref.inverse_cdf(t_vals, blurred,
                               np.broadcast_to(np.linspace(0, 1 - ref.EPS32, NUM_SAMPLES + 1),
                                               t_vals.shape))
    moments = ref.frustum_naive(t_vals[:, :-1], t_vals[:, 1:], np.asarray(rays.radii, np.float64))
    means, covs = ref.lift(d, *moments)
    means = means + o[:, None]
    enc = ref.ipe(means, covs, 0, max_deg_point) * pm
    raw_rgb, raw_density = _np_mlp(p, enc, view_enc, skip_layer, activation)
    density = _softplus64(raw_density - 1.0)
    rgb = _sigmoid64(raw_rgb) * (1 + 2 * RGB_PAD) - RGB_PAD
    out = ref.render(rgb, density, t_vals, d, True)
    out.update(t_vals=t_vals, density=density, sample_rgb=rgb, means=means, covs=covs)
    outs.append(out)
  return outs


@pytest.mark.slow
def test_output_shapes_two_levels(tiny):
  outs = tiny['apply'](tiny['params'], tiny['rays'], *tiny['masks'])
  assert len(outs) == 2
  n, s = NUM_RAYS, NUM_SAMPLES
  shapes = {'rgb': (n, 3), 'acc': (n,), 'distance': (n,), 'distance_median': (n,),
            'weights': (n, s), 't_vals': (n, s + 1), 'density': (n, s), 'sample_rgb': (n, s, 3)}
  for out in outs:
    for key, shape in shapes.items():
      assert out[key].shape == shape, key
      assert out[key].dtype == jnp.float32
      assert np.all(np.isfinite(np.asarray(out[key])))
  # randomized (training) path too
  outs_r = tiny['apply'](tiny['params'], tiny['rays'], *tiny['masks'], True)
  for out in outs_r:
    for key, shape in shapes.items():
      assert out[key].shape == shape
  assert np.all(np.diff(np.asarray(outs_r[1]['t_vals']), axis=-1) >= 0)


def test_forward_pass_matches_float64_numpy(tiny):
  outs = tiny['apply'](tiny['params'], tiny['rays'], *tiny['masks'])
  expected = _np_forward(tiny['params'], tiny['rays'], *tiny['masks'])
  for level in range(2):
    # (measured: <= 7e-7 for every key)
    for key, atol in (('t_vals', 1e-5), ('density', 1e-5), ('sample_rgb', 2e-6),
                      ('weights', 2e-6), ('rgb', 2e-6), ('acc', 2e-6), ('distance', 1e-5)):
      got = np.asarray(outs[level][key], np.float64)
      np.testing.assert_allclose(got, expected[level][key], rtol=1e-5, atol=atol,
                                 err_msg=f'level {level} {key}')


def test_masks_are_arrays_changing_them_does_not_retrace(tiny):
  apply, params, rays = tiny['apply'], tiny['params'], tiny['rays']
  point_mask, view_mask = tiny['masks']
  apply(params, rays, point_mask, view_mask)
  before = len(tiny['traces'])
  a = apply(params, rays, point_mask * 0.5, view_mask)
  b = apply(params, rays, jnp.ones_like(point_mask), jnp.ones_like(view_mask))
  c = apply(params, rays, point_mask, view_mask * 0.0 + 1e-8)
  assert len(tiny['traces']) == before  # three new mask values, no new trace
  # and the masks are really applied
  assert not np.allclose(np.asarray(a[1]['rgb']), np.asarray(b[1]['rgb']))
  assert not np.allclose(np.asarray(c[0]['sample_rgb']), np.asarray(b[0]['sample_rgb']))
  # the view mask does not touch density, the point mask does
  np.testing.assert_array_equal(np.asarray(c[0]['density']),
                                np.asarray(apply(params, rays, point_mask, view_mask)[0]['density']))


@pytest.mark.slow
def test_skip_concat_shapes():
  for depth, skip, widened in ((4, 2, [3]), (8, 4, [5]), (2, 4, []), (6, 1, [2, 3, 4, 5])):
    model = _model(net_depth=depth, skip_layer=skip)
    rays = _rays(n=2)
    pm, vm = _masks(model)
    params = jax.eval_shape(lambda: model.init(jax.random.key(0), jax.random.key(1), rays, False,
                                               True, pm, vm))['params']
    p = params[next(iter(params))]
    assert p['trunk_layers_0']['kernel'].shape == (99, 32)
    for i in range(1, depth):
      expected_in = 32 + 99 if i in widened else 32
      assert p[f'trunk_layers_{i}']['kernel'].shape == (expected_in, 32), (depth, skip, i)
    last_widened = (depth - 1) % skip == 0 and depth > 1
    assert p['density_layer']['kernel'].shape[0] == (32 + 99 if last_widened else 32)


@pytest.mark.slow
def test_trunk_matches_numpy_with_skip():
  """The trunk alone on random inputs: the concatenation order [h, inputs] matters."""
  model = _model(net_depth=4, skip_layer=2)
  rays = _rays(n=2)
  pm, vm = _masks(model)
  params = _init(model, rays, pm, vm, seed=3)
  p = params[next(iter(params))]
  x = np.random.default_rng(4).normal(size=(5, 7, 99)).astype(np.float32)
  trunk = jax.jit(lambda p, x: model.apply({'params': p}, x, method=lambda m, x: m.net.trunk(x)))
  _, raw_density = trunk(params, jnp.asarray(x))
  view = np.zeros((5, 27))
  _, expected = _np_mlp(p, x.astype(np.float64), view, 2, _relu64)
  np.testing.assert_allclose(np.asarray(raw_density), expected, rtol=1e-4, atol=1e-5)
  # reading the same kernel as if the concat were [inputs, h] must break the match
  p_swapped = dict(p)
  k = np.asarray(p['trunk_layers_3']['kernel'])  # [32 + 99, 32]
  p_swapped['trunk_layers_3'] = {'kernel': np.concatenate([k[99:], k[:99]]),
                                 'bias': p['trunk_layers_3']['bias']}
  _, wrong = _np_mlp(p_swapped, x.astype(np.float64), view, 2, _relu64)
  assert not np.allclose(np.asarray(raw_density), wrong, atol=1e-3)


def test_rgb_within_padded_range(tiny):
  params = jax.tree_util.tree_map(lambda a: a, tiny['params'])
  key = next(iter(params))
  big = dict(params[key])
  big['rgb_layer'] = {'kernel': params[key]['rgb_layer']['kernel'] * 1e3,
                      'bias': params[key]['rgb_layer']['bias']}
  params = {key: big}
  outs = tiny['apply'](params, tiny['rays'], *tiny['masks'])
  for out in outs:
    rgb = np.asarray(out['sample_rgb'])
    assert rgb.min() >= -RGB_PAD - 1e-7 and rgb.max() <= 1 + RGB_PAD + 1e-7
    assert rgb.min() < -RGB_PAD / 2 and rgb.max() > 1 + RGB_PAD / 2  # saturated into the pad
  normal = tiny['apply'](tiny['params'], tiny['rays'], *tiny['masks'])
  rgb = np.asarray(normal[1]['sample_rgb'])
  assert rgb.min() > -RGB_PAD and rgb.max() < 1 + RGB_PAD


@pytest.mark.slow
def test_normals_match_finite_differences_of_density(tiny):
  # He-uniform kernels: Glorot's smaller weights leave some samples with a density gradient so
  # small that float32 rounding turns its direction by ~1e-3 (measured 6e-4), which says nothing
  # about the code.
  model = _model(kernel_init='he_uniform')
  rays = tiny['rays']
  params = _init(model, rays, *tiny['masks'])
  _, vm = tiny['masks']
  # Keep bands < 8: a float32 gradient through sin(2^k x) carries ~2^k x 1e-7 of rounding, so
  # through bands up to 2^15 the normal's direction is only good to ~1e-2 whatever the code does
  # (measured: 3e-2 for one random init). The masked-off bands still exercise the mask path.
  pm = np.where(np.asarray(model.point_band_ids()) < 8, 1.0, 0.0).astype(np.float32)
  max_deg = 16
  outs = jax.jit(lambda p: model.apply({'params': p}, jax.random.key(2), rays, False, True, pm, vm,
                                       compute_normals=True))(params)
  expected = _np_forward(params, rays, pm, vm)
  p = params[next(iter(params))]
  pm64 = np.asarray(pm, np.float64)
  zero_view = np.zeros((NUM_RAYS, 27))
  for level in range(2):
    means, covs = expected[level]['means'], expected[level]['covs']
    density_of = lambda m: _np_mlp(p, ref.ipe(m, covs, 0, max_deg) * pm64, zero_view, 2,
                                   _relu64)[1]
    h = 1e-6
    grad = np.zeros(means.shape)
    for c in range(3):
      step = np.zeros(3)
      step[c] = h
      grad[..., c] = (density_of(means + step) - density_of(means - step)) / (2 * h)
    per_sample = -grad / np.linalg.norm(grad, axis=-1, keepdims=True)
    weights = np.asarray(outs[level]['weights'], np.float64)
    # Rendered on white: 1 - opacity is added to the normals too, as the release does.
    composite = np.sum(weights[..., None] * per_sample, axis=-2) + (1 - weights.sum(-1))[:, None]
    got = np.asarray(outs[level]['normals'], np.float64)
    assert got.shape == (NUM_RAYS, 3)
    np.testing.assert_allclose(got, composite, atol=2e-5)  # measured 1e-6


@pytest.mark.slow
def test_bfloat16_matmuls_run_and_are_close_to_float32(tiny):
  model16 = _model(matmul_dtype='bfloat16')
  outs16 = jax.jit(lambda p: model16.apply({'params': p}, jax.random.key(2), tiny['rays'], False,
                                           True, *tiny['masks']))(tiny['params'])
  outs32 = tiny['apply'](tiny['params'], tiny['rays'], *tiny['masks'])
  for level in range(2):
    for key in ('rgb', 'acc', 'sample_rgb', 'distance'):
      a = np.asarray(outs16[level][key])
      b = np.asarray(outs32[level][key])
      assert a.dtype == np.float32 and np.all(np.isfinite(a))
      # bf16 operands keep 8 significant bits (relative 3.9e-3 per operand); measured <= 1.6e-3.
      np.testing.assert_allclose(a, b, atol=5e-3, err_msg=key)
  # bf16 operands really are used (results differ from float32)
  assert not np.array_equal(np.asarray(outs16[1]['rgb']), np.asarray(outs32[1]['rgb']))


def test_bad_matmul_dtype_is_rejected(tiny):
  model = _model(matmul_dtype='float16')
  with pytest.raises(ValueError, match='matmul_dtype'):
    jax.eval_shape(lambda: model.init(jax.random.key(0), jax.random.key(1), tiny['rays'], False,
                                      True, *tiny['masks']))


def test_band_ids_of_the_model():
  p_ids, v_ids = models.point_and_view_band_ids(_model())
  np.testing.assert_array_equal(p_ids, ref.layout_band_ids(3, 16, True, 'sin_then_cos'))
  np.testing.assert_array_equal(v_ids, ref.layout_band_ids(3, 4, True, 'sin_then_cos'))


@pytest.mark.slow
def test_remat_gives_the_same_outputs_and_gradients():
  """Rematerialization changes memory and time, never the math or the parameter tree."""
  import jax
  import numpy as np
  from internal.core import models as models_lib
  from internal.geometry.rays import Rays
  mlp = models_lib.MLP(net_depth=3, net_width=16, skip_layer=2, net_width_condition=8)
  plain = models_lib.MipNerfModel(num_samples=8, mlp=mlp)
  remat = models_lib.MipNerfModel(num_samples=8, mlp=mlp, remat=True)
  rng = np.random.default_rng(0)
  d = rng.normal(size=(16, 3)).astype(np.float32)
  ones = np.ones((16, 1), np.float32)
  rays = Rays(origins=-3 * d, directions=d, viewdirs=d / np.linalg.norm(d, axis=-1, keepdims=True),
              radii=ones * 0.01, near=ones, far=ones * 5, lossmult=ones)
  masks = (np.ones(plain.point_band_ids().shape, np.float32),
           np.ones(plain.view_band_ids().shape, np.float32))
  key = jax.random.key(0)
  params = plain.init(key, key, rays, False, True, *masks)
  assert jax.tree_util.tree_structure(params) == jax.tree_util.tree_structure(
      remat.init(key, key, rays, False, True, *masks))

  def loss(model, p):
    return sum(o['rgb'].sum() + o['distance'].sum() for o in model.apply(p, key, rays, True, True,
                                                                         *masks))
  grads = [jax.grad(lambda p, m=m: loss(m, p))(params) for m in (plain, remat)]
  for a, b in zip(jax.tree_util.tree_leaves(grads[0]), jax.tree_util.tree_leaves(grads[1])):
    np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)


def _dot_operand_ranks(jaxpr):
  """Ranks of the left operand of every dot_general in `jaxpr` and its sub-jaxprs."""
  ranks = []
  for eqn in jaxpr.eqns:
    if eqn.primitive.name == 'dot_general':
      ranks.append(eqn.invars[0].aval.ndim)
    for sub in jax.extend.core.jaxprs_in_params(eqn.params):
      ranks += _dot_operand_ranks(sub)
  return ranks


@pytest.mark.parametrize('matmul_dtype', ['float32', 'bfloat16'])
def test_mlp_layers_run_on_rows_forward_and_backward(matmul_dtype):
  """Every product of the MLP's gradient is of [N, D] rows, never of [..., S, D] blocks: XLA:CPU
  gives the latter a transpose per layer in the backward pass (a third slower step at the
  release's CPU-scale shape, benchmarks/results/release_step.md)."""
  mlp = models.MLP(net_depth=3, net_width=16, skip_layer=2, net_width_condition=8,
                   matmul_dtype=matmul_dtype)
  x = jnp.ones((4, 5, 9), jnp.float32)
  view = jnp.ones((4, 6), jnp.float32)
  params = mlp.init(jax.random.key(0), x, view)

  def loss(p):
    rgb, density = mlp.apply(p, x, view)
    return rgb.sum() + density.sum()
  ranks = _dot_operand_ranks(jax.make_jaxpr(jax.grad(loss))(params).jaxpr)
  assert len(ranks) >= 3 * 3  # each of >= 3 layers: forward, input and kernel gradients
  assert set(ranks) == {2}, ranks
  rgb, density = mlp.apply(params, x, view)
  assert rgb.shape == (4, 5, 3) and density.shape == (4, 5)
  features, trunk_density = mlp.apply(params, x, method=models.MLP.trunk)
  assert features.shape[:-1] == (4, 5)
  np.testing.assert_array_equal(trunk_density, density)
