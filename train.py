"""Trains FreeNeRF (or mip-NeRF) on one scene; resumes from the newest intact checkpoint.

    python train.py --gin_configs configs/demo.gin [--gin_bindings "Config.max_steps = 100"]

Exit status 1 with one `error: ...` line for a bad setting, file or folder (checked before
anything is written), a run folder in use, a run that only skips updates or a failed write;
128 + the signal number after SIGTERM / SIGINT, with a checkpoint of the step it stopped at.
"""
import sys

from internal.config import config_docs
from internal.core import parallel
from internal.run import cli
from internal.run import experiment
from internal.run import training


def add_flags(parser):
  """train.py's own flags: the multi-host start-up and --list_configs."""
  hosts = parser.add_argument_group(
      'multi-host start-up (jax.distributed)',
      'The JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES and JAX_PROCESS_ID environment variables\n'
      'work too; one host needs none of them.')
  hosts.add_argument('--coordinator_address', help='host:port of process 0')
  hosts.add_argument('--num_processes', type=int, help='number of hosts')
  hosts.add_argument('--process_id', type=int, help="this host's index")
  parser.add_argument('--list_configs', action='store_true',
                      help='print the paper configs (file, dataset, views, method, steps) and exit')


@cli.main
def main(argv=None):
  """The script: one `error: ...` line and exit status 1 on bad settings, data or writes;
  128 + the signal number after a SIGTERM / SIGINT (with its checkpoint written)."""
  if '--list_configs' in (sys.argv[1:] if argv is None else argv):  # needs no Config
    print(config_docs.list_text())
    return
  args, config = experiment.parse_flags(__doc__, argv, extra_flags=add_flags, prog='train.py')
  parallel.initialize_distributed(args.coordinator_address, args.num_processes, args.process_id)
  training.train(config)


if __name__ == '__main__':
  main()
