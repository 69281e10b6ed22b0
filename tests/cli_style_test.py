"""One command-line helper (internal/run/cli.py) for every command: its parser shows the whole
docstring, `fail` ends on one `error:` line, `reported` maps typed errors and stops to their
statuses, `log_lines` shows the library's records as the command's lines (once, even when mains
nest or run one after another). Every command of scripts/, benchmarks/, tools/,
`python -m internal.data.synthetic`, train.py, eval.py and render.py builds its parser with the
helper, names itself as the user types it, spells its flags with underscores, gives each argument
help text, and runs its `main` through `cli.main`."""
import argparse
import glob
import importlib
import logging
import os
import signal
import subprocess
import sys

import pytest

import eval as eval_script
import render
import train
from internal.core import errors
from internal.run import cli
from internal.run import experiment

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MODULES = [f'{folder}.{os.path.basename(path)[:-3]}' for folder in ('scripts', 'benchmarks', 'tools')
           for path in sorted(glob.glob(os.path.join(ROOT, folder, '*.py')))
           if not path.endswith('__init__.py')] + ['internal.data.synthetic.__main__']
GIN_SCRIPTS = {'train.py': train, 'eval.py': eval_script, 'render.py': render}
DOC = 'A command.\n\n    python -m scripts.x --flag_a 1\n\nA second paragraph, kept as written.\n'


def check_parser(name, parser, doc):
  """The parser was built by cli.parser for `doc`, and each flag has underscores and help."""
  assert type(parser) is cli.Parser, name  # pylint: disable=unidiomatic-typecheck
  assert parser.formatter_class is argparse.RawDescriptionHelpFormatter, name
  assert parser.description == doc, name
  shown = parser.format_help()
  for line in doc.strip().splitlines():
    assert line.rstrip() in shown, (name, line)  # Not cut after the first line.
  for action in parser._actions:  # pylint: disable=protected-access
    if isinstance(action, argparse._HelpAction):  # pylint: disable=protected-access
      continue
    for option in action.option_strings:
      assert '-' not in option.lstrip('-'), f'{name}: {option}: use underscores'
    assert action.help, f'{name}: {action.option_strings or action.dest} has no help text'


def runs_through_the_helper(main):
  """Whether `main` is the wrapper `cli.main` returns (logging and error exits included)."""
  return main.__code__ is cli.main(lambda: None).__code__ and callable(main.__wrapped__)


@pytest.mark.parametrize('name', MODULES)
def test_every_command_line_has_the_projects_style(name):
  module = importlib.import_module(name)
  if not hasattr(module, 'main'):
    assert not hasattr(module, 'make_parser'), name  # A module of shared pieces only.
    return
  parser = module.make_parser()
  assert parser.prog == 'python -m ' + name.replace('.__main__', '')
  check_parser(name, parser, module.__doc__)
  assert runs_through_the_helper(module.main), f'{name}.main: decorate it with @cli.main'


@pytest.mark.parametrize('prog', sorted(GIN_SCRIPTS))
def test_train_eval_and_render_build_their_flags_with_the_helper(prog, capsys):
  script = GIN_SCRIPTS[prog]
  with pytest.raises(SystemExit) as info:
    script.main(['--help'])
  assert info.value.code == 0
  assert capsys.readouterr().out.startswith(f'usage: {prog} ')  # The name the user types.
  check_parser(prog, experiment.flag_parser(script.__doc__, script.add_flags, prog), script.__doc__)
  assert runs_through_the_helper(script.main), prog


def test_every_module_with_a_command_line_is_walked():
  assert 'scripts.study' in MODULES and 'benchmarks.suite' in MODULES
  assert len(MODULES) == len(set(MODULES)) >= 15


def test_the_helpers_parser_shows_the_whole_docstring(capsys):
  parser = cli.parser('python -m scripts.x', DOC)
  parser.add_argument('--flag_a', help='a flag')
  with pytest.raises(SystemExit) as info:
    parser.parse_args(['--help'])
  assert info.value.code == 0
  out = capsys.readouterr().out
  assert out.startswith('usage: python -m scripts.x') and DOC.strip() in out  # Unwrapped.
  check_parser('x', parser, DOC)
  with pytest.raises(AssertionError):  # The check sees a parser built without the helper.
    check_parser('x', argparse.ArgumentParser(description=DOC,
                                              formatter_class=argparse.RawDescriptionHelpFormatter),
                 DOC)


def test_fail_ends_on_one_error_line_and_status_1():
  with pytest.raises(SystemExit) as info:
    cli.fail('x is missing; pass --y')
  assert info.value.code == 'error: x is missing; pass --y'  # Python prints it, exits 1.
  result = subprocess.run([sys.executable, '-c', 'from internal.run import cli; cli.fail("bad x")'],
                          cwd=ROOT, capture_output=True, text=True, check=False)
  assert (result.returncode, result.stdout, result.stderr) == (1, '', 'error: bad x\n')


@pytest.mark.parametrize('raised, code, line', [
    (errors.ConfigError('Config.x = 0 is not allowed'), 'error: Config.x = 0 is not allowed', ''),
    (errors.Interrupted('SIGTERM at step 4', signal.SIGTERM), 128 + signal.SIGTERM,
     'stopped: SIGTERM at step 4\n'),
    (KeyboardInterrupt(), 128 + signal.SIGINT, 'stopped: SIGINT (Ctrl-C)\n'),
    (OSError(2, 'No such file or directory', 'a.txt'),
     'error: [Errno 2] No such file or directory: \'a.txt\'', ''),
])
def test_reported_maps_each_ending_to_its_status(raised, code, line, capsys):
  with pytest.raises(SystemExit) as info, cli.reported():
    raise raised
  assert info.value.code == code and capsys.readouterr().err == line


def test_reported_lets_other_errors_through():
  with pytest.raises(ZeroDivisionError), cli.reported():
    raise ZeroDivisionError


@cli.main
def _command(lines, argv=None):
  """A command logging through the library's logger; a nested one logs once too."""
  log = logging.getLogger('internal.run.some_module')
  for line in lines:
    log.info(line)
  log.warning('note: a note')
  if argv == ['nested']:
    _command(['inner'])
  if argv == ['fail']:
    raise errors.DatasetError('no such scene')
  return 3


def test_main_shows_the_library_log_as_bare_lines_once(capsys, caplog):
  assert _command(['Resuming from step 2 (x).']) == 3
  assert capsys.readouterr() == ('Resuming from step 2 (x).\n', 'note: a note\n')
  assert not caplog.records  # Not passed on to the root logger (absl's handler would repeat it).
  assert _command(['a'], ['nested']) == 3
  assert capsys.readouterr() == ('a\ninner\n', 'note: a note\nnote: a note\n')  # Not doubled.
  with pytest.raises(SystemExit) as info:
    _command([], ['fail'])
  assert info.value.code == 'error: no such scene'
  assert capsys.readouterr() == ('', 'note: a note\n')  # Still once after several mains.


def test_after_a_command_the_library_logger_is_as_it_was(caplog):
  logger = logging.getLogger('internal')
  before = logger.level, logger.propagate, list(logger.handlers)
  _command(['x'])
  assert (logger.level, logger.propagate, list(logger.handlers)) == before
  logging.getLogger('internal.run.x').warning('warning: seen by the test')
  assert [r.getMessage() for r in caplog.records] == ['warning: seen by the test']


def test_the_library_is_silent_until_logging_is_configured():
  """Library users choose: nothing on stderr (no lastResort line) until they configure logging."""
  code = ('import logging, internal\n'
          'log = logging.getLogger("internal.run.training")\n'
          'log.warning("warning: unseen")\n'
          'logging.basicConfig(format="%(message)s")\n'
          'log.warning("warning: seen")\n')
  result = subprocess.run([sys.executable, '-c', code], cwd=ROOT, capture_output=True, text=True,
                          check=True)
  assert (result.stdout, result.stderr) == ('', 'warning: seen\n')
