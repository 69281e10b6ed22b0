"""Every RenderConfig field reaches what it sets: the camera path builders
(internal/geometry/camera_paths.py) and render.py's train views and frame writer; gin bindings set it."""
import dataclasses
import types

import numpy as np
import pytest

import render
from internal.config import configs
from internal.config import render_config
from internal.data.synthetic import scenes
from internal.data.synthetic import writers
from internal.geometry import camera_paths
from internal.geometry import poses as poses_lib

DEFAULT = render_config.RenderConfig(num_frames=8)
# The fields the tests below set (a new field needs a test that shows it takes effect).
EXERCISED = {'num_frames', 'num_rotations', 'path_uses_all_train_views', 'orbit_radius',
             'orbit_elevation_deg', 'spiral_rotations', 'spiral_radius_percentile',
             'spiral_focus_dt', 'dtu_radius', 'dtu_elevation_deg', 'dtu_distance_scale',
             'dtu_depth_amplitude', 'fps', 'quality', 'depth_mode', 'depth_percentiles',
             'depth_min_acc'}


def orbit_rig():
  """Blender- and DTU-like cameras: 8 on a 30-degree orbit of radius 4, looking at the origin."""
  return camera_paths.orbit_path(4.0, 30.0, 8, start_azimuth_deg=5.0)


def forward_rig():
  """LLFF-like cameras on a jittered patch of the z = 0 plane, looking along -z."""
  rng = np.random.default_rng(0)
  eyes = np.concatenate([rng.uniform(-1, 1, (12, 2)) * [0.6, 0.4], rng.normal(0, 0.05, (12, 1))],
                        axis=1)
  targets = eyes + np.array([0.0, 0.0, -10.0]) + rng.normal(0, 0.3, (12, 3))
  return np.stack([poses_lib.look_at(e, t, up=(0, 1, 0)) for e, t in zip(eyes, targets)])


# Config.dataset_loader -> (train cameras, near, far).
RIGS = {'blender': (orbit_rig, 2.0, 6.0), 'dtu': (orbit_rig, 0.5, 3.5),
        'llff': (forward_rig, 1.0, 9.0)}


def path(loader, **fields):
  rig, near, far = RIGS[loader]
  return camera_paths.build_path(loader, rig(), near, far, dataclasses.replace(DEFAULT, **fields))


@pytest.mark.parametrize('loader,field,value', [
    ('blender', 'num_rotations', 2.0), ('blender', 'orbit_radius', 3.0),
    ('blender', 'orbit_elevation_deg', 45.0),
    ('llff', 'spiral_rotations', 1.0), ('llff', 'spiral_radius_percentile', 50.0),
    ('llff', 'spiral_focus_dt', 0.5),
    ('dtu', 'num_rotations', 2.0), ('dtu', 'dtu_radius', 0.5), ('dtu', 'dtu_elevation_deg', 10.0),
    ('dtu', 'dtu_distance_scale', 1.5), ('dtu', 'dtu_depth_amplitude', 0.2)])
def test_each_path_field_changes_its_datasets_path(loader, field, value):
  assert not np.allclose(path(loader, **{field: value}), path(loader))


def test_path_fields_mean_what_they_say():
  assert all(path(loader, num_frames=5).shape == (5, 4, 4) for loader in RIGS)
  orbit = path('blender', orbit_radius=3.0, orbit_elevation_deg=45.0)
  assert camera_paths.orbit_parameters(orbit) == pytest.approx((3.0, 45.0))
  assert camera_paths.orbit_parameters(path('blender')) == pytest.approx((4.0, 30.0))
  np.testing.assert_allclose(path('llff', num_rotations=3.0), path('llff'))  # spiral_rotations'


def test_writer_fields_reach_the_frame_writer(tmp_path):
  config = types.SimpleNamespace(dataset_loader='llff', white_background=False)
  views = types.SimpleNamespace(near=0.0, far=1.0, ray_kind='ndc')
  rc = render_config.RenderConfig(fps=12, quality=5, depth_percentiles=(5.0, 95.0),
                                  depth_min_acc=0.25)
  writer = render.make_writer(str(tmp_path / 'a'), config, views, rc)
  assert (writer.fps, writer.quality, writer.percentiles, writer.min_acc) == (
      12, 5, (5.0, 95.0), 0.25)
  assert writer.depth_mode == 'disparity' and writer.ndc  # depth_mode None: disparity for LLFF
  depth = dataclasses.replace(rc, depth_mode='depth')
  assert render.make_writer(str(tmp_path / 'b'), config, views, depth).depth_mode == 'depth'


def test_path_uses_all_train_views(tmp_path, monkeypatch):
  writers.write_scene(scenes.get_scene('spheres'), str(tmp_path), 8, num_train=5, num_val=1,
                      num_test=1)
  config = configs.load_config([], [f"Config.data_dir = '{tmp_path}'",
                                    'Config.train_ids = (0, 3)'])
  cameras, build = [], camera_paths.build_path

  def counting_build(loader, c2w_train, *rest):
    cameras.append(len(c2w_train))
    return build(loader, c2w_train, *rest)

  monkeypatch.setattr(camera_paths, 'build_path', counting_build)
  args = types.SimpleNamespace(path='dataset', poses=None)
  for uses_all in (False, True):
    rc = dataclasses.replace(DEFAULT, path_uses_all_train_views=uses_all)
    render.frame_views(args, config, rc)
  assert cameras == [2, 5]


def test_gin_bindings_set_the_fields():
  configs.load_config([], ['RenderConfig.fps = 12', "RenderConfig.depth_mode = 'depth'",
                           'RenderConfig.dtu_radius = 0.5'])
  rc = render_config.RenderConfig()
  assert (rc.fps, rc.depth_mode, rc.dtu_radius) == (12, 'depth', 0.5)


def test_every_field_is_exercised():
  assert {f.name for f in dataclasses.fields(render_config.RenderConfig)} == EXERCISED
