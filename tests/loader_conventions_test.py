"""Loader conventions checked on files written here from typed-in numbers (not by the project's
writers or camera functions), with the expected values worked out by hand in the comments.

Blender (transforms json + RGBA PNG), LLFF (poses_bounds.npy + images_8/) and DTU (cal18
projection matrices, Rectified images, idrmasks) as docs/data.md describes them, with the released
code's conventions of docs/release_differences.md.
"""
import json
import os

import imageio.v3 as iio
import numpy as np
import pytest

from internal.data import blender
from internal.data import dtu
from internal.data import llff
from internal.data import views as views_lib

RADIUS_SCALE = 2.0 / np.sqrt(12.0)  # mip-NeRF: a pixel of side dx has a disc of radius dx * this


def _png(path, pixels):
  """Writes uint8 `pixels` [H, W] or [H, W, C] as a PNG (folders made)."""
  os.makedirs(os.path.dirname(path), exist_ok=True)
  iio.imwrite(path, np.asarray(pixels, dtype=np.uint8))


def _ray(views, i, row, col):
  """(origin, direction, viewdir, radius, near, far) of pixel (row, col) of view i."""
  rays = views_lib.image_rays(views, i)
  return tuple(np.asarray(getattr(rays, name))[row, col] for name in
               ('origins', 'directions', 'viewdirs', 'radii', 'near', 'far'))


# Blender: a 2x4 RGBA image (H = 2, W = 4; W != H so the focal must come from W).

BLENDER_ANGLE = 1.5707963267948966  # camera_angle_x = pi / 2: tan(angle / 2) = 1
# focal = 0.5 * W / tan(0.5 * angle) = 0.5 * 4 / 1 = 2 (as a half angle: tan(pi / 2) -> ~0).
BLENDER_FOCAL = 2.0
# OpenGL camera-to-world: columns right = (0, 1, 0), up = (0, 0, 1), back = (1, 0, 0) (det +1),
# position (4, 0.5, 1): the camera looks down world -x. A camera direction (dx, dy, dz) becomes
# dx * right + dy * up + dz * back = (dz, dx, dy) in the world.
BLENDER_C2W = [[0.0, 0.0, 1.0, 4.0],
               [1.0, 0.0, 0.0, 0.5],
               [0.0, 1.0, 0.0, 1.0],
               [0.0, 0.0, 0.0, 1.0]]
BLENDER_RGBA = [[[200, 100, 0, 64], [200, 100, 0, 128], [10, 20, 30, 0], [40, 80, 120, 255]],
                [[255, 255, 255, 64], [0, 0, 0, 128], [0, 50, 250, 255], [90, 60, 30, 191]]]
# Composited on white in 8-bit steps: c / 255 * a / 255 + (1 - a / 255)
#   = (c * a + 255 * (255 - a)) / 65025.
#   a = 64:  255 * 191 = 48705;  a = 128: 255 * 127 = 32385;  a = 191: 255 * 64 = 16320.
BLENDER_EXPECTED = np.array([
    [[(12800 + 48705) / 65025, (6400 + 48705) / 65025, 48705 / 65025],  # 200*64, 100*64, 0
     [(25600 + 32385) / 65025, (12800 + 32385) / 65025, 32385 / 65025],  # 200*128, 100*128, 0
     [1.0, 1.0, 1.0],  # a = 0: the white background
     [40 / 255, 80 / 255, 120 / 255]],  # a = 255: the colour itself
    [[1.0, 1.0, 1.0],  # 255 * 64 + 48705 = 65025
     [32385 / 65025, 32385 / 65025, 32385 / 65025],  # black at a = 128: 127 / 255
     [0.0, 50 / 255, 250 / 255],
     [(17190 + 16320) / 65025, (11460 + 16320) / 65025, (5730 + 16320) / 65025]],  # 90*191...
])


@pytest.fixture(scope='module')
def blender_dir(tmp_path_factory):
  """transforms_{train,val,test}.json with one frame each, all naming the 2x4 RGBA image."""
  out = str(tmp_path_factory.mktemp('blender_typed'))
  for split in blender.SPLITS:
    _png(os.path.join(out, split, 'r_0.png'), BLENDER_RGBA)
    meta = {'camera_angle_x': BLENDER_ANGLE,
            'frames': [{'file_path': f'./{split}/r_0', 'transform_matrix': BLENDER_C2W}]}
    with open(os.path.join(out, f'transforms_{split}.json'), 'w') as f:
      json.dump(meta, f)
  return out


@pytest.mark.parametrize('split', ['train', 'val', 'test'])
def test_blender_composites_rgba_on_white_in_8_bit_steps(blender_dir, split):
  views = blender.load_blender(blender_dir, split)
  assert views.images.shape == (1, 2, 4, 3)
  np.testing.assert_allclose(views.images[0], BLENDER_EXPECTED, atol=1e-6)
  # The opacity is the alpha channel / 255: 64, 128, 0, 255 / 255, 128, 255, 191.
  np.testing.assert_allclose(views.alphas[0], np.array([[64, 128, 0, 255], [64, 128, 255, 191]])
                             / 255, atol=1e-6)


def test_blender_black_background_is_rgb_times_alpha(blender_dir):
  views = blender.load_blender(blender_dir, 'train', white_background=False)
  # c * a / 65025: pixel (0, 0) = (200 * 64, 100 * 64, 0) / 65025; (0, 2) (a = 0) is black.
  np.testing.assert_allclose(views.images[0, 0, 0], [12800 / 65025, 6400 / 65025, 0.0], atol=1e-6)
  np.testing.assert_allclose(views.images[0, 0, 2], [0.0, 0.0, 0.0], atol=1e-6)


def test_blender_focal_pose_and_bounds(blender_dir):
  views = blender.load_blender(blender_dir, 'train')
  assert views.focal == pytest.approx(BLENDER_FOCAL)
  assert (views.h, views.w) == (2, 4)
  np.testing.assert_allclose(views.c2w[0], BLENDER_C2W, atol=1e-7)
  assert (views.near, views.far) == (2.0, 6.0)


@pytest.mark.parametrize('row, col, direction', [
    # Camera direction through the pixel centre (j + 0.5, i + 0.5), y up, z = -1:
    # ((j + 0.5 - W / 2) / f, -(i + 0.5 - H / 2) / f, -1), in the world (dz, dx, dy).
    (0, 0, (-1.0, -0.75, 0.25)),   # camera ((0.5 - 2) / 2, -(0.5 - 1) / 2, -1) = (-0.75, 0.25, -1)
    (0, 2, (-1.0, 0.25, 0.25)),    # camera ((2.5 - 2) / 2, 0.25, -1)
    (1, 3, (-1.0, 0.75, -0.25)),   # camera ((3.5 - 2) / 2, -(1.5 - 1) / 2, -1) = (0.75, -0.25, -1)
])
def test_blender_ray_through_pixel_centre(blender_dir, row, col, direction):
  views = blender.load_blender(blender_dir, 'test')
  origin, d, viewdir, radius, near, far = _ray(views, 0, row, col)
  np.testing.assert_allclose(origin, [4.0, 0.5, 1.0], atol=1e-6)  # the camera position
  np.testing.assert_allclose(d, direction, atol=1e-6)
  np.testing.assert_allclose(viewdir, np.array(direction) / np.linalg.norm(direction), atol=1e-6)
  # Neighbouring rows differ by 1 / f = 0.5 in camera y: radius 0.5 * 2 / sqrt(12).
  np.testing.assert_allclose(radius, [0.5 * RADIUS_SCALE], rtol=1e-6)
  np.testing.assert_allclose([near[0], far[0]], [2.0, 6.0])


# LLFF: 9 images (ids 0 and 8 are the test views; 1..7 the rest), full size 16x32 with focal 40,
# images_8/ at 2x4 (focal 40 / 8 = 5).

LLFF_HWF = (16.0, 32.0, 40.0)
# Per camera the columns of poses_bounds' 3x3 rotation in the LLFF order down, right, back (world
# vectors), then the position. In OpenGL terms (right, up = -down, back) the cameras are:
#   I:   right (1, 0, 0), up (0, 1, 0), back (0, 0, 1)
#   Ry+: [[.8, 0, .6], [0, 1, 0], [-.6, 0, .8]] (columns right, up, back); Ry-: sin -> -sin
#   Rx+: [[1, 0, 0], [0, .8, -.6], [0, .6, .8]];                           Rx-: sin -> -sin
_I = ((0, -1, 0), (1, 0, 0), (0, 0, 1))
_RY_PLUS = ((0, -1, 0), (.8, 0, -.6), (.6, 0, .8))
_RY_MINUS = ((0, -1, 0), (.8, 0, .6), (-.6, 0, .8))
_RX_PLUS = ((0, -.8, -.6), (1, 0, 0), (0, -.6, .8))
_RX_MINUS = ((0, -.8, .6), (1, 0, 0), (0, .6, .8))
LLFF_CAMERAS = [  # (down, right, back), position, (near, far)
    (_I, (6, -3, 9), (2.0, 10.0)),
    (_I, (9, -3, 9), (3.0, 12.0)),
    (_I, (3, -3, 9), (3.0, 12.0)),
    (_RY_PLUS, (6, 0, 9), (3.0, 12.0)),
    (_RY_MINUS, (6, -6, 9), (3.0, 12.0)),
    (_RX_PLUS, (6, -3, 12), (3.0, 12.0)),
    (_RX_MINUS, (6, -3, 6), (3.0, 12.0)),
    (_I, (6, -3, 9), (3.0, 12.0)),
    (_I, (6, -3, 9), (2.5, 9.0)),
]
# Bounds: scale = 1 / (min near * 0.75) = 1 / (2 * 0.75) = 2 / 3 (the nearest bound -> 4 / 3).
# Mean position (6, -3, 9) (the pairs cancel), scaled (4, -2, 6). Mean backward axis:
# 5 * (0, 0, 1) + Ry pair (0, 0, 1.6) + Rx pair (0, 0, 1.6) -> +z; mean up: 5 * (0, 1, 0) + Ry pair
# (0, 2, 0) + Rx pair (0, 1.6, 0) -> +y; so the average pose has the identity rotation and
# re-centring only subtracts (4, -2, 6).
# Loaded positions: 2 / 3 * (position - (6, -3, 9)); rotations stay those above.
LLFF_POSITIONS = [(0, 0, 0), (2, 0, 0), (-2, 0, 0), (0, 2, 0), (0, -2, 0), (0, 0, 2), (0, 0, -2),
                  (0, 0, 0), (0, 0, 0)]
LLFF_ROTATIONS = {
    0: np.eye(3),
    3: [[.8, 0, .6], [0, 1, 0], [-.6, 0, .8]],
    4: [[.8, 0, -.6], [0, 1, 0], [.6, 0, .8]],
    5: [[1, 0, 0], [0, .8, -.6], [0, .6, .8]],
    6: [[1, 0, 0], [0, .8, .6], [0, -.6, .8]],
}


def _llff_row(columns, position, bounds):
  """One poses_bounds row: the 3x5 [down | right | back | position | hwf], row-major, and bounds."""
  matrix = np.column_stack([*columns, position, LLFF_HWF])
  return np.concatenate([matrix.ravel(), bounds])


@pytest.fixture(scope='module')
def llff_dir(tmp_path_factory):
  """poses_bounds.npy of LLFF_CAMERAS and images_8/ with 9 2x4 images; image k has red 20k + 10."""
  out = str(tmp_path_factory.mktemp('llff_typed'))
  np.save(os.path.join(out, 'poses_bounds.npy'),
          np.stack([_llff_row(*camera) for camera in LLFF_CAMERAS]))
  for k in range(len(LLFF_CAMERAS)):
    pixels = np.zeros((2, 4, 3), np.uint8)
    pixels[..., 0] = 20 * k + 10
    pixels[..., 1] = [[0, 1, 2, 3], [4, 5, 6, 7]]
    pixels[..., 2] = 200
    _png(os.path.join(out, 'images_8', f'IMG_{k:04d}.png'), pixels)
  return out


def test_llff_test_split_is_every_8th_image(llff_dir):
  views = llff.load_llff(llff_dir, 'test')
  assert views.ids.tolist() == [0, 8]
  assert views.names == ('images_8/IMG_0000.png', 'images_8/IMG_0008.png')
  np.testing.assert_allclose(views.images[:, 0, 0, 0], [10 / 255, 170 / 255], atol=1e-6)


def test_llff_train_split_picks_round_half_to_even(llff_dir):
  assert llff.load_llff(llff_dir, 'train').ids.tolist() == [1, 2, 3, 4, 5, 6, 7]
  views = llff.load_llff(llff_dir, 'train', num_train_views=5)
  # rest = [1..7]; linspace(0, 6, 5) = 0, 1.5, 3, 4.5, 6 -> round half to even 0, 2, 3, 4, 6
  # -> ids 1, 3, 4, 5, 7 (round half up would give 0, 2, 3, 5, 6 -> 1, 3, 4, 6, 7).
  assert views.ids.tolist() == [1, 3, 4, 5, 7]
  np.testing.assert_allclose(views.images[:, 0, 0, 0], np.array([30, 70, 90, 110, 150]) / 255,
                             atol=1e-6)
  np.testing.assert_allclose(views.images[0, ..., 1], np.array([[0, 1, 2, 3], [4, 5, 6, 7]]) / 255,
                             atol=1e-6)


def test_llff_poses_are_reordered_scaled_and_recentred(llff_dir):
  views = llff.load_llff(llff_dir, 'train')  # ids 1..7
  for k, view_id in enumerate(views.ids):
    np.testing.assert_allclose(views.c2w[k, :3, 3], LLFF_POSITIONS[view_id], atol=1e-5)
    if view_id in LLFF_ROTATIONS:
      np.testing.assert_allclose(views.c2w[k, :3, :3], LLFF_ROTATIONS[view_id], atol=1e-6)
    else:
      np.testing.assert_allclose(views.c2w[k, :3, :3], np.eye(3), atol=1e-6)
    np.testing.assert_allclose(views.c2w[k, 3], [0, 0, 0, 1])
  test = llff.load_llff(llff_dir, 'test')
  np.testing.assert_allclose(test.c2w[:, :3, :], np.tile(np.eye(3, 4), (2, 1, 1)), atol=1e-5)
  # x -> 2 / 3 * x - (4, -2, 6).
  np.testing.assert_allclose(views.transform, [[2 / 3, 0, 0, -4], [0, 2 / 3, 0, 2],
                                               [0, 0, 2 / 3, -6], [0, 0, 0, 1]], atol=1e-9)
  # Bounds * 2 / 3: id 0 (2, 10) -> (4 / 3, 20 / 3), id 8 (2.5, 9) -> (5 / 3, 6).
  np.testing.assert_allclose(test.bounds, [[4 / 3, 20 / 3], [5 / 3, 6.0]], rtol=1e-6)
  assert views.bounds.min() == pytest.approx(2.0)  # 3 * 2 / 3: the train views' nearest


def test_llff_focal_after_downsampling_and_ndc_bounds(llff_dir):
  views = llff.load_llff(llff_dir, 'train')
  assert views.focal == pytest.approx(5.0)  # 40 / 8
  assert (views.h, views.w) == (2, 4)
  assert (views.near, views.far) == (0.0, 1.0)


@pytest.mark.parametrize('view_id, row, col, origin, direction, viewdir', [
    # View 1: identity rotation at (2, 0, 0). Pixel (0, 0): camera direction
    # ((0.5 - 2) / 5, -(0.5 - 1) / 5, -1) = (-0.3, 0.1, -1), also the world one.
    # Onto the near plane z = -1: t = 1, o' = (1.7, 0.1, -1).
    # NDC origin (-2f/W * ox/oz, -2f/H * oy/oz, 1 + 2 / oz) = (2.5 * 1.7, 5 * 0.1, -1);
    # NDC direction (-2.5 * (dx/dz - ox/oz), -5 * (dy/dz - oy/oz), -2 / oz)
    #   = (-2.5 * (0.3 + 1.7), -5 * (-0.1 + 0.1), 2).
    (1, 0, 0, (4.25, 0.5, -1.0), (-5.0, 0.0, 2.0), (-0.3, 0.1, -1.0)),
    # View 5: Rx+ at (0, 0, 2). Pixel (1, 3): camera ((3.5 - 2) / 5, -(1.5 - 1) / 5, -1)
    # = (0.3, -0.1, -1); world (0.3, .8 * -.1 - .6 * -1, .6 * -.1 + .8 * -1) = (0.3, 0.52, -0.86).
    # t = (-1 - 2) / -0.86 = 150 / 43: o' = (45 / 43, 78 / 43, -1); NDC origin
    # (2.5 * 45 / 43, 5 * 78 / 43, -1); direction (-2.5 * (-15 / 43 + 45 / 43),
    # -5 * (-26 / 43 + 78 / 43), 2).
    (5, 1, 3, (112.5 / 43, 390 / 43, -1.0), (-75 / 43, -260 / 43, 2.0), (0.3, 0.52, -0.86)),
])
def test_llff_ndc_ray_by_hand(llff_dir, view_id, row, col, origin, direction, viewdir):
  views = llff.load_llff(llff_dir, 'train')
  i = views.ids.tolist().index(view_id)
  o, d, v, _, near, far = _ray(views, i, row, col)
  np.testing.assert_allclose(o, origin, rtol=1e-5, atol=1e-5)
  np.testing.assert_allclose(d, direction, rtol=1e-5, atol=1e-5)
  np.testing.assert_allclose(v, viewdir, atol=1e-6)  # world direction, not normalized
  np.testing.assert_allclose([near[0], far[0]], [0.0, 1.0])


# DTU: 49 (50) projection matrices P = lambda K [R | t] with t = -R C, 8x8 images.

DTU_K = np.array([[16.0, 0.0, 3.0], [0.0, 20.0, 5.0], [0.0, 0.0, 1.0]])  # f_x 16, f_y 20, c (3, 5)
_RY = [[.8, 0, .6], [0, 1, 0], [-.6, 0, .8]]  # OpenCV world-to-camera rotations
_RY_T = [[.8, 0, -.6], [0, 1, 0], [.6, 0, .8]]
# (R, camera centre C, lambda) of view ids 0..5; ids 6..48 (and 49) are (I, C0, 1).
# C0 = (10, 20, -30); offsets (+-40, 0, 0), (0, +-25, 0), (0, 0, +-20).
DTU_C0 = (10.0, 20.0, -30.0)
DTU_CAMERAS = [
    (np.eye(3), (50.0, 20.0, -30.0), 1.0),
    (np.eye(3), (-30.0, 20.0, -30.0), 1.0),
    (_RY, (10.0, 45.0, -30.0), 2.5),
    (_RY_T, (10.0, -5.0, -30.0), 1.0),
    (np.eye(3), (10.0, 20.0, -10.0), 0.5),
    (np.eye(3), (10.0, 20.0, -50.0), 2.5),
]
# OpenGL camera-to-world of the files: [R^T D | C], D = diag(1, -1, -1). Average pose: mean
# position C0; mean backward axis -R[2, :]: (0, 0, -1) for I, (.6, 0, -.8) and (-.6, 0, -.8) for the
# Ry pair -> (0, 0, -1); mean up -R[1, :] = (0, -1, 0) -> average rotation D. Re-centred positions
# D (C - C0): (40, 0, 0), (-40, 0, 0), (0, -25, 0), (0, 25, 0), (0, 0, -20), (0, 0, 20); the largest
# |coordinate| (and |position|) is 40: scale 1 / 40. Rotations become D R^T D: I for R = I and
# [[.8, 0, .6], [0, 1, 0], [-.6, 0, .8]] for view 2 (its transpose for view 3).
DTU_POSITIONS = [(1, 0, 0), (-1, 0, 0), (0, -0.625, 0), (0, 0.625, 0), (0, 0, -0.5), (0, 0, 0.5)]
DTU_ROTATIONS = [np.eye(3), np.eye(3), _RY, _RY_T, np.eye(3), np.eye(3)]
# The similarity x -> D (x - C0) / 40 = D x / 40 - (0.25, -0.5, 0.75).
DTU_TRANSFORM = [[1 / 40, 0, 0, -0.25], [0, -1 / 40, 0, 0.5], [0, 0, -1 / 40, -0.75], [0, 0, 0, 1]]
DTU_IDS = [2, 4, 5]  # views with images (and masks)

# Red channel of every image (green 10, blue 250). The four 4x4 blocks at factor 4:
#   (0, 0): 40 with 200 at a corner: area (15 * 40 + 200) / 16 = 50; released (central 2x2) 40
#   (0, 1): 20 with a central 2x2 of 100: area (12 * 20 + 4 * 100) / 16 = 40; released 100
#   (1, 0): 80: 80 either way
#   (1, 1): 0 with 160 in its last column: area 4 * 160 / 16 = 40; released 0
DTU_RED = [[200, 40, 40, 40, 20, 20, 20, 20],
           [40, 40, 40, 40, 20, 100, 100, 20],
           [40, 40, 40, 40, 20, 100, 100, 20],
           [40, 40, 40, 40, 20, 20, 20, 20],
           [80, 80, 80, 80, 0, 0, 0, 160],
           [80, 80, 80, 80, 0, 0, 0, 160],
           [80, 80, 80, 80, 0, 0, 0, 160],
           [80, 80, 80, 80, 0, 0, 0, 160]]
# An anti-aliased mask. Object only where it is 255; the 4x4 blocks at factor 4:
#   (0, 0): all 255                       -> object (area and released)
#   (0, 1): 255 but a border pixel 128    -> area: no; released (central 2x2 all 255): object
#   (1, 0): 255 but a central pixel 128   -> no either way (a threshold of 128 would say object)
#   (1, 1): 0                             -> no
DTU_MASK = [[255, 255, 255, 255, 128, 255, 255, 255],
            [255, 255, 255, 255, 255, 255, 255, 255],
            [255, 255, 255, 255, 255, 255, 255, 255],
            [255, 255, 255, 255, 255, 255, 255, 255],
            [255, 255, 255, 255, 0, 0, 0, 0],
            [255, 128, 255, 255, 0, 0, 0, 0],
            [255, 255, 255, 255, 0, 0, 0, 0],
            [255, 255, 255, 255, 0, 0, 0, 0]]


def _dtu_projection(view_id):
  """P = lambda K [R | -R C] of a view (numpy products of the typed numbers)."""
  rotation, centre, scale = (DTU_CAMERAS[view_id] if view_id < len(DTU_CAMERAS)
                             else (np.eye(3), DTU_C0, 1.0))
  rotation = np.asarray(rotation, dtype=np.float64)
  t = -rotation @ np.asarray(centre)
  return scale * DTU_K @ np.column_stack([rotation, t])


def _dtu_image():
  """The 8x8 RGB image of every DTU view: red DTU_RED, green 10, blue 250."""
  pixels = np.zeros((8, 8, 3), np.uint8)
  pixels[..., 0], pixels[..., 1], pixels[..., 2] = DTU_RED, 10, 250
  return pixels


@pytest.fixture(scope='module')
def dtu_root(tmp_path_factory):
  """Calibration/cal18/pos_001..050.txt, Rectified/scan8 and scan40 images of DTU_IDS (and
  rect_050_3_r7000.png of scan 8), idrmasks/scan8/{id}.png and idrmasks/scan40/mask/{id}.png."""
  root = str(tmp_path_factory.mktemp('dtu_typed'))
  os.makedirs(os.path.join(root, 'Calibration', 'cal18'))
  for view_id in range(50):
    np.savetxt(os.path.join(root, 'Calibration', 'cal18', f'pos_{view_id + 1:03d}.txt'),
               _dtu_projection(view_id), fmt='%.10f')
  for scan, mask_folder in ((8, 'scan8'), (40, os.path.join('scan40', 'mask'))):
    for view_id in DTU_IDS:
      _png(os.path.join(root, 'Rectified', f'scan{scan}', f'rect_{view_id + 1:03d}_3_r5000.png'),
           _dtu_image())
      _png(os.path.join(root, 'idrmasks', mask_folder, f'{view_id:03d}.png'), DTU_MASK)
  _png(os.path.join(root, 'Rectified', 'scan8', 'rect_050_3_r7000.png'), _dtu_image())
  return root


def _load_dtu(root, scan=8, **kwargs):
  """The train split of DTU_IDS (unless given) with the idrmasks (unless mask_dir is given)."""
  kwargs.setdefault('train_ids', DTU_IDS)
  kwargs.setdefault('mask_dir', os.path.join(root, 'idrmasks'))
  return dtu.load_dtu(os.path.join(root, 'Rectified'), 'train', scan, **kwargs)


def test_dtu_decomposes_projections_into_k_and_camera_centres(dtu_root):
  views = _load_dtu(dtu_root, factor=1)
  # K back from lambda K [R | t] whatever lambda (0.5, 1, 2.5): K[2, 2] = 1.
  np.testing.assert_allclose(views.intrinsics, np.tile(DTU_K, (3, 1, 1)), atol=1e-6)
  assert views.focal == pytest.approx(18.0)  # mean of f_x 16 and f_y 20
  # Camera centres C = -R^T t, mapped back through the typed inverse x = C0 + 40 D y.
  positions = views.rig_c2w[:6, :3, 3].astype(np.float64)
  centres = np.asarray(DTU_C0) + 40.0 * positions * [1.0, -1.0, -1.0]
  np.testing.assert_allclose(centres, [c for _, c, _ in DTU_CAMERAS], atol=1e-4)


def test_dtu_recentres_and_scales_the_largest_position_to_1(dtu_root):
  # In this rig the largest |coordinate| and the largest |position| are both 40 (view 0); the next
  # test tells the two apart.
  views = _load_dtu(dtu_root, factor=1)
  np.testing.assert_allclose(views.transform, DTU_TRANSFORM, atol=1e-9)
  np.testing.assert_allclose(views.rig_c2w[:6, :3, 3], DTU_POSITIONS, atol=1e-6)
  np.testing.assert_allclose(views.rig_c2w[6:, :3, 3], np.zeros((43, 3)), atol=1e-6)
  np.testing.assert_allclose(views.rig_c2w[:6, :3, :3], DTU_ROTATIONS, atol=1e-6)
  np.testing.assert_allclose(views.rig_c2w[6:, :3, :3], np.tile(np.eye(3), (43, 1, 1)), atol=1e-6)
  assert np.abs(views.rig_c2w[:, :3, 3]).max() == pytest.approx(1.0)
  for k, view_id in enumerate(DTU_IDS):
    np.testing.assert_allclose(views.c2w[k, :3, 3], DTU_POSITIONS[view_id], atol=1e-6)
    np.testing.assert_allclose(views.c2w[k, :3, :3], DTU_ROTATIONS[view_id], atol=1e-6)
  assert (views.near, views.far) == (0.5, 3.5)
  assert views.names == ('scan8/rect_003_3_r5000.png', 'scan8/rect_005_3_r5000.png',
                         'scan8/rect_006_3_r5000.png')


@pytest.mark.parametrize('view_id, row, col, origin, direction', [
    # Factor 1. Pixel centre (j + 0.5, i + 0.5); OpenCV K^-1 direction
    # ((x - 3) / 16, (y - 5) / 20, 1), OpenGL (x', -y', -1).
    # View 5 at (0, 0, 0.5), identity rotation. Pixel (0, 0): ((0.5 - 3) / 16, -(0.5 - 5) / 20, -1)
    # = (-0.15625, 0.225, -1); onto z = 0 at t = 0.5: (-0.078125, 0.1125, 0).
    (5, 0, 0, (-0.078125, 0.1125, 0.0), (-0.15625, 0.225, -1.0)),
    # Pixel (7, 7): ((7.5 - 3) / 16, -(7.5 - 5) / 20, -1) = (0.28125, -0.125, -1); t = 0.5.
    (5, 7, 7, (0.140625, -0.0625, 0.0), (0.28125, -0.125, -1.0)),
    # View 4 at (0, 0, -0.5): t = -0.5: (0, 0, -0.5) - 0.5 * (-0.15625, 0.225, -1).
    (4, 0, 0, (0.078125, -0.1125, 0.0), (-0.15625, 0.225, -1.0)),
    # View 2 at (0, -0.625, 0) (already on z = 0), rotation [[.8, 0, .6], [0, 1, 0], [-.6, 0, .8]]:
    # (.8 * -0.15625 + .6 * -1, 0.225, -.6 * -0.15625 + .8 * -1) = (-0.725, 0.225, -0.70625).
    (2, 0, 0, (0.0, -0.625, 0.0), (-0.725, 0.225, -0.70625)),
])
def test_dtu_near_origin_rays_through_pixel_centres(dtu_root, view_id, row, col, origin,
                                                    direction):
  views = _load_dtu(dtu_root, factor=1)
  o, d, v, radius, near, far = _ray(views, DTU_IDS.index(view_id), row, col)
  np.testing.assert_allclose(o, origin, atol=1e-6)
  np.testing.assert_allclose(d, direction, atol=1e-6)
  np.testing.assert_allclose(v, np.array(direction) / np.linalg.norm(direction), atol=1e-6)
  np.testing.assert_allclose(radius, [RADIUS_SCALE / 20.0], rtol=1e-5)  # 2 / sqrt(12) / f_y
  np.testing.assert_allclose([near[0], far[0]], [0.5, 3.5])


@pytest.mark.parametrize('view_id', DTU_IDS)
def test_dtu_rays_project_back_onto_their_pixels(dtu_root, view_id):
  views = _load_dtu(dtu_root, factor=1)
  rays = views_lib.image_rays(views, DTU_IDS.index(view_id))
  # A point 1.7 along each ray, back in the files' frame by the typed inverse x = C0 + 40 D y,
  # projected by the typed P, lands on the pixel centre (j + 0.5, i + 0.5).
  points = np.asarray(rays.origins, np.float64) + 1.7 * np.asarray(rays.directions, np.float64)
  world = np.asarray(DTU_C0) + 40.0 * points * [1.0, -1.0, -1.0]
  image = np.concatenate([world, np.ones((8, 8, 1))], axis=-1) @ _dtu_projection(view_id).T
  rows, cols = np.meshgrid(np.arange(8), np.arange(8), indexing='ij')
  np.testing.assert_allclose(image[..., 0] / image[..., 2], cols + 0.5, atol=1e-4)
  np.testing.assert_allclose(image[..., 1] / image[..., 2], rows + 0.5, atol=1e-4)


def test_dtu_factor_4_scales_k_and_the_footprint(dtu_root):
  views = _load_dtu(dtu_root, factor=4)
  # diag(1/4, 1/4, 1) K: f (4, 5), principal point (0.75, 1.25).
  np.testing.assert_allclose(views.intrinsics[0], [[4, 0, 0.75], [0, 5, 1.25], [0, 0, 1]],
                             atol=1e-6)
  assert (views.h, views.w) == (2, 2)
  o, d, _, radius, _, _ = _ray(views, DTU_IDS.index(5), 1, 1)
  # Pixel (1, 1) of view 5: ((1.5 - 0.75) / 4, -(1.5 - 1.25) / 5, -1) = (0.1875, -0.05, -1), the
  # centre (6, 6) of its 4x4 block at full resolution; origin (0, 0, 0.5) + 0.5 d.
  np.testing.assert_allclose(d, [0.1875, -0.05, -1.0], atol=1e-6)
  np.testing.assert_allclose(o, [0.09375, -0.025, 0.0], atol=1e-6)
  np.testing.assert_allclose(radius, [RADIUS_SCALE / 5.0], rtol=1e-5)  # 2 / sqrt(12) / (20 / 4)
  rays = views_lib.image_rays(views, 0)
  np.testing.assert_allclose(rays.radii, np.full((2, 2, 1), RADIUS_SCALE / 5.0), rtol=1e-5)


def test_dtu_images_at_factor_1(dtu_root):
  views = _load_dtu(dtu_root, factor=1)
  np.testing.assert_allclose(views.images[1, ..., 0], np.array(DTU_RED) / 255, atol=1e-6)
  np.testing.assert_allclose(views.images[1, ..., 1:], np.tile([10 / 255, 250 / 255], (8, 8, 1)),
                             atol=1e-6)


@pytest.mark.parametrize('mode, red', [
    ('area', [[50, 40], [80, 40]]),
    ('released', [[40, 100], [80, 0]]),
])
def test_dtu_image_downsampling_modes(dtu_root, mode, red):
  views = _load_dtu(dtu_root, factor=4, resize_mode=mode)
  np.testing.assert_allclose(views.images[0, ..., 0], np.array(red) / 255, atol=1e-6)
  np.testing.assert_allclose(views.images[0, ..., 2], np.full((2, 2), 250 / 255), atol=1e-6)


def test_dtu_mask_is_255_only_at_factor_1(dtu_root):
  views = _load_dtu(dtu_root, factor=1)
  np.testing.assert_array_equal(views.masks[0], np.array(DTU_MASK) == 255)


@pytest.mark.parametrize('mode, expected', [
    ('area', [[True, False], [False, False]]),
    ('released', [[True, True], [False, False]]),
])
@pytest.mark.parametrize('scan', [8, 40])  # scan 40 keeps its masks in idrmasks/scan40/mask/
def test_dtu_masks_binarized_then_downsampled(dtu_root, mode, expected, scan):
  views = _load_dtu(dtu_root, scan=scan, factor=4, resize_mode=mode)
  assert views.masks.shape == (3, 2, 2)
  np.testing.assert_array_equal(views.masks, np.tile(expected, (3, 1, 1)))


def test_dtu_view_49_reads_the_r7000_image(dtu_root):
  views = _load_dtu(dtu_root, factor=1, train_ids=[49], num_scan_views=50, mask_dir=None)
  assert views.names == ('scan8/rect_050_3_r7000.png',)
  np.testing.assert_allclose(views.c2w[0, :3, 3], [0, 0, 0], atol=1e-6)  # the camera at C0


def test_dtu_scale_is_the_largest_coordinate_as_the_release(tmp_path):
  # The release's rescale_poses divides by max |x|, |y|, |z| of the re-centred positions (not
  # the largest Euclidean norm). Views 0 and 1 at C0 +- (30, 40, 0), the others at C0 (R = I):
  # re-centred D (+-30, +-40, 0) = (+-30, -+40, 0): max |coordinate| 40 (norm 50) -> scale 1 / 40.
  os.makedirs(os.path.join(tmp_path, 'Calibration', 'cal18'))
  for view_id in range(49):
    centre = np.array([10.0, 20.0, -30.0]) + {0: (30, 40, 0), 1: (-30, -40, 0)}.get(view_id, 0)
    projection = DTU_K @ np.column_stack([np.eye(3), -centre])
    np.savetxt(os.path.join(tmp_path, 'Calibration', 'cal18', f'pos_{view_id + 1:03d}.txt'),
               projection)
  _png(os.path.join(tmp_path, 'Rectified', 'scan8', 'rect_001_3_r5000.png'), _dtu_image())
  views = dtu.load_dtu(os.path.join(tmp_path, 'Rectified'), 'train', 8, factor=1, train_ids=[0])
  np.testing.assert_allclose(views.c2w[0, :3, 3], [0.75, -1.0, 0.0], atol=1e-6)
