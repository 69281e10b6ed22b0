"""Up-front checks of a whole configuration: every setting's type and allowed values.

The scripts call `validate` right after parsing the gin files, before anything is written or
compiled, so a bad value costs the process start-up and gives one line that names the setting,
its value and what is allowed. The types come from the dataclass annotations of `Config` and of
the gin-configured model classes (new fields are checked too); the ranges are listed here.
"""
import dataclasses
import math
import numbers
import typing

import numpy as np

from internal.config import configs
from internal.core import encoding
from internal.core.errors import ConfigError
from internal.core import freq_reg
from internal.core import image_metrics
from internal.core import losses
from internal.core import lpips
from internal.core import models
from internal.core import nerf_model
from internal.core import schedules
from internal.data import batching
from internal.data import dtu

RAY_SHAPES = ('cone', 'cylinder')
FLOAT32_MAX = float(np.finfo(np.float32).max)


_NOUNS = {bool: 'bool (True or False)', int: 'integer', float: 'number', str: 'string'}


def _type_name(hint):
  """How a type annotation reads in a message: 'an integer', 'a tuple of integers', ..."""
  origin, args = typing.get_origin(hint), typing.get_args(hint)
  if origin is typing.Union:
    names = [_type_name(a) for a in args if a is not type(None)]
    return ' or '.join(names) + (' or None' if type(None) in args else '')
  if origin in (tuple, typing.Tuple):
    if len(args) == 2 and args[1] is Ellipsis:
      return f'a tuple of {_NOUNS.get(args[0], args[0])}s'
    nouns = [_NOUNS.get(a, str(a)) for a in args]
    same = len(set(nouns)) == 1
    return f'a tuple of {len(args)} ' + (nouns[0] + 's' if same else ', '.join(nouns))
  noun = _NOUNS.get(hint, getattr(hint, '__name__', str(hint)))
  return ('an ' if noun[0] in 'aeiou' else 'a ') + noun


def matches(value, hint):
  """True when `value` fits the annotation `hint` (int fits float; bool is not an int)."""
  origin, args = typing.get_origin(hint), typing.get_args(hint)
  if origin is typing.Union:
    return any(matches(value, a) for a in args)
  if hint is type(None):
    return value is None
  if hint is bool:
    return isinstance(value, bool)
  if hint is int:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)
  if hint is float:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)
  if hint is str:
    return isinstance(value, str)
  if origin in (tuple, typing.Tuple):
    if not isinstance(value, (tuple, list)):
      return False
    if len(args) == 2 and args[1] is Ellipsis:
      return all(matches(v, args[0]) for v in value)
    return len(value) == len(args) and all(matches(v, a) for v, a in zip(value, args))
  return True  # Callables, modules, Any: not checked here.


def check_types(obj, name):
  """Raises ConfigError for the first field of dataclass `obj` whose value does not fit its type."""
  hints = typing.get_type_hints(type(obj))
  for field in dataclasses.fields(obj):
    if field.name not in hints or field.name in ('parent', 'name'):  # flax's own fields
      continue
    value = getattr(obj, field.name)
    if not matches(value, hints[field.name]):
      raise ConfigError(f'{name}.{field.name} = {value!r} has the wrong type; it must be '
                        f'{_type_name(hints[field.name])}.')


class _Checker:
  """Range checks of one object's fields; each failure raises ConfigError naming the setting."""

  def __init__(self, obj, name):
    self.obj, self.name = obj, name

  def fail(self, field, allowed):
    value = getattr(self.obj, field)
    raise ConfigError(f'{self.name}.{field} = {value!r} is not allowed; {allowed}.')

  def at_least(self, field, low, optional=False):
    value = getattr(self.obj, field, None)
    if value is None and optional:
      return
    if value is None or not value >= low:
      kind = 'an integer' if isinstance(low, int) else 'a number'
      self.fail(field, f'use {kind} >= {low}' + (' (or None)' if optional else ''))

  def positive(self, field, optional=False, limit=math.inf):
    value = getattr(self.obj, field, None)
    if value is None and optional:
      return
    if value is None or not (value > 0 and math.isfinite(value) and value < limit):
      bound = f' and < {limit:.3g}' if limit < math.inf else ''
      self.fail(field, f'use a finite number > 0{bound}' + (' (or None)' if optional else ''))

  def within(self, field, low, high, low_open=False, optional=False):
    value = getattr(self.obj, field, None)
    if value is None and optional:
      return
    ok = value is not None and (low < value if low_open else low <= value) and value <= high
    if not ok:
      self.fail(field, f'use a number in {"(" if low_open else "["}{low}, {high}]'
                + (' (or None)' if optional else ''))

  def one_of(self, field, choices):
    if getattr(self.obj, field, None) not in tuple(choices):
      self.fail(field, 'use one of ' + ', '.join(repr(c) for c in choices))

  def ids(self, field):
    value = getattr(self.obj, field, None)
    if value is None:
      return
    if len(value) == 0:
      self.fail(field, 'list at least one view id (or None for the split file\'s)')
    if min(value) < 0:
      self.fail(field, 'view ids count from 0')

  def text(self, field, required=None):
    value = getattr(self.obj, field, None)
    if value is None and required is None:
      return
    if value is None:
      raise ConfigError(f'{self.name}.{field} is not set; {required}.')
    if not value.strip():
      self.fail(field, 'use a non-empty folder path (an empty one means the working folder)')


def _check_data(c, config, loaders, model_names, require_data):
  """Config's model and data settings."""
  c.one_of('model', model_names)
  c.one_of('dataset_loader', loaders)
  c.text('data_dir', 'bind it to a scene folder' if require_data else None)
  c.at_least('synthetic_res', 1)
  c.at_least('factor', 1)
  c.at_least('num_train_views', 1, optional=True)
  c.ids('train_ids')
  c.ids('test_ids')
  c.at_least('num_test_views', 1, optional=True)
  if config.dataset_loader == 'dtu':
    if config.dtu_scan is None:
      raise ConfigError('Config.dtu_scan is not set; bind it to a scan number such as 8.')
    c.at_least('dtu_scan', 0)
  c.one_of('dtu_light', dtu.LIGHTS)
  c.one_of('dtu_resize_mode', dtu.RESIZE_MODES)
  c.text('dtu_mask_dir')
  c.at_least('llff_hold', 1, optional=True)
  c.one_of('batching', batching.BATCHING_MODES)
  c.at_least('batch_size', 1)
  c.at_least('grad_accum_steps', 1)
  if config.batch_size % config.grad_accum_steps:
    c.fail('grad_accum_steps', f'use a divisor of Config.batch_size = {config.batch_size}')
  c.at_least('precrop_steps', 0)
  c.within('precrop_fraction', 0, 1, low_open=True)
  c.at_least('render_chunk_size', 1, optional=True)
  c.one_of('matmul_precision', configs.MATMUL_PRECISIONS)


def _check_optimization(c, config):
  """Config's schedule, optimizer, clipping and loss weights."""
  c.at_least('max_steps', 1)
  c.positive('max_train_seconds', optional=True)
  c.at_least('clock_sync_every', 1)
  c.one_of('schedule_clock', schedules.SCHEDULE_CLOCKS)
  if config.schedule_clock == 'seconds' and config.max_train_seconds is None:
    raise ConfigError("Config.schedule_clock = 'seconds' makes the schedules follow the time "
                      'budget; set Config.max_train_seconds.')
  c.one_of('lr_schedule', schedules.LR_SCHEDULES)
  c.positive('lr_init', limit=FLOAT32_MAX)  # The step computes in float32: 1e39 is inf there.
  if config.lr_schedule == 'log_linear':
    c.positive('lr_final', limit=FLOAT32_MAX)
  else:
    c.positive('lr_decay_rate')
    c.at_least('lr_decay_steps', 1)
  c.at_least('lr_delay_steps', 0)
  c.within('lr_delay_mult', 0, 1, low_open=True)
  c.within('adam_beta1', 0, 1)
  c.within('adam_beta2', 0, 1)
  c.positive('adam_eps')
  for field in ('grad_max_val', 'grad_max_norm', 'coarse_loss_mult', 'occ_reg_mult',
                'distortion_mult', 'depth_tv_mult'):
    c.at_least(field, 0.0)
  c.one_of('color_loss_reduction', losses.COLOR_REDUCTIONS)


def _check_regularizers(c, config):
  """Config's FreeNeRF and RegNeRF regularizer settings."""
  if config.freq_reg:
    c.one_of('freq_reg_mode', freq_reg.MODES)
    if (config.freq_reg_end_ratio is None) == (config.freq_reg_end_steps is None):
      raise ConfigError(f'Config.freq_reg_end_ratio = {config.freq_reg_end_ratio!r} and '
                        f'Config.freq_reg_end_steps = {config.freq_reg_end_steps!r}: set exactly '
                        'one of them (the other to None).')
    c.within('freq_reg_end_ratio', 0, 1, optional=True)
    c.at_least('freq_reg_end_steps', 0, optional=True)
    if config.freq_reg_mode == 'fixed':
      c.within('freq_reg_fixed_ratio', 0, 1)
  c.at_least('occ_reg_range', 0)
  c.at_least('occ_wb_range', 0)
  c.positive('depth_tv_mult_final', optional=True)
  c.at_least('depth_tv_anneal_steps', 0)
  c.one_of('depth_tv_type', losses.TV_KINDS)
  c.at_least('depth_tv_acc_weight', 0.0, optional=True)
  if config.depth_tv_mult > 0:
    c.at_least('patch_size', 1)
    c.at_least('patch_batch_size', 1)
    c.at_least('random_pose_pool_size', 1)
  c.at_least('anneal_near_far_steps', 0)
  c.within('anneal_near_far_fraction', 0, 1, low_open=True)
  c.within('anneal_near_far_mid', 0, 1)


def _check_evaluation_and_bookkeeping(c, config):
  """Config's evaluation, seed, checkpoint and logging settings."""
  c.at_least('eval_factor', 1)
  if config.eval_at_train_seconds is not None and (
      not config.eval_at_train_seconds or min(config.eval_at_train_seconds) <= 0):
    c.fail('eval_at_train_seconds', 'list training times in seconds > 0 (or None)')
  c.one_of('lpips_input_range', lpips.INPUT_RANGES)
  c.one_of('ssim_window', image_metrics.SSIM_WINDOWS)
  c.text('pseudo_depth_dir')
  c.at_least('seed', 0)
  c.text('checkpoint_dir', 'bind it in a gin file or with --gin_bindings '
                           '"Config.checkpoint_dir = \'DIR\'"')
  c.at_least('checkpoint_every', 1)
  c.at_least('print_every', 1)
  c.at_least('visualize_every', 0)
  c.at_least('max_checkpoints', 1)
  c.at_least('max_consecutive_skipped_updates', 1)


def validate_config(config, loaders, model_names, require_data=True):
  """Raises ConfigError for the first bad setting of a `Config` (types first, then each group in
  the order of Config's fields).

  Args:
    config: the Config.
    loaders, model_names: the known Config.dataset_loader and Config.model names.
    require_data: Config.data_dir must be set (every script except render.py's --compare).
  """
  check_types(config, 'Config')
  c = _Checker(config, 'Config')
  _check_data(c, config, loaders, model_names, require_data)
  _check_optimization(c, config)
  _check_regularizers(c, config)
  _check_evaluation_and_bookkeeping(c, config)


def validate_mlp(mlp, name='MLP'):
  """Raises ConfigError for the first bad setting of an MLP."""
  check_types(mlp, name)
  c = _Checker(mlp, name)
  c.at_least('net_depth', 1)
  c.at_least('net_width', 1)
  c.at_least('net_depth_condition', 0)
  c.at_least('net_width_condition', 1)
  c.at_least('skip_layer', 1)
  if mlp.num_rgb_channels != 3:  # The loaders, losses and metrics are RGB.
    c.fail('num_rgb_channels', 'the images, losses and metrics are RGB: use 3')
  c.one_of('matmul_dtype', models.MATMUL_DTYPES)
  c.one_of('kernel_init', models.KERNEL_INITS)


def validate_model(model):
  """Raises ConfigError for the first bad setting of a MipNerfModel or NerfModel (and its MLP)."""
  name = type(model).__name__
  check_types(model, name)
  c = _Checker(model, name)
  if isinstance(model, models.MipNerfModel):
    c.at_least('num_levels', 1)
    c.at_least('num_samples', 1)
    c.one_of('ray_shape', RAY_SHAPES)
    c.at_least('resample_padding', 0.0)
    c.one_of('density_noise_scope', models.DENSITY_NOISE_SCOPES)
  if isinstance(model, nerf_model.NerfModel):
    c.at_least('num_coarse_samples', 1)
    c.at_least('num_fine_samples', 0)
  c.at_least('min_deg_point', 0)
  if getattr(model, 'max_deg_point', 0) < getattr(model, 'min_deg_point', 0):
    c.fail('max_deg_point', f'use a value >= {name}.min_deg_point = {model.min_deg_point}')
  c.at_least('deg_view', 0)
  c.one_of('encoding_layout', encoding.LAYOUTS)
  c.at_least('density_noise', 0.0)
  validate_mlp(models.MLP())  # What the model builds when its mlp fields are None (gin's MLP).
