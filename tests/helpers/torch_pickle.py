"""Test-only reader of PyTorch .pth state dicts into numpy, without PyTorch.

Handles both of torch.save's layouts:
- legacy (torch < 1.6): five pickles in a row (magic number, protocol version, system info, the
  object with tensors as persistent storage ids, the list of storage keys) followed by each
  storage's raw bytes, in that key order, each after an 8-byte little-endian element count;
- zip (torch >= 1.6): `<name>/data.pkl` with the same persistent ids and `<name>/data/<key>`
  holding each storage's raw bytes.

Only float/int tensor storages and OrderedDict containers are rebuilt; any other global refuses.
"""
import collections
import pickle
import struct
import zipfile

import numpy as np

LEGACY_MAGIC = 0x1950a86a20f9469cfc6c
STORAGE_DTYPES = {'FloatStorage': np.float32, 'DoubleStorage': np.float64,
                  'HalfStorage': np.float16, 'LongStorage': np.int64, 'IntStorage': np.int32,
                  'ByteStorage': np.uint8}


class _StorageType:
  def __init__(self, name):
    self.dtype = np.dtype(STORAGE_DTYPES[name])


class _TensorRef:
  """A tensor awaiting its storage's bytes: (storage key, offset, size, stride) in elements."""

  def __init__(self, storage, offset, size, stride, *unused):
    self.storage, self.offset, self.size, self.stride = storage, offset, tuple(size), tuple(stride)


def _rebuild_tensor(storage, offset, size, stride, *unused):
  return _TensorRef(storage, offset, size, stride)


class _Unpickler(pickle.Unpickler):
  def find_class(self, module, name):
    if module == 'collections' and name == 'OrderedDict':
      return collections.OrderedDict
    if module == 'torch._utils' and name in ('_rebuild_tensor', '_rebuild_tensor_v2'):
      return _rebuild_tensor
    if module == 'torch' and name in STORAGE_DTYPES:
      return _StorageType(name)
    raise pickle.UnpicklingError(f'unsupported global {module}.{name}')

  def persistent_load(self, pid):
    # ('storage', storage_type, key, location, numel[, view_metadata])
    if pid[0] != 'storage':
      raise pickle.UnpicklingError(f'unsupported persistent id {pid!r}')
    return (str(pid[2]), pid[1].dtype)


def _materialize(tree, storages):
  if isinstance(tree, dict):
    return collections.OrderedDict((k, _materialize(v, storages)) for k, v in tree.items())
  if isinstance(tree, _TensorRef):
    key, dtype = tree.storage
    flat = storages[key]
    itemsize = dtype.itemsize
    view = np.lib.stride_tricks.as_strided(flat[tree.offset:], shape=tree.size,
                                           strides=[s * itemsize for s in tree.stride])
    return np.array(view)
  return tree


def _load_legacy(f):
  if pickle.load(f) != LEGACY_MAGIC:
    raise ValueError('not a legacy torch.save file (bad magic number)')
  pickle.load(f)  # protocol version
  pickle.load(f)  # system info (endianness, type sizes)
  unpickler = _Unpickler(f)
  tree = unpickler.load()
  keys = pickle.load(f)
  dtypes = {}

  def collect(node):
    if isinstance(node, dict):
      for v in node.values():
        collect(v)
    elif isinstance(node, _TensorRef):
      dtypes[node.storage[0]] = node.storage[1]
  collect(tree)
  storages = {}
  for key in keys:
    (count,) = struct.unpack('<q', f.read(8))
    dtype = dtypes[str(key)]
    storages[str(key)] = np.frombuffer(f.read(count * dtype.itemsize), dtype.newbyteorder('<'))
  return _materialize(tree, storages)


def _load_zip(path):
  with zipfile.ZipFile(path) as z:
    pkl = next(n for n in z.namelist() if n.endswith('/data.pkl'))
    prefix = pkl[:-len('data.pkl')]
    with z.open(pkl) as f:
      tree = _Unpickler(f).load()
    refs = []

    def collect(node):
      if isinstance(node, dict):
        for v in node.values():
          collect(v)
      elif isinstance(node, _TensorRef):
        refs.append(node.storage)
    collect(tree)
    storages = {key: np.frombuffer(z.read(f'{prefix}data/{key}'), dtype.newbyteorder('<'))
                for key, dtype in refs}
  return _materialize(tree, storages)


def load_state_dict(path):
  """{name: numpy array} of a .pth state dict saved by torch.save, in either layout."""
  if zipfile.is_zipfile(path):
    return _load_zip(path)
  with open(path, 'rb') as f:
    return _load_legacy(f)
