"""The library's structure: internal/ holds only its layer packages; each package's `May import`
line is the layers before it; no module imports a later layer (but a `__main__` command, which
may import any layer) or forms an import circle; no file is over MAX_LINES lines; no library
module prints (it logs through its own logger; commands print their results)."""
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


def is_command(module):
  """Whether `module` is a command (`python -m internal.PACKAGE`), like train.py: any layer."""
  return module.rsplit('.', 1)[-1] == '__main__'


def later_layer_imports(edges):
  """'A imports B' for each import of a later layer in {module: imported modules}."""
  order = {name: i for i, name in enumerate(internal.LAYERS)}
  wrong = []
  for module, targets in edges.items():
    if layer(module) is None or is_command(module):
      continue
    for target in sorted(targets):
      if layer(target) is not None and order[layer(target)] > order[layer(module)]:
        wrong.append(f'{module} imports {target}')
  return wrong


def import_circles(edges):
  """The import circles of {module: imported modules}, each as [A, B, ..., A]."""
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
  return circles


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
  wrong = later_layer_imports(graph())
  assert not wrong, wrong


def test_only_commands_may_import_any_layer_and_they_still_join_the_circle_check():
  edges = {'internal.data.synthetic.__main__': {'internal.run.cli'},
           'internal.data.synthetic.main': {'internal.run.cli'},  # Not a command: no exemption.
           'internal.data.__main__helpers': {'internal.run.cli'},
           'internal.run.cli': {'internal.core.errors'}}
  assert sorted(later_layer_imports(edges)) == [
      'internal.data.__main__helpers imports internal.run.cli',
      'internal.data.synthetic.main imports internal.run.cli']
  assert 'internal.data.synthetic.__main__' in graph()  # The real command is walked.
  edges['internal.run.cli'] = {'internal.data.synthetic.__main__'}
  assert [sorted(c) for c in import_circles(edges)] == [
      ['internal.data.synthetic.__main__', 'internal.run.cli', 'internal.run.cli']]


def test_no_import_circle():
  circles = import_circles(graph())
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


def config_parameters(path):
  """'file:line name(param)' of every function or lambda in `path` with a parameter named
  `config` or annotated with a Config (`Config`, `configs.Config`, 'Config' as a string)."""
  with open(path) as f:
    tree = ast.parse(f.read(), path)
  found = []
  for node in ast.walk(tree):
    if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
      continue
    args = node.args
    params = args.posonlyargs + args.args + args.kwonlyargs + [
        a for a in (args.vararg, args.kwarg) if a is not None]
    for param in params:
      annotation = ast.unparse(param.annotation) if param.annotation is not None else ''
      if param.arg == 'config' or re.search(r'\bConfig\b', annotation):
        found.append(f'{os.path.relpath(path, ROOT)}:{node.lineno} '
                     f'{getattr(node, "name", "lambda")}({param.arg})')
  return found


def test_no_function_below_the_run_layer_takes_a_config(tmp_path):
  """core, geometry and data take numbers and arrays; the run layer (train_settings) turns a
  Config into them. The walk sees keyword-only parameters, lambdas and annotations too."""
  planted = tmp_path / 'm.py'
  planted.write_text('def f(x, *, config=None):\n  pass\n'
                     "def g(c: 'configs.Config'):\n  pass\n"
                     'h = lambda config: 0\n'
                     'def ok(configuration, settings):\n  pass\n')
  assert [s.split(' ', 1)[1] for s in config_parameters(str(planted))] == [
      'f(config)', 'g(c)', 'lambda(config)']
  below = ('core', 'geometry', 'data')
  takers = [hit for module, path in sorted(modules().items()) if layer(module) in below
            for hit in config_parameters(path)]
  assert not takers, takers


def library_prints(path):
  """'path:line' of each print() call, and of each call through the root logger
  (logging.info(...), logging.basicConfig(...)), in the module at `path`."""
  with open(path) as f:
    tree = ast.parse(f.read(), path)
  found = []
  for node in ast.walk(tree):
    if not isinstance(node, ast.Call):
      continue
    func = node.func
    if isinstance(func, ast.Name) and func.id == 'print':
      found.append(f'{path}:{node.lineno}: print')
    elif (isinstance(func, ast.Attribute) and isinstance(func.value, ast.Name)
          and func.value.id == 'logging' and func.attr in ROOT_LOGGER_CALLS):
      found.append(f'{path}:{node.lineno}: logging.{func.attr}')
  return found


ROOT_LOGGER_CALLS = ('debug', 'info', 'warning', 'warn', 'error', 'exception', 'critical', 'log',
                     'basicConfig')


def test_the_library_logs_instead_of_printing():
  """Library modules log through logging.getLogger(__name__) (internal/run/cli.py shows the
  records in the commands); only `__main__` commands print their results."""
  found = [hit for module, path in modules().items() if not is_command(module)
           for hit in library_prints(path)]
  assert not found, found


def test_the_print_check_sees_prints_and_root_logger_calls(tmp_path):
  path = tmp_path / 'm.py'
  path.write_text('import logging\nlogger = logging.getLogger(__name__)\nlogger.info("fine")\n'
                  'def f():\n  print("x", file=None)\n  logging.warning("y")\n')
  assert library_prints(str(path)) == [f'{path}:5: print', f'{path}:6: logging.warning']


# The only test modules that may import benchmarks/: a benchmark's own test, tests/<name>_test.py
# importing benchmarks.<name>, and the two that test a benchmark through what it calls
# (gpu_tier measures with paper_costs' child; paper_costs counts FLOPs with common's mlp_layers).
# Other tests build their inputs with tests/helpers/ (e.g. train_states.sphere_batch).
BENCHMARK_IMPORTS = {
    'tests/gpu_first_check_test.py': {'benchmarks.gpu_first_check'},
    'tests/gpu_tier_test.py': {'benchmarks.gpu_tier', 'benchmarks.paper_costs'},
    'tests/paper_costs_test.py': {'benchmarks.paper_costs', 'benchmarks.common'},
}


def benchmark_imports(path):
  """The benchmarks modules `path` imports, at any depth ('benchmarks.x' for `from benchmarks
  import x`)."""
  with open(path) as f:
    tree = ast.parse(f.read(), path)
  found = set()
  for node in ast.walk(tree):
    if isinstance(node, ast.Import):
      found |= {a.name for a in node.names if a.name.split('.')[0] == 'benchmarks'}
    elif (isinstance(node, ast.ImportFrom) and node.level == 0 and node.module and
          node.module.split('.')[0] == 'benchmarks'):
      if node.module == 'benchmarks':
        found |= {f'benchmarks.{a.name}' for a in node.names}
      else:
        found.add(node.module)
  return found


def test_tests_import_no_benchmark_but_their_own():
  path_of = lambda *parts: os.path.join(ROOT, *parts)
  for name, allowed in BENCHMARK_IMPORTS.items():  # the list names real files and modules
    assert os.path.isfile(path_of(name)), name
    assert all(os.path.isfile(path_of(*m.split('.')) + '.py') for m in allowed), allowed
  wrong = {}
  for folder, _, files in os.walk(os.path.join(ROOT, 'tests')):
    for file in files:
      if file.endswith('.py'):
        path = os.path.join(folder, file)
        name = os.path.relpath(path, ROOT).replace(os.sep, '/')
        extra = benchmark_imports(path) - BENCHMARK_IMPORTS.get(name, set())
        if extra:
          wrong[name] = sorted(extra)
  assert not wrong, wrong


def test_the_benchmark_import_check_sees_every_form(tmp_path):
  path = tmp_path / 'm.py'
  path.write_text('from benchmarks.common import random_batch\nimport benchmarks.suite as s\n'
                  'def f():\n  from benchmarks import gpu_tier, paper_costs\n'
                  'from internal.run import cli\nimport benchmarking\n')
  assert benchmark_imports(str(path)) == {'benchmarks.common', 'benchmarks.suite',
                                          'benchmarks.gpu_tier', 'benchmarks.paper_costs'}
