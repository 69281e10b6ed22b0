"""Float images as the 8-bit pixels that image files store."""
import numpy as np


def to_uint8(image):
  """uint8 [...] of a float image [...] in [0, 1]: clipped, NaN -> 0, rounded half up (in float32,
  plenty for 256 levels)."""
  image = np.nan_to_num(np.asarray(image, np.float32))
  return (np.clip(image, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
