"""One command-line style for train.py, eval.py and render.py: --help shows the script's whole
description, every flag is spelled with underscores and has a help text."""
import argparse

import pytest

import eval as eval_script
import render
import train
from internal.run import experiment

SCRIPTS = [train, eval_script, render]


@pytest.mark.parametrize('script', SCRIPTS, ids=lambda s: s.__name__)
def test_help_shows_the_whole_description(script, capsys):
  with pytest.raises(SystemExit) as info:
    script.main(['--help'])
  assert info.value.code == 0
  out = capsys.readouterr().out
  assert script.__doc__.strip() in out  # every paragraph and example line, unwrapped
  assert len(script.__doc__.strip().splitlines()) > 3


@pytest.mark.parametrize('script', SCRIPTS, ids=lambda s: s.__name__)
def test_every_flag_has_underscores_and_help(script):
  parser = experiment.flag_parser(script.__doc__, script.add_flags)
  actions = [a for a in parser._actions if a.option_strings]  # pylint: disable=protected-access
  assert len(actions) > 3
  for action in actions:
    for flag in action.option_strings:
      assert '-' not in flag.lstrip('-'), flag
    assert action.help and action.help != argparse.SUPPRESS, action.option_strings
