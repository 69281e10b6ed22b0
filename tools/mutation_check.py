"""Plants each bug of `tools/mutations.py` in a scratch copy of the project, one at a time, and
runs the quick suite (`pytest -m "not slow"`) on it: a bug is killed when a test fails.

    .venv/bin/python -m tools.mutation_check [--only NAME ...] [--out FILE]

The copy holds the tracked and untracked files of the working tree (not .venv, not .git) and is
made once; the quick suite must pass on it unmutated (else the check stops); each mutation
edits one file there and restores it afterwards. The quick suite runs with `-x`, the mutation's
own test files alone first, so a killed bug costs seconds and a surviving one the whole quick
suite. Writes a Markdown table (default benchmarks/results/mutation_check.md) and exits 1 when
any bug survives. A development tool: nothing in the project imports it.
"""
import os
import shutil
import subprocess
import sys
import tempfile
import time

from internal.run import cli
from tools.mutations import MUTATIONS

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def make_parser():
  parser = cli.parser('python -m tools.mutation_check', __doc__)
  parser.add_argument('--only', nargs='+', default=None, help='mutation names to run')
  parser.add_argument('--out', default=os.path.join(ROOT, 'benchmarks', 'results',
                                                    'mutation_check.md'),
                      help='the Markdown table to write')
  parser.add_argument('--timeout_s', type=float, default=600.0, help='per mutation')
  return parser


def project_files(root):
  """Tracked and untracked-but-not-ignored files of the work tree, relative to root."""
  listed = subprocess.run(['git', 'ls-files', '-co', '--exclude-standard', '-z'], cwd=root,
                          check=True, capture_output=True).stdout.decode()
  return [p for p in listed.split('\0') if p and os.path.isfile(os.path.join(root, p))]


def copy_tree(root, dest):
  for rel in project_files(root):
    os.makedirs(os.path.dirname(os.path.join(dest, rel)), exist_ok=True)
    shutil.copy2(os.path.join(root, rel), os.path.join(dest, rel))


def check_applies(mutation, text):
  """The mutated text, or a ValueError when the original does not occur exactly once."""
  count = text.count(mutation.old)
  if count != 1:
    raise ValueError(f'mutation {mutation.name}: its text occurs {count} times in '
                     f'{mutation.path} (expected once); update tools/mutations.py')
  return text.replace(mutation.old, mutation.new)


def _pytest(copy, targets, timeout_s):
  """(return code, stdout) of the quick suite on `targets` in `copy`, stopping at a failure."""
  command = [sys.executable, '-m', 'pytest', '-q', '-x', '-m', 'not slow', '-p', 'no:cacheprovider',
             *targets]
  try:
    result = subprocess.run(command, cwd=copy, capture_output=True, text=True, timeout=timeout_s,
                            env=dict(os.environ, PYTHONPATH=copy, PYTHONDONTWRITEBYTECODE='1'))
  except subprocess.TimeoutExpired:
    return -1, 'timeout'
  return result.returncode, result.stdout


def run_one(mutation, copy, timeout_s):
  """(killed, seconds, first failing test or '') of one mutation planted in `copy`."""
  path = os.path.join(copy, mutation.path)
  with open(path) as f:
    original = f.read()
  mutated = check_applies(mutation, original)
  first = [os.path.join('tests', name + '.py') for name in mutation.first.split()]
  start = time.perf_counter()
  try:
    with open(path, 'w') as f:
      f.write(mutated)
    # Its own test files first (seconds), then, if they pass, the whole quick suite.
    for targets in (first, ['tests']):
      returncode, output = _pytest(copy, targets, timeout_s)
      if returncode != 0:
        break
  finally:
    with open(path, 'w') as f:
      f.write(original)
  failed = [line.split(' ', 1)[1].split(' - ')[0] for line in output.splitlines()
            if line.startswith(('FAILED ', 'ERROR '))]
  return returncode != 0, time.perf_counter() - start, failed[0] if failed else output[-200:]


def markdown(rows, commit):
  killed = sum(r[1] for r in rows)
  lines = [f'# Mutation check: {killed} of {len(rows)} planted bugs killed by the quick suite',
           '', 'Command: `.venv/bin/python -m tools.mutation_check` (tools/mutations.py), on the '
           f'work tree of commit {commit}.', '',
           '| mutation | kind | file | killed | seconds | first failing test |',
           '|---|---|---|---|---|---|']
  for m, killed_one, seconds, test in rows:
    lines.append(f'| {m.name} | {m.kind} | {m.path} | {"yes" if killed_one else "**no**"} | '
                 f'{seconds:.0f} | {test if killed_one else ""} |')
  return '\n'.join(lines) + '\n'


@cli.main
def main(argv=None):
  args = make_parser().parse_args(argv)
  mutations = [m for m in MUTATIONS if args.only is None or m.name in args.only]
  if not mutations:
    print(f'error: no mutation named {args.only}; see tools/mutations.py', file=sys.stderr)
    return 2
  rows = []
  with tempfile.TemporaryDirectory(prefix='mutation_check_') as copy:
    copy_tree(ROOT, copy)
    for m in mutations:  # Fail before running anything when a text no longer matches.
      with open(os.path.join(copy, m.path)) as f:
        check_applies(m, f.read())
    returncode, output = _pytest(copy, ['tests'], args.timeout_s)
    if returncode != 0:  # Otherwise every mutation would count as killed.
      print('error: the quick suite fails without any mutation; fix it first:\n' + output[-2000:],
            file=sys.stderr)
      return 2
    print('the quick suite passes without mutations', flush=True)
    for i, m in enumerate(mutations, 1):
      killed, seconds, test = run_one(m, copy, args.timeout_s)
      rows.append((m, killed, seconds, test))
      print(f'[{i}/{len(mutations)}] {m.name}: {"killed" if killed else "SURVIVED"} '
            f'({seconds:.0f} s) {test if killed else ""}', flush=True)
  os.makedirs(os.path.dirname(args.out), exist_ok=True)
  with open(args.out, 'w') as f:
    commit = subprocess.run(['git', 'rev-parse', '--short', 'HEAD'], cwd=ROOT, capture_output=True,
                            text=True).stdout.strip()
    f.write(markdown(rows, commit))
  survived = [r[0].name for r in rows if not r[1]]
  print(f'{len(rows) - len(survived)} of {len(rows)} killed; wrote {args.out}'
        + (f'; survived: {", ".join(survived)}' if survived else ''))
  return 1 if survived else 0


if __name__ == '__main__':
  sys.exit(main())
