"""The library's structure: internal/ holds only its layer packages; each package's `May import`
line is the layers before it; no module imports a later layer or forms an import circle; no file
is over MAX_LINES lines."""
import ast
import os
import re

import internal

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
INTERNAL = os.path.join(ROOT, 'internal')
MAX_LINES = 400


def modules():
  """{dotted module name: path} of every module under internal/."""
  found = {}
  for folder, _, files in os.walk(INTERNAL):
    for name in files:
      if name.endswith('.py'):
        path = os.path.join(folder, name)
        dotted = os.path.relpath(path, ROOT)[:-3].replace(os.sep, '.')
        found[dotted[:-len('.__init__')] if dotted.endswith('.__init__') else dotted] = path
  return found


def imports(path, known):
  """The internal modules `path` imports (at any depth of the file: function-level imports too)."""
  with open(path) as f:
    tree = ast.parse(f.read(), path)
  out = set()
  for node in ast.walk(tree):
    if isinstance(node, ast.Import):
      names = [alias.name for alias in node.names]
    elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
      # `from package import module` imports the module; `from module import name`, the module.
      names = [f'{node.module}.{alias.name}' if f'{node.module}.{alias.name}' in known
               else node.module for alias in node.names]
    else:
      continue
    for name in names:
      while name and name not in known:
        name = name.rpartition('.')[0]
      if name and name.startswith('internal.'):
        out.add(name)
  return out


def layer(module):
  parts = module.split('.')
  return parts[1] if len(parts) > 1 else None


def graph():
  known = modules()
  return {m: imports(p, known) - {m} for m, p in known.items()}


def test_internal_holds_only_the_layer_packages():
  entries = sorted(e for e in os.listdir(INTERNAL) if e != '__pycache__')
  assert entries == sorted(internal.LAYERS + ('__init__.py',))
  for package in internal.LAYERS:
    assert os.path.isfile(os.path.join(INTERNAL, package, '__init__.py'))


def test_each_package_declares_the_layers_before_it():
  for index, package in enumerate(internal.LAYERS):
    with open(os.path.join(INTERNAL, package, '__init__.py')) as f:
      doc = ast.get_docstring(ast.parse(f.read()))
    match = re.search(r'^May import: (.*)$', doc, re.M)
    assert match, f'internal/{package}/__init__.py has no "May import:" line'
    declared = re.findall(r'internal\.(\w+)', match.group(1))
    assert declared == list(internal.LAYERS[:index]), (package, declared)


def test_no_module_imports_a_later_layer():
  order = {name: i for i, name in enumerate(internal.LAYERS)}
  wrong = []
  for module, targets in graph().items():
    if layer(module) is None:
      continue
    for target in targets:
      if layer(target) is not None and order[layer(target)] > order[layer(module)]:
        wrong.append(f'{module} imports {target}')
  assert not wrong, wrong


def test_no_import_circle():
  edges = graph()
  state, stack, circles = {}, [], []

  def visit(module):
    state[module] = 'open'
    stack.append(module)
    for target in sorted(edges.get(module, ())):
      if state.get(target) == 'open':
        circles.append(stack[stack.index(target):] + [target])
      elif target not in state:
        visit(target)
    stack.pop()
    state[module] = 'done'
  for module in sorted(edges):
    if module not in state:
      visit(module)
  assert not circles, circles


def test_no_file_is_over_the_line_limit():
  long = {m: n for m, p in modules().items() if (n := sum(1 for _ in open(p))) > MAX_LINES}
  assert not long, long


def test_the_checks_see_imports_inside_functions(tmp_path):
  """The import walk finds function-level imports, so a late import cannot slip past the order."""
  path = tmp_path / 'm.py'
  path.write_text('def f():\n  from internal.run import training\n  import internal.core.models\n')
  found = imports(str(path), modules())
  assert found == {'internal.run.training', 'internal.core.models'}
