"""The one setup path shared by train.py, eval.py and render.py.

Flags -> Config -> dataset views -> model -> TrainState (fresh or restored) -> jitted functions.
"""
import dataclasses
import logging
import os

import jax

from internal.config import configs
from internal.config import saved_config
from internal.config import validation
from internal.core import errors
from internal.core.errors import ConfigError
from internal.core import models
from internal.core import nerf_model
from internal.core import parallel
from internal.data import blender
from internal.data import dtu
from internal.data import llff
from internal.data.synthetic import scenes as synthetic_scenes
from internal.data.synthetic import writers as synthetic_writers
from internal.data import views as views_lib
from internal.geometry import random_poses
from internal.run import checkpoints
from internal.run import cli
from internal.run import train_utils

log = logging.getLogger(__name__)



def _blender(config, split):
  kwargs = dict(factor=config.factor, white_background=config.white_background)
  if split == 'train':
    kwargs.update(num_train_views=config.num_train_views, train_ids=config.train_ids)
  elif split == 'test':
    kwargs.update(num_test_views=config.num_test_views)
  return blender.load_blender(config.data_dir, split, **kwargs)


def _dtu(config, split):
  if config.dtu_scan is None:
    raise ConfigError('Config.dtu_scan is not set; bind it to a scan number such as 8.')
  return dtu.load_dtu(config.data_dir, split, config.dtu_scan, factor=config.factor,
                      num_train_views=config.num_train_views, train_ids=config.train_ids,
                      test_ids=config.test_ids, light=config.dtu_light,
                      resize_mode=config.dtu_resize_mode, mask_dir=config.dtu_mask_dir)


def _llff(config, split):
  return llff.load_llff(config.data_dir, split, factor=config.factor,
                        num_train_views=config.num_train_views, train_ids=config.train_ids,
                        test_ids=config.test_ids, llff_hold=config.llff_hold)


# Config.dataset_loader -> (config, split) -> Views.
LOADERS = {'blender': _blender, 'dtu': _dtu, 'llff': _llff}


def parse_flags(description, argv=None, extra_flags=None, require_checkpoint_dir=True,
                require_data=True, prog=None):
  """Parses --gin_configs / --gin_bindings (plus script flags), loads and validates the Config.

  `description` (a script's docstring) is shown whole by --help. Nothing is written or compiled
  here. Raises ConfigError naming the first bad setting (see `validate`); argparse exits by
  itself on unknown flags and after --help.
  """
  args = flag_parser(description, extra_flags, prog).parse_args(argv)
  config = configs.load_config(args.gin_configs, args.gin_bindings)
  validate(config, require_checkpoint_dir, require_data)
  return args, config


def flag_parser(description, extra_flags=None, prog=None):
  """The parser of a script's flags (cli.parser): --gin_configs, --gin_bindings and
  `extra_flags(parser)`.

  Flags are spelled with underscores and each has a help text; --help prints `description` as
  written (paragraphs and the indented example commands kept). `prog` is the script's name
  ('train.py'; None: argparse's, the program's file name).
  """
  parser = cli.parser(prog, description)
  parser.add_argument('--gin_configs', nargs='+', action='extend', default=[], metavar='FILE',
                      help='gin files, applied in order')
  parser.add_argument('--gin_bindings', nargs='+', action='extend', default=[], metavar='BINDING',
                      help="extra bindings such as \"Config.max_steps = 100\", applied after "
                      'the files')
  if extra_flags:
    extra_flags(parser)
  return parser


def matmul_precision(config):
  """A context in which jitted functions are traced with Config.matmul_precision's float32
  matrix products (jax.default_matmul_precision); training, evaluation and rendering run in it."""
  return jax.default_matmul_precision(config.matmul_precision)


def validate(config, require_checkpoint_dir=True, require_data=True):
  """Raises ConfigError for the first bad setting of the Config and of the configured model."""
  if config.checkpoint_dir is None and require_checkpoint_dir:
    raise ConfigError('Config.checkpoint_dir is not set; bind it in a gin file or with '
                      '--gin_bindings "Config.checkpoint_dir = \'DIR\'".')
  if config.checkpoint_dir is None:  # render.py --compare reads each run's own folder.
    config = dataclasses.replace(config, checkpoint_dir='.')
  validation.validate_config(config, LOADERS, MODELS, require_data)
  validation.validate_model(build_model(config))


def load_run_config(run_dir, gin_bindings=()):
  """The validated Config of a finished run: its saved `config.gin`, then `gin_bindings`.

  Config.checkpoint_dir becomes `run_dir`. Raises ConfigError when the file is missing or bad.
  """
  path = os.path.join(run_dir, 'config.gin')
  if not os.path.isfile(path):
    raise ConfigError(f'{path} is missing; train.py writes it next to the checkpoints of a run '
                      '(check the folder name)')
  bindings = list(gin_bindings) + [f'Config.checkpoint_dir = {os.path.abspath(run_dir)!r}']
  try:
    config = configs.load_config([path], bindings)
    validate(config)
  except ConfigError as e:
    raise ConfigError(f'{path}: {e}') from None
  return config


def load_views(config, split):
  """Loads `split` of the configured dataset (DatasetError names the file and the fix)."""
  if config.dataset_loader not in LOADERS:
    raise ConfigError(f'Config.dataset_loader = {config.dataset_loader!r} is unknown; use one of '
                      f'{sorted(LOADERS)}.')
  if config.data_dir is None:
    raise ConfigError('Config.data_dir is not set; bind it to a scene folder.')
  ensure_synthetic_scene(config)
  views = LOADERS[config.dataset_loader](config, split)
  if split == 'test' and config.eval_factor > 1:
    try:
      views = views_lib.downscale_views(views, config.eval_factor)
    except ValueError as e:
      raise ConfigError(f'Config.eval_factor = {config.eval_factor}: {e}.') from None
  return views


def ensure_synthetic_scene(config):
  """Generates config.synthetic_scene into an empty or missing data_dir (the demo's first run)."""
  if config.synthetic_scene is None:
    return
  if os.path.isdir(config.data_dir) and os.listdir(config.data_dir):
    return
  # The DTU layout puts scans under <root>/Rectified, cameras under <root>/Calibration.
  root = config.data_dir
  kwargs = {}
  if config.dataset_loader == 'dtu':
    root = os.path.dirname(os.path.normpath(config.data_dir))
    kwargs = {'scan': config.dtu_scan}
  elif config.dataset_loader == 'llff':
    kwargs = {'factors': (config.factor,)}
  log.info(f'Generating synthetic scene {config.synthetic_scene!r} at {config.synthetic_res}px '
           f'into {root} ...')
  synthetic_writers.write_scene(synthetic_scenes.get_scene(config.synthetic_scene), root,
                                config.synthetic_res, fmt=config.dataset_loader, **kwargs)


# Config.model -> the gin-configurable model class.
MODELS = {'mipnerf': models.MipNerfModel, 'nerf': nerf_model.NerfModel}


def build_model(config=None):
  """The gin-configured model of Config.model (MipNerfModel when no config is given)."""
  name = 'mipnerf' if config is None else config.model
  if name not in MODELS:
    raise ConfigError(f'Config.model = {name!r} is unknown; use one of {sorted(MODELS)}.')
  return MODELS[name]()


def patch_setup(config, train_views):
  """(camera.CameraModel, pose pool [M, 4, 4] float32) for RegNeRF's patches, or (None, None) when
  Config.depth_tv_mult is 0. The pool is drawn once, seeded by Config.seed."""
  if config.depth_tv_mult <= 0:
    return None, None
  try:
    pool = random_poses.pose_pool(config.dataset_loader, train_views,
                                  config.random_pose_pool_size, config.seed)
  except ValueError as e:
    raise ConfigError(errors.one_line(e)) from None
  return views_lib.camera_model(train_views), pool


def example_rays(views):
  """A handful of rays of view 0, for parameter initialization."""
  rays = views_lib.image_rays(views, 0)
  return jax.tree_util.tree_map(lambda x: x.reshape(-1, x.shape[-1])[:8], rays)


def fresh_state(model, config, views):
  """A fresh TrainState, initialized under jit (eager init compiles every small op: ~5x slower)."""
  create = jax.jit(lambda rays: train_utils.create_train_state(model, config, rays))
  return create(example_rays(views))


def warn(message):
  """Logs a `warning: ...` line (on stderr in the commands, internal/run/cli.py)."""
  log.warning(f'warning: {message}')


def restore_latest(checkpointer, template, config, quarantine=False):
  """The newest intact checkpoint of `checkpointer` in the structure of `template`, or None.

  Each damaged checkpoint newer than it gets a warning line (and with `quarantine`, train.py's
  case, is moved to <checkpoint_dir>/damaged_checkpoints/). A checkpoint of another model shape
  raises ConfigError naming the settings that differ from the run's saved config.gin.
  """
  def report(state):
    using = 'none' if state is None else f'step {int(state.step)}'
    for step, problem in checkpointer.damaged:
      moved = f'; moved to {checkpointer.quarantine(step)}' if quarantine and state else ''
      warn(f'checkpoint {checkpointer.step_dir(step)} is damaged ({problem}){moved}; using '
           f'{using} instead')
  try:
    state = checkpointer.restore_latest(template)
  except errors.CheckpointMismatchError as e:
    found = saved_config.model_differences(config.checkpoint_dir)
    if not found:
      raise
    raise ConfigError(f'{checkpointer.step_dir(e.step)} was trained with another model: '
                      f'{saved_config.describe_differences(found, config.checkpoint_dir)}; bind '
                      'the saved values or use another Config.checkpoint_dir') from None
  except errors.CheckpointError:
    report(None)
    raise
  report(state)
  return state


def open_checkpoints(config):
  """The run's checkpoints, read-only: a missing folder raises CheckpointError (and is not made)."""
  return checkpoints.Checkpointer(config.checkpoint_dir, config.max_checkpoints, read_only=True)


def restore_state(config, model, views, checkpointer=None):
  """The newest intact checkpoint of config.checkpoint_dir, read-only (eval.py, render.py).

  Raises CheckpointError when the folder or any intact checkpoint is missing (nothing is created).
  """
  own = checkpointer is None
  checkpointer = open_checkpoints(config) if own else checkpointer
  try:
    state = restore_latest(checkpointer, fresh_state(model, config, views), config)
  finally:
    if own:
      checkpointer.close()
  if state is None:
    raise errors.CheckpointError(f'no checkpoint in {checkpointer.directory}; train first with '
                                 'train.py and the same --gin_configs')
  return state


def check_devices(config, mesh):
  """Raises ConfigError unless the batch (and its micro-batches) and the render chunk split over
  the devices and hosts; run before anything is written. Returns the rays per host."""
  try:
    local_batch = parallel.local_batch_size(config.batch_size, mesh)
    if (config.visualize_every or config.eval_at_train_seconds) and config.render_chunk_size:
      parallel.check_divisible(config.render_chunk_size, mesh, 'Config.render_chunk_size')
  except ValueError as e:
    raise errors.ConfigError(str(e)) from None
  if local_batch % config.grad_accum_steps:
    raise errors.ConfigError(f'Config.grad_accum_steps = {config.grad_accum_steps} does not divide '
                             f'the {local_batch} rays per host; use a divisor.')
  return local_batch
