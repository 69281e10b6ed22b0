"""Tests of internal/config/gin_setup.py: paper configs load without gin's
false 'Path not found' lines, an include of a missing file is still a one-line error, and every
module with configurables is registered before parsing."""
import glob
import logging
import os
import re
import subprocess
import sys

import pytest

from internal.config import configs
from internal.config import gin_setup

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _gin_lookup_errors(caplog):
  return [r for r in caplog.records if r.getMessage().startswith('Path not found')]


def test_paper_config_loads_without_path_not_found(caplog):
  caplog.set_level(logging.DEBUG)
  config = configs.load_config([os.path.join(configs.CONFIG_DIR, 'dtu_3_freenerf.gin')])
  assert config.max_steps == 43945  # the includes were found
  assert _gin_lookup_errors(caplog) == []


def test_without_the_filter_gin_logs_the_lookups(caplog):
  """The premise: gin itself logs the failed working-directory lookup (so the test above can
  fail)."""
  root = logging.getLogger()
  installed = [f for f in root.filters if isinstance(f, gin_setup.IncludeLookupFilter)]
  for f in installed:
    root.removeFilter(f)
  try:
    caplog.set_level(logging.DEBUG)
    import gin
    gin_setup.register_all()
    gin.clear_config()
    gin.parse_config_files_and_bindings(
        [os.path.join(configs.CONFIG_DIR, 'dtu_3_freenerf.gin')], [], skip_unknown=False)
    assert [r.getMessage() for r in _gin_lookup_errors(caplog)] == [
        'Path not found: dtu.gin', 'Path not found: base.gin', 'Path not found: freenerf.gin']
  finally:
    for f in installed:
      root.addFilter(f)


def test_filter_keeps_records_of_files_found_nowhere(tmp_path):
  (tmp_path / 'here.gin').write_text('')
  keep = gin_setup.IncludeLookupFilter([str(tmp_path)])

  def record(name, msg='Path not found: %s', module_path='/x/gin/resource_reader.py'):
    return logging.LogRecord('root', logging.ERROR, module_path, 1, msg, (name,), None)

  assert not keep.filter(record('here.gin'))  # gin will find it in tmp_path
  assert keep.filter(record('missing.gin'))
  assert keep.filter(record('here.gin', module_path='/x/other.py'))  # not gin's lookup
  assert keep.filter(record('here.gin', msg='something else %s'))


def test_installing_twice_adds_one_filter():
  logger = logging.getLogger('gin_setup_test')
  first = gin_setup.install_log_filter(['/a'], logger)
  assert gin_setup.install_log_filter(['/a'], logger) is first
  assert len(logger.filters) == 1
  logger.removeFilter(first)


def test_missing_include_is_one_line_naming_both_files(tmp_path, caplog):
  path = tmp_path / 'mine.gin'
  path.write_text("# comment include 'not_this.gin'\ninclude 'dtu.gin'\ninclude 'nope.gin'\n")
  with pytest.raises(configs.ConfigError) as error:
    configs.load_config([str(path)])
  message = str(error.value)
  assert '\n' not in message
  assert str(path) in message and "include 'nope.gin'" in message
  assert 'not_this' not in message


def test_nested_missing_include_names_the_including_file(tmp_path):
  (tmp_path / 'inner.gin').write_text("include 'gone.gin'\n")
  outer = tmp_path / 'outer.gin'
  outer.write_text(f"include '{tmp_path / 'inner.gin'}'\n")
  with pytest.raises(gin_setup.MissingIncludeError, match="inner.gin: include 'gone.gin'"):
    gin_setup.check_includes([str(outer)], [configs.CONFIG_DIR])


def test_include_cycle_terminates(tmp_path):
  a, b = tmp_path / 'a.gin', tmp_path / 'b.gin'
  a.write_text(f"include '{b}'\n")
  b.write_text(f"include '{a}'\n")
  gin_setup.check_includes([str(a)], [])


@pytest.mark.slow
def test_train_script_prints_no_lookup_errors_and_one_line_for_a_missing_include(tmp_path):
  bad = tmp_path / 'bad.gin'
  bad.write_text("include 'dtu.gin'\ninclude 'nope.gin'\n")
  code = ('import sys\nfrom internal.run import cli, experiment\nwith cli.reported():\n'
          '  experiment.parse_flags("x", sys.argv[1:], require_checkpoint_dir=False)\n'
          'print("loaded")')
  data = ['--gin_bindings', "Config.data_dir = 'data/dtu/Rectified'", 'Config.dtu_scan = 8']
  ok = subprocess.run([sys.executable, '-c', code, '--gin_configs', 'configs/dtu_3_freenerf.gin']
                      + data, cwd=ROOT, capture_output=True, text=True, timeout=120)
  assert ok.returncode == 0 and 'loaded' in ok.stdout, ok.stderr
  assert 'Path not found' not in ok.stderr
  failed = subprocess.run([sys.executable, '-c', code, '--gin_configs', str(bad)], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
  assert failed.returncode != 0
  lines = [line for line in failed.stderr.splitlines() if line.strip()]
  assert len(lines) == 1 and lines[0].startswith('error: ') and 'nope.gin' in lines[0], lines


def test_registry_lists_every_module_with_configurables():
  registers = re.compile(r'^\s*(@gin\.configurable|gin\.external_configurable\()', re.M)
  found = set()
  for path in glob.glob(os.path.join(ROOT, 'internal', '**', '*.py'), recursive=True):
    with open(path) as f:
      if registers.search(f.read()):
        found.add(os.path.relpath(path, ROOT)[:-3].replace(os.sep, '.'))
  assert found == set(gin_setup.CONFIGURABLE_MODULES) | {'internal.config.configs'}


@pytest.mark.slow
def test_configs_imports_no_model_module_until_it_parses():
  code = ('import sys\nfrom internal.config import configs\n'
          'print(sorted(set(sys.modules) & {"internal.core.models", "internal.core.nerf_model", '
          '"internal.config.render_config", "jax", "flax"}))\n'
          'configs.load_config([], ["MipNerfModel.num_samples = 3", "RenderConfig.fps = 5"])\n'
          'print(sorted(set(sys.modules) & {"internal.core.models", "internal.core.nerf_model", '
          '"internal.config.render_config"}))')
  result = subprocess.run([sys.executable, '-c', code], cwd=ROOT, capture_output=True, text=True,
                          timeout=120)
  assert result.returncode == 0, result.stderr
  assert result.stdout.splitlines() == [
      '[]', "['internal.config.render_config', 'internal.core.models', 'internal.core.nerf_model']"]
