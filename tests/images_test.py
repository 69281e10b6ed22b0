"""Tests of internal/data/image_io.py: the float -> uint8 conversion of every PNG the project writes."""
import numpy as np

from internal.data import image_io


def test_clips_and_maps_non_finite_values():
  values = np.array([-1.0, 0.0, 0.5, 1.0, 2.0, np.nan, np.inf, -np.inf])
  np.testing.assert_array_equal(image_io.to_uint8(values), [0, 0, 128, 255, 255, 0, 255, 0])


def test_every_level_round_trips_and_rounds_to_the_nearest():
  levels = np.arange(256)
  np.testing.assert_array_equal(image_io.to_uint8(levels / 255.0), levels)
  np.testing.assert_array_equal(image_io.to_uint8((levels[:-1] + 0.49) / 255.0), levels[:-1])
  np.testing.assert_array_equal(image_io.to_uint8((levels[:-1] + 0.51) / 255.0), levels[1:])


def test_keeps_the_shape_and_reads_any_array_like():
  out = image_io.to_uint8(np.full((2, 3, 4), 0.25, np.float64))
  assert out.dtype == np.uint8 and out.shape == (2, 3, 4) and np.all(out == 64)
  np.testing.assert_array_equal(image_io.to_uint8([[True, False]]), [[255, 0]])
