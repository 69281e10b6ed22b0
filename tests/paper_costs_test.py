"""benchmarks/paper_costs.py: the paper configs it finds, what decides a step's work, the FLOP
and byte counts against hand arithmetic and the MLP's own parameters, the GPU estimate's bound,
measured GPU rows, the --card flag, a real (shrunken) measurement, the projection and the stored
results."""
import json
import os

import jax
import numpy as np
import pytest

from benchmarks import common
from benchmarks import paper_costs
from internal.core import models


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
def test_macs_and_layers_equal_the_mlps_kernels(kwargs):
  """One sample's multiply-adds are the entries of every dense kernel the MLP applies; the byte
  model's layers are those kernels' shapes and its weights all of the MLP's parameters."""
  mlp = models.MLP(**kwargs)
  point_dims, view_dims = 99, 27
  params = mlp.init(jax.random.key(0), np.zeros((1, 2, point_dims), np.float32),
                    np.zeros((1, view_dims), np.float32))['params']
  leaves = jax.tree_util.tree_flatten_with_path(params)[0]
  kernels = [x.shape for path, x in leaves if 'kernel' in jax.tree_util.keystr(path)]
  assert common.mlp_macs_per_sample(mlp, point_dims, view_dims) == sum(i * o for i, o in kernels)
  layers = common.mlp_layers(mlp, point_dims, view_dims)
  assert sorted(layers) == sorted(kernels)
  assert sum(i * o + o for i, o in layers) == sum(x.size for _, x in leaves)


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
                               card='A100', progress=lambda m: None,
                               extra_bindings=['Config.batch_size = 64'])
  # mip-NeRF shares FreeNeRF's step; the extra bindings reach every measurement.
  assert calls == [('dtu_3_freenerf', ('Config.batch_size = 64',)),
                   ('dtu_6_regnerf', ('Config.batch_size = 64',))]
  by = {r['config']: r for r in rows}
  assert by['dtu_3_mipnerf']['measured_as'] == 'dtu_3_freenerf'
  assert by['dtu_3_freenerf']['run_h'] == pytest.approx(43945 * 2.0 / 3600)
  regnerf = by['dtu_6_regnerf']
  assert regnerf['gpu_card']['name'] == 'NVIDIA A100 80GB SXM'
  gpu_step = max(regnerf['mlp_tflop_per_step'] / 156.0, regnerf['mlp_gb_per_step'] / 2039.0)
  assert regnerf['gpu']['default']['run_h'] == pytest.approx(87891 * gpu_step / 3600)
  text = paper_costs.markdown(rows, 'test machine')
  assert 'dtu_6_regnerf | 87891 | 4096 | 256 | 4096 |' in text
  assert '2.00 (as dtu_3_freenerf)' in text
  assert '| 24.4 h |' in text  # 43945 x 2 s


# The paper step (dtu_3_freenerf: 4096 rays, 2 levels x 128 samples) by hand. Point encoding
# 3 + 2*3*16 = 99 dims, view encoding 3 + 2*3*4 = 27. Layers (inputs, outputs): trunk (99, 256),
# 4 x (256, 256), (256 + 99 = 355, 256) after the skip, 2 x (256, 256); density (256, 1),
# bottleneck (256, 256), view (256 + 27 = 283, 128), rgb (128, 3).
PAPER_MACS = 99 * 256 + 6 * 256 * 256 + 355 * 256 + 256 + 256 * 256 + 283 * 128 + 128 * 3  # 611840
# inputs + outputs: 355 + 6 * 512 + 611 + 257 + 512 + 411 + 131 = 5349 floats per sample;
# parameters: the multiply-adds + biases 8 * 256 + 1 + 256 + 128 + 3 = 2436.
PAPER_IN_OUT, PAPER_PARAMS = 5349, PAPER_MACS + 2436
PAPER_SAMPLES = 4096 * 256


def test_the_paper_steps_flops_are_unchanged_and_its_bytes_follow_the_model(plan):
  facts = plan['dtu_3_freenerf'][0]
  # FLOPs: 2 per multiply-add, x 3 for forward + backward (the count before the byte model).
  assert facts['mlp_tflop_per_step'] * 1e12 == 6 * PAPER_MACS * PAPER_SAMPLES
  with open(paper_costs.RESULTS) as f:
    stored = {r['config']: r for r in json.load(f)['rows']}
  assert stored['dtu_3_freenerf']['mlp_tflop_per_step'] == pytest.approx(3.84936443904, rel=1e-12)
  # Bytes: 4 x (3 x (inputs + outputs) per sample + 3 x parameters per level, 2 levels).
  expected = 4 * (3 * PAPER_IN_OUT * PAPER_SAMPLES + 3 * PAPER_PARAMS * 2)
  assert facts['mlp_gb_per_step'] * 1e9 == pytest.approx(expected, rel=1e-12)
  assert expected == pytest.approx(67.32e9, rel=1e-3)
  # RegNeRF renders 4096 patch rays more in the same two MLP calls.
  regnerf = plan['dtu_3_regnerf'][0]['mlp_gb_per_step'] * 1e9
  assert regnerf == pytest.approx(4 * (3 * PAPER_IN_OUT * 2 * PAPER_SAMPLES + 3 * PAPER_PARAMS * 2))


def test_the_byte_model_of_a_small_mlp_by_hand():
  mlp = models.MLP(net_depth=2, net_width=4, skip_layer=1, net_depth_condition=1,
                   net_width_condition=2)
  # point dims 3, view dims 2. Layers (inputs, outputs): trunk (3, 4), (4, 4) then the skip
  # concatenates the 3 input dims (width 7); density (7, 1), bottleneck (7, 4), view (4 + 2, 2),
  # rgb (2, 3).
  assert common.mlp_layers(mlp, 3, 2) == [(3, 4), (4, 4), (7, 1), (7, 4), (6, 2), (2, 3)]
  assert sum(i * o for i, o in common.mlp_layers(mlp, 3, 2)) == (
      common.mlp_macs_per_sample(mlp, 3, 2))
  # inputs + outputs = 7 + 8 + 8 + 11 + 8 + 5 = 47 floats per sample; forward 47, backward
  # 2 x 47: 141 per sample, x 10 rays x 10 samples = 14100 floats. Parameters
  # 16 + 20 + 8 + 32 + 14 + 9 = 99, read forward, read backward, gradient written: 3 x 99 per
  # call, x 2 calls = 594 floats. (14100 + 594) x 4 bytes = 58776.
  assert paper_costs.mlp_bytes_per_step(mlp, 3, 2, rays=10, samples_per_ray=10,
                                        mlp_calls=2) == 58776


def test_the_estimate_is_the_larger_bound_and_names_it():
  card = paper_costs.Card('test card', tf32_tflops=2.0, fp32_tflops=1.0, memory_tb_s=1.0,
                          memory='X')
  # 2 TFLOP at 2 TFLOP/s (TF32) = 1 s, 3000 GB at 1 TB/s = 3 s: memory binds.
  e = paper_costs.gpu_estimate(2.0, 3000.0, card, 'default')
  assert (e['compute_s'], e['memory_s'], e['estimate_s'], e['bound']) == (1.0, 3.0, 3.0, 'memory')
  # The same step at FP32 (1 TFLOP/s) with 500 GB: compute 2 s > memory 0.5 s.
  e = paper_costs.gpu_estimate(2.0, 500.0, card, 'highest')
  assert (e['compute_s'], e['memory_s'], e['estimate_s'], e['bound']) == (2.0, 0.5, 2.0,
                                                                          'compute')


def _rows(plan, names, cpu_step_s=30.0):
  """Rows as projected() returns them before the GPU columns, from the plan's facts."""
  sig = {}
  rows = []
  for name in names:
    facts, s = plan[name]
    sig.setdefault(s, name)
    rows.append(dict(facts, config=name, step_s=cpu_step_s, measured_as=sig[s],
                     run_h=facts['steps'] * cpu_step_s / 3600))
  return rows


def test_the_paper_step_is_memory_bound_at_tf32_on_the_a40(plan):
  rows = paper_costs.gpu_columns(_rows(plan, ['dtu_3_freenerf', 'blender_8_nerf']))
  assert rows[0]['gpu_card']['name'] == 'NVIDIA A40'  # the default card
  tf32, fp32 = rows[0]['gpu']['default'], rows[0]['gpu']['highest']
  assert tf32['bound'] == 'memory' and tf32['source'] == 'estimate'
  assert tf32['step_s'] == pytest.approx(rows[0]['mlp_gb_per_step'] / 696.0)  # 96.7 ms
  assert tf32['compute_s'] == pytest.approx(6 * PAPER_MACS * PAPER_SAMPLES / 74.8e12)  # 51.5 ms
  assert fp32['bound'] == 'compute'  # 102.9 ms at 37.4 TFLOP/s > 96.7 ms of memory
  assert fp32['step_s'] == pytest.approx(6 * PAPER_MACS * PAPER_SAMPLES / 37.4e12)
  assert fp32['run_h'] == pytest.approx(43945 * fp32['step_s'] / 3600)
  # A card with 100x the bandwidth: compute binds at TF32 too.
  fast = paper_costs.Card('wide card', 74.8, 37.4, 69.6, 'X')
  assert paper_costs.gpu_columns(rows, fast)[0]['gpu']['default']['bound'] == 'compute'


def test_measured_step_times_replace_the_estimates_they_cover(plan, tmp_path):
  path = str(tmp_path / 'results.json')
  with open(path, 'w') as f:
    json.dump({'device': 'NVIDIA H100 80GB HBM3',
               'steps': {'dtu_3_mipnerf': {'default': {'median_s': 0.5, 'runs': 5}}}}, f)
  measured = paper_costs.read_measured(path)
  assert measured == ('NVIDIA H100 80GB HBM3', {'dtu_3_mipnerf': {'default': 0.5}})
  names = ['dtu_3_freenerf', 'dtu_3_mipnerf', 'dtu_3_regnerf', 'dtu_6_freenerf']
  rows = {r['config']: r for r in paper_costs.gpu_columns(_rows(plan, names), 'A40', measured)}
  own = rows['dtu_3_mipnerf']['gpu']['default']
  assert (own['step_s'], own['source']) == (0.5, 'measured on NVIDIA H100 80GB HBM3')
  assert own['run_h'] == pytest.approx(43945 * 0.5 / 3600)
  assert own['estimate_s'] == pytest.approx(rows['dtu_3_mipnerf']['mlp_gb_per_step'] / 696.0)
  for shared in ('dtu_3_freenerf', 'dtu_6_freenerf'):  # the same step, measured as mip-NeRF
    column = rows[shared]['gpu']['default']
    assert column['step_s'] == 0.5
    assert column['source'] == 'measured on NVIDIA H100 80GB HBM3 (as dtu_3_mipnerf)'
  assert rows['dtu_6_freenerf']['gpu']['default']['run_h'] == pytest.approx(87891 * 0.5 / 3600)
  # Not measured: RegNeRF's step, and every FP32 step.
  assert rows['dtu_3_regnerf']['gpu']['default']['source'] == 'estimate'
  assert rows['dtu_3_mipnerf']['gpu']['highest']['source'] == 'estimate'
  text = paper_costs.markdown(list(rows.values()), 'test machine')
  assert '| 500.0 | measured on NVIDIA H100 80GB HBM3 | 6.1 h |' in text  # 43945 x 0.5 s
  assert 'replaces that row\'s estimate' in text


@pytest.mark.parametrize('content, message', [
    ({'steps': {}}, 'expected {"device"'),
    ({'device': 'x', 'steps': {'dtu_3_freenerf': {'default': {'mean_s': 1}}}}, 'median_s'),
    ({'device': 'x', 'steps': {'dtu_3_freenerf': {'tf32': {'median_s': 1}}}}, "['tf32']"),
])
def test_a_bad_measured_file_is_named(tmp_path, content, message):
  path = str(tmp_path / 'bad.json')
  with open(path, 'w') as f:
    json.dump(content, f)
  with pytest.raises(ValueError, match='bad.json') as e:
    paper_costs.read_measured(path)
  assert message in str(e.value)


def test_measured_times_of_a_config_that_is_not_a_papers(plan):
  with pytest.raises(ValueError, match='dtu_3_freenerff'):
    paper_costs.gpu_columns(_rows(plan, ['dtu_3_freenerf']), 'A40',
                            ('x', {'dtu_3_freenerff': {'default': 1.0}}))


def _stored_subset(tmp_path, names):
  with open(paper_costs.RESULTS) as f:
    stored = json.load(f)
  stored['rows'] = [r for r in stored['rows'] if r['config'] in names]
  path = str(tmp_path / 'paper_costs.json')
  with open(path, 'w') as f:
    json.dump(stored, f)
  return path, {r['config']: r for r in stored['rows']}


def test_the_card_flag_recomputes_the_stored_rows(tmp_path, capsys):
  path, stored = _stored_subset(tmp_path, ('dtu_3_freenerf', 'dtu_3_mipnerf'))
  out = str(tmp_path / 'out')
  assert paper_costs.main(['--card', 'H100', '--rows', path, '--out_dir', out]) == 0
  with open(os.path.join(out, 'paper_costs.json')) as f:
    result = json.load(f)
  row = result['rows'][0]
  assert row['gpu_card']['name'] == 'NVIDIA H100 SXM'
  assert row['step_s'] == stored['dtu_3_freenerf']['step_s']  # the CPU time, not re-measured
  assert row['gpu']['default']['bound'] == 'memory'  # 20.1 ms of bytes > 7.8 ms at TF32
  assert row['gpu']['default']['step_s'] == pytest.approx(row['mlp_gb_per_step'] / 3350.0)
  assert row['gpu']['highest']['bound'] == 'compute'  # 57.5 ms at 67 TFLOP/s
  text = open(os.path.join(out, 'paper_costs.md')).read()
  assert 'an estimate, not a measurement, for one NVIDIA H100 SXM (494.7 TFLOP/s TF32' in text
  assert ('| dtu_3_freenerf | 43945 | 4096 | 256 | 0 | 3.85 | 67.3 | 32.27 | 16.4 d | 7.8 | 57.5 | '
          '20.1 | 20.1 | memory | 15 min | 57.5 | compute | 42 min |') in text
  assert text in capsys.readouterr().out
  # Without the flag: the A40; an unknown card is refused by the parser.
  assert paper_costs.main(['--rows', path, '--out_dir', out]) == 0
  with open(os.path.join(out, 'paper_costs.json')) as f:
    assert json.load(f)['rows'][0]['gpu_card']['name'] == 'NVIDIA A40'
  with pytest.raises(SystemExit):
    paper_costs.main(['--card', 'B200', '--rows', path])


def test_measured_through_the_command_line_and_a_stale_store(tmp_path, capsys):
  path, _ = _stored_subset(tmp_path, ('dtu_3_freenerf',))
  measured = str(tmp_path / 'results.json')
  with open(measured, 'w') as f:
    json.dump({'device': 'NVIDIA A40', 'steps': {
        'dtu_3_freenerf': {'default': {'median_s': 0.3}, 'highest': {'median_s': 0.6}}}}, f)
  assert paper_costs.main(['--rows', path, '--measured', measured]) == 0
  with open(path) as f:
    result = json.load(f)
  assert result['gpu_measured'] == {'device': 'NVIDIA A40', 'file': measured}
  assert [c['step_s'] for c in result['rows'][0]['gpu'].values()] == [0.3, 0.6]
  # A config whose work changed since the measurement: measure again, says the error.
  result['rows'][0]['rays'] = 1024
  with open(path, 'w') as f:
    json.dump(result, f)
  capsys.readouterr()
  assert paper_costs.main(['--rows', path]) == 2
  assert "stored ['rays'] differ" in capsys.readouterr().err


def test_the_stored_results_are_the_current_estimate():
  """benchmarks/results/paper_costs.{json,md} are the A40 estimate of the stored CPU rows
  (`python -m benchmarks.paper_costs` regenerates them without measuring)."""
  with open(paper_costs.RESULTS) as f:
    stored = json.load(f)
  assert 'gpu_measured' not in stored
  rows = paper_costs.gpu_columns(stored['rows'], 'A40')
  assert rows == stored['rows']
  with open(os.path.join(os.path.dirname(paper_costs.RESULTS), 'paper_costs.md')) as f:
    assert f.read() == paper_costs.markdown(rows, paper_costs.machine_line(stored['machine']))
