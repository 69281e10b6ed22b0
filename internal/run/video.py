"""Frames and videos of rendered quantities: PNG frames plus one H.264 mp4 per quantity.

`FrameWriter` takes render outputs frame by frame and writes, under its folder,
`<quantity>/<frame:04d>.png` and `<quantity>.mp4` for
- rgb: the colour, clipped to [0, 1];
- acc: opacity as grey;
- normals: world-space normals n as colour (n + 1) / 2;
- depth or disparity (from the expected distance): a colour map with ONE range for the whole video,
  percentiles of every frame's values (where the opacity is high), so colours do not flicker; near
  is bright. The map is composited over the background colour by the opacity.

Videos are written with imageio's ffmpeg plugin (imageio-ffmpeg's own ffmpeg binary) after all PNG
frames exist, from those PNGs; odd frame sizes are padded by one edge pixel to even (H.264 4:2:0
needs even sizes). An encoding failure raises `VideoEncodingError` with one line; the PNGs stay.
"""
import contextlib
import os
import tempfile
import warnings

import imageio.v2 as imageio_v2
import imageio.v3 as iio
import imageio_ffmpeg
import numpy as np

from internal.core import errors
from internal.core.errors import FreenerfError
from internal.data import image_io

# Anchor colours of the depth colour map, dark (far) to bright (near), luminance increasing.
SUNSET = np.array([[0.02, 0.02, 0.12], [0.23, 0.07, 0.42], [0.55, 0.13, 0.50],
                   [0.85, 0.30, 0.38], [0.98, 0.60, 0.25], [0.99, 0.92, 0.60]])
DEPTH_MODES = ('depth', 'disparity')


class VideoEncodingError(FreenerfError, RuntimeError):
  """An mp4 could not be written; the one-line message says why and where the PNG frames are."""


def colorize(values, lo, hi, colormap=SUNSET):
  """Colours [..., 3] in [0, 1] of values [...]: lo -> colormap[0], hi -> colormap[-1], clipped.

  lo > hi reverses the map.
  """
  span = hi - lo if abs(hi - lo) > 1e-12 else 1e-12
  t = np.clip((np.asarray(values, np.float64) - lo) / span, 0.0, 1.0)
  knots = np.linspace(0.0, 1.0, len(colormap))
  return np.stack([np.interp(t, knots, colormap[:, c]) for c in range(3)], axis=-1)


def display_values(distance, mode, ndc=False):
  """The quantity shown for a distance map [...]: its depth or its disparity.

  Metric distances: depth = distance, disparity = 1 / distance. NDC ray parameters t in [0, 1]
  (LLFF; near plane at z = -n): disparity n / |z| = 1 - t, depth = 1 / (1 - t), up to the scale n.
  """
  if mode not in DEPTH_MODES:
    raise ValueError(f'depth mode {mode!r}; use one of {DEPTH_MODES}')
  distance = np.asarray(distance, np.float64)
  if ndc:
    disparity = 1.0 - distance
    return disparity if mode == 'disparity' else 1.0 / np.maximum(disparity, 1e-10)
  return distance if mode == 'depth' else 1.0 / np.maximum(distance, 1e-10)


def fixed_range(values, weights=None, percentiles=(1.0, 99.0), min_weight=0.5, fallback=(0, 1)):
  """(lo, hi) over all frames: percentiles of values [N, H, W] where weights >= min_weight.

  `fallback` is returned when no value qualifies; a range of zero width is widened slightly.
  """
  values = np.asarray(values, np.float64)
  keep = np.isfinite(values)
  if weights is not None:
    keep &= np.asarray(weights) >= min_weight
  if not keep.any():
    return tuple(float(v) for v in fallback)
  lo, hi = np.percentile(values[keep], percentiles)
  if hi - lo < 1e-9 * max(abs(hi), 1.0):
    lo, hi = lo - 1e-3 * max(abs(lo), 1.0), hi + 1e-3 * max(abs(hi), 1.0)
  return float(lo), float(hi)


def depth_colors(values, acc, lo, hi, mode, background=1.0):
  """Colour map of display values [H, W] in the fixed range, near bright, matted by acc [H, W]."""
  if mode == 'depth':
    lo, hi = hi, lo  # Far (large depth) dark, near bright, as for disparity.
  colours = colorize(values, lo, hi)
  acc = np.clip(np.asarray(acc, np.float64), 0.0, 1.0)[..., None]
  return colours * acc + background * (1.0 - acc)


def grey(x):
  """[H, W, 3] grey image of x [H, W] (or [H, W, 1]) in [0, 1]."""
  x = np.asarray(x)
  return np.repeat(x.reshape(x.shape[:2] + (1,)), 3, axis=-1)


def normals_to_rgb(normals):
  """Colours (n + 1) / 2 of normals [H, W, 3] in [-1, 1]."""
  return (np.asarray(normals) + 1.0) / 2.0


def pad_to_even(frame):
  """Frame [H, W, C] with its last row / column repeated where H / W is odd."""
  h, w = frame.shape[:2]
  return np.pad(frame, ((0, h % 2), (0, w % 2), (0, 0)), mode='edge')


@contextlib.contextmanager
def _stderr_to(file):
  """Redirects file descriptor 2 (where ffmpeg writes) into `file` while inside."""
  saved = os.dup(2)
  try:
    os.dup2(file.fileno(), 2)
    yield
  finally:
    os.dup2(saved, 2)
    os.close(saved)


def _encode(path, frame_files, fps, quality):
  """Writes the PNG files (in order) into an H.264 mp4 and checks its frame count."""
  with warnings.catch_warnings():
    # Starting ffmpeg forks and at once execs, which is safe despite JAX's threads.
    warnings.filterwarnings('ignore', message=r'os\.fork\(\) was called', category=RuntimeWarning)
    writer = imageio_v2.get_writer(path, format='FFMPEG', mode='I', fps=fps, codec='libx264',
                                   quality=quality, macro_block_size=1, ffmpeg_log_level='error')
    try:
      for name in frame_files:
        writer.append_data(pad_to_even(iio.imread(name)))
    finally:
      writer.close()
    written = imageio_ffmpeg.count_frames_and_secs(path)[0] if os.path.getsize(path) else 0
  if written != len(frame_files):
    raise RuntimeError(f'ffmpeg wrote {written} of {len(frame_files)} frames')


def write_mp4(path, frame_files, fps=30, quality=8):
  """Encodes PNG frames into `path`; raises VideoEncodingError with ffmpeg's reason in one line."""
  with tempfile.TemporaryFile(mode='w+') as log:
    try:
      with _stderr_to(log):
        _encode(path, frame_files, fps, quality)
    except Exception as e:  # ffmpeg and imageio fail with many exception types.
      log.seek(0)
      ffmpeg_said = [line.strip() for line in log.read().splitlines() if line.strip()]
      reason = ffmpeg_said[-1] if ffmpeg_said else errors.one_line(e)
      if os.path.exists(path):
        os.remove(path)  # No broken video next to the frames.
      raise VideoEncodingError(f'{path}: {reason}') from None


def side_by_side(outputs_list, ground_truth=None):
  """One frame of panels, left to right: `ground_truth`'s (where it has the quantity), then each
  of `outputs_list`'s; only quantities every output has are kept.

  For aligned depth panels, a ground truth with 'distance' needs 'acc' too (and vice versa).
  """
  keys = set.intersection(*(set(o) for o in outputs_list)) & {'rgb', 'acc', 'distance', 'normals'}
  frame = {}
  for key in sorted(keys):
    panels = [np.asarray(o[key]) for o in outputs_list]
    if ground_truth is not None and key in ground_truth:
      panels.insert(0, np.asarray(ground_truth[key], panels[0].dtype))
    frame[key] = np.concatenate(panels, axis=1)
  return frame


class FrameWriter:
  """Writes each frame's PNGs at once and, in `finish`, the depth PNGs and every mp4.

  Args:
    folder: output folder (created).
    depth_mode: 'depth' or 'disparity': what the distance output is shown as (and named).
    near, far: the fallback depth range (when no pixel is opaque enough).
    percentiles, min_acc: the fixed colour range: these percentiles of all frames' values with
      opacity >= min_acc.
    background: grey level behind transparent depth pixels (1 white, 0 black).
    fps, quality: of the mp4 files.
    ndc: the distances are NDC ray parameters (see `display_values`).
  """

  def __init__(self, folder, depth_mode='depth', near=0.0, far=1.0, percentiles=(1.0, 99.0),
               min_acc=0.5, background=1.0, fps=30, quality=8, ndc=False):
    if depth_mode not in DEPTH_MODES:
      raise ValueError(f'depth mode {depth_mode!r}; use one of {DEPTH_MODES}')
    self.folder, self.depth_mode, self.fps, self.quality = folder, depth_mode, fps, quality
    self.percentiles, self.min_acc, self.background = percentiles, min_acc, background
    self.ndc = ndc
    bounds = display_values(np.array([near, far]), depth_mode, ndc) if ndc or near > 0 else (
        near, far)
    self.fallback = (float(min(bounds)), float(max(bounds)))
    self.frame_files = {}  # quantity -> PNG paths, in frame order.
    self._depths, self._accs = [], []
    self.num_frames = 0
    os.makedirs(folder, exist_ok=True)

  def _save(self, quantity, index, image):
    os.makedirs(os.path.join(self.folder, quantity), exist_ok=True)
    path = os.path.join(self.folder, quantity, f'{index:04d}.png')
    iio.imwrite(path, image_io.to_uint8(image))
    self.frame_files.setdefault(quantity, []).append(path)

  def add(self, outputs):
    """One frame of render outputs: rgb [H, W, 3], acc [H, W], distance [H, W], normals [H, W, 3].

    Any of them may be missing; depth needs `distance` (its opacity is `acc`, else 1).
    """
    index = self.num_frames
    if 'rgb' in outputs:
      self._save('rgb', index, outputs['rgb'])
    if 'acc' in outputs:
      self._save('acc', index, grey(outputs['acc']))
    if 'normals' in outputs:
      self._save('normals', index, normals_to_rgb(outputs['normals']))
    if 'distance' in outputs:
      distance = np.asarray(outputs['distance'], np.float32)
      self._depths.append(display_values(distance, self.depth_mode, self.ndc).astype(np.float32))
      self._accs.append(np.asarray(outputs.get('acc', np.ones_like(distance)), np.float32))
    self.num_frames += 1

  def depth_range(self):
    """The fixed (lo, hi) of the depth colour map over every frame added so far."""
    if not self._depths:
      return self.fallback
    values = np.concatenate([d.ravel() for d in self._depths])
    weights = np.concatenate([a.ravel() for a in self._accs])
    return fixed_range(values, weights, self.percentiles, self.min_acc, self.fallback)

  def finish(self):
    """Writes the depth PNGs and the mp4s; returns {quantity: mp4 path}.

    Raises:
      VideoEncodingError: one line naming the videos that failed, why, and where the PNGs are.
    """
    lo, hi = self.depth_range()
    for i, (values, acc) in enumerate(zip(self._depths, self._accs)):
      self._save(self.depth_mode, i, depth_colors(values, acc, lo, hi, self.depth_mode,
                                                  self.background))
    videos, failures = {}, []
    for quantity, files in self.frame_files.items():
      path = os.path.join(self.folder, quantity + '.mp4')
      try:
        write_mp4(path, files, self.fps, self.quality)
        videos[quantity] = path
      except VideoEncodingError as e:
        failures.append((quantity, str(e)))
    if failures:
      names = ', '.join(f'{q}.mp4' for q, _ in failures)
      raise VideoEncodingError(f'could not encode {names} ({failures[0][1]}); the PNG frames are '
                               f'in {self.folder}')
    return videos
