"""Scores renders of the test views: per-image metrics, their costs, and the files eval.py writes.

`Evaluator` renders and scores every test view of a run for given parameters; eval.py uses it on
the latest checkpoint and train.py at the training times of Config.eval_at_train_seconds.
"""
import csv
import glob
import json
import logging
import math
import os
import time

import imageio.v3 as iio
import jax
import numpy as np
import tqdm

from internal.config import saved_config
from internal.core.errors import ConfigError
from internal.core.errors import DatasetError
from internal.core.errors import EvaluationError
from internal.core import image_metrics
from internal.core import lpips
from internal.core import parallel
from internal.data import image_io
from internal.data import views as views_lib
from internal.run import experiment
from internal.run import render_utils
from internal.run import train_clock

log = logging.getLogger(__name__)

# A pixel is a floater when its rendered depth is in front of the true surface by more than
# this fraction of the ray's [near, far].
FLOATER_MARGIN = 0.1


def method_name(config):
  """The method label of a run: Config.method_name, else freenerf (any regularizer) or mipnerf."""
  if config.method_name:
    return config.method_name
  return 'freenerf' if config.freq_reg or config.occ_reg_mult > 0 else 'mipnerf'


def run_info(config, step):
  """What scripts/make_tables.py groups runs by: dataset, method, train views and scene."""
  num_views = config.num_train_views
  if num_views is None and config.train_ids is not None:
    num_views = len(config.train_ids)
  scene = getattr(config, 'dtu_scan', None) or os.path.basename(os.path.normpath(config.data_dir))
  return {'dataset_loader': config.dataset_loader, 'method': method_name(config),
          'num_train_views': num_views, 'scene': scene, 'data_dir': config.data_dir, 'step': step,
          'max_steps': config.max_steps}


def eval_options(config):
  """The metric options used, recorded in metrics.json next to the numbers they produced."""
  return {'compute_lpips': config.compute_lpips,
          'lpips_network': 'vgg16, lin v0.1' if config.compute_lpips else None,
          'lpips_input_range': config.lpips_input_range if config.compute_lpips else None,
          'ssim_window': config.ssim_window,
          'dtu_resize_mode': getattr(config, 'dtu_resize_mode', None)}


def make_lpips_fn(config):
  """The LPIPS callable for `score` (None when disabled); bad options raise ConfigError before
  rendering."""
  if config.ssim_window not in image_metrics.SSIM_WINDOWS:
    raise ConfigError(f'Config.ssim_window = {config.ssim_window!r} is unknown; use one of '
                      f'{image_metrics.SSIM_WINDOWS}.')
  if not config.compute_lpips:
    return None
  if config.lpips_input_range not in lpips.INPUT_RANGES:
    raise ConfigError(f'Config.lpips_input_range = {config.lpips_input_range!r} is unknown; use '
                      f'one of {lpips.INPUT_RANGES}.')
  return lpips.make_lpips_fn(config.lpips_input_range)


def load_pseudo_depths(path, views):
  """Depth maps [N, H, W] that eval.py saved for the same test views of another run.

  The supplement's protocol: a mip-NeRF trained on all views gives pseudo ground-truth depth.
  `path` is that run's checkpoint_dir (its newest eval_step_* folder is used) or an eval folder.
  """
  folders = sorted(glob.glob(os.path.join(path, 'eval_step_*')),
                   key=lambda f: int(f.rsplit('_', 1)[1]))
  folder = folders[-1] if folders else path
  meta = os.path.join(folder, 'metrics.json')
  if not os.path.isfile(meta):
    raise DatasetError(f'Config.pseudo_depth_dir: no {meta}; run eval.py on the all-views run '
                       'first.')
  try:
    with open(meta) as f:
      names = [m['name'] for m in json.load(f)['per_image']]
  except (OSError, ValueError, KeyError, TypeError) as e:
    raise DatasetError(f'{meta}: not a metrics file ({e}); re-run eval.py on the all-views '
                       'run.') from None
  if names != list(views.names):
    raise DatasetError(f'{meta} scores other test views than this run ({names[:3]}... vs '
                       f'{list(views.names)[:3]}...); evaluate both runs on the same split.')
  files = [os.path.join(folder, f'{i:03d}_depth.npy') for i in range(len(names))]
  missing = [f for f in files if not os.path.isfile(f)]
  if missing:
    raise DatasetError(f'{missing[0]} is missing; re-run eval.py on the all-views run.')
  return np.stack([np.load(f) for f in files])


def score(out, views, i, lpips_fn=None, ssim_window='uniform', pseudo_depths=None):
  """Per-image metrics of a rendered test view (object metrics too when the views have masks).

  Depth errors compare the expected depth (ray parameter t) with the scene's true depth where it
  has one, and with a pseudo ground truth from another run when given (over object pixels when
  the views have masks, else over every pixel).
  """
  masks = views.masks
  metrics = {'name': views.names[i]}
  metrics.update(image_metrics.image_metrics_for_view(
      out['rgb'], views.images[i], mask=None if masks is None else masks[i], lpips_fn=lpips_fn,
      ssim_window=ssim_window))
  if views.depths is not None:
    valid = views.depths[i] > 0
    metrics.update(image_metrics.depth_errors(out['distance'], views.depths[i], valid))
    metrics['depth_median_rel'] = image_metrics.depth_median_relative_error(
        out['distance'], views.depths[i], valid)
    if masks is not None:
      metrics['object_depth_median_rel'] = image_metrics.depth_median_relative_error(
          out['distance'], views.depths[i], valid & masks[i])
  if views.depths is not None:
    metrics.update(floater_metrics(out, views.depths[i], views.near, views.far))
  if pseudo_depths is not None:
    valid = np.ones(pseudo_depths[i].shape, bool) if masks is None else masks[i]
    errors = image_metrics.depth_errors(out['distance'], pseudo_depths[i], valid)
    metrics.update({f'pseudo_{k}': v for k, v in errors.items()})
  return metrics


def floater_metrics(out, true_depth, near, far):
  """Near-camera floaters of one view: 'floater_fraction' (pixels with a true depth whose
  rendered depth is > FLOATER_MARGIN (far - near) in front of it) and, when rendered,
  'near_weight' (the fraction of the image's rendered weight in the near span, see
  rendering.near_weight)."""
  valid = true_depth > 0
  metrics = {}
  if valid.any():
    in_front = out['distance'][valid] < true_depth[valid] - FLOATER_MARGIN * (far - near)
    metrics['floater_fraction'] = float(np.mean(in_front))
  if 'near_weight' in out:
    total = float(np.sum(out['acc']))
    metrics['near_weight'] = float(np.sum(out['near_weight']) / total) if total > 0 else 0.0
  return metrics


def save_images(out, views, i, folder):
  depth = (out['distance'] - views.near) / (views.far - views.near)
  stem = os.path.join(folder, f'{i:03d}')
  iio.imwrite(stem + '_rgb.png', image_io.to_uint8(out['rgb']))
  iio.imwrite(stem + '_depth.png', image_io.to_uint8(depth))
  iio.imwrite(stem + '_acc.png', image_io.to_uint8(out['acc']))
  np.save(stem + '_depth.npy', out['distance'].astype(np.float32))  # for pseudo-GT depth


def _undefined(value):
  return value is None or (isinstance(value, float) and math.isnan(value))


def write_results(per_image, summary, folder, info=None, options=None):
  """metrics.json ({run_info, options, mean, per_image}) and metrics.csv (per image, then mean).

  A metric a view does not define (NaN: depth errors of a view without true depth) is written as
  null (JSON has no NaN); the JSON goes to a temporary file first, so a failed write keeps the
  previous one.
  """
  per_image = [{k: None if isinstance(v, float) and not math.isfinite(v) else v
                for k, v in m.items()} for m in per_image]
  path = os.path.join(folder, 'metrics.json')
  with open(path + '.tmp', 'w') as f:
    json.dump({'run_info': info, 'options': options, 'mean': summary, 'per_image': per_image}, f,
              indent=2, allow_nan=False)
  os.replace(path + '.tmp', path)
  keys = []
  for m in per_image:
    keys += [k for k in m if k != 'name' and k not in keys]
  with open(os.path.join(folder, 'metrics.csv'), 'w', newline='') as f:
    writer = csv.writer(f)
    writer.writerow(['name'] + keys)
    for m in per_image:
      writer.writerow([m['name']] + [m.get(k) for k in keys])
    writer.writerow(['mean'] + [summary.get(k) for k in keys])


def mean_metrics(per_image):
  """Mean of every numeric metric over the images that define it (a view without true depth has
  no depth metrics: None or NaN)."""
  keys = []
  for m in per_image:
    keys += [k for k, v in m.items() if k != 'name' and not _undefined(v) and k not in keys]
  return {k: float(np.mean([m[k] for m in per_image if not _undefined(m.get(k))])) for k in keys}


# Rendered outputs that must be finite for the metrics to mean anything.
CHECKED_OUTPUTS = ('rgb', 'acc', 'distance')


def check_finite(out, name, step):
  """Raises EvaluationError when a rendered output of test view `name` has NaN or inf."""
  for key in CHECKED_OUTPUTS:
    if key in out and not np.all(np.isfinite(out[key])):
      raise EvaluationError(f'step {step} renders non-finite {key} for test view {name}; no '
                            'metrics are written (check the run\'s checkpoints and the test '
                            'cameras)')


class Evaluator:
  """Renders and scores the test views of `config`'s scene; compiled once, called per checkpoint.

  Writes <checkpoint_dir>/eval_step_<step>/ (PNGs, depth .npy, metrics.json/csv) and copies the
  metrics beside the checkpoints. The metrics carry their cost: the training time and steps of
  the checkpoint (from train_clock.json) and the render time per image.
  """

  def __init__(self, config, model, mesh=None, progress=True, views=None):
    self.config = config
    self.lpips_fn = make_lpips_fn(config)
    self.views = experiment.load_views(config, 'test') if views is None else views
    self.pseudo_depths = (None if config.pseudo_depth_dir is None else
                          load_pseudo_depths(config.pseudo_depth_dir, self.views))
    near_fraction = None
    num_samples = getattr(model, 'num_samples', None)
    if num_samples:  # The span L_occ acts on: its first M of the S coarse samples.
      near_fraction = min(config.occ_reg_range / num_samples, 1.0)
    self.render_fn = render_utils.make_render_fn(model, config, mesh=mesh or parallel.make_mesh(),
                                                 near_fraction=near_fraction)
    self.progress = progress
    self.render_compile_seconds = None
    self.chunk_size = None  # set by _warm_up (render_utils.chunk_size)

  def _warm_up(self, params, step):
    """Compiles the render function on one chunk, so per-image times are render times."""
    rays = views_lib.image_rays(self.views, 0)
    self.chunk_size = render_utils.chunk_size(self.config, self.render_fn, params, step, rays)
    chunk = jax.tree_util.tree_map(lambda x: np.asarray(x)[:1], rays)
    start = time.perf_counter()
    render_utils.render_image(self.render_fn, params, step, chunk, self.chunk_size)
    self.render_compile_seconds = time.perf_counter() - start

  def __call__(self, params, step, clock_record=None):
    """Scores `params` (trained for `step` steps); returns the mean metrics."""
    config, views = self.config, self.views
    folder = os.path.join(config.checkpoint_dir, f'eval_step_{step}')
    os.makedirs(folder, exist_ok=True)
    mask_step = train_clock.schedule_step_of(config, step, clock_record)
    if self.render_compile_seconds is None:
      self._warm_up(params, mask_step)
    per_image = []
    with tqdm.tqdm(total=views.num_images * views.h * views.w, desc='eval', unit='ray',
                   unit_scale=True, dynamic_ncols=True, disable=not self.progress,
                   leave=False) as bar:
      for i in range(views.num_images):
        start = time.perf_counter()
        out = render_utils.render_image(self.render_fn, params, mask_step,
                                        views_lib.image_rays(views, i), self.chunk_size,
                                        progress=bar.update)
        render_seconds = time.perf_counter() - start
        check_finite(out, views.names[i], step)
        metrics = score(out, views, i, self.lpips_fn, config.ssim_window, self.pseudo_depths)
        metrics['render_seconds'] = render_seconds
        per_image.append(metrics)
        save_images(out, views, i, folder)
    summary = mean_metrics(per_image)
    summary.update(step=step, num_images=views.num_images)
    summary.update(cost_metrics(clock_record, step))
    summary['render_compile_seconds'] = self.render_compile_seconds
    bad = [k for k, v in summary.items() if isinstance(v, float) and not math.isfinite(v)]
    if bad:
      raise EvaluationError(f'step {step}: mean {bad[0]} = {summary[bad[0]]} is not finite; no '
                            'metrics are written')
    info, options = run_info(config, step), eval_options(config)
    for name in (folder, config.checkpoint_dir):  # The latest results also sit beside checkpoints.
      write_results(per_image, summary, name, info, options)
    return summary


def cost_metrics(clock_record, step):
  """What the scored checkpoint cost: training steps and seconds (None when the run has no clock
  record for it), compile and evaluation seconds."""
  record = clock_record or {}
  return {'train_steps': int(step), 'train_seconds': record.get('train_seconds'),
          'compile_seconds': record.get('compile_seconds'),
          'train_eval_seconds': record.get('eval_seconds')}


def evaluate(config, force=False):
  """Scores the newest intact checkpoint of config.checkpoint_dir on every test view; returns the
  mean metrics.

  Checked before anything is rendered or written: the run folder exists (it is never created)
  and, unless `force`, its saved config.gin names the same data (loader and scene).
  """
  experiment.validate(config)
  checkpointer = experiment.open_checkpoints(config)
  try:
    if not force:
      saved_config.check_same_data(config)
    model = experiment.build_model(config)
    evaluator = Evaluator(config, model)
    state = experiment.restore_state(config, model, evaluator.views, checkpointer)
  finally:
    checkpointer.close()
  step = int(state.step)
  record = train_clock.record_for(config.checkpoint_dir, step)
  if record is None:
    log.info(f'note: {config.checkpoint_dir} has no train_clock.json record for step {step}; '
             'the metrics carry no training time.')
  with experiment.matmul_precision(config):
    return evaluator(state.params, step, record)
