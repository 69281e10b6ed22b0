"""Up-front validation: every shipped configuration passes, and types are read from annotations."""
import dataclasses
import glob
import os
from typing import Optional, Tuple

import pytest

from internal.config import configs
from internal.config import validation
from internal.core import models
from internal.run import experiment

GIN_FILES = sorted(glob.glob(os.path.join(configs.CONFIG_DIR, '*.gin')))
PLACES = ["Config.data_dir = 'data/x'", "Config.checkpoint_dir = 'runs/x'"]


@pytest.mark.parametrize('path', GIN_FILES, ids=os.path.basename)
def test_every_shipped_gin_file_validates(path):
  config = configs.load_config([path], PLACES)
  if config.dataset_loader == 'dtu':
    config = dataclasses.replace(config, dtu_scan=8)
  experiment.validate(config)


def test_the_defaults_validate():
  config = configs.load_config([], PLACES)
  experiment.validate(config)
  assert config.max_consecutive_skipped_updates >= 1


@pytest.mark.parametrize('value, hint, ok', [
    (3, int, True), (True, int, False), (3.0, int, False), ('3', int, False),
    (3, float, True), (2.5, float, True), (False, float, False),
    (None, Optional[int], True), ((1, 2), Optional[Tuple[int, ...]], True),
    ([1, 2], Tuple[int, ...], True), ((1, 'a'), Tuple[int, ...], False),
    ((1.0, 99.0), Tuple[float, float], True), ((1.0,), Tuple[float, float], False),
    ('x', str, True), (1, bool, False), (True, bool, True)])
def test_matches(value, hint, ok):
  assert validation.matches(value, hint) == ok


def test_messages_name_the_setting_its_value_and_what_is_allowed():
  config = dataclasses.replace(configs.load_config([], PLACES), batch_size=True)
  with pytest.raises(configs.ConfigError) as info:
    experiment.validate(config)
  assert str(info.value) == ('Config.batch_size = True has the wrong type; it must be an '
                             'integer.')
  config = dataclasses.replace(configs.load_config([], PLACES), lr_delay_mult=0.0)
  with pytest.raises(configs.ConfigError, match=r'Config.lr_delay_mult = 0.0 .*\(0, 1\]'):
    experiment.validate(config)


def test_render_compare_needs_neither_data_nor_checkpoint_dir():
  experiment.validate(configs.load_config([]), require_checkpoint_dir=False, require_data=False)
  with pytest.raises(configs.ConfigError, match='Config.checkpoint_dir is not set'):
    experiment.validate(configs.load_config([], PLACES[:1]))
  with pytest.raises(configs.ConfigError, match='Config.data_dir is not set'):
    experiment.validate(configs.load_config([], PLACES[1:]))


def test_a_colour_head_that_is_not_rgb_is_refused():
  validation.validate_mlp(models.MLP())
  with pytest.raises(configs.ConfigError,
                     match=r'^MLP.num_rgb_channels = 4 is not allowed; .*RGB'):
    validation.validate_mlp(models.MLP(num_rgb_channels=4))
