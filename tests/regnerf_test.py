"""Tests of RegNeRF's pieces: the depth smoothness loss, its weight schedule, sample-space
annealing of near/far, and the train step that renders patches of random poses."""
import gin
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from internal.config import configs
from internal.core import losses
from internal.core import models
from internal.core import schedules
from internal.data.synthetic import scenes
from internal.data.synthetic import writers
from internal.data import views as views_lib
from internal.geometry import random_poses
from internal.geometry.rays import Rays
from internal.run import train_settings
from internal.run import train_utils
from tests.helpers import tiny_runs
from tests.helpers import tiny_views
from tests.helpers import train_states

_tv_map = jax.jit(losses.depth_tv_map, static_argnums=(2,))


def _tv_map_loop(depth, weighting, kind):
  """The release's compute_tv_norm written as a float64 loop over pixels."""
  depth = np.asarray(depth, np.float64)
  n, p, _ = depth.shape
  out = np.zeros((n, p - 1, p - 1))
  norm = (lambda x: x * x) if kind == 'l2' else abs
  for k, i, j in np.ndindex(out.shape):
    out[k, i, j] = norm(depth[k, i, j] - depth[k, i, j + 1]) + norm(depth[k, i, j] -
                                                                    depth[k, i + 1, j])
  return out if weighting is None else out * np.asarray(weighting, np.float64)


def test_depth_tv_is_zero_on_a_plane_of_constant_depth():
  rng = np.random.default_rng(0)
  depth = np.full((3, 8, 8), 2.7, np.float32)
  weighting = rng.uniform(size=(3, 7, 7)).astype(np.float32)
  assert np.all(np.asarray(_tv_map(depth, weighting, 'l2')) == 0.0)


@pytest.mark.parametrize('kind', ['l2', 'l1'])
def test_depth_tv_map_matches_the_release_loop(kind):
  rng = np.random.default_rng(3)
  depth = rng.uniform(1, 3, (4, 8, 8)).astype(np.float32)
  weighting = rng.uniform(size=(4, 7, 7)).astype(np.float32)
  for w in (None, weighting):
    got = np.asarray(_tv_map(depth, w, kind), np.float64)
    assert got.shape == (4, 7, 7)
    np.testing.assert_allclose(got, _tv_map_loop(depth, w, kind), rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize('a,b,c', [(0.3, -0.1, 1.0), (1.0, 2.0, 0.5), (0.0, 0.25, 0.9)])
def test_depth_tv_on_a_ramp(a, b, c):
  """d = a i + b j weighted by c: every pixel costs c (a^2 + b^2) ('l2'), c (|a| + |b|) ('l1')."""
  i, j = np.meshgrid(np.arange(8), np.arange(8), indexing='ij')
  depth = np.stack([1.0 + a * i + b * j] * 2).astype(np.float32)
  weighting = np.full((2, 7, 7), c, np.float32)
  assert float(jnp.mean(_tv_map(depth, weighting, 'l2'))) == pytest.approx(
      c * (a**2 + b**2), rel=1e-5, abs=1e-7)
  assert float(jnp.mean(_tv_map(depth, weighting, 'l1'))) == pytest.approx(
      c * (abs(a) + abs(b)), rel=1e-5, abs=1e-7)


def test_depth_tv_hand_computed_small_patch():
  """A 2 x 2 patch has one TV pixel, (0, 0): (1 - 2)^2 + (1 - 4)^2 = 10, times its weight."""
  depth = np.float32([[[1.0, 2.0], [4.0, 3.0]]])
  np.testing.assert_allclose(_tv_map(depth, np.float32([[[0.5]]]), 'l2'), [[[5.0]]])
  np.testing.assert_allclose(_tv_map(depth, None, 'l1'), [[[4.0]]])
  with pytest.raises(ValueError, match='l2'):
    losses.depth_tv_map(depth, None, 'l3')


@pytest.mark.slow
def test_depth_tv_of_the_train_step_weights_by_stop_gradient_opacity():
  """The step's TV (train_utils._depth_tv) weights each pixel by sg(acc of pixel 00): the
  opacity gets no gradient, the depth does; the fine level gets the annealed weight, the coarse
  level coarse_loss_mult alone (the release)."""
  config = _config(patch_size=4, coarse_loss_mult=0.1)
  rng = np.random.default_rng(1)
  levels = [{'distance': rng.uniform(1, 3, 32).astype(np.float32),
             'acc': rng.uniform(size=32).astype(np.float32)} for _ in range(2)]

  def total(distances, accs, tv_mult):
    outs = [{'distance': d, 'acc': a} for d, a in zip(distances, accs)]
    settings = train_settings.TrainSettings.from_config(config)
    return train_utils._depth_tv(outs, 2, tv_mult, settings.losses.coarse_mult,
                                 settings.depth_tv)[0]
  distances = [lv['distance'] for lv in levels]
  accs = [lv['acc'] for lv in levels]
  g_depth, g_acc = jax.grad(total, argnums=(0, 1))(distances, accs, 400.0)
  assert all(np.all(np.asarray(g) == 0.0) for g in g_acc)
  assert all(np.abs(np.asarray(g)).max() > 0 for g in g_depth)
  per_level = [np.mean(_tv_map_loop(lv['distance'].reshape(2, 4, 4),
                                    lv['acc'].reshape(2, 4, 4)[:, :-1, :-1], 'l2'))
               for lv in levels]
  assert float(total(distances, accs, 400.0)) == pytest.approx(
      400.0 * per_level[1] + 0.1 * per_level[0], rel=1e-5)


def _config(**overrides):
  gin.clear_config()
  return configs.Config(**overrides)


def test_depth_tv_weight_anneals_linearly_from_400_to_0_1_over_512_steps():
  """The release's compute_tvnorm_weight: start (1 - w) + end w, w = clip(step / 512, 0, 1)."""
  config = _config(depth_tv_mult=400.0, depth_tv_mult_final=0.1, depth_tv_anneal_steps=512)
  weight = jax.jit(train_settings.TrainSettings.from_config(config).depth_tv.weight)
  assert float(weight(0)) == pytest.approx(400.0, rel=1e-6)
  assert float(weight(256)) == pytest.approx(200.05, rel=1e-6)
  assert float(weight(128)) == pytest.approx(400.0 * 0.75 + 0.1 * 0.25, rel=1e-6)
  for step in (512, 513, 5000):
    assert float(weight(step)) == pytest.approx(0.1, rel=1e-5)
  constant = _config(depth_tv_mult=3.0)
  assert float(train_settings.TrainSettings.from_config(constant).depth_tv.weight(77)) == 3.0


def _rays(near, far):
  n = len(near)
  f = lambda a: np.asarray(a, np.float32)
  ones = np.ones((n, 1))
  return Rays(origins=f(ones * [0, 0, 0]), directions=f(ones * [0, 0, -1]),
                               viewdirs=f(ones * [0, 0, -1]), radii=f(ones * 0.01),
                               near=f(near), far=f(far), lossmult=f(ones))


@pytest.mark.parametrize('mid', [0.5, 1.0])
def test_near_far_widen_linearly_from_the_fraction_to_the_full_range(mid):
  """The release's anneal_nearfar: near_i = c + eta (near - c), far_i = c + eta (far - c) about
  c = near + mid (far - near), eta = f + (1 - f) min(step / N, 1)."""
  config = _config(anneal_near_far_steps=256, anneal_near_far_fraction=0.5,
                   anneal_near_far_mid=mid)
  near, far = np.float32([[0.5], [2.0], [0.0]]), np.float32([[3.5], [6.0], [1.0]])
  rays = _rays(near, far)
  settings = train_settings.TrainSettings.from_config(config)

  @jax.jit
  def annealed(step):
    fraction = schedules.near_far_fraction(step, settings.near_far_steps, settings.near_far_start)
    out = train_utils.anneal_rays(rays, fraction, settings.near_far_mid)
    return fraction, out.near, out.far

  centre = near + mid * (far - near)
  for step in (0, 1, 64, 128, 192, 255):
    fraction, n, f = annealed(step)
    eta = 0.5 + 0.5 * step / 256
    assert float(fraction) == pytest.approx(eta, rel=1e-6)
    np.testing.assert_allclose(n, centre + eta * (near - centre), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(f, centre + eta * (far - centre), rtol=1e-6, atol=1e-7)
  for step in (256, 257, 10000):  # the full range, exactly
    fraction, n, f = annealed(step)
    assert float(fraction) == 1.0
    np.testing.assert_array_equal(n, near)
    np.testing.assert_array_equal(f, far)
  assert annealed._cache_size() == 1  # one trace for every step
  off = train_settings.TrainSettings.from_config(_config())
  assert float(schedules.near_far_fraction(0, off.near_far_steps, off.near_far_start)) == 1.0


@pytest.fixture(scope='module')
def regnerf_step():
  """A tiny mip-NeRF with RegNeRF's regularizers on a DTU-like rig (jitted once)."""
  config = _config(max_steps=100, batch_size=64, freq_reg=False, occ_reg_mult=0.0,
                   depth_tv_mult=400.0, depth_tv_mult_final=0.1, depth_tv_anneal_steps=512,
                   patch_batch_size=3, patch_size=8, anneal_near_far_steps=4,
                   anneal_near_far_fraction=0.5)
  # the smallest graph that still trains (a much faster compile)
  model = models.MipNerfModel(num_levels=1, num_samples=2, use_viewdirs=False, max_deg_point=2,
                              mlp=models.MLP(net_depth=1, net_width=8))
  views = tiny_views.for_dataset('dtu')
  cam = views_lib.camera_model(views)
  pool = jnp.asarray(random_poses.pose_pool('dtu', views, 8, seed=0))
  batch = train_states.sphere_batch(n=64)
  state = train_states.create_state(model, config, batch)
  step = jax.jit(train_utils.make_train_step(model, config, cam))
  return config, step, state, batch, pool


@pytest.mark.slow
def test_train_step_renders_patches_and_logs_the_losses(regnerf_step):
  config, step, state, batch, pool = regnerf_step
  fractions = []
  for _ in range(3):
    new_state, stats = step(state, batch, pool)
    stats = jax.device_get(stats)
    assert all(np.isfinite(v) for v in stats.values())
    assert stats['loss_depth_tv'] > 0
    assert stats['loss_depth_tv_weighted'] == pytest.approx(
        stats['depth_tv_mult'] * stats['loss_depth_tv'], rel=1e-5)
    assert stats['loss'] == pytest.approx(
        stats['loss_color'] + stats['loss_depth_tv_weighted'], rel=1e-5)
    assert 'psnr_level0' in stats and 'psnr_level1' not in stats  # patches are not scored
    assert not train_states.trees_equal(new_state.params, state.params)
    fractions.append(float(stats['near_far_fraction']))
    state = new_state
  assert fractions == [0.625, 0.75, 0.875]  # steps 1..3 with N = 4: 0.5 + 0.5 step / 4
  assert step._cache_size() == 1


@pytest.mark.slow
def test_depth_smoothness_alone_moves_the_parameters(regnerf_step):
  """The patch loss's gradient reaches the model: with zero colour error the update is nonzero
  only through the depth term."""
  _, step, state, batch, pool = regnerf_step
  no_colour = batch.replace(rays=batch.rays.replace(lossmult=0 * batch.rays.lossmult))
  new_state, stats = step(state, no_colour, pool)
  assert float(stats['loss_color']) == 0.0 and float(stats['grad_norm']) > 0
  assert not train_states.trees_equal(new_state.params, state.params)


@pytest.mark.slow
def test_patches_need_a_camera_and_a_pool(regnerf_step):
  config, _, state, batch, _ = regnerf_step
  model = models.MipNerfModel(num_samples=4)
  with pytest.raises(ValueError, match='patch_camera'):
    train_utils.make_train_step(model, config)
  cam = views_lib.camera_model(tiny_views.for_dataset('dtu'))
  with pytest.raises(ValueError, match='pose_pool'):
    train_utils.make_train_step(model, config, cam)(state, batch)


REGNERF_TAGS = ('loss', 'loss_color', 'loss_depth_tv', 'loss_depth_tv_weighted', 'depth_tv_mult',
                'near_far_fraction', 'psnr_level1', 'grad_norm')


def _check_regnerf_run(state, log, depth_tv_on=True):
  assert int(state.step) == 6 and int(state.skipped_updates) == 0
  log.assert_finite(REGNERF_TAGS)
  # The release's LLFF RegNeRF weights the depth smoothness by opacity x 0 (regnerf_llff.gin).
  assert (log['loss_depth_tv'][6] > 0) == depth_tv_on
  weight = log['depth_tv_mult']  # 400 -> 0.1 over 512 steps (linear, as the release)
  assert weight[1] == pytest.approx(400 * (1 - 1 / 512) + 0.1 / 512, rel=1e-5)
  assert weight[6] == pytest.approx(400 * (1 - 6 / 512) + 0.6 / 512, rel=1e-5)
  assert log['near_far_fraction'] == {s: 0.5 + 0.5 * s / 8 for s in range(1, 7)}


@pytest.mark.slow
def test_dtu_3_regnerf_trains(tmp_path):
  root = str(tmp_path / 'dtu')
  writers.write_scene(scenes.get_scene('table'), root, 32, fmt='dtu', scan=8)
  state, config, log = tiny_runs.train_tiny(['dtu_3_regnerf'], [
      f"Config.data_dir = '{root}/Rectified'", 'Config.dtu_scan = 8', 'Config.factor = 1',
      f"Config.checkpoint_dir = '{tmp_path}/run'", 'Config.anneal_near_far_steps = 8'])
  assert config.method_name == 'regnerf' and not config.freq_reg and config.occ_reg_mult == 0
  _check_regnerf_run(state, log)


@pytest.mark.slow
def test_llff_3_regnerf_trains(tmp_path):
  root = str(tmp_path / 'llff')
  writers.write_scene(scenes.get_scene('forward'), root, 128, fmt='llff', factors=(8,))
  state, _, log = tiny_runs.train_tiny(['llff_3_regnerf'], [
      f"Config.data_dir = '{root}'", f"Config.checkpoint_dir = '{tmp_path}/run'",
      'Config.anneal_near_far_steps = 8', 'Config.anneal_near_far_fraction = 0.5',
      'Config.anneal_near_far_mid = 0.5'])
  _check_regnerf_run(state, log, depth_tv_on=False)
