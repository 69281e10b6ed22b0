"""Shared by the scripts/reproduce.py end-to-end tests: tiny-model bindings for every run and a
call of the script that returns its exit status and output."""
from scripts import reproduce

TINY = ['Config.max_steps = 2', 'Config.batch_size = 64', 'Config.print_every = 1',
        'Config.checkpoint_every = 2', 'Config.visualize_every = 0',
        'Config.compute_lpips = False', 'Config.render_chunk_size = 512',
        'MipNerfModel.num_samples = 8', 'MLP.net_depth = 2', 'MLP.net_width = 16',
        'MLP.net_width_condition = 8']


def reproduce_main(capsys, *argv, bindings=()):
  """(exit status, stdout, stderr) of scripts.reproduce with TINY and `bindings` appended."""
  code = reproduce.main(list(argv) + ['--gin_bindings'] + TINY + list(bindings))
  out = capsys.readouterr()
  return code, out.out, out.err
