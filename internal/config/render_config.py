"""Settings of render.py (camera paths and videos): one gin-configurable dataclass.

`configs.load_config` registers it before every parse (internal/config/gin_setup.py), so
`RenderConfig.*` bindings may sit in the gin files that train.py and eval.py read too (they do
not use them). render.py's flags (--num_frames) override the gin values.
"""
import dataclasses
from typing import Optional, Tuple

import gin


@gin.configurable
@dataclasses.dataclass
class RenderConfig:
  """How render.py builds camera paths and writes videos."""
  # Every path.
  num_frames: int = 120  # Frames of a path; the closing frame (= frame 0) is not repeated.
  num_rotations: float = 1.0  # Turns of the orbit / spiral (whole numbers close the loop).
  path_uses_all_train_views: bool = False  # Derive the path from every train camera of the
  #   split, not only the few-shot ones (loads all their images).
  # Blender orbit (None: the mean of the training cameras).
  orbit_radius: Optional[float] = None  # Camera distance to the origin, world units.
  orbit_elevation_deg: Optional[float] = None  # Elevation above the z = 0 plane, degrees.
  # LLFF spiral.
  spiral_rotations: float = 2.0  # Turns of the LLFF spiral (overrides num_rotations there).
  spiral_radius_percentile: float = 90.0  # Radii: this percentile of |camera - mean camera|.
  spiral_focus_dt: float = 0.75  # Focus depth 1 / ((1 - dt) / near + dt / far).
  # DTU spiral.
  dtu_radius: Optional[float] = None  # Circle radius, world units (None: the cameras' spread).
  dtu_elevation_deg: float = 0.0  # Tilts the circle's centre upwards about the focus point.
  dtu_distance_scale: float = 1.0  # Camera distance to the focus / the cameras' mean distance.
  dtu_depth_amplitude: float = 0.0  # Relative in-and-out motion along the view axis.
  # Video.
  fps: int = 30  # Frames per second of the mp4 files.
  quality: int = 8  # imageio-ffmpeg quality, 1 (worst) to 10 (best; 8 is H.264 crf 10).
  depth_mode: Optional[str] = None  # 'depth' or 'disparity' (None: disparity for llff).
  depth_percentiles: Tuple[float, float] = (1.0, 99.0)  # Fixed colour range over all frames.
  depth_min_acc: float = 0.5  # Pixels with less opacity do not set the colour range.
