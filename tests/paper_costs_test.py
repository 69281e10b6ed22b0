"""benchmarks/paper_costs.py: the paper configs it finds, what decides a step's work, the FLOP
count against the MLP's own parameters, a real (shrunken) measurement, and the projection."""
import jax
import numpy as np
import pytest

from benchmarks import common
from benchmarks import paper_costs
from internal import models


def test_finds_every_paper_config():
  names = paper_costs.paper_configs()
  expected = {f'{d}_{v}_{m}' for d in ('dtu', 'llff') for v in (3, 6, 9)
              for m in ('freenerf', 'mipnerf', 'regnerf')}
  expected |= {'blender_8_freenerf', 'blender_8_mipnerf', 'blender_8_nerf',
               'blender_8_freenerf_nerf'}
  assert set(names) == expected
  assert names[0].startswith('dtu') and names[-1].startswith('blender')


@pytest.fixture(scope='module')
def plan():
  return {name: (facts, sig) for name, facts, sig in paper_costs.plan(paper_costs.paper_configs())}


def test_plan_reads_the_configs_work(plan):
  facts, _ = plan['dtu_3_freenerf']
  assert (facts['steps'], facts['rays'], facts['samples_per_ray']) == (43945, 4096, 256)
  assert plan['dtu_3_regnerf'][0]['patch_rays'] == 64 * 8 ** 2
  assert plan['blender_8_nerf'][0]['samples_per_ray'] == 64 + 64 + 128  # coarse, fine sees both
  assert plan['blender_8_nerf'][0]['rays'] == 1024


def test_signatures_group_equal_work(plan):
  sig = {name: s for name, (_, s) in plan.items()}
  assert sig['dtu_3_freenerf'] == sig['dtu_3_mipnerf'] == sig['dtu_9_freenerf']
  assert sig['dtu_3_regnerf'] != sig['dtu_3_mipnerf']  # the patches double the rays
  assert sig['llff_3_freenerf'] != sig['dtu_3_freenerf']  # NDC cylinders, other model fields
  assert sig['blender_8_nerf'] == sig['blender_8_freenerf_nerf']
  assert sig['blender_8_nerf'] != sig['blender_8_mipnerf']


@pytest.mark.slow
@pytest.mark.parametrize('kwargs', [{}, dict(net_depth=4, net_width=32, skip_layer=2,
                                             net_width_condition=16)])
def test_macs_equal_the_mlps_kernel_sizes(kwargs):
  """One sample's multiply-adds are the entries of every dense kernel the MLP applies."""
  mlp = models.MLP(**kwargs)
  point_dims, view_dims = 99, 27
  params = mlp.init(jax.random.key(0), np.zeros((1, 2, point_dims), np.float32),
                    np.zeros((1, view_dims), np.float32))['params']
  kernels = [x.size for path, x in jax.tree_util.tree_flatten_with_path(params)[0]
             if 'kernel' in jax.tree_util.keystr(path)]
  assert common.mlp_macs_per_sample(mlp, point_dims, view_dims) == sum(kernels)


@pytest.mark.slow
def test_a_shrunken_regnerf_step_is_measured():
  row = paper_costs.measure('llff_3_regnerf', 1, ['Config.batch_size = 32',
                                                  'MipNerfModel.num_samples = 4',
                                                  'Config.patch_batch_size = 1',
                                                  'MLP.net_width = 16', 'MLP.net_depth = 2',
                                                  'MLP.skip_layer = 1'])
  assert row['config'] == 'llff_3_regnerf'
  assert 0 < row['step_s'] < 60
  assert row['mlp_tflop_per_step'] > 0


def test_projection_multiplies_steps_and_shares_measurements(monkeypatch):
  calls = []

  def fake_child(name, steps, extra_bindings):
    calls.append((name, tuple(extra_bindings)))
    return {'config': name, 'step_s': 2.0}
  monkeypatch.setattr(paper_costs, '_child', fake_child)
  rows = paper_costs.projected(['dtu_3_freenerf', 'dtu_3_mipnerf', 'dtu_6_regnerf'], steps=1,
                               gpu_tflops=10.0, progress=lambda m: None,
                               extra_bindings=['Config.batch_size = 64'])
  # mip-NeRF shares FreeNeRF's step; the extra bindings reach every measurement.
  assert calls == [('dtu_3_freenerf', ('Config.batch_size = 64',)),
                   ('dtu_6_regnerf', ('Config.batch_size = 64',))]
  by = {r['config']: r for r in rows}
  assert by['dtu_3_mipnerf']['measured_as'] == 'dtu_3_freenerf'
  assert by['dtu_3_freenerf']['run_h'] == pytest.approx(43945 * 2.0 / 3600)
  gpu_step = by['dtu_6_regnerf']['mlp_tflop_per_step'] / 10.0
  assert by['dtu_6_regnerf']['gpu_run_h'] == pytest.approx(87891 * gpu_step / 3600)
  text = paper_costs.markdown(rows, 'test machine')
  assert 'dtu_6_regnerf | 87891 | 4096 | 256 | 4096 |' in text
  assert '2.00 (as dtu_3_freenerf)' in text
  assert '| 24.4 h |' in text  # 43945 x 2 s
