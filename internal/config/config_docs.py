"""The configuration reference (docs/configs.md), generated from the code, and the paper configs.

`field_docs(cls)` reads a gin-configurable dataclass's fields from its module's source: name,
type and default as written there, the meaning from the field's trailing comment (plus the
comment-only lines right after it that start with '#   ', its continuation), and the section
from the last comment-only line '# Title.' above it. `markdown()` renders every class of
`CLASSES` and the list of paper configs (`list_configs`); `python -m scripts.config_docs --write`
writes it to docs/configs.md and `--check` fails when the file is out of date.
"""
import ast
import dataclasses
import glob
import inspect
import io
import os
import re
import sys
import tokenize
from typing import Optional

import internal
from internal.config import configs

ROOT = internal.PROJECT_ROOT
DOC_PATH = os.path.join(ROOT, 'docs', 'configs.md')
# (class, module) of every documented configurable, in the order of the document.
CLASSES = (('Config', 'internal.config.configs'), ('MipNerfModel', 'internal.core.models'),
           ('MLP', 'internal.core.models'), ('NerfModel', 'internal.core.nerf_model'),
           ('RenderConfig', 'internal.config.render_config'))
# flax adds these to every Module; they are no settings.
_FLAX_FIELDS = ('parent', 'name')
# configs/{dataset}_{views}_{method}.gin: the paper-table configs.
PAPER_CONFIG = re.compile(r'^(?P<dataset>dtu|llff|blender)_(?P<views>\d+)_(?P<method>[a-z_]+)\.gin$')
# A comment-only line continues the field above it when its text starts with this many spaces.
_CONTINUATION_INDENT = 2


class ConfigDocsError(ValueError):
  """A documented class cannot be read from its source; the message names the class."""


@dataclasses.dataclass(frozen=True)
class FieldDoc:
  """One field: `name`, `type` and `default` as written in the source, its `meaning` (the
  trailing comment, '' when it has none) and `section` (the heading comment above, or '')."""
  name: str
  type: str
  default: str
  meaning: str
  section: str


@dataclasses.dataclass(frozen=True)
class PaperConfig:
  """One paper config file: its file name, dataset, view count, method and train steps."""
  name: str
  dataset: str
  views: int
  method: str
  steps: int

  def line(self):
    """One line: file, dataset, views, method, steps."""
    return (f'{self.name:<28} {self.dataset:<8} {self.views} views  {self.method:<14} '
            f'{self.steps:>6} steps')


def _comments(source):
  """{line: (comment text without '#', comment-only line?)} of a module's source."""
  out = {}
  lines = source.splitlines()
  for token in tokenize.generate_tokens(io.StringIO(source).readline):
    if token.type == tokenize.COMMENT:
      row, col = token.start
      out[row] = (token.string[1:], not lines[row - 1][:col].strip())
  return out


def _class_node(tree, name, module_name):
  for node in tree.body:
    if isinstance(node, ast.ClassDef) and node.name == name:
      return node
  raise ConfigDocsError(f'{module_name}: no top-level class {name}; update config_docs.CLASSES')


def field_docs(cls):
  """[FieldDoc] of the dataclass `cls`, in source order (see the module doc)."""
  module = sys.modules[cls.__module__]
  source = inspect.getsource(module)
  node = _class_node(ast.parse(source), cls.__name__, cls.__module__)
  comments = _comments(source)
  fields = {f.name: f for f in dataclasses.fields(cls) if f.name not in _FLAX_FIELDS}
  statements = {s.lineno: s for s in node.body if isinstance(s, ast.AnnAssign)
                and isinstance(s.target, ast.Name) and s.target.id in fields}
  if not statements:
    raise ConfigDocsError(f'{cls.__module__}.{cls.__name__}: no dataclass fields in its source')
  docs, section, current = [], '', None
  line, end = node.body[0].lineno, max(s.end_lineno for s in statements.values())
  while line <= end or (current is not None and comments.get(line, ('', False))[1]):
    statement = statements.get(line)
    text, comment_only = comments.get(line, ('', False))
    if statement is not None:
      trailing = [comments[r][0].strip() for r in range(statement.lineno, statement.end_lineno + 1)
                  if r in comments and not comments[r][1]]
      default = ('(required)' if statement.value is None else
                 ast.get_source_segment(source, statement.value))
      current = dict(name=statement.target.id, default=default, section=section,
                     type=ast.get_source_segment(source, statement.annotation),
                     meaning=' '.join(trailing))
      docs.append(current)
      line = statement.end_lineno + 1
      continue
    if comment_only and current is not None and text.startswith(' ' * _CONTINUATION_INDENT):
      current['meaning'] = f"{current['meaning']} {text.strip()}".strip()
    elif comment_only:
      section, current = text.strip().rstrip('.'), None
    else:
      current = None
    line += 1
  found = {d['name'] for d in docs}
  docs += [dict(name=f.name, type=getattr(f.type, '__name__', str(f.type)),
                default=repr(f.default), meaning='', section='(inherited)')
           for f in fields.values() if f.name not in found]
  return [FieldDoc(**d) for d in docs]


def list_configs(config_dir=configs.CONFIG_DIR):
  """[PaperConfig] of configs/{dataset}_{views}_{method}.gin, sorted by dataset, views, method.

  Parses every file (so the steps are what the file sets; gin's configuration is cleared).
  """
  found = []
  for path in sorted(glob.glob(os.path.join(config_dir, '*.gin'))):
    match = PAPER_CONFIG.match(os.path.basename(path))
    if match:
      steps = configs.load_config([path]).max_steps
      found.append(PaperConfig(os.path.basename(path), match['dataset'], int(match['views']),
                               match['method'], steps))
  return sorted(found, key=lambda c: (c.dataset, c.views, c.method))


def list_text(paper_configs=None):
  """The paper configs, one `PaperConfig.line()` each (what `train.py --list_configs` prints)."""
  paper_configs = list_configs() if paper_configs is None else paper_configs
  return '\n'.join(c.line() for c in paper_configs)


def _cell(text):
  return text.replace('|', '\\|')


def _first_paragraph(cls):
  doc = inspect.getdoc(cls) or ''
  return ' '.join(doc.split('\n\n')[0].split())


def class_section(cls, module_name):
  """Markdown lines of one class: its docstring's first paragraph and a table per section."""
  path = module_name.replace('.', '/') + '.py'
  lines = [f'## {cls.__name__}', '', f'`{path}`: {_first_paragraph(cls)}']
  previous: Optional[str] = None
  for doc in field_docs(cls):
    if doc.section != previous or not lines[-1].startswith('|'):
      lines += ['', f'### {cls.__name__}: {doc.section}', ''] if doc.section else ['']
      lines += ['| Binding | Type | Default | Meaning |', '|---|---|---|---|']
      previous = doc.section
    lines.append(f'| `{cls.__name__}.{doc.name}` | `{_cell(doc.type)}` | `{_cell(doc.default)}` '
                 f'| {_cell(doc.meaning) or "–"} |')
  return lines + ['']


def markdown(paper_configs=None):
  """The whole docs/configs.md text; `paper_configs` defaults to `list_configs()`."""
  paper_configs = list_configs() if paper_configs is None else paper_configs
  lines = [
      '# Configuration reference', '',
      '<!-- Generated by `python -m scripts.config_docs --write` from the dataclass fields and '
      'their comments; do not edit by hand (tests/config_docs_test.py fails when it is out of '
      'date). -->', '',
      'Every field below can be set in a gin file or on the command line of `train.py`, '
      '`eval.py` and `render.py`: `--gin_bindings "Config.max_steps = 1000" "MLP.net_width = 64"`. '
      'A misspelled name is an error that names it. Defaults are as written in the code; the '
      'paper configs override many of them.', '',
      '## Paper configs', '',
      'The configs of the paper\'s tables are named `configs/{dataset}_{views}_{method}.gin`: '
      '`dataset` is `dtu`, `llff` or `blender` (the file `configs/{dataset}.gin` it includes '
      'holds the data protocol and includes `configs/base.gin`, the optimization and logging '
      'settings the three share), `views` the number of training views and `method` '
      'the method file it includes (`freenerf.gin`, `mipnerf.gin`, `regnerf.gin`; `nerf` and '
      '`freenerf_nerf` are the plain-NeRF model). Other gin files are building blocks or '
      'ablations applied after one of these (`configs/ablations.gin`, `corrected.gin`). '
      '`python -m scripts.config_docs --list` prints this list.', '',
      '| File | Dataset | Views | Method | Steps |', '|---|---|---|---|---|']
  lines += [f'| `{c.name}` | {c.dataset} | {c.views} | {c.method} | {c.steps} |'
            for c in paper_configs]
  lines.append('')
  for name, module_name in CLASSES:
    __import__(module_name)
    lines += class_section(getattr(sys.modules[module_name], name), module_name)
  return '\n'.join(lines)
