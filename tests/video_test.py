"""Frame conversion, the fixed depth colour range, mp4 encoding and its failure modes."""
import os
import stat

import imageio.v3 as iio
import numpy as np
import pytest

from internal.data import image_io
from internal.run import video

# ffmpeg is started (fork + exec) from a process that runs JAX's threads: harmless here.
pytestmark = pytest.mark.filterwarnings('ignore:os.fork:RuntimeWarning')


def frame(h, w, depth, acc=1.0, seed=0):
  """Render outputs with a smooth colour gradient (4:2:0 video keeps it) shifted by `seed`."""
  yy, xx = np.meshgrid(np.linspace(0, 1, h), np.linspace(0, 1, w), indexing='ij')
  rgb = np.stack([yy, xx, np.full_like(xx, (seed % 5) / 4)], axis=-1)
  return {'rgb': rgb, 'acc': np.full((h, w), acc),
          'distance': np.asarray(depth, np.float64) * np.ones((h, w)),
          'normals': np.broadcast_to([0.0, 0.0, 1.0], (h, w, 3))}


def test_conversions():
  np.testing.assert_array_equal(image_io.to_uint8(np.array([-1.0, 0.0, 0.5, 1.0, 2.0, np.nan])),
                                [0, 0, 128, 255, 255, 0])
  np.testing.assert_allclose(video.colorize(np.array([0.0, 1.0, -5.0, 5.0]), 0.0, 1.0),
                             video.SUNSET[[0, -1, 0, -1]])
  np.testing.assert_allclose(video.colorize(np.array([0.0, 1.0]), 1.0, 0.0), video.SUNSET[[-1, 0]])
  np.testing.assert_allclose(video.normals_to_rgb(np.array([[-1.0, 0.0, 1.0]])), [[0, 0.5, 1]])
  assert video.grey(np.zeros((2, 3))).shape == (2, 3, 3)
  np.testing.assert_allclose(video.display_values(np.array([2.0, 4.0]), 'disparity'), [0.5, 0.25])
  with pytest.raises(ValueError, match='depth mode'):
    video.display_values(np.ones(2), 'height')


def test_colour_map_brightens_monotonically():
  luminance = video.colorize(np.linspace(0, 1, 50), 0, 1) @ [0.2126, 0.7152, 0.0722]
  assert np.all(np.diff(luminance) > 0)


def test_fixed_range_ignores_transparent_pixels_and_falls_back():
  values = np.array([1.0, 2.0, 3.0, 100.0])
  assert video.fixed_range(values, np.array([1, 1, 1, 0.1]), (0, 100)) == (1.0, 3.0)
  assert video.fixed_range(values, np.zeros(4), fallback=(2, 6)) == (2.0, 6.0)
  lo, hi = video.fixed_range(np.full(4, 5.0))
  assert lo < 5.0 < hi


@pytest.mark.slow
def test_depth_colours_are_fixed_across_frames(tmp_path):
  """The same depth has the same colour in frames whose own depth ranges differ."""
  writer = video.FrameWriter(str(tmp_path), 'depth', near=2.0, far=6.0, percentiles=(0, 100))
  a, b = frame(8, 8, np.linspace(2.0, 3.0, 64).reshape(8, 8)), frame(8, 8, 6.0)
  a['distance'][7, 7] = b['distance'][7, 7] = 2.5
  writer.add(a)
  writer.add(b)
  assert writer.depth_range() == (2.0, 6.0)  # Over both frames, not per frame.
  writer.finish()
  first, second = (iio.imread(tmp_path / 'depth' / f'{i:04d}.png') for i in (0, 1))
  np.testing.assert_array_equal(first[7, 7], second[7, 7])
  assert first[0, 1].astype(int).sum() > second[1, 1].astype(int).sum()  # Near is brighter.
  normals = iio.imread(tmp_path / 'normals' / '0000.png')
  np.testing.assert_array_equal(normals[0, 0], [128, 128, 255])


@pytest.mark.slow
def test_disparity_range_and_matte(tmp_path):
  writer = video.FrameWriter(str(tmp_path), 'disparity', near=1.0, far=10.0, background=0.0)
  writer.add(frame(4, 4, 2.0, acc=0.0))  # Fully transparent: range falls back to near/far.
  assert writer.depth_range() == pytest.approx((0.1, 1.0))
  writer.finish()
  np.testing.assert_array_equal(iio.imread(tmp_path / 'disparity' / '0000.png'), 0)


@pytest.mark.slow
@pytest.mark.parametrize('h, w', [(16, 24), (9, 13)])
def test_mp4_decodes_to_every_frame(tmp_path, h, w):
  writer = video.FrameWriter(str(tmp_path), fps=10)
  for i in range(5):
    writer.add(frame(h, w, 2.0 + i, seed=i))
  videos = writer.finish()
  assert sorted(videos) == ['acc', 'depth', 'normals', 'rgb']
  frames = iio.imread(videos['rgb'], index=None, plugin='FFMPEG')
  assert frames.shape == (5, h + h % 2, w + w % 2, 3)  # Odd sizes padded by one pixel.
  assert len(list(iio.imiter(videos['depth'], plugin='FFMPEG'))) == 5
  assert iio.imread(tmp_path / 'rgb' / '0004.png').shape == (h, w, 3)
  png = iio.imread(tmp_path / 'rgb' / '0000.png').astype(float)
  assert np.abs(frames[0, :h, :w] - png).mean() < 8  # Lossy, but the same picture.


def run_failing(tmp_path, monkeypatch, exe):
  monkeypatch.setenv('IMAGEIO_FFMPEG_EXE', exe)
  writer = video.FrameWriter(str(tmp_path / 'out'))
  for i in range(2):
    writer.add(frame(6, 6, 3.0, seed=i))
  with pytest.raises(video.VideoEncodingError) as info:
    writer.finish()
  message = str(info.value)
  assert '\n' not in message and str(tmp_path / 'out') in message
  for quantity in ('rgb', 'acc', 'normals', 'depth'):
    assert len(os.listdir(tmp_path / 'out' / quantity)) == 2
    assert not os.path.exists(tmp_path / 'out' / f'{quantity}.mp4')
  return message


@pytest.mark.slow
def test_missing_ffmpeg_keeps_the_pngs(tmp_path, monkeypatch):
  message = run_failing(tmp_path, monkeypatch, str(tmp_path / 'no_such_ffmpeg'))
  assert 'no_such_ffmpeg' in message and 'rgb.mp4' in message


@pytest.mark.slow
def test_failing_ffmpeg_reports_its_last_words(tmp_path, monkeypatch, capfd):
  script = tmp_path / 'ffmpeg'
  script.write_text('#!/bin/sh\necho "Unknown encoder libx264" >&2\nexit 1\n')
  script.chmod(script.stat().st_mode | stat.S_IEXEC)
  message = run_failing(tmp_path, monkeypatch, str(script))
  assert 'Unknown encoder libx264' in message
  assert 'Unknown encoder' not in capfd.readouterr().err  # Captured into the message instead.


def test_side_by_side_panels():
  a, b = frame(4, 5, 2.0), frame(4, 5, 3.0)
  truth = {'rgb': np.zeros((4, 5, 3)), 'distance': np.full((4, 5), 2.5), 'acc': np.ones((4, 5))}
  panels = video.side_by_side([a, b], truth)
  assert panels['rgb'].shape == (4, 15, 3) and panels['distance'].shape == (4, 15)
  assert panels['acc'].shape == (4, 15) and panels['normals'].shape == (4, 10, 3)
  np.testing.assert_array_equal(panels['rgb'][:, 5:10], a['rgb'])
  assert 'rgb' in video.side_by_side([a, {'rgb': b['rgb']}]) and len(
      video.side_by_side([a, {'rgb': b['rgb']}])) == 1
