"""evaluation.floater_metrics: the near-camera floater share and the near weight, by hand.

A pixel with a true depth (> 0) is a floater when its rendered depth is in front of the true
surface by more than 0.1 (far - near); the threshold is written out here, not imported.
"""
import numpy as np
import pytest

from internal.run import evaluation

NEAR, FAR = 2.0, 6.0
MARGIN = 0.1 * (FAR - NEAR)  # 0.4 scene units

# True depth: 0 (no true depth), NaN and -1 are not valid.
TRUE_DEPTH = np.array([[3.0, 3.0, 0.0, 4.0],
                       [4.0, 5.0, np.nan, -1.0]])
# Rendered depth, pixel by pixel against TRUE_DEPTH (floater when depth < true - 0.4):
#   (0, 0) 2.5 vs 3: 0.5 in front  -> floater (but not with a doubled 0.8 threshold)
#   (0, 1) 3.3 vs 3: behind        -> no
#   (0, 2) 1.0 vs 0: no true depth -> not counted
#   (0, 3) 3.7 vs 4: 0.3 in front  -> no (within the margin)
#   (1, 0) 2.0 vs 4: 2.0 in front  -> floater
#   (1, 1) 6.0 vs 5: behind        -> no
#   (1, 2) 0.5 vs NaN, (1, 3) 0.5 vs -1: not counted
# 5 valid pixels, 2 floaters: 2 / 5 = 0.4. (A doubled threshold gives 1 / 5 = 0.2; the flipped
# comparison depth > true - 0.4 gives 3.3, 3.7, 6.0: 3 / 5 = 0.6.)
DEPTH = np.array([[2.5, 3.3, 1.0, 3.7],
                  [2.0, 6.0, 0.5, 0.5]])


def test_floater_fraction_counts_pixels_in_front_by_more_than_the_margin():
  assert MARGIN == pytest.approx(0.4)
  metrics = evaluation.floater_metrics({'distance': DEPTH}, TRUE_DEPTH, NEAR, FAR)
  assert metrics == {'floater_fraction': pytest.approx(0.4, rel=1e-12)}


def test_margin_scales_with_the_ray_range():
  """near 0, far 1 (LLFF's NDC): margin 0.1. Against true depth 0.5 everywhere, rendered
  0.35 (0.15 in front), 0.45 (0.05 in front), 0.39 (0.11 in front), 0.5: 2 floaters of 4."""
  true_depth = np.full((2, 2), 0.5)
  depth = np.array([[0.35, 0.45], [0.39, 0.5]])
  metrics = evaluation.floater_metrics({'distance': depth}, true_depth, 0.0, 1.0)
  assert metrics['floater_fraction'] == pytest.approx(0.5, rel=1e-12)
  # The same renders on a [2, 6] ray: margin 0.4, none is a floater.
  metrics = evaluation.floater_metrics({'distance': depth}, true_depth, NEAR, FAR)
  assert metrics['floater_fraction'] == 0.0


def test_no_true_depth_gives_no_floater_fraction():
  true_depth = np.array([[0.0, np.nan], [-1.0, 0.0]])
  metrics = evaluation.floater_metrics({'distance': np.zeros((2, 2))}, true_depth, NEAR, FAR)
  assert 'floater_fraction' not in metrics


def test_near_weight_is_the_share_of_the_rendered_weight():
  """sum(near_weight) / sum(acc) = (0.1 + 0.0 + 0.2 + 0.1 + 0 + 0 + 0.05 + 0.05)
  / (1 + 0.5 + 1 + 0.5 + 0 + 0.25 + 0.5 + 0.25) = 0.5 / 4 = 0.125."""
  out = {'distance': DEPTH,
         'acc': np.array([[1.0, 0.5, 1.0, 0.5], [0.0, 0.25, 0.5, 0.25]]),
         'near_weight': np.array([[0.1, 0.0, 0.2, 0.1], [0.0, 0.0, 0.05, 0.05]])}
  metrics = evaluation.floater_metrics(out, TRUE_DEPTH, NEAR, FAR)
  assert set(metrics) == {'floater_fraction', 'near_weight'}
  assert metrics['floater_fraction'] == pytest.approx(0.4, rel=1e-12)
  assert metrics['near_weight'] == pytest.approx(0.125, rel=1e-12)
  # Nothing rendered (acc 0 everywhere): 0, not NaN.
  empty = dict(out, acc=np.zeros((2, 4)), near_weight=np.zeros((2, 4)))
  assert evaluation.floater_metrics(empty, TRUE_DEPTH, NEAR, FAR)['near_weight'] == 0.0
