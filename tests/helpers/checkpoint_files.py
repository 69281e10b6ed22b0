"""Shared by the tests that damage a saved checkpoint on purpose: its array files and a one-bit
corruption."""
import glob
import os


def array_files(run_dir, step):
  """The paths of checkpoint `step`'s array data files in `run_dir`, smallest first."""
  folder = os.path.join(run_dir, 'checkpoints', str(step), 'default')
  return sorted(glob.glob(os.path.join(folder, 'ocdbt.process_0', 'd', '*')), key=os.path.getsize)


def flip_a_bit(path):
  """Flips one bit in the middle of the file at `path` (its size stays the same)."""
  data = bytearray(open(path, 'rb').read())
  data[len(data) // 2] ^= 0x04
  open(path, 'wb').write(data)
