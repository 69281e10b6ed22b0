"""Camera rigs of the synthetic scenes: where the train, test and path cameras of a scene stand
(`HemisphereRig` around an object, Blender and DTU-like; `ForwardRig` facing forward, LLFF-like).
Poses are camera-to-world [4, 4] in OpenGL axes."""
import dataclasses
from typing import Tuple, Union

import numpy as np

from internal.geometry import poses as poses_lib

Vec3 = Tuple[float, float, float]


@dataclasses.dataclass(frozen=True)
class HemisphereRig:
  """Cameras on a sphere around `target`, looking at it, with world +z up (Blender, DTU-like).

  Attributes:
    radius: camera distance to the target.
    near, far: ray bounds in z-depth.
    camera_angle_x: horizontal field of view in radians.
    elevation_deg: (min, max) elevation above the target's horizontal plane.
    azimuth_deg: (min, max) azimuth range, measured from +x towards +y.
    test_elevation_deg: elevation of the circular test path.
  """
  radius: float = 4.0
  near: float = 2.0
  far: float = 6.0
  camera_angle_x: float = 0.6911112070083618  # the Blender scenes' field of view
  elevation_deg: Tuple[float, float] = (5.0, 85.0)
  azimuth_deg: Tuple[float, float] = (-180.0, 180.0)
  test_elevation_deg: float = 30.0
  target: Vec3 = (0.0, 0.0, 0.0)

  def _pose(self, azimuth, elevation):
    """Camera-to-world [4, 4] at azimuth/elevation in radians."""
    direction = np.array([np.cos(elevation) * np.cos(azimuth),
                          np.cos(elevation) * np.sin(azimuth), np.sin(elevation)])
    return poses_lib.look_at(np.asarray(self.target) + self.radius * direction, self.target)

  def random_poses(self, num, seed):
    """[num, 4, 4] poses uniform over the rig's patch of the sphere (uniform in sin(elevation))."""
    rng = np.random.default_rng(seed)
    lo, hi = np.sin(np.radians(self.elevation_deg))
    elevations = np.arcsin(rng.uniform(lo, hi, num))
    azimuths = np.radians(rng.uniform(*self.azimuth_deg, num))
    return np.stack([self._pose(a, e) for a, e in zip(azimuths, elevations)]).reshape(num, 4, 4)

  def grid_poses(self, rows, cols):
    """[rows * cols, 4, 4] poses on an evenly spaced elevation x azimuth grid over the rig's patch,
    row after row from the lowest elevation, alternating the azimuth direction (a serpentine path,
    like the robot arm of DTU)."""
    elevations = np.radians(np.linspace(*self.elevation_deg, rows))
    azimuths = np.radians(np.linspace(*self.azimuth_deg, cols))
    return np.stack([self._pose(a, e) for r, e in enumerate(elevations)
                     for a in (azimuths if r % 2 == 0 else azimuths[::-1])])

  def path_poses(self, num):
    """[num, 4, 4] poses evenly spaced in azimuth at `test_elevation_deg` (a turntable path)."""
    lo, hi = np.radians(self.azimuth_deg)
    azimuths = np.linspace(lo, hi, num, endpoint=(hi - lo) < 2 * np.pi - 1e-9)
    elevation = np.radians(self.test_elevation_deg)
    return np.stack([self._pose(a, elevation) for a in azimuths]).reshape(num, 4, 4)

@dataclasses.dataclass(frozen=True)
class ForwardRig:
  """Forward-facing cameras near `center`, all looking along -z at `focus_depth` (LLFF-like).

  Attributes:
    center: mean camera position.
    spread: half extent of the square patch (in x and y) the cameras are drawn from.
    focus_depth: distance along -z to the point every camera looks at.
    near, far: ray bounds in z-depth (LLFF derives per-view bounds from the depth instead).
    camera_angle_x: horizontal field of view in radians.
  """
  center: Vec3 = (0.0, 0.0, 0.0)
  spread: float = 0.4
  focus_depth: float = 4.0
  near: float = 1.0
  far: float = 9.0
  camera_angle_x: float = 1.0

  def _pose(self, offset):
    """Camera-to-world [4, 4] of a camera shifted by `offset` [2] in x and y."""
    eye = np.asarray(self.center) + np.array([offset[0], offset[1], 0.0])
    target = np.asarray(self.center) - np.array([0.0, 0.0, self.focus_depth])
    return poses_lib.look_at(eye, target, up=(0.0, 1.0, 0.0))

  def random_poses(self, num, seed):
    """[num, 4, 4] poses with offsets uniform over the square patch."""
    offsets = np.random.default_rng(seed).uniform(-self.spread, self.spread, (num, 2))
    return np.stack([self._pose(o) for o in offsets]).reshape(num, 4, 4)

  def path_poses(self, num):
    """[num, 4, 4] poses on a circle of radius `spread` (LLFF's spiral, flattened)."""
    angles = np.linspace(0.0, 2 * np.pi, num, endpoint=False)
    offsets = self.spread * np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    return np.stack([self._pose(o) for o in offsets]).reshape(num, 4, 4)

Rig = Union[HemisphereRig, ForwardRig]
