"""Renders videos of the latest checkpoint along the dataset's camera path, the test views or poses.

    python render.py --gin_configs configs/demo.gin [--factor 2] [--path test] [--poses P.npy]
    python render.py --compare_checkpoint_dirs runs/mipnerf runs/freenerf [--factor 2]

Writes <checkpoint_dir>/render_step_<N>/<source>[_factor<K>]/ with <quantity>.mp4 and
<quantity>/<frame>.png for rgb, depth (disparity for LLFF), acc and, with --normals, normals. The
path's settings are `RenderConfig` gin bindings (internal/config/render_config.py); the path is the
Blender orbit, the LLFF spiral or the DTU spiral, chosen by Config.dataset_loader.
--compare_checkpoint_dirs renders the test views of two runs, each with its own saved config.gin
(plus --gin_bindings), into ground truth | first run | second run videos under the second run.
"""
import dataclasses
import os
import time

import numpy as np

from internal.config import render_config
from internal.core.errors import ConfigError
from internal.core.errors import DatasetError
from internal.core import parallel
from internal.data import views as views_lib
from internal.geometry import camera_paths
from internal.run import cli
from internal.run import experiment
from internal.run import render_utils
from internal.run import train_clock
from internal.run import video


def add_flags(parser):
  """render.py's own flags (the path's shape is set by RenderConfig in gin)."""
  parser.add_argument('--path', choices=('dataset', 'test'), default='dataset',
                      help="'dataset': the dataset's camera path; 'test': the test views")
  parser.add_argument('--poses', help='.npy of camera-to-world matrices [N, 4, 4] or [N, 3, 4], '
                      "rendered with the train views' intrinsics and bounds")
  parser.add_argument('--num_frames', type=int, help='frames of the path (RenderConfig.num_frames)')
  parser.add_argument('--factor', type=int, default=1, metavar='K',
                      help='preview: divide h, w and focal by K')
  parser.add_argument('--normals', action='store_true', help='also render normals (slower)')
  parser.add_argument('--compare_checkpoint_dirs', nargs=2, metavar=('MIPNERF_DIR', 'FREENERF_DIR'),
                      help='side-by-side test views of two runs')


def scene_bounds(views):
  """(near, far) scene depths: LLFF's per-view bounds when present (its rays are NDC)."""
  if views.bounds is not None:
    return float(np.min(views.bounds)), float(np.max(views.bounds))
  return views.near, views.far


def frame_views(args, config, rc):
  """(Views to render, output folder name) for --path / --poses."""
  if args.path == 'test':
    return experiment.load_views(config, 'test'), 'test'
  path_config = config
  if rc.path_uses_all_train_views:
    path_config = dataclasses.replace(config, num_train_views=None, train_ids=None)
  train = experiment.load_views(path_config, 'train')
  try:
    if args.poses:
      stem = os.path.splitext(os.path.basename(args.poses))[0]
      poses, name = camera_paths.load_poses(args.poses), f'poses_{stem}'
    else:
      poses, name = camera_paths.build_path(config.dataset_loader, train.c2w,
                                            *scene_bounds(train), rc), 'path'
  except (ValueError, FileNotFoundError) as e:
    raise DatasetError(str(e)) from None
  return views_lib.views_with_cameras(train, poses), name


def preview(views, factor):
  """`views` at 1 / factor resolution; ConfigError on a bad factor."""
  try:
    return views_lib.downscale_views(views, factor)
  except ValueError as e:
    raise ConfigError(f'--factor: {e}') from None


def render_run(config, views, normals, desc='render'):
  """(checkpoint step, iterator over the views' render outputs) of config.checkpoint_dir."""
  model = experiment.build_model(config)
  state = experiment.restore_state(config, model, views)
  step = int(state.step)
  mask_step = train_clock.schedule_step_of(config, step,
                                           train_clock.record_for(config.checkpoint_dir, step))
  render_fn = render_utils.make_render_fn(model, config, compute_normals=normals,
                                           mesh=parallel.make_mesh())
  chunk = render_utils.chunk_size(config, render_fn, state.params, mask_step,
                                  views_lib.image_rays(views, 0))
  return step, render_utils.render_views(render_fn, state.params, mask_step, views, chunk, desc)


def make_writer(folder, config, views, rc):
  """The FrameWriter of a render: depth (disparity for LLFF) over the configured background."""
  depth_mode = rc.depth_mode or ('disparity' if config.dataset_loader == 'llff' else 'depth')
  return video.FrameWriter(folder, depth_mode, views.near, views.far, rc.depth_percentiles,
                           rc.depth_min_acc, 1.0 if config.white_background else 0.0, rc.fps,
                           rc.quality, ndc=views.ray_kind == 'ndc')


def timed(frames, seconds):
  """Yields `frames`, appending each one's render time to the list `seconds`."""
  frames = iter(frames)
  while True:
    start = time.time()
    try:
      out = next(frames)
    except StopIteration:
      return
    seconds.append(time.time() - start)
    yield out


def report_rate(seconds, views, label):
  """Prints and returns the frames per second after the first frame (which compiles)."""
  rate = (len(seconds) - 1) / sum(seconds[1:]) if len(seconds) > 1 else float('nan')
  print(f'{label}: {len(seconds)} frames of {views.h}x{views.w} px, {rate:.2f} frames/s after the '
        f'first ({seconds[0]:.1f} s with compilation).')
  return rate


def write_frames(writer, frames):
  """Adds every frame, then writes the videos (VideoEncodingError names the failed video)."""
  for out in frames:
    writer.add(out)
  writer.finish()
  print(f'Wrote {writer.folder}')


def ground_truth(views, i):
  """rgb and (when the views have depth) distance and acc of test view i, as panels."""
  truth = {'rgb': views.images[i]}
  if views.depths is not None:
    alpha = views.alphas[i] if views.alphas is not None else (views.depths[i] > 0)
    truth.update(distance=views.depths[i], acc=alpha)
  return truth


def compare(args, rc, suffix):
  """Ground truth | first run | second run on the test views, under the second run.

  Every run folder is checked (config.gin, settings, an intact checkpoint folder) before anything
  is rendered.
  """
  if args.gin_configs:
    raise ConfigError('--compare_checkpoint_dirs reads each run\'s config.gin; pass overrides '
                      'with --gin_bindings, not --gin_configs.')
  for run_dir in args.compare_checkpoint_dirs:
    experiment.open_checkpoints(experiment.load_run_config(run_dir, args.gin_bindings)).close()
  runs, rates = [], []
  for run_dir in args.compare_checkpoint_dirs:  # One at a time: gin holds one run's model.
    config = experiment.load_run_config(run_dir, args.gin_bindings)
    views = preview(experiment.load_views(config, 'test'), args.factor)
    step, frames = render_run(config, views, args.normals, desc=os.path.basename(run_dir))
    seconds = []
    runs.append((config, views, step, list(timed(frames, seconds))))
    rates.append(report_rate(seconds, views, run_dir))
  (_, first_views, first_step, _), (config, views, step, _) = runs
  if first_views.c2w.shape != views.c2w.shape or not np.allclose(first_views.c2w, views.c2w,
                                                                  atol=1e-5):
    raise ConfigError('the two runs have different test cameras; bind the same Config.data_dir '
                      'and Config.num_test_views with --gin_bindings.')
  name = f'compare_{os.path.basename(os.path.normpath(args.compare_checkpoint_dirs[0]))}'
  folder = os.path.join(config.checkpoint_dir, f'render_step_{step}',
                        f'{name}_step_{first_step}{suffix}')
  panels = (video.side_by_side([r[3][i] for r in runs], ground_truth(views, i))
            for i in range(views.num_images))
  write_frames(make_writer(folder, config, views, rc), panels)
  return rates


@cli.main
def main(argv=None):
  """The script (returns the frame rate): one `error: ...` line and exit status 1 on bad flags,
  settings, folders or encoding."""
  args, config = experiment.parse_flags(__doc__, argv, add_flags, require_checkpoint_dir=False,
                                        require_data=False, prog='render.py')
  with experiment.matmul_precision(config):
    return _render(args, config)


def _render(args, config):
  """Renders what the flags ask for at Config.matmul_precision; returns the exit status."""
  rc = render_config.RenderConfig()
  if args.num_frames is not None:
    rc = dataclasses.replace(rc, num_frames=args.num_frames)
  if args.num_frames is not None and args.num_frames < 1:
    raise ConfigError(f'--num_frames {args.num_frames} is not allowed; use an integer >= 1.')
  if args.factor < 1:
    raise ConfigError(f'--factor {args.factor} is not allowed; use an integer >= 1.')
  if args.poses and args.path == 'test':
    raise ConfigError('pass either --poses or --path test, not both.')
  suffix = f'_factor{args.factor}' if args.factor != 1 else ''
  if args.compare_checkpoint_dirs:
    return compare(args, rc, suffix)
  experiment.validate(config)
  experiment.open_checkpoints(config).close()  # A mistyped folder fails here, before any work.
  views, name = frame_views(args, config, rc)
  views = preview(views, args.factor)
  step, frames = render_run(config, views, args.normals)
  folder = os.path.join(config.checkpoint_dir, f'render_step_{step}', name + suffix)
  writer = make_writer(folder, config, views, rc)
  if args.path != 'test':
    np.save(os.path.join(folder, 'poses.npy'), views.c2w)
  seconds = []
  write_frames(writer, timed(frames, seconds))
  return report_rate(seconds, views, config.checkpoint_dir)


if __name__ == '__main__':
  main()
