"""The numbers README.md and the docs quote are the ones in benchmarks/results/ (each file made by
the command named in its module), and the tested versions are those of constraints.txt and of the
environment the tests run in."""
import importlib.metadata
import json
import os
import re

from packaging import requirements

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RESULTS = os.path.join(ROOT, 'benchmarks', 'results')


def _read(*parts):
  with open(os.path.join(ROOT, *parts)) as f:
    return f.read()


def _result(name):
  return json.loads(_read('benchmarks', 'results', name))


def _flat(text):
  return ' '.join(text.split())


def _pins():
  pins = {}
  for line in _read('constraints.txt').splitlines():
    if line.strip() and not line.startswith('#'):
      name, version = line.strip().split('==')
      pins[name] = version
  return pins


def test_constraints_pin_every_requirement_and_the_readme_lists_them():
  wanted = [requirements.Requirement(line.strip()) for line in _read('requirements.txt').splitlines()
            if line.strip() and not line.startswith('#')]
  pins = _pins()
  section = _flat(_read('README.md').split('## Requirements\n', 1)[1].split('\n## ', 1)[0])
  listed = section.split('tested with, on ', 1)[1].split(': ', 1)[1].split('. ', 1)[0]
  readme = dict(re.findall(r'([A-Za-z][\w-]*) (\d+(?:\.\d+)+)', listed))
  assert readme == pins, 'README.md\'s tested versions differ from constraints.txt'
  for requirement in wanted:
    assert requirement.name in pins, f'constraints.txt does not pin {requirement.name}'
    assert requirement.specifier.contains(pins[requirement.name]), requirement


def test_this_environment_is_the_tested_one():
  """Fails on an environment that is not constraints.txt's: reinstall with `-c constraints.txt`
  (or, after testing other versions on purpose, update constraints.txt and README.md)."""
  installed = {name: importlib.metadata.version(name) for name in _pins()}
  assert installed == _pins()


def test_the_demo_numbers_are_the_measured_ones():
  """README's first command states benchmarks/results/demo.json (`python -m benchmarks.demo_run`)."""
  demo = _result('demo.json')
  minutes, seconds = divmod(round(demo['total_seconds']), 60)
  first = _read('README.md').split('```bash\n', 1)[1].split('\n', 3)[:3]
  comment = _flat(' '.join(first))
  assert f"2 cores of an {demo['machine']['cpu']}" in comment, comment
  assert f'{minutes} min {seconds} s' in comment, comment
  assert f"test PSNR {demo['test_psnr']:.2f} dB" in comment, comment
  assert f"{demo['test_views']} held-out views" in comment, comment


def test_step_memory_figures_are_the_measured_ones():
  """The XLA temporaries of the paper step at k = 1 and 4 micro-batches: step_memory.json
  (`python -m benchmarks.step_memory paper_4096x128 paper_4096x128_accum4 --out ...`)."""
  temps = _result('step_memory.json')['temp_gib']
  sentence = (f"{temps['paper_4096x128']:.2f} GiB of XLA temporaries at k = 1 and "
              f"{temps['paper_4096x128_accum4']:.2f} GiB at k = 4")
  for doc in (('README.md',), ('docs', 'troubleshooting.md')):
    assert sentence in _flat(_read(*doc)), (doc, sentence)


def test_bfloat16_figures_are_the_measured_ones():
  """The side-by-side bfloat16 speed-up (suite.json, `python -m benchmarks.suite`) and its PSNR
  cost (precision_accuracy.json, `python -m benchmarks.precision_accuracy --out ...`)."""
  speedup = _result('suite.json')['derived']['bf16_speedup_side_by_side']
  readme = _flat(_read('README.md'))
  doc = _flat(_read('docs', 'accuracy_vs_time.md'))
  assert f'side by side: {speedup:.2f}x per step at 1024 x 64' in readme
  assert doc.count(f'the benchmark suite measures {speedup:.2f}x') == 2
  accuracy = _result('precision_accuracy.json')
  psnrs = f"({accuracy['float32']['psnr']:.3f} vs {accuracy['bfloat16']['psnr']:.3f} dB)"
  assert psnrs in doc


def test_the_cost_table_is_paper_costs_json():
  """README's cost table states benchmarks/results/paper_costs.json (`python -m
  benchmarks.paper_costs`): the CPU seconds per step and the A40 estimates of each row."""
  rows = {r['config']: r for r in _result('paper_costs.json')['rows']}
  table = {line.split(' | ')[0].lstrip('| '): line.split(' | ')
           for line in _read('README.md').split('## What a paper run costs', 1)[1]
           .split('\n## ', 1)[0].splitlines() if line.startswith('| ') and '_{' in line}
  assert len(table) == 6
  hours = lambda names, p: ' / '.join(f"{rows[n]['gpu'][p]['run_h']:.1f}" for n in names)
  for label, cells in table.items():
    dataset, views, methods = re.match(r'(\w+)_\{?([\d,]+)\}?_\{?([\w,]+)\}?', label).groups()
    names = [f'{dataset}_{v}_{methods.split(",")[0]}' for v in views.split(',')]
    assert cells[4] == f"{rows[names[0]]['step_s']:.1f}", label
    for column, precision in ((6, 'default'), (7, 'highest')):
      bound = rows[names[0]]['gpu'][precision]['bound']
      assert cells[column].rstrip(' |') == f'{hours(names, precision)} h ({bound})', label


def test_the_step_speed_beside_the_release_is_the_measured_one():
  """Ours / release train-step ratios in docs/release_differences.md: release_step.json (the
  scratch-folder drivers named in benchmarks/results/release_step.md)."""
  result = _result('release_step.json')
  lock, paper = result['lockstep_anchor'], result['paper_shape']
  doc = _flat(_read('docs', 'release_differences.md'))
  assert (f"ours / release = {lock['after_fix']['ratio_of_medians']:.3f} stepped in lockstep "
          f"({lock['before_fix']['ratio_of_medians']:.3f} before our MLP ran on rows)") in doc
  assert (f"{paper['ratio_median']:.3f} ({paper['ours_ms'] / 1e3:.1f} vs "
          f"{paper['release_ms'] / 1e3:.1f} s per step)") in doc
  assert abs(paper['ratio_median'] - paper['ours_ms'] / paper['release_ms']) < 1e-12  # one rep
