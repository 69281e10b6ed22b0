"""TensorBoard event files (tensorboardX: no TensorFlow needed) and the saved resolved config."""
import os

import gin
import numpy as np
import tensorboardX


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
    for name, value in values.items():
      self._writer.add_scalar(prefix + name, float(value), step)

  def image(self, step, name, image):
    """image: [H, W, 3] or [H, W] float in [0, 1]."""
    image = np.clip(np.asarray(image, np.float32), 0, 1)
    if image.ndim == 2:
      image = image[..., None]
    self._writer.add_image(name, image, step, dataformats='HWC')

  def close(self):
    self._writer.flush()
    self._writer.close()
