"""What a run's saved config.gin says, read without touching the live gin configuration.

train.py writes the resolved bindings of a run to `<checkpoint_dir>/config.gin`. eval.py and
train.py compare them with the configuration at hand: the data a run was trained on (loader and
scene) and, when a checkpoint does not fit the configured model, the model settings that differ.
A setting absent from a file has its class default on both sides.
"""
import dataclasses
import os

import gin
from gin import config as gin_config
from gin import config_parser

from internal.config import configs
from internal.core.errors import ConfigError
from internal.core import models
from internal.core import nerf_model

CONFIG_FILE = 'config.gin'
# Gin selectors whose settings shape the model's parameters.
MODEL_SELECTORS = ('MLP', 'MipNerfModel', 'NerfModel')
CLASSES = {'Config': configs.Config, 'MLP': models.MLP, 'MipNerfModel': models.MipNerfModel,
           'NerfModel': nerf_model.NerfModel}


def parse_bindings(text, source):
  """{'Selector.param': value} of gin binding statements in `text` (includes are not followed)."""
  bindings = {}
  try:
    for statement in config_parser.ConfigParser(text, gin_config.ParserDelegate(skip_unknown=True)):
      if isinstance(statement, config_parser.BindingStatement):
        scope = f'{statement.scope}/' if statement.scope else ''
        bindings[f'{scope}{statement.selector}.{statement.arg_name}'] = statement.value
  except (SyntaxError, ValueError) as e:
    raise ConfigError(f'{source}: cannot be parsed ({" ".join(str(e).split())[:200]})') from None
  return bindings


def read_bindings(run_dir):
  """The bindings of `<run_dir>/config.gin`, or None when the run has no such file."""
  path = os.path.join(run_dir, CONFIG_FILE)
  if not os.path.isfile(path):
    return None
  with open(path) as f:
    return parse_bindings(f.read(), path)


def current_bindings():
  """The bindings of the live gin configuration (what train.py would save now)."""
  return parse_bindings(gin.config_str(), 'the current gin configuration')


def _normalized(value):
  """A comparable form: gin references and callables by name, lists as tuples."""
  if isinstance(value, gin_config.ConfigurableReference):
    return '@' + value.selector.rsplit('.', 1)[-1]
  if callable(value):
    return '@' + getattr(value, '__name__', repr(value))
  if isinstance(value, list):
    return tuple(_normalized(v) for v in value)
  if isinstance(value, tuple):
    return tuple(_normalized(v) for v in value)
  return value


def value_of(bindings, key):
  """The value of 'Selector.param' under `bindings`, else the class default (None if unknown)."""
  if key in bindings:
    return bindings[key]
  selector, _, param = key.rpartition('.')
  cls = CLASSES.get(selector)
  if cls is None:
    return None
  for field in dataclasses.fields(cls):
    if field.name == param:
      if field.default is not dataclasses.MISSING:
        return field.default
      if field.default_factory is not dataclasses.MISSING:
        return field.default_factory()
  return None


def shown(value):
  value = _normalized(value)
  return value if isinstance(value, str) and value.startswith('@') else repr(value)


def differences(saved, current, selectors):
  """[(key, saved value, current value)] of the settings of `selectors` that differ."""
  keys = sorted(k for k in set(saved) | set(current)
                if k.rpartition('.')[0].rsplit('/', 1)[-1] in selectors)
  return [(k, value_of(saved, k), value_of(current, k)) for k in keys
          if _normalized(value_of(saved, k)) != _normalized(value_of(current, k))]


def model_differences(run_dir):
  """Differences of the model settings (and Config.model) between a run's config.gin and now;
  [] when the run has no config.gin."""
  saved = read_bindings(run_dir)
  if saved is None:
    return []
  current = current_bindings()
  found = differences(saved, current, MODEL_SELECTORS)
  if _normalized(value_of(saved, 'Config.model')) != _normalized(value_of(current, 'Config.model')):
    found.insert(0, ('Config.model', value_of(saved, 'Config.model'),
                     value_of(current, 'Config.model')))
  return found


def describe_differences(found, run_dir, limit=3):
  """'MLP.net_width = 64 in RUN/config.gin but 16 now, ...' of `differences` output."""
  path = os.path.join(run_dir, CONFIG_FILE)
  parts = [f'{key} = {shown(was)} in {path} but {shown(now)} now' for key, was, now in
           found[:limit]]
  more = f' (and {len(found) - limit} more)' if len(found) > limit else ''
  return '; '.join(parts) + more


def data_identity(loader, data_dir, dtu_scan):
  """(dataset loader, scene) as run_info names them: the DTU scan, else the data folder's name."""
  scene = dtu_scan if loader == 'dtu' and dtu_scan is not None else (
      os.path.basename(os.path.normpath(data_dir)) if data_dir else None)
  return loader, scene


def check_same_data(config):
  """Raises ConfigError when config's data (loader, scene) is not what the run at
  config.checkpoint_dir was trained on, per its config.gin (no file: nothing to compare)."""
  saved = read_bindings(config.checkpoint_dir)
  if saved is None:
    return
  trained = data_identity(value_of(saved, 'Config.dataset_loader'),
                          value_of(saved, 'Config.data_dir'), value_of(saved, 'Config.dtu_scan'))
  now = data_identity(config.dataset_loader, config.data_dir, config.dtu_scan)
  if trained != now:
    raise ConfigError(
        f'{config.checkpoint_dir} was trained on {trained[0]} scene {trained[1]!r} (its '
        f'{CONFIG_FILE}) but this reads {now[0]} scene {now[1]!r} (Config.data_dir = '
        f'{config.data_dir!r}); bind the run\'s data or another Config.checkpoint_dir, or pass '
        '--force to evaluate anyway')
