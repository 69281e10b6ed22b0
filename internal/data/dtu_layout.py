"""The two DTU folder trees the loader reads, and which one a path is: RegNeRF's (Rectified/scanN/,
Calibration/cal18/, idrmasks/) and the released FreeNeRF configs' (Rectified/images/scanN/,
Rectified/Calibration/cal18/, Rectified/mask/); docs/data.md shows both."""
import dataclasses
import os
from internal.core.errors import DatasetError
from internal.data import dtu

@dataclasses.dataclass(frozen=True)
class Tree:
  """One way DTU is laid out: the scans folder and the default mask folder under its root (the
  cameras are always the scans folder's ../Calibration/cal18, where the loader reads them)."""
  title: str
  scans: str
  masks: str

# The release's first: its scans folder lies inside RegNeRF's.
LAYOUTS = {
    'release': Tree('the FreeNeRF release\'s', os.path.join('Rectified', 'images'),
                    os.path.join('Rectified', 'mask')),
    'regnerf': Tree('RegNeRF\'s', 'Rectified', 'idrmasks'),
}

@dataclasses.dataclass(frozen=True)
class Layout:
  """The folders of a DTU tree: `name` (a key of LAYOUTS), its `root`, the scans folder
  `data_dir` (Config.data_dir), `calibration_dir` and the default `mask_dir`."""
  name: str
  root: str
  data_dir: str
  calibration_dir: str
  mask_dir: str

  def describe(self):
    """One line: which layout, where, and its three folders relative to the root."""
    rel = lambda path: os.path.relpath(path, self.root) + '/'
    return (f'{LAYOUTS[self.name].title}, in {self.root} (scans {rel(self.data_dir)}, '
            f'cameras {rel(self.calibration_dir)}, masks {rel(self.mask_dir)})')

def layout_at(root, name):
  """The `Layout` of tree `name` (a key of LAYOUTS) under `root`, whether or not it exists."""
  tree = LAYOUTS[name]
  data_dir = os.path.normpath(os.path.join(root, tree.scans))
  return Layout(name, os.path.normpath(root), data_dir,
                os.path.dirname(dtu.calibration_path(data_dir, 0)),
                os.path.normpath(os.path.join(root, tree.masks)))

def _holds_scans(folder):
  """True when `folder` has a scanN/ subfolder."""
  if not os.path.isdir(folder):
    return False
  return any(n.startswith('scan') and n[4:].isdigit() and os.path.isdir(os.path.join(folder, n))
             for n in os.listdir(folder))

def _candidate_roots(path, scans):
  """The roots under which `path` is the root itself or a leading part of `scans`
  (ROOT, ROOT/Rectified, ROOT/Rectified/images for the release's)."""
  parts = scans.split(os.sep)
  roots = [path]
  for k in range(1, len(parts) + 1):
    root = path
    for _ in range(k):
      root = os.path.dirname(root)
    if os.path.join(root, *parts[:k]) == path:
      roots.append(root)
  return roots

def find_layout(path, default=None):
  """The `Layout` (absolute paths) of the DTU tree that `path` is the root of, or its Rectified/
  or (the release's) Rectified/images/ folder: the first of LAYOUTS whose scans folder holds
  scanN/ folders.

  When none does: the Layout of tree `default` (a key of LAYOUTS) with `path` as its root, for a
  plan made where the data is not, or, with `default` None, DatasetError naming the folders
  looked in.
  """
  path = os.path.abspath(path)
  looked = []
  for name, tree in LAYOUTS.items():
    for root in _candidate_roots(path, tree.scans):
      layout = layout_at(root, name)
      if _holds_scans(layout.data_dir):
        return layout
      looked.append(layout.data_dir)
  if default is not None:
    return layout_at(path, default)
  raise DatasetError(
      f'{path}: no DTU scan folders (scanN/) in {", ".join(dict.fromkeys(looked))}; pass the '
      'folder that holds Rectified/ (RegNeRF\'s Rectified/scanN/ beside Calibration/ and '
      'idrmasks/, or the release\'s Rectified/images/scanN/; docs/data.md)')
