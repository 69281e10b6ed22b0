"""The study's long tier (internal/experiments/study/plan.py): its runs' settings, and the resolution scaling
of RegNeRF's depth smoothness weights checked on the closed-form depth of a tilted plane."""
import dataclasses

import gin
import numpy as np
import pytest

from internal.config import configs
from internal.core import losses
from internal.experiments.study import plan

FOLDERS = {kind: f'/data/{kind}' for kind in plan.SCENE_KINDS}


def _config(run, max_steps=1500):
  return plan.run_config(run, plan.LONG_SCALE, FOLDERS, '/tmp/x', max_steps)


def test_the_long_tier_trains_at_the_scale_where_mipnerf_collapses():
  grid = plan.long_grid()
  assert [(r.kind, r.knobs.method, r.knobs.seed, r.parts[0]) for r in grid[:9]] == [
      ('dtu', 'mipnerf', 0, 'long'), ('dtu', 'freenerf', 0, 'long'), ('dtu', 'regnerf', 0, 'long'),
      ('dtu', 'mipnerf', 0, 'long_noise'), ('dtu', 'mipnerf', 1, 'long'),
      ('dtu', 'freenerf', 1, 'long'), ('dtu', 'freenerf', 0, 'long_occ_range'),
      ('dtu', 'regnerf', 1, 'long'), ('dtu', 'freenerf', 1, 'long_occ_range')]
  for kind in plan.SCENE_KINDS:  # Every scene: the three methods, two seeds each.
    assert sorted((r.knobs.method, r.knobs.seed) for r in grid
                  if r.kind == kind and r.parts == ('long',)) == sorted(
                      (m, s) for m in ('mipnerf', 'freenerf', 'regnerf') for s in (0, 1))
  assert {r.kind for r in grid} == set(plan.SCENE_KINDS)
  assert len({r.name for r in grid}) == len(grid)
  assert plan.LONG_SCALE.res >= 200 and len(plan.LONG_SCALE.eval_fractions) >= 6
  for run in grid:
    config = _config(run)
    assert (config.batch_size, config.max_steps, config.eval_factor) == (512, 1500, 2)
    assert gin.query_parameter('MipNerfModel.num_samples') == run.knobs.num_samples
    assert gin.query_parameter('MLP.net_depth') == 8
    assert gin.query_parameter('MLP.net_width') == run.knobs.net_width
    assert gin.query_parameter('MLP.net_width_condition') == run.knobs.net_width // 2
    assert gin.query_parameter('MLP.matmul_dtype') == run.knobs.matmul_dtype
    assert config.lr_delay_steps == 512  # The paper config's warm-up at 1500 steps.
    assert (config.lr_init, config.lr_final) == (2e-3, 2e-5)
    noise = 'level' if 'long_noise' in run.parts else 'sample'  # corrected.gin's, or the release's.
    assert gin.query_parameter('MipNerfModel.density_noise_scope') == noise
    if 'long_fixed_ratio' in run.parts:  # The paper's Fig. 2: no L_occ.
      assert config.freq_reg_mode == 'fixed' and config.occ_reg_mult == 0
      assert config.freq_reg_fixed_ratio == run.knobs.fixed_ratio
    elif run.knobs.method == 'freenerf':
      assert config.freq_reg and config.freq_reg_end_ratio == 0.9 and config.occ_reg_mult == 0.01
      scaled = {'long_occ_range', 'long_knobs_scaled_m'} & set(run.parts)
      expected = 4 if scaled else (10 if run.kind == 'dtu' else 20)
      assert config.occ_reg_range == expected
    if run.knobs.method == 'regnerf':
      scale = (plan.LONG_SCALE.res / plan.PAPER_WIDTH[run.kind]) ** 2
      assert config.depth_tv_mult == pytest.approx(400 * scale)
      assert config.depth_tv_mult_final == pytest.approx(0.1 * scale)
      near_far = 512 if run.kind == 'llff' else 256  # The configs' own anneal lengths.
      fraction = run.knobs.tv_anneal_fraction
      tv_anneal = 512 if fraction is None else round(fraction * 1500)
      assert (config.depth_tv_anneal_steps, config.anneal_near_far_steps) == (tv_anneal, near_far)
      assert config.patch_batch_size * config.patch_size ** 2 == config.batch_size


def test_each_knob_run_changes_one_knob_of_freenerf_and_comes_before_the_other_scenes():
  grid = plan.long_grid()
  knob_runs = [r for r in grid if r.parts == ('long_knobs',)]
  assert len(knob_runs) == 2 * len(plan.LONG_KNOBS)
  expected = [(seed, field, value) for seed in (0, 1) for field, value in plan.LONG_KNOBS]
  for run, (seed, field, value) in zip(knob_runs, expected):  # Seed 0's knobs, then seed 1's.
    assert run.kind == 'dtu' and run.knobs == dataclasses.replace(
        plan.LONG_BASE, seed=seed, **{field: value})
  # Each knob run has FreeNeRF at the same seed in the main comparison to be measured against.
  main = {r.knobs.seed for r in grid if r.parts == ('long',) and r.kind == 'dtu'
          and r.knobs == dataclasses.replace(plan.LONG_BASE, seed=r.knobs.seed)}
  assert main == set(plan.LONG_KNOB_SEEDS) == {0, 1}
  assert plan.LONG_BASE.method == 'freenerf' and plan.LONG_BASE.seed == 0
  assert {('num_samples', 96), ('net_width', 256), ('matmul_dtype', 'bfloat16')} == set(
      plan.LONG_KNOBS)  # Twice the samples, twice the width, bfloat16: what the issue asks.
  first_other_scene = min(i for i, r in enumerate(grid) if r.kind != 'dtu')
  assert all(i < first_other_scene for i, r in enumerate(grid)
             if r.parts[0] in ('long_knobs', 'long_regnerf_anneal', 'long_fixed_ratio'))


def test_a_knob_at_the_scaled_m_comes_last_with_its_float32_twin_earlier():
  grid = plan.long_grid()
  scaled = [r for r in grid if r.parts == ('long_knobs_scaled_m',)]
  assert grid[-len(scaled):] == scaled  # Added after the tier ran: resumes keep their order.
  assert [r.knobs for r in scaled] == [
      dataclasses.replace(plan.LONG_BASE, occ_reg_range=plan.LONG_OCC_RANGE_SCALED,
                          **{field: value}) for field, value in plan.LONG_KNOBS_AT_SCALED_M]
  assert set(plan.LONG_KNOBS_AT_SCALED_M) <= set(plan.LONG_KNOBS)
  twin = dataclasses.replace(plan.LONG_BASE, occ_reg_range=plan.LONG_OCC_RANGE_SCALED)
  assert [r.parts for r in grid if r.knobs == twin] == [('long_occ_range',)]


def test_regnerf_anneals_its_depth_smoothness_over_the_papers_share_of_the_run():
  grid = plan.long_grid()
  for kind in plan.SCENE_KINDS:  # The constant is each paper config's own share.
    run = next(r for r in grid if r.kind == kind and r.knobs.method == 'regnerf')
    paper = configs.load_config(plan.config_files(run))
    assert plan.PAPER_TV_ANNEAL_FRACTION[kind] == pytest.approx(
        paper.depth_tv_anneal_steps / paper.max_steps, abs=1e-4)
  regnerf = [r for r in grid if r.knobs.method == 'regnerf']
  (diagnostic,) = [r for r in regnerf if r.parts == ('long_regnerf_anneal',)]
  assert diagnostic.knobs == dataclasses.replace(plan.LONG_BASE, method='regnerf')
  assert all(r.knobs.tv_anneal_fraction == plan.PAPER_TV_ANNEAL_FRACTION[r.kind]
             for r in regnerf if r is not diagnostic)
  main = next(r for r in regnerf if r.kind == 'dtu' and r.parts == ('long',))
  config, reference = _config(main, max_steps=880), _config(diagnostic, max_steps=880)
  assert reference.depth_tv_anneal_steps == 300  # 512 of a 1500-step run, stretched to 880.
  assert config.depth_tv_anneal_steps == round(880 * 0.0117) == 10
  bindings = plan.schedule_bindings(plan.LONG_SCALE, 880, reference, 0.0117)
  assert [b for b in bindings if 'depth_tv_anneal_steps' in b] == [
      'Config.depth_tv_anneal_steps = 10']  # One binding: the saved config.gin is unambiguous.
  # Nothing else changes: the same weights, warm-up and sample-space anneal.
  for name in ('depth_tv_mult', 'depth_tv_mult_final', 'lr_delay_steps', 'anneal_near_far_steps'):
    assert getattr(config, name) == getattr(reference, name)


def test_schedule_lengths_follow_the_runs_steps():
  # RegNeRF with the 1500-step run's anneal: every schedule length applies.
  (run,) = [r for r in plan.long_grid() if r.parts == ('long_regnerf_anneal',)]
  config = _config(run, max_steps=750)
  assert (config.lr_delay_steps, config.depth_tv_anneal_steps,
          config.anneal_near_far_steps) == (256, 256, 128)
  default = plan.run_config(run, plan.Scale(), FOLDERS, '/tmp/x', 600)
  assert (default.lr_delay_steps, default.depth_tv_anneal_steps,
          default.anneal_near_far_steps) == (50, 50, 25)


def test_unscaled_regnerf_keeps_the_paper_weights():
  run = [r for r in plan.default_grid() if 'regnerf_tv' in r.parts][0]
  config = plan.run_config(run, plan.Scale(), FOLDERS, '/tmp/x', 600)
  assert (config.depth_tv_mult, config.depth_tv_mult_final) == (400.0, 0.1)
  scaled = [r for r in plan.default_grid() if 'regnerf' in r.parts and r.kind == 'dtu'][0]
  config = plan.run_config(scaled, plan.Scale(), FOLDERS, '/tmp/x', 600)
  assert config.depth_tv_mult == pytest.approx(400 * (48 / 400) ** 2)


def _plane_patch_depth(width, patch=8, fov=np.radians(50.0)):
  """[1, patch, patch] distance along each pixel's unit ray to the plane z = 2 + 0.5 x (camera
  looking down +z), for the centre patch of a `width`-wide pinhole image: closed form."""
  focal = width / (2 * np.tan(fov / 2))
  offsets = np.arange(patch) - patch / 2 + 0.5
  u, v = np.meshgrid(offsets / focal, offsets / focal, indexing='xy')
  directions = np.stack([u, v, np.ones_like(u)], -1)
  directions /= np.linalg.norm(directions, axis=-1, keepdims=True)
  # Plane n . p = 2 with n = (-0.5, 0, 1): t = 2 / (n . d).
  t = 2.0 / (directions @ np.array([-0.5, 0.0, 1.0]))
  return t[None].astype(np.float64)


def test_scaled_weights_weigh_the_same_surface_alike_at_every_resolution():
  """The cause of RegNeRF's collapse at CPU scale: the same surface has a 69x larger depth TV at
  48 px than at the paper's 400 px, so the paper's weight 400 flattens it 69x harder."""
  tv = {w: float(np.mean(losses.depth_tv_map(_plane_patch_depth(w)))) for w in (48, 200, 400)}
  # The square law holds for the plane's linear part; its perspective curvature adds a few
  # per cent at 48 px, hence the loose ratios.
  assert tv[48] / tv[400] == pytest.approx((400 / 48) ** 2, rel=0.05)
  assert tv[200] / tv[400] == pytest.approx(4.0, rel=0.02)
  for width in (48, 200):
    weighted = 400 * plan.depth_tv_scale('dtu', width) * tv[width]
    assert weighted == pytest.approx(400 * tv[400], rel=0.05)
