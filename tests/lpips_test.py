"""LPIPS (VGG16, v0.1 lins): metric properties, weights, and an independent numpy forward pass."""
import hashlib
import importlib.util
import os

import numpy as np
import pytest
import scipy.ndimage

from internal import lpips
from tests.helpers import torch_pickle

SIZE = 64
# sha256 of the five v0.1 VGG lin weight vectors (float32 little-endian, tap order, concatenated)
# as read from `lpips/weights/v0.1/vgg.pth` of the reference `lpips` 0.1.4 wheel (that file's own
# sha256: a78928a0af1e5f0fcb1f3b9e8f8c3a2a5a3de244d830ad5c1feddc79b8432868).
REFERENCE_LIN_SHA256 = '9153a2043dccf3b525d4f13db916e93ef040548ea923b6f2100de5ebac141a78'
# torchvision VGG16 features[0].weight[0, 0] (output 0, red input), rows = kernel y, to 4 decimals.
TORCHVISION_CONV1_FILTER0_RED = [[-0.5537, 0.1427, 0.5290], [-0.5831, 0.3566, 0.7657],
                                 [-0.6902, -0.0480, 0.4841]]


def textured_image(size=SIZE, seed=0):
  """[size, size, 3] in [0, 1]: oriented sinusoids, a checkerboard and smoothed noise."""
  y, x = np.mgrid[:size, :size] / size
  rng = np.random.default_rng(seed)
  noise = scipy.ndimage.gaussian_filter(rng.random((size, size, 3)), (1.5, 1.5, 0))
  checker = ((np.floor(x * 8) + np.floor(y * 8)) % 2)[..., None]
  waves = np.stack([np.sin(2 * np.pi * (5 * x + 3 * y + p)) for p in (0, 0.3, 0.6)], -1)
  return np.clip(0.5 + 0.2 * waves + 0.2 * (checker - 0.5) + 0.8 * (noise - 0.5), 0, 1)


def blur(image, sigma):
  return scipy.ndimage.gaussian_filter(image, (sigma, sigma, 0), mode='reflect')


@pytest.fixture(scope='module')
def image():
  return textured_image()


@pytest.mark.slow
def test_identical_images_score_zero(image):
  assert lpips.lpips(image, image) == pytest.approx(0.0, abs=1e-7)


def test_symmetric(image):
  other = blur(image, 1.0)
  assert lpips.lpips(image, other) == pytest.approx(lpips.lpips(other, image), rel=1e-5)


@pytest.mark.slow
def test_increases_with_blur_strength(image):
  sigmas = (0.5, 1.0, 2.0, 4.0)
  blurred = np.stack([blur(image, s) for s in sigmas])
  scores = lpips.lpips(blurred, np.broadcast_to(image, blurred.shape))
  assert scores.shape == (4,)
  assert np.all(np.diff(scores) > 0) and scores[0] > 0, scores
  assert scores[1] == pytest.approx(lpips.lpips(blurred[1], image), rel=1e-5)  # batch == single


def test_increases_with_noise_strength(image):
  rng = np.random.default_rng(1)
  noise = rng.standard_normal(image.shape)
  noisy = np.stack([np.clip(image + s * noise, 0, 1) for s in (0.02, 0.05, 0.1, 0.2)])
  scores = lpips.lpips(noisy, np.broadcast_to(image, noisy.shape))
  assert np.all(np.diff(scores) > 0) and scores[0] > 0, scores


def test_released_and_standard_ranges_differ(image):
  other = blur(image, 2.0)
  standard = lpips.lpips(other, image)  # the default
  released = lpips.lpips(other, image, input_range='released')
  assert standard > 0 and released > 0 and abs(standard - released) > 1e-3
  np.testing.assert_allclose(lpips.to_network_range([0.0, 0.5, 1.0], 'standard'), [-1, 0, 1])
  np.testing.assert_allclose(lpips.to_network_range([0.0, 0.5, 1.0], 'released'), [0, 0.5, 1])
  assert lpips.make_lpips_fn('released')(other, image) == pytest.approx(released, rel=1e-6)


def test_bad_arguments_raise(image):
  with pytest.raises(ValueError, match='input_range'):
    lpips.make_lpips_fn('unit')
  with pytest.raises(ValueError, match='at least 16'):
    lpips.lpips(image[:8], image[:8])
  with pytest.raises(ValueError, match='one shape'):
    lpips.lpips(image, image[:32])


def test_layer_shapes_and_nonnegative_lins():
  weights = lpips.load_weights()
  assert [w.shape for w in weights['lins']] == [(64,), (128,), (256,), (512,), (512,)]
  assert all(float(w.min()) >= 0 for w in weights['lins'])
  kernels = [k.shape for k, _ in weights['convs']]
  assert kernels == [(3, 3, 3, 64), (3, 3, 64, 64), (3, 3, 64, 128), (3, 3, 128, 128),
                     (3, 3, 128, 256), (3, 3, 256, 256), (3, 3, 256, 256), (3, 3, 256, 512)] + [
                         (3, 3, 512, 512)] * 5
  assert [b.shape for _, b in weights['convs']] == [(k[-1],) for k in kernels]


def test_lin_weights_are_the_reference_v0_1_vgg_weights():
  """Bit-for-bit: the digest recorded from the reference lpips 0.1.4 `v0.1/vgg.pth`."""
  lins = lpips.load_weights()['lins']
  data = b''.join(np.ascontiguousarray(w, '<f4').tobytes() for w in lins)
  assert hashlib.sha256(data).hexdigest() == REFERENCE_LIN_SHA256


def _reference_pth():
  """`v0.1/vgg.pth` of an installed lpips package (never imported) or $LPIPS_VGG_PTH, or None."""
  path = os.environ.get('LPIPS_VGG_PTH')
  if path is None:
    spec = importlib.util.find_spec('lpips')
    if spec is not None and spec.submodule_search_locations:
      path = os.path.join(list(spec.submodule_search_locations)[0], 'weights', 'v0.1', 'vgg.pth')
  return path if path and os.path.isfile(path) else None


@pytest.mark.skipif(_reference_pth() is None, reason='reference lpips vgg.pth not available; set '
                    'LPIPS_VGG_PTH to lpips/weights/v0.1/vgg.pth of the lpips 0.1.4 wheel')
def test_lin_weights_match_the_reference_pth_file():
  reference = torch_pickle.load_state_dict(_reference_pth())
  names = [f'lin{i}.model.1.weight' for i in range(5)]
  assert list(reference) == names
  for name, ours in zip(names, lpips.load_weights()['lins']):
    theirs = reference[name]
    assert theirs.shape == (1, ours.size, 1, 1) and theirs.dtype == np.float32
    np.testing.assert_array_equal(theirs.reshape(-1).view(np.uint32), ours.view(np.uint32))


def test_first_filter_has_torchvision_orientation():
  """kernel[ky, kx, c_in, c_out] == torch weight[c_out, c_in, ky, kx] (no spatial transpose)."""
  kernel = lpips.load_weights()['convs'][0][0]
  np.testing.assert_allclose(kernel[:, :, 0, 0], TORCHVISION_CONV1_FILTER0_RED, atol=6e-5)


def _numpy_lpips(x0, x1, weights):
  """LPIPS of [H, W, 3] images in [-1, 1] written out with im2col in float64 numpy."""
  def conv_relu(x, kernel, bias):
    h, w, _ = x.shape
    padded = np.pad(x, ((1, 1), (1, 1), (0, 0)))
    patches = np.stack([padded[dy:dy + h, dx:dx + w] for dy in range(3) for dx in range(3)], 2)
    return np.maximum(patches.reshape(h, w, -1) @ kernel.reshape(-1, kernel.shape[-1]) + bias, 0)

  def taps(x):
    out, layer = [], 0
    for b, block in enumerate(lpips.VGG16_BLOCKS):
      if b:
        h, w = x.shape[0] // 2 * 2, x.shape[1] // 2 * 2
        x = x[:h, :w].reshape(h // 2, 2, w // 2, 2, -1).max(axis=(1, 3))
      for _ in block:
        kernel, bias = weights['convs'][layer]
        x = conv_relu(x, kernel.astype(np.float64), bias.astype(np.float64))
        layer += 1
      out.append(x)
    return out

  total = 0.0
  scale = lambda x: (x - lpips.SHIFT.astype(np.float64)) / lpips.SCALE.astype(np.float64)
  for f0, f1, lin in zip(taps(scale(x0)), taps(scale(x1)), weights['lins']):
    n0 = f0 / (np.sqrt((f0**2).sum(-1, keepdims=True)) + 1e-10)
    n1 = f1 / (np.sqrt((f1**2).sum(-1, keepdims=True)) + 1e-10)
    total += float(np.mean(((n0 - n1)**2) @ lin.astype(np.float64)))
  return total


@pytest.mark.slow
def test_matches_an_independent_numpy_forward_pass():
  """21x19 (odd sides: pooling floors; relu5_3 is 1x1) checks padding, pooling and weighting."""
  a = textured_image(24, seed=2)[:21, :19]
  b = np.clip(a + 0.1 * np.random.default_rng(3).standard_normal(a.shape), 0, 1)
  expected = _numpy_lpips(2 * a - 1, 2 * b - 1, lpips.load_weights())
  assert lpips.lpips(a, b) == pytest.approx(expected, rel=1e-4)
