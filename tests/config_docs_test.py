"""Tests of internal/config/config_docs.py and scripts/config_docs.py: docs/configs.md is the generated
reference, every field is in it, and the comment parsing reads meanings and sections."""
import dataclasses
import importlib.util
import os
import re
import sys

import pytest

from internal.config import config_docs
from internal.config import configs
from internal.run import experiment
from scripts import config_docs as script

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

SAMPLE = '''"""A sample module."""
import dataclasses
from typing import Optional


@dataclasses.dataclass
class Sample:
  """Sample settings.

  More text.
  """
  # First part.
  rate: float = 2e-3  # The rate.
  size: Optional[int] = None  # Size in pixels; None
  #   keeps the image's (a continuation).
  bare: int = 1
  # Second part.
  mode: str = 'a|b'  # 'a|b' or 'c'.

  # Not a field:
  def method(self):
    return 1
'''


@pytest.fixture()
def sample_class(tmp_path):
  path = tmp_path / 'config_docs_sample.py'
  path.write_text(SAMPLE)
  spec = importlib.util.spec_from_file_location('config_docs_sample', path)
  module = importlib.util.module_from_spec(spec)
  sys.modules['config_docs_sample'] = module
  spec.loader.exec_module(module)
  yield module.Sample
  del sys.modules['config_docs_sample']


@pytest.mark.slow
def test_docs_file_is_up_to_date():
  with open(config_docs.DOC_PATH) as f:
    current = f.read()
  assert current == config_docs.markdown(), (
      'docs/configs.md is out of date: run python -m scripts.config_docs --write')


def test_fields_meanings_defaults_and_sections(sample_class):
  docs = {d.name: d for d in config_docs.field_docs(sample_class)}
  assert list(docs) == ['rate', 'size', 'bare', 'mode']
  assert docs['rate'] == config_docs.FieldDoc('rate', 'float', '2e-3', 'The rate.', 'First part')
  assert docs['size'].meaning == "Size in pixels; None keeps the image's (a continuation)."
  assert docs['bare'].meaning == '' and docs['bare'].section == 'First part'
  assert docs['mode'].section == 'Second part' and docs['mode'].default == "'a|b'"


def test_class_section_escapes_pipes_and_marks_missing_meanings(sample_class):
  text = '\n'.join(config_docs.class_section(sample_class, 'config_docs_sample'))
  assert '### Sample: First part' in text and '### Sample: Second part' in text
  assert "| `Sample.mode` | `str` | `'a\\|b'` | 'a\\|b' or 'c'. |" in text
  assert '| `Sample.bare` | `int` | `1` | – |' in text
  assert 'Sample settings.' in text and 'More text' not in text


@pytest.mark.slow
@pytest.mark.parametrize('name,module', config_docs.CLASSES)
def test_every_dataclass_field_is_documented(name, module):
  cls = getattr(sys.modules[module], name)
  expected = [f.name for f in dataclasses.fields(cls) if f.name not in ('parent', 'name')]
  docs = config_docs.field_docs(cls)
  assert sorted(d.name for d in docs) == sorted(expected)
  text = config_docs.markdown(paper_configs=[])
  for field in expected:
    assert f'`{name}.{field}`' in text


@pytest.mark.parametrize('field,names', [('dataset_loader', experiment.LOADERS),
                                         ('model', experiment.MODELS)])
def test_a_name_settings_meaning_lists_exactly_the_known_names(field, names):
  meaning = {d.name: d.meaning for d in config_docs.field_docs(configs.Config)}[field]
  assert sorted(set(re.findall(r"'([a-z_]+)'", meaning))) == sorted(names), meaning


def test_a_field_added_to_config_shows_up():
  """The generator works from the dataclass: a new field (another developer's) is listed."""
  @dataclasses.dataclass
  class Extended(configs.Config):
    new_setting: int = 3
  Extended.__module__ = 'internal.config.configs'
  Extended.__name__ = 'Config'
  docs = config_docs.field_docs(Extended)
  assert docs[-1] == config_docs.FieldDoc('new_setting', 'int', '3', '', '(inherited)')


def test_list_configs_names_every_paper_config():
  found = config_docs.list_configs()
  names = {c.name for c in found}
  for dataset, views, methods in (('dtu', (3, 6, 9), ('freenerf', 'mipnerf', 'regnerf')),
                                  ('llff', (3, 6, 9), ('freenerf', 'mipnerf', 'regnerf')),
                                  ('blender', (8,), ('freenerf', 'mipnerf'))):
    for v in views:
      for m in methods:
        assert f'{dataset}_{v}_{m}.gin' in names
  assert 'dtu.gin' not in names and 'ablations.gin' not in names
  by_name = {c.name: c for c in found}
  assert by_name['dtu_3_freenerf.gin'].steps == 43945
  assert by_name['blender_8_freenerf_nerf.gin'].method == 'freenerf_nerf'
  line = by_name['llff_6_regnerf.gin'].line()
  assert line.split() == ['llff_6_regnerf.gin', 'llff', '6', 'views', 'regnerf', '139535',
                          'steps']


@pytest.mark.slow
def test_script_check_write_and_list(tmp_path, capsys):
  path = str(tmp_path / 'configs.md')
  assert script.main(['--check', '--path', path]) == 1  # missing
  assert 'error:' in capsys.readouterr().err
  assert script.main(['--write', '--path', path]) == 0
  assert script.main(['--check', '--path', path]) == 0
  with open(path, 'a') as f:
    f.write('hand edit\n')
  assert script.main(['--check', '--path', path]) == 1
  assert 'out of date' in capsys.readouterr().err
  assert script.main(['--list']) == 0
  assert 'dtu_9_mipnerf.gin' in capsys.readouterr().out
