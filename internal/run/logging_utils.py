"""TensorBoard event files (tensorboardX: no TensorFlow needed) and the saved resolved config."""
import logging
import os
import struct

import gin
import numpy as np
import tensorboardX
from tensorboardX.proto import event_pb2

# A diverging run logs NaN losses (kept: TensorBoard shows them); tensorboardX would add a warning
# line per value, burying the one line train.py ends with.
logging.getLogger('tensorboardX.x2num').setLevel(logging.ERROR)


def save_gin_config(checkpoint_dir, name='config.gin'):
  """Writes the fully resolved gin configuration next to the checkpoints."""
  os.makedirs(checkpoint_dir, exist_ok=True)
  path = os.path.join(checkpoint_dir, name)
  with open(path, 'w') as f:
    f.write(gin.config_str())
  return path


class SummaryLogger:
  """Scalars and images for TensorBoard under `<checkpoint_dir>/<subdir>`."""

  def __init__(self, checkpoint_dir, subdir='train'):
    self._writer = tensorboardX.SummaryWriter(os.path.join(checkpoint_dir, subdir))

  def scalars(self, step, values, prefix=''):
    """Writes and flushes, so a killed run keeps the scalars logged before the kill."""
    for name, value in values.items():
      self._writer.add_scalar(prefix + name, float(value), step)
    self._writer.flush()

  def image(self, step, name, image):
    """image: [H, W, 3] or [H, W] float in [0, 1]."""
    image = np.clip(np.asarray(image, np.float32), 0, 1)
    if image.ndim == 2:
      image = image[..., None]
    self._writer.add_image(name, image, step, dataformats='HWC')

  def close(self):
    self._writer.flush()
    self._writer.close()


def _records(path):
  """Yields the payloads of a TFRecord file (length, crc, data, crc), skipping a torn tail."""
  with open(path, 'rb') as f:
    while True:
      header = f.read(12)
      if len(header) < 12:
        return
      length = struct.unpack('<Q', header[:8])[0]
      data = f.read(length)
      if len(f.read(4)) < 4 or len(data) < length:
        return
      yield data


def read_scalars(log_dir, tag):
  """{step: value} of one scalar tag from the event files in `log_dir` (no TensorFlow needed)."""
  values = {}
  for name in sorted(os.listdir(log_dir)):
    if 'tfevents' not in name:
      continue
    for payload in _records(os.path.join(log_dir, name)):
      event = event_pb2.Event.FromString(payload)
      for value in event.summary.value:
        if value.tag == tag:
          values[event.step] = value.simple_value
  return values
