"""Training batches: every ray of a split as flat arrays, random batches of them, and prefetching.

`RayDataset.from_views` flattens the rays of `views.image_rays`; `BatchSampler` draws batches of
it with its own seeded random generator; `Prefetcher` makes them in a background thread.
"""
import dataclasses
import queue
import threading

import jax
import numpy as np

from internal.data import views as views_lib
from internal.geometry import rays as rays_lib


@dataclasses.dataclass(frozen=True)
class RayDataset:
  """Every ray of a split as flat arrays; image k owns rows [k * h * w, (k + 1) * h * w).

  Attributes:
    rays: `Rays` with leading dim [num_images * h * w].
    rgb: [num_images * h * w, 3] target colours.
    num_images, h, w: the per-image structure of the rows.
  """
  rays: rays_lib.Rays
  rgb: np.ndarray
  num_images: int
  h: int
  w: int

  @property
  def pixels_per_image(self):
    return self.h * self.w

  @classmethod
  def from_views(cls, views):
    """Builds the flat rays [N * H * W, ...] of `views` (row-major per image)."""
    per_image = [views_lib.image_rays(views, i) for i in range(views.num_images)]
    rays = jax.tree.map(lambda *xs: np.concatenate([x.reshape(-1, x.shape[-1]) for x in xs]),
                        *per_image)
    rgb = views.images.reshape(-1, 3)
    return cls(rays=rays, rgb=rgb, num_images=views.num_images, h=views.h, w=views.w)

  def gather(self, indices):
    """The `Batch` of flat row indices [B] (numpy arrays with leading dim [B])."""
    return rays_lib.Batch(rays=jax.tree.map(lambda x: x[indices], self.rays),
                          rgb=self.rgb[indices])


BATCHING_MODES = ('single_image', 'all_images')


def centre_crop_pixels(h, w, fraction):
  """Flat pixel indices [n] (row-major) of the centre crop NeRF's precrop samples from: rows
  [h // 2 - dh, h // 2 + dh) with dh = max(1, int(h // 2 * fraction)), and likewise columns."""
  if not 0 < fraction <= 1:
    raise ValueError(f'precrop_fraction must be in (0, 1], got {fraction}')
  dh, dw = max(1, int(h // 2 * fraction)), max(1, int(w // 2 * fraction))
  rows = np.arange(max(0, h // 2 - dh), min(h, h // 2 + dh))
  cols = np.arange(max(0, w // 2 - dw), min(w, w // 2 + dw))
  return (rows[:, None] * w + cols[None, :]).reshape(-1)


class BatchSampler:
  """An endless iterator of random `Batch`es of exactly `batch_size` rays (with replacement).

  Modes: 'single_image' draws every batch from one randomly chosen image (RegNeRF's default);
  'all_images' draws rays uniformly from every image. The sampler owns its numpy Generator, so a
  seed fixes the whole sequence. With `precrop_steps` (NeRF), the batches of train steps
  start_step + 1 .. precrop_steps draw only pixels of the centre crop of each image
  (`centre_crop_pixels`); the sampler counts the batches it made, so prefetching does not matter.
  """

  def __init__(self, dataset, batch_size, mode='single_image', seed=0, precrop_steps=0,
               precrop_fraction=0.5, start_step=0):
    if mode not in BATCHING_MODES:
      raise ValueError(f'batching mode {mode!r}; use one of {BATCHING_MODES}')
    if batch_size < 1:
      raise ValueError(f'batch_size must be positive, got {batch_size}')
    self.dataset, self.batch_size, self.mode = dataset, batch_size, mode
    self._rng = np.random.default_rng(seed)
    self.precrop_steps = precrop_steps
    self._crop = (centre_crop_pixels(dataset.h, dataset.w, precrop_fraction)
                  if precrop_steps > 0 else None)
    self.step = start_step  # the train step of the last batch made

  def _pixels(self, size):
    """Pixel indices within an image [size]: anywhere, or in the centre crop while precropping."""
    if self._crop is not None and self.step <= self.precrop_steps:
      return self._crop[self._rng.integers(0, len(self._crop), size)]
    return self._rng.integers(0, self.dataset.pixels_per_image, size)

  def sample_indices(self):
    """Flat row indices [batch_size] of the next batch (the batch of train step self.step + 1)."""
    data, size = self.dataset, self.batch_size
    self.step += 1
    if self.mode == 'single_image':
      image = self._rng.integers(data.num_images)
      return image * data.pixels_per_image + self._pixels(size)
    if self._crop is not None and self.step <= self.precrop_steps:
      return self._rng.integers(0, data.num_images, size) * data.pixels_per_image + self._pixels(
          size)
    return self._rng.integers(0, data.num_images * data.pixels_per_image, size)

  def __iter__(self):
    return self

  def __next__(self):
    return self.dataset.gather(self.sample_indices())


class Prefetcher:
  """Iterates `iterable` in a background thread, `depth` items ahead.

  Each item goes through `put_fn` (e.g. `jax.device_put`) in the thread. Errors of the source are
  re-raised by `__next__`. Only the thread may advance the source, so the sequence equals plain
  iteration of it. Call `close()` (or use `with`) to stop the thread early.
  """

  def __init__(self, iterable, depth=2, put_fn=None):
    if depth < 1:
      raise ValueError(f'prefetch depth must be positive, got {depth}')
    self._queue = queue.Queue(maxsize=depth)
    self._stop = threading.Event()
    self._done = False
    self._thread = threading.Thread(target=self._fill, args=(iter(iterable), put_fn), daemon=True)
    self._thread.start()

  def _put(self, message):
    """Queues a (kind, value) message unless stopped; False once stopped."""
    while not self._stop.is_set():
      try:
        self._queue.put(message, timeout=0.05)
        return True
      except queue.Full:
        continue
    return False

  def _fill(self, iterator, put_fn):
    try:
      for item in iterator:
        if not self._put(('item', item if put_fn is None else put_fn(item))):
          return
      self._put(('end', None))
    except Exception as e:  # handed to the consumer, which re-raises it.
      self._put(('error', e))

  def __iter__(self):
    return self

  def __next__(self):
    if self._done:
      raise StopIteration
    kind, value = self._queue.get()
    if kind == 'item':
      return value
    self._done = True
    if kind == 'error':
      raise value
    raise StopIteration

  def close(self):
    """Stops the background thread and drops queued items."""
    self._stop.set()
    self._done = True
    while self._thread.is_alive():
      try:
        self._queue.get(timeout=0.05)
      except queue.Empty:
        pass
    self._thread.join()

  def __enter__(self):
    return self

  def __exit__(self, *exc):
    self.close()


def prefetch(iterable, depth=2, put_fn=None):
  """A `Prefetcher` over `iterable` (see there)."""
  return Prefetcher(iterable, depth=depth, put_fn=put_fn)
