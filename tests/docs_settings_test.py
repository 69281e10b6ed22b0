"""Every setting docs/troubleshooting.md and docs/data.md name exists, every --gin_bindings line of
troubleshooting.md parses (so a renamed field breaks this test, not a user's run). The README's
tested versions: docs_numbers_test.py."""
import dataclasses
import os
import re
import shlex
import sys

import pytest

from internal.config import config_docs
from internal.config import configs

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DOCS = ('troubleshooting.md', 'data.md')
NAME = re.compile(r'\b(Config|MipNerfModel|MLP|NerfModel|RenderConfig)\.([a-z][a-z0-9_]*)')


def _text(name):
  with open(os.path.join(ROOT, 'docs', name)) as f:
    return f.read()


def _fields():
  out = {}
  for name, module in config_docs.CLASSES:
    __import__(module)
    cls = getattr(sys.modules[module], name)
    out[name] = {f.name for f in dataclasses.fields(cls)}
  return out


@pytest.mark.parametrize('doc', DOCS)
def test_every_named_setting_exists(doc):
  fields = _fields()
  named = NAME.findall(_text(doc))
  assert named, doc
  unknown = sorted({f'{c}.{f}' for c, f in named if f not in fields[c]})
  assert unknown == [], f'{doc} names settings that do not exist: {unknown}'


def test_every_binding_line_of_troubleshooting_parses():
  text = _text('troubleshooting.md').replace('\\\n', ' ')  # join continued lines
  lines = [line for line in text.splitlines() if line.startswith('--gin_bindings ')]
  assert len(lines) >= 6
  for line in lines:
    bindings = shlex.split(line, comments=True)[1:]
    assert bindings, line
    configs.load_config([], bindings)  # raises ConfigError on a bad name or value
