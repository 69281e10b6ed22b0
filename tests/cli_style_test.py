"""One command-line style in scripts/, benchmarks/, tools/ and `python -m internal.data.synthetic`: every module
with a `main` builds its parser in `make_parser()`, names itself `python -m MODULE`, spells its
flags with underscores, gives each argument help text and shows its whole docstring in --help."""
import argparse
import glob
import importlib
import os

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MODULES = [f'{folder}.{os.path.basename(path)[:-3]}' for folder in ('scripts', 'benchmarks', 'tools')
           for path in sorted(glob.glob(os.path.join(ROOT, folder, '*.py')))
           if not path.endswith('__init__.py')] + ['internal.data.synthetic.__main__']


@pytest.mark.parametrize('name', MODULES)
def test_every_command_line_has_the_projects_style(name):
  module = importlib.import_module(name)
  if not hasattr(module, 'main'):
    assert not hasattr(module, 'make_parser'), name  # A module of shared pieces only.
    return
  parser = module.make_parser()
  assert parser.prog == 'python -m ' + name.replace('.__main__', '')
  assert parser.formatter_class is argparse.RawDescriptionHelpFormatter, name
  assert parser.description == module.__doc__, name
  shown = parser.format_help()
  for line in module.__doc__.strip().splitlines():
    assert line.rstrip() in shown, (name, line)  # Not cut after the first line.
  for action in parser._actions:  # pylint: disable=protected-access
    if isinstance(action, argparse._HelpAction):  # pylint: disable=protected-access
      continue
    for option in action.option_strings:
      assert '-' not in option.lstrip('-'), f'{name}: {option}: use underscores'
    assert action.help, f'{name}: {action.option_strings or action.dest} has no help text'


def test_every_module_with_a_command_line_is_walked():
  assert 'scripts.study' in MODULES and 'benchmarks.suite' in MODULES
  assert len(MODULES) == len(set(MODULES)) >= 15
