"""Tests of internal/core/nerf_model.py (plain NeRF), NeRF's learning-rate schedule and centre crop."""
import gin
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from internal.config import configs
from internal.core import encoding
from internal.core import models
from internal.core import nerf_model
from internal.core import schedules
from internal.data import batching
from internal.data.synthetic import scenes
from internal.data.synthetic import writers
from internal.run import checkpoints
from internal.run import train_clock
from internal.run import train_settings
from tests.helpers import float64_reference as ref
from tests.helpers import tiny_runs
from tests.helpers import train_states

NUM_COARSE, NUM_FINE = 8, 8


def _model():
  mlp = lambda: models.MLP(net_depth=2, net_width=16, net_width_condition=8, skip_layer=1)
  return nerf_model.NerfModel(num_coarse_samples=NUM_COARSE, num_fine_samples=NUM_FINE,
                              max_deg_point=4, coarse_mlp=mlp(), fine_mlp=mlp())


@pytest.fixture(scope='module')
def setup():
  model = _model()
  batch = train_states.sphere_batch(n=32)
  point_mask = jnp.ones(model.point_band_ids().shape)
  view_mask = jnp.ones(model.view_band_ids().shape)
  key = jax.random.key(0)

  def apply(params, normals=False):
    return model.apply({'params': params}, key, batch.rays, randomized=True,
                       white_background=True, point_mask=point_mask, view_mask=view_mask,
                       compute_normals=normals)

  params = jax.jit(lambda: model.init(key, key, batch.rays, randomized=False,
                                      white_background=True, point_mask=point_mask,
                                      view_mask=view_mask))()['params']

  @jax.jit
  def forward_and_grads(p):
    """Outputs (with normals) and the gradient of each level's colour loss (one compile)."""
    level_losses = lambda q: jnp.stack([jnp.mean((o['rgb'] - batch.rgb)**2) for o in apply(q)])
    per_level = jax.jacrev(level_losses)(p)  # leaves [2, ...]: coarse loss, fine loss
    return apply(p, normals=True), per_level

  outputs, per_level = jax.device_get(forward_and_grads(params))
  coarse = jax.tree_util.tree_map(lambda g: g[0], per_level)
  fine = jax.tree_util.tree_map(lambda g: g[1], per_level)
  total = jax.tree_util.tree_map(lambda g: g[0] + g[1], per_level)
  return dict(model=model, params=params, grads=(coarse, fine, total), outputs=outputs)


def _norm(tree):
  return float(np.sqrt(sum(np.sum(np.square(x)) for x in jax.tree_util.tree_leaves(tree))))


@pytest.mark.slow
def test_coarse_and_fine_mlps_have_separate_parameters(setup):
  params = setup['params']
  assert set(params) == {'coarse_net', 'fine_net'}
  coarse, fine = params['coarse_net'], params['fine_net']
  assert jax.tree_util.tree_structure(coarse) == jax.tree_util.tree_structure(fine)
  for a, b in zip(jax.tree_util.tree_leaves(coarse), jax.tree_util.tree_leaves(fine)):
    if a.ndim == 2:  # kernels (biases start at zero in both)
      assert not np.allclose(a, b)


@pytest.mark.slow
def test_gradients_flow_to_both_mlps_and_only_from_their_own_level(setup):
  coarse_loss, fine_loss, total = setup['grads']
  # The coarse loss trains only the coarse MLP; the fine loss only the fine MLP (no gradient
  # through the importance-sampled positions).
  assert _norm(coarse_loss['coarse_net']) > 0 and _norm(coarse_loss['fine_net']) == 0.0
  assert _norm(fine_loss['fine_net']) > 0 and _norm(fine_loss['coarse_net']) == 0.0
  assert _norm(total['coarse_net']) > 0 and _norm(total['fine_net']) > 0


@pytest.mark.slow
def test_fine_level_renders_the_sorted_union_of_coarse_and_importance_samples(setup):
  coarse, fine = setup['outputs']
  z_coarse, z_fine = coarse['t_vals'][..., :-1], fine['t_vals'][..., :-1]
  assert z_coarse.shape == (32, NUM_COARSE) and z_fine.shape == (32, NUM_COARSE + NUM_FINE)
  assert np.all(np.diff(z_fine, axis=-1) >= 0)
  for row_c, row_f in zip(z_coarse, z_fine):
    assert np.all(np.isin(row_c, row_f))
  assert np.all((z_fine >= 2.0) & (z_fine <= 6.0))
  # The last edge is the ray's far bound.
  np.testing.assert_allclose(fine['t_vals'][..., -1], 6.0)


@pytest.mark.slow
def test_outputs_have_mipnerf_keys_and_shapes(setup):
  keys = {'rgb', 'acc', 'distance', 'distance_median', 'weights', 't_vals', 'density',
          'sample_rgb', 'normals'}
  for out, s in zip(setup['outputs'], (NUM_COARSE, NUM_COARSE + NUM_FINE)):
    assert set(out) == keys
    assert out['rgb'].shape == (32, 3) and out['weights'].shape == (32, s)
    assert out['density'].shape == (32, s) and out['sample_rgb'].shape == (32, s, 3)
    assert np.all(out['density'] >= 0)  # ReLU density
    assert all(np.all(np.isfinite(v)) for v in out.values())


def _raw2outputs(raw_density, rgb, z, directions, white_background):
  """NeRF's compositing, written from its description: deltas between samples (the last 1e10)
  times |d|, alpha = 1 - exp(-relu(raw) delta), T = cumprod(1 - alpha), float64."""
  deltas = np.concatenate([np.diff(z, axis=-1), np.full(z.shape[:-1] + (1,), 1e10)], axis=-1)
  deltas = deltas * np.linalg.norm(directions, axis=-1, keepdims=True)
  alpha = 1 - np.exp(-np.maximum(raw_density, 0) * deltas)
  trans = np.cumprod(np.concatenate([np.ones_like(alpha[..., :1]), 1 - alpha[..., :-1]], -1), -1)
  weights = alpha * trans
  acc = weights.sum(-1)
  color = (weights[..., None] * rgb).sum(-2) + (1 - acc[..., None] if white_background else 0)
  return color, acc, (weights * z).sum(-1), weights


@pytest.mark.slow
@pytest.mark.parametrize('white_background', [True, False])
def test_compositing_matches_nerf(white_background):
  rng = np.random.default_rng(0)
  n, s = 20, 12
  z = np.sort(rng.uniform(2, 6, (n, s)), axis=-1)
  raw = rng.normal(0, 2, (n, s))
  raw[:5, -1] = -1.0  # rays whose last sample is empty
  raw[5:8] = -3.0  # empty rays
  rgb = rng.uniform(size=(n, s, 3))
  directions = rng.normal(size=(n, 3))
  far = np.full((n, 1), 6.0)
  f = lambda a: jnp.asarray(a, jnp.float32)
  out = nerf_model._composite(f(rgb), jax.nn.relu(f(raw)), f(z), f(directions), f(far),
                              white_background, 1e10)
  color, acc, depth_sum, weights = _raw2outputs(raw, rgb, z, directions, white_background)
  np.testing.assert_allclose(out['weights'], weights, atol=2e-6)
  np.testing.assert_allclose(out['acc'], acc, atol=2e-6)
  np.testing.assert_allclose(out['rgb'], color, atol=2e-6)
  full = acc > 1e-6
  np.testing.assert_allclose(out['distance'][full], (depth_sum / np.maximum(acc, 1e-30))[full],
                             rtol=1e-5)
  np.testing.assert_allclose(out['distance'][~full], z[~full, 0], rtol=1e-6)  # empty: near


@pytest.mark.slow
def test_point_encoding_is_nerf_band_by_band_with_the_raw_input():
  model = nerf_model.NerfModel()
  ids = model.point_band_ids()
  assert len(ids) == 3 + 2 * 3 * 10  # 63
  np.testing.assert_array_equal(ids[:3], -1)
  np.testing.assert_array_equal(ids[3:], np.repeat(np.arange(10), 6))
  assert len(model.view_band_ids()) == 27
  x = np.float32([[0.3, -1.2, 2.5]])
  got = np.asarray(encoding.pos_enc(x, 0, 10, True, 'by_band'), np.float64)[0]
  expected = [x[0].astype(np.float64)]
  for k in range(10):  # NeRF's embedder: for each frequency, sin then cos
    expected += [np.sin(2.0**k * x[0]), np.cos(2.0**k * x[0])]
  np.testing.assert_allclose(got, np.concatenate(expected), atol=2e-6)


def test_exponential_learning_rate():
  lr = lambda s: float(schedules.exponential_decay(s, 5e-4, 0.1, 500000))
  assert lr(0) == pytest.approx(5e-4, rel=1e-6)
  assert lr(500000) == pytest.approx(5e-5, rel=1e-5)
  assert lr(250000) == pytest.approx(5e-4 * 0.1**0.5, rel=1e-5)
  assert lr(200000) == pytest.approx(5e-4 * 0.1**0.4, rel=1e-5)
  gin.clear_config()
  config = configs.Config(lr_schedule='exponential', lr_init=5e-4, lr_decay_rate=0.1,
                          lr_decay_steps=500000, lr_delay_steps=0)
  lr_of = lambda c, s: schedules.learning_rate_at(s, train_settings.TrainSettings.from_config(c).lr)
  assert float(lr_of(config, 1234)) == pytest.approx(lr(1234), rel=1e-6)
  with pytest.raises(ValueError, match='lr_schedule'):
    lr_of(configs.Config(lr_schedule='cosine'), 1)


def test_centre_crop_is_nerfs():
  pixels = batching.centre_crop_pixels(400, 400, 0.5)
  rows, cols = pixels // 400, pixels % 400
  assert (rows.min(), rows.max(), cols.min(), cols.max()) == (100, 299, 100, 299)
  assert len(pixels) == 200 * 200
  with pytest.raises(ValueError, match='precrop_fraction'):
    batching.centre_crop_pixels(8, 8, 0.0)


@pytest.mark.parametrize('mode', batching.BATCHING_MODES)
@pytest.mark.parametrize('start_step', [0, 2])
def test_precrop_draws_from_the_centre_for_the_first_steps(mode, start_step):
  h, w, num_images = 8, 12, 3
  data = batching.RayDataset(rays=None, rgb=None, num_images=num_images, h=h, w=w)
  sampler = batching.BatchSampler(data, 500, mode, seed=1, precrop_steps=4, precrop_fraction=0.5,
                                  start_step=start_step)
  for step in range(start_step + 1, 9):
    indices = sampler.sample_indices()
    pixel = indices % (h * w)
    rows, cols = pixel // w, pixel % w
    inside = (rows >= 2) & (rows < 6) & (cols >= 3) & (cols < 9)
    if step <= 4:
      assert np.all(inside), step
      assert len(np.unique(pixel)) == 4 * 6  # the whole crop is used
    else:
      assert not np.all(inside), step
    if mode == 'all_images':
      assert len(np.unique(indices // (h * w))) == num_images
  plain = batching.BatchSampler(data, 500, mode, seed=1)
  crop_off = batching.BatchSampler(data, 500, mode, seed=1, precrop_steps=0)
  np.testing.assert_array_equal(plain.sample_indices(), crop_off.sample_indices())


@pytest.fixture(scope='module')
def blender_scene(tmp_path_factory):
  out = str(tmp_path_factory.mktemp('spheres'))
  writers.write_scene(scenes.get_scene('spheres'), out, 16, num_train=100, num_val=1, num_test=2)
  return out


@pytest.mark.slow
def test_blender_8_nerf_trains_and_stops_at_its_time_budget(blender_scene, tmp_path, monkeypatch):
  """A fake clock that advances 1 s per reading: the clock starts after step 1, so a 3.5 s
  budget stops training after step 5 (4 readings later), with a checkpoint there."""
  ticks = iter(range(1000))
  monkeypatch.setattr(train_clock.WallClock, 'now', staticmethod(lambda: float(next(ticks))))
  state, config, log = tiny_runs.train_tiny(['blender_8_nerf'], [
      f"Config.data_dir = '{blender_scene}'", f"Config.checkpoint_dir = '{tmp_path}/run'",
      'Config.num_train_views = 3', 'Config.precrop_steps = 3', 'Config.max_steps = 8',
      'Config.max_train_seconds = 3.5'])
  assert config.model == 'nerf' and config.coarse_loss_mult == 1.0
  assert int(state.step) == 5 and int(state.skipped_updates) == 0
  with checkpoints.Checkpointer(config.checkpoint_dir) as checkpointer:
    assert checkpointer.latest_step() == 5
  log.assert_finite(('loss', 'psnr_level0', 'psnr_level1', 'learning_rate', 'grad_norm'))
  assert sorted(log['loss']) == [1, 2, 3, 4, 5]
  lr = log['learning_rate']
  for step in (1, 5):  # 5e-4 * 0.1^(step / 500000), no warm-up
    assert lr[step] == pytest.approx(5e-4 * 0.1**(step / 500000), rel=1e-6)
  assert all(v == 1.0 for v in log['point_mask_mean'].values())


@pytest.mark.slow
def test_blender_8_freenerf_nerf_trains(blender_scene, tmp_path):
  state, config, log = tiny_runs.train_tiny(['blender_8_freenerf_nerf'], [
      f"Config.data_dir = '{blender_scene}'", f"Config.checkpoint_dir = '{tmp_path}/run'",
      'Config.num_train_views = 3', 'Config.precrop_steps = 3', 'Config.occ_reg_range = 2'])
  assert config.freq_reg_mode == 'release_torch' and config.occ_reg_mult == 0.01
  assert int(state.step) == 6 and int(state.skipped_updates) == 0
  log.assert_finite(('loss', 'loss_occ', 'loss_occ_weighted', 'point_mask_mean', 'psnr_level1'))
  # The mask is the release's stepping over NeRF's 63-dim by_band encoding, T = 0.9 * 6 = 5.
  ids = nerf_model.NerfModel(max_deg_point=10).point_band_ids()
  for step in (1, 4, 6):
    expected = np.mean(ref.release_jax_mask(step, 5, len(ids)))
    assert log['point_mask_mean'][step] == pytest.approx(expected, rel=1e-5)
