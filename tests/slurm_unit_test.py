"""Tests of internal/experiments/slurm.py without a cluster: time limits, the array spec, the sbatch script
(run by bash), job ids, squeue's lines, which runs go into a submission and how the status reads
Slurm's queue; scripts.reproduce --slurm --dry_run and its errors. tests/slurm_test.py runs the
same on a real Slurm."""
import json
import os
import subprocess
import sys

import pytest

from internal.core import errors
from internal.experiments import reproduce_plan
from internal.experiments import run_status
from internal.experiments import slurm
from scripts import reproduce


def test_time_limits_in_slurms_formats():
  assert slurm.time_seconds('90') == 90 * 60  # a bare number is minutes
  assert slurm.time_seconds('10:30') == 10 * 60 + 30
  assert slurm.time_seconds('01:02:03') == 3723
  assert slurm.time_seconds('2-03') == 2 * 86400 + 3 * 3600
  assert slurm.time_seconds('1-00:30') == 86400 + 30 * 60
  assert slurm.time_seconds('1-01:02:03') == 86400 + 3723
  for bad in ('1:2:3:4', 'two hours', '', '1-'):
    with pytest.raises(errors.SlurmError, match='not a Slurm time limit'):
      slurm.time_seconds(bad)
  assert slurm.signal_seconds(None) == slurm.SIGNAL_SECONDS == 120
  assert slurm.signal_seconds('12:00:00') == 120
  assert slurm.signal_seconds('00:02:00') == 30  # a quarter of a short limit
  assert slurm.signal_seconds('0:02') == 1


def test_array_spec():
  assert slurm.array_spec(1) == '0-0'
  assert slurm.array_spec(240, 16) == '0-239%16'
  with pytest.raises(ValueError):
    slurm.array_spec(0)


def _opts(**kw):
  return slurm.Options('reproduce_dtu', **kw)


def test_script_asks_for_what_the_flags_say():
  text = slurm.script_text(['scan8_3_freenerf', 'scan21_3_freenerf'],
                           _opts(partition='gpu', time='1-00:00:00', account='lab',
                                 gpus_per_task=2, max_parallel=4),
                           ['/venv/python', '-m', 'scripts.reproduce', '--out', '/o u t'],
                           '/repo', '/o u t/slurm')
  lines = text.splitlines()
  assert lines[0] == '#!/bin/bash'
  sbatch = [l for l in lines if l.startswith('#SBATCH')]
  assert sbatch == ['#SBATCH --job-name=reproduce_dtu', '#SBATCH --array=0-1%4',
                    '#SBATCH --output=/o u t/slurm/%A_%a.out', '#SBATCH --ntasks=1',
                    '#SBATCH --signal=B:TERM@120', '#SBATCH --partition=gpu',
                    '#SBATCH --time=1-00:00:00', '#SBATCH --account=lab',
                    '#SBATCH --gpus-per-task=2']
  assert lines[-1] == ("exec /venv/python -m scripts.reproduce --out '/o u t' --run_name "
                       '"${RUNS[$SLURM_ARRAY_TASK_ID]}"')
  plain = slurm.script_text(['a'], _opts(gpus_per_task=0), ['p'], '/repo', '/o')
  assert '#SBATCH --array=0-0\n' in plain
  assert not any(word in plain for word in ('--gpus', '--partition', '--time', '--account'))


def test_each_array_task_execs_its_own_run(tmp_path):
  """bash runs the script: task i's process (exec'ed, same pid) gets --run_name RUNS[i]."""
  probe = 'import os, sys; print(os.getpid(), os.getcwd(), sys.argv[1:])'
  text = slurm.script_text(['r0', 'r1', 'r2'], _opts(gpus_per_task=0),
                           [sys.executable, '-c', probe], str(tmp_path), str(tmp_path))
  script = tmp_path / 'job.sbatch'
  script.write_text(text)
  for task in (0, 2):
    process = subprocess.Popen(['bash', str(script)], stdout=subprocess.PIPE, text=True,
                               env=dict(os.environ, SLURM_ARRAY_TASK_ID=str(task)))
    pid, cwd, argv = process.communicate(timeout=60)[0].split(' ', 2)
    assert int(pid) == process.pid  # exec: Slurm's B:TERM reaches the runner itself
    assert cwd == str(tmp_path) and argv.strip() == f"['--run_name', 'r{task}']"


def test_job_ids_of_sbatch():
  assert slurm.parse_job_id('12\n') == '12'
  assert slurm.parse_job_id('12;cluster2\n') == '12'
  assert slurm.parse_job_id('Submitted batch job 77\n') == '77'
  with pytest.raises(errors.SlurmError, match='sbatch printed no job id'):
    slurm.parse_job_id('sbatch: error: Batch job submission failed')


JOBS = [{'job_id': '12', 'runs': ['a', 'b', 'c', 'd']}, {'job_id': '15', 'runs': ['b']}]


def test_queue_lines_map_array_tasks_to_runs():
  text = '\n'.join(['12|0|RUNNING|n1|None', '12|1|COMPLETED|n1|None', '12|2|PENDING||Priority',
                    '15|0|PENDING||JobArrayTaskLimit', '99|0|RUNNING|n2|None',
                    '13|N/A|RUNNING|n1|None', '12|7|PENDING||None', '12|3|CANCELLED|n1|None',
                    'garbage'])
  assert slurm.parse_queue(text, JOBS) == {
      'a': slurm.Task('12_0', 'RUNNING', 'n1', 'None'),
      'c': slurm.Task('12_2', 'PENDING', '', 'Priority'),
      'b': slurm.Task('15_0', 'PENDING', '', 'JobArrayTaskLimit')}
  assert slurm.running(slurm.parse_queue(text, JOBS)) == 1


def _state(status, step=0):
  return run_status.RunState(status, step, 100, None, None, None)


def test_only_runs_neither_done_nor_queued_are_submitted():
  states = [('done', _state('done', 100)), ('interrupted', _state('waiting', 30)),
            ('failed', _state('failed', 10)), ('queued', _state('waiting')),
            ('here', _state('running', 5)), ('new', _state('waiting'))]
  queue = {'queued': slurm.Task('12_3', 'PENDING', '', 'Priority')}
  names, lines = slurm.to_submit(states, queue)
  assert names == ['interrupted', 'failed', 'new']
  assert lines == ['done: done, skipped', 'queued: pending in Slurm (job 12_3), skipped',
                   'here: running in another process, skipped']


def test_status_reads_slurms_queue(tmp_path):
  run_dir = str(tmp_path)
  with open(os.path.join(run_dir, run_status.RUNNING), 'w') as f:
    json.dump({'pid': 1, 'host': 'elsewhere', 'stage': 'train'}, f)
  waiting = _state('waiting', 30)  # another host's marker: the folder alone says waiting
  running = slurm.queued_state(waiting, slurm.Task('12_0', 'RUNNING', 'n1', 'None'), run_dir)
  assert (running.status, running.note, running.step) == ('running', 'train on n1 (Slurm 12_0)', 30)
  pending = slurm.queued_state(waiting, slurm.Task('12_1', 'PENDING', '', 'Priority'), run_dir)
  assert (pending.status, pending.note) == ('waiting',
                                            'pending in Slurm 12_1: Priority, resumes from step 30')
  done = _state('done', 100)
  assert slurm.queued_state(done, slurm.Task('12_2', 'COMPLETING', 'n1', 'None'), run_dir) is done
  assert slurm.queued_state(waiting, None, run_dir) is waiting


def _args(*extra):
  return reproduce.make_parser().parse_args(['--out', 'o', '--dataset', 'dtu'] + list(extra))


def test_slurm_flags_are_checked():
  assert slurm.options(_args(), 'j') is None
  opts = slurm.options(_args('--slurm', '--time', '2:00:00', '--max_parallel', '3'), 'j')
  assert opts == slurm.Options('j', None, '2:00:00', None, 1, 3)  # one GPU a task by default
  for flags, message in ((['--partition', 'p'], '--partition is a Slurm setting: add --slurm'),
                         (['--slurm', '--gpus', '2'], '--gpus is for one machine'),
                         (['--slurm', '--run_name', 'x'], '--run_name is what each array task'),
                         (['--slurm', '--max_parallel', '0'], '--max_parallel 0: pass 1 or more'),
                         (['--slurm', '--gpus_per_task', '-1'], '--gpus_per_task -1'),
                         (['--slurm', '--time', '2h'], '--time 2h: not a Slurm time limit')):
    with pytest.raises(errors.SlurmError, match=message):
      slurm.options(_args(*flags), 'j')


def _blender(tmp_path, *extra):
  """scripts.reproduce's flags of a Blender table of two runs (its data is never read here)."""
  return ['--dataset', 'blender', '--methods', 'freenerf', 'mipnerf', '--scenes', 'spheres',
          '--data_dir', str(tmp_path), '--out', str(tmp_path / 'out')] + list(extra)


def test_dry_run_writes_the_script_of_the_runs_not_done(tmp_path, capsys):
  out = str(tmp_path / 'out')
  os.makedirs(os.path.join(out, 'spheres_8_freenerf'))
  with open(os.path.join(out, 'spheres_8_freenerf', run_status.DONE), 'w') as f:
    f.write('{}')
  assert reproduce.main(_blender(tmp_path, '--slurm', '--partition', 'gpu', '--compile_cache',
                                 str(tmp_path / 'cache'), '--dry_run')) == 0
  path = os.path.join(out, 'slurm', 'reproduce_1.sbatch')
  assert capsys.readouterr().out.splitlines() == [f'wrote {path}', f'sbatch {path}']
  with open(path) as f:
    text = f.read()
  assert 'RUNS=(spheres_8_mipnerf)\n' in text and '#SBATCH --partition=gpu' in text
  assert f'--out {out} --compile_cache {tmp_path / "cache"} --run_name' in text
  assert '#SBATCH --array=0-0\n' in text and '#SBATCH --gpus-per-task=1' in text
  assert os.path.isfile(os.path.join(out, reproduce.PLAN_FILE))  # the tasks read the plan
  assert not os.path.exists(os.path.join(out, 'slurm', slurm.JOBS_FILE))  # nothing submitted


def test_without_sbatch_one_line_says_what_to_do(tmp_path, monkeypatch):
  monkeypatch.setenv('PATH', str(tmp_path / 'empty'))
  with pytest.raises(SystemExit, match=r'^error: sbatch not found: run it on a Slurm login node '
                     r'\(tools/slurm_localhost.sh starts a one-node Slurm here\)$'):
    reproduce.main(_blender(tmp_path, '--slurm'))


def test_a_task_runs_a_run_of_the_saved_plan_only(tmp_path):
  reproduce.main(_blender(tmp_path, '--slurm', '--dry_run'))
  with pytest.raises(SystemExit, match='error: spheres_8_nerf is not a run of the plan in'):
    reproduce.main(['--out', str(tmp_path / 'out'), '--run_name', 'spheres_8_nerf'])


def _stand_in(out, name):
  """A Run of the Blender config whose train.py and eval.py are stand-ins that print its name."""
  config = os.path.join(reproduce_plan.CONFIG_DIR, 'blender_8_freenerf.gin')
  command = (sys.executable, '-c', f'print("ran {name}")')
  return reproduce_plan.Run(name, 'blender', 'spheres', 8, 'freenerf', config,
                            os.path.join(out, name), command, command)


def test_a_task_runs_its_run_only_and_the_last_one_writes_the_tables(tmp_path, capsys):
  out = str(tmp_path)
  runs = [_stand_in(out, 'first'), _stand_in(out, 'second')]
  steps = {runs[0].config: None}
  args = reproduce.make_parser().parse_args(['--out', out, '--run_name', 'second'])
  assert reproduce.run_here(args, runs, steps) == 0
  assert not os.path.exists(runs[0].run_dir)  # the other task's run is left alone
  said = capsys.readouterr().out
  assert _state_of(runs[1]) == 'done' and 'second: started' in said
  assert 'tables not written' not in said  # a run is not done: no tables yet
  args.run_name = 'first'
  assert reproduce.run_here(args, runs, steps) == 0
  said = capsys.readouterr().out
  assert 'first: started' in said and 'second: started' not in said
  assert 'tables not written' in said  # every run done: the tables (here: no metrics to table)


def _state_of(run):
  return run_status.read_state(run.run_dir).status
