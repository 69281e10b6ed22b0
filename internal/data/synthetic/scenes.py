"""Declarations of procedural scenes: primitives, materials, light, effects, registry (camera rigs:
rigs.py).

Everything here is an immutable description plus the per-primitive analytic geometry (ray hit,
normal, distance, texture coordinates); `raycast.py` turns a scene into images. All geometry works
on flat float64 arrays: origins/directions/points are [N, 3], ray parameters are [N].

A scene declares the effects it needs in `Effects`; the renderer simulates only those.
"""
import dataclasses
from typing import Optional, Tuple, Union

import numpy as np

from internal.data.synthetic import rigs

Vec3 = rigs.Vec3

# Ray parameters at or below this are not hits (avoids self-hits of rays that start on a surface).
T_MIN = 1e-6


@dataclasses.dataclass(frozen=True)
class Material:
  """Albedo texture in object-local coordinates plus optional Blinn-Phong parameters.

  Attributes:
    color_a, color_b: the two albedos (RGB in [0, 1]) of the pattern.
    pattern: 'solid' (color_a), 'checker' (3D checkerboard) or 'stripes' (bands along `axis`).
    frequency: cells per unit length of the local coordinates.
    axis: local axis (0, 1, 2) the stripes vary along.
    specular: Blinn-Phong strength (used only by scenes whose effects enable specular).
    shininess: Blinn-Phong exponent.
  """
  color_a: Vec3 = (0.8, 0.8, 0.8)
  color_b: Vec3 = (0.2, 0.2, 0.2)
  pattern: str = 'checker'
  frequency: float = 4.0
  axis: int = 2
  specular: float = 0.0
  shininess: float = 32.0


# The pattern's cell boundaries are shifted by a quarter cell so that the faces of boxes and planes
# placed at round coordinates do not sit on a boundary (which would flicker with rounding).
_PHASE = 0.25


def texture(material, local):
  """Albedo [M, 3] of `material` at object-local points [M, 3]."""
  a, b = np.asarray(material.color_a), np.asarray(material.color_b)
  cells = np.floor(local * material.frequency + _PHASE)
  if material.pattern == 'solid':
    return np.broadcast_to(a, local.shape).copy()
  if material.pattern == 'checker':
    parity = cells.sum(axis=-1) % 2
  elif material.pattern == 'stripes':
    parity = cells[:, material.axis] % 2
  else:
    raise ValueError(f'unknown texture pattern {material.pattern!r}; use solid, checker or stripes')
  return np.where(parity[:, None] == 0, a, b)


def _nearest_positive(t0, t1):
  """Per ray the smaller of two ray parameters [N] that exceeds T_MIN, inf if neither does."""
  t0 = np.where(t0 > T_MIN, t0, np.inf)
  t1 = np.where(t1 > T_MIN, t1, np.inf)
  return np.minimum(t0, t1)


class _Centred:
  """Primitives whose texture coordinates are the offset from their `center`."""

  def local(self, points):
    """Texture coordinates [N, 3]."""
    return points - np.asarray(self.center)


@dataclasses.dataclass(frozen=True)
class Sphere(_Centred):
  """A sphere; texture coordinates are the offset from its centre."""
  center: Vec3
  radius: float
  material: Material = Material()

  def intersect(self, origins, directions):
    """Nearest ray parameter t [N] > T_MIN of a hit, inf on a miss (t in units of `directions`)."""
    offset = origins - np.asarray(self.center)
    a = np.sum(directions * directions, axis=-1)
    b = np.sum(offset * directions, axis=-1)
    c = np.sum(offset * offset, axis=-1) - self.radius**2
    disc = b * b - a * c
    root = np.sqrt(np.maximum(disc, 0.0))
    with np.errstate(invalid='ignore'):
      t = _nearest_positive((-b - root) / a, (-b + root) / a)
    return np.where(disc >= 0.0, t, np.inf)

  def normal_at(self, points):
    """Outward unit normals [N, 3] at surface points [N, 3]."""
    offset = points - np.asarray(self.center)
    return offset / np.linalg.norm(offset, axis=-1, keepdims=True)

  def distance(self, points):
    """Unsigned distance [N] from points [N, 3] to the surface."""
    return np.abs(np.linalg.norm(points - np.asarray(self.center), axis=-1) - self.radius)

  def bounding_radius(self):
    """Radius of the smallest origin-centred ball holding the primitive."""
    return float(np.linalg.norm(self.center)) + self.radius


@dataclasses.dataclass(frozen=True)
class Box(_Centred):
  """An axis-aligned box; texture coordinates are the offset from its centre."""
  center: Vec3
  half_size: Vec3
  material: Material = Material()

  def intersect(self, origins, directions):
    """Nearest ray parameter t [N] > T_MIN of a hit, inf on a miss (slab method)."""
    safe = np.where(np.abs(directions) < 1e-12, 1e-12, directions)
    lo = (np.asarray(self.center) - np.asarray(self.half_size) - origins) / safe
    hi = (np.asarray(self.center) + np.asarray(self.half_size) - origins) / safe
    t_enter = np.minimum(lo, hi).max(axis=-1)
    t_exit = np.maximum(lo, hi).min(axis=-1)
    t = _nearest_positive(t_enter, t_exit)
    return np.where(t_enter <= t_exit, t, np.inf)

  def normal_at(self, points):
    """Outward unit normals [N, 3] at surface points [N, 3] (the face the point is closest to)."""
    scaled = (points - np.asarray(self.center)) / np.asarray(self.half_size)
    axis = np.argmax(np.abs(scaled), axis=-1)
    normals = np.zeros_like(points)
    rows = np.arange(len(points))
    normals[rows, axis] = np.sign(scaled[rows, axis])
    return normals

  def distance(self, points):
    """Unsigned distance [N] from points [N, 3] to the surface."""
    q = np.abs(points - np.asarray(self.center)) - np.asarray(self.half_size)
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    inside = np.minimum(q.max(axis=-1), 0.0)
    return np.abs(outside + inside)

  def bounding_radius(self):
    """Radius of the smallest origin-centred ball holding the primitive."""
    corner = np.abs(np.asarray(self.center)) + np.asarray(self.half_size)
    return float(np.linalg.norm(corner))


def _tangents(normal):
  """Two unit tangents [3], [3] completing the unit `normal` to a right-handed frame."""
  helper = np.eye(3)[np.argmin(np.abs(normal))]
  u = np.cross(normal, helper)
  u /= np.linalg.norm(u)
  return u, np.cross(normal, u)


@dataclasses.dataclass(frozen=True)
class Plane:
  """A two-sided plane through `point` with `normal`; finite (a rectangle) if `half_extent` is set.

  Texture coordinates are (u, v, 0) in the plane's tangent frame around `point`.
  """
  point: Vec3
  normal: Vec3
  half_extent: Optional[Tuple[float, float]] = None
  material: Material = Material()

  def _frame(self):
    """Unit normal, u and v tangents, each [3]."""
    n = np.asarray(self.normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    return (n,) + _tangents(n)

  def _plane_coords(self, points):
    """Coordinates [N, 3] of points along (u, v, n) relative to `point`."""
    n, u, v = self._frame()
    offset = points - np.asarray(self.point)
    return np.stack([offset @ u, offset @ v, offset @ n], axis=-1)

  def intersect(self, origins, directions):
    """Ray parameter t [N] > T_MIN of the hit, inf on a miss (parallel rays miss)."""
    n = self._frame()[0]
    denom = directions @ n
    with np.errstate(divide='ignore', invalid='ignore'):
      t = ((np.asarray(self.point) - origins) @ n) / denom
    t = np.where((np.abs(denom) > 1e-12) & (t > T_MIN), t, np.inf)
    if self.half_extent is not None:
      hit = np.isfinite(t)
      points = origins + np.where(hit, t, 0.0)[:, None] * directions
      coords = np.abs(self._plane_coords(points)[:, :2])
      inside = np.all(coords <= np.asarray(self.half_extent), axis=-1)
      t = np.where(hit & inside, t, np.inf)
    return t

  def normal_at(self, points):
    """The plane's unit normal [N, 3] (the renderer flips it to face the viewer)."""
    return np.broadcast_to(self._frame()[0], points.shape).copy()

  def distance(self, points):
    """Unsigned distance [N] from points [N, 3] to the plane or rectangle."""
    coords = self._plane_coords(points)
    if self.half_extent is None:
      return np.abs(coords[:, 2])
    outside = np.maximum(np.abs(coords[:, :2]) - np.asarray(self.half_extent), 0.0)
    return np.sqrt(np.sum(outside**2, axis=-1) + coords[:, 2]**2)

  def local(self, points):
    """Texture coordinates [N, 3]: (u, v, 0)."""
    coords = self._plane_coords(points)
    coords[:, 2] = 0.0
    return coords


Primitive = Union[Sphere, Box, Plane]


@dataclasses.dataclass(frozen=True)
class Light:
  """A directional light plus ambient light.

  Attributes:
    direction: direction TOWARDS the light (normalized by the renderer).
    intensity: scale of the Lambertian term.
    ambient: constant light added to every surface.
  """
  direction: Vec3 = (0.4, -0.3, 0.85)
  intensity: float = 0.75
  ambient: float = 0.3


@dataclasses.dataclass(frozen=True)
class Effects:
  """The effects a scene calls for; the renderer computes only the enabled ones.

  Attributes:
    background_alpha: transparent background: the renderer returns an alpha channel (Blender).
    specular: Blinn-Phong highlights on materials with `specular > 0` (view-dependent colour).
    table_plane: the scene's `table` is rendered (DTU-like); it is not part of the object mask.
    shadows: objects occlude the directional light (shadow rays towards the light).
    near_camera_content: content may come close to the cameras (LLFF-like); the renderer reports
      per-view depth bounds (what LLFF's poses_bounds.npy stores).
  """
  background_alpha: bool = False
  specular: bool = False
  table_plane: bool = False
  shadows: bool = False
  near_camera_content: bool = False


@dataclasses.dataclass(frozen=True)
class Scene:
  """A procedural scene.

  Attributes:
    name: registry name.
    objects: the primitives that make up the object (they form the object mask).
    effects: which effects the renderer simulates.
    rig: how the writers place cameras.
    light: the directional + ambient light.
    background: RGB of rays that hit nothing (rgb under alpha 0 for transparent backgrounds).
    table: the support plane, present exactly when `effects.table_plane` is set.
  """
  name: str
  objects: Tuple[Primitive, ...]
  effects: Effects
  rig: rigs.Rig
  light: Light = Light()
  background: Vec3 = (0.0, 0.0, 0.0)
  table: Optional[Plane] = None

  def __post_init__(self):
    if (self.table is not None) != self.effects.table_plane:
      raise ValueError(f'scene {self.name!r}: give a table exactly when effects.table_plane is set')
    if not self.objects:
      raise ValueError(f'scene {self.name!r} has no objects')

  def surfaces(self):
    """The primitives the renderer intersects: objects first, then the table if enabled."""
    return self.objects + ((self.table,) if self.effects.table_plane else ())

  def bounding_radius(self):
    """Radius of the smallest origin-centred ball holding every object (not the table)."""
    return max(p.bounding_radius() for p in self.objects)


def _checker(a, b, frequency, **kwargs):
  return Material(color_a=a, color_b=b, pattern='checker', frequency=frequency, **kwargs)


def _stripes(a, b, frequency, axis, **kwargs):
  return Material(color_a=a, color_b=b, pattern='stripes', frequency=frequency, axis=axis,
                  **kwargs)


def _sphere_objects(specular=0.0):
  """Three textured spheres and a box inside a ball of radius ~1.2 around the origin."""
  return (
      Sphere((-0.45, -0.35, 0.05), 0.45,
             _checker((0.9, 0.2, 0.15), (0.95, 0.9, 0.8), 7.0, specular=specular)),
      Sphere((0.5, 0.15, -0.05), 0.38,
             _stripes((0.15, 0.3, 0.9), (0.95, 0.85, 0.2), 9.0, 2, specular=specular)),
      Sphere((0.0, 0.45, 0.55), 0.3,
             _checker((0.1, 0.7, 0.3), (0.05, 0.05, 0.1), 10.0, specular=specular)),
      Box((0.05, -0.1, -0.63), (0.53, 0.43, 0.19),
          _stripes((0.6, 0.4, 0.25), (0.9, 0.75, 0.55), 6.0, 0)),
  )


def _spheres():
  return Scene('spheres', _sphere_objects(), Effects(background_alpha=True), rigs.HemisphereRig())


def _shiny():
  return Scene('shiny', _sphere_objects(specular=0.6),
               Effects(background_alpha=True, specular=True), rigs.HemisphereRig())


def _table():
  objects = (
      Sphere((0.0, 0.0, 0.1), 0.6, _checker((0.85, 0.3, 0.2), (0.9, 0.9, 0.85), 8.0)),
      Box((0.0, 0.0, -0.38), (0.7, 0.7, 0.12), _stripes((0.3, 0.5, 0.8), (0.9, 0.9, 0.9), 7.0, 1)),
  )
  table = Plane((0.0, 0.0, -0.5), (0.0, 0.0, 1.0), (2.0, 2.0),
                _checker((0.85, 0.85, 0.8), (0.6, 0.6, 0.55), 2.0))
  rig = rigs.HemisphereRig(far=7.0, elevation_deg=(20.0, 60.0), azimuth_deg=(-140.0, -40.0),
                      test_elevation_deg=40.0)
  return Scene('table', objects, Effects(table_plane=True, shadows=True), rig,
               background=(0.05, 0.05, 0.06), table=table)


def _forward():
  objects = (
      Sphere((-0.6, 0.2, -1.8), 0.35, _checker((0.9, 0.6, 0.1), (0.2, 0.1, 0.05), 12.0)),
      Box((0.5, -0.3, -3.2), (0.45, 0.45, 0.45), _checker((0.2, 0.6, 0.9), (0.9, 0.9, 0.9), 6.0)),
      Sphere((-0.2, -0.5, -5.0), 0.9, _stripes((0.8, 0.2, 0.5), (0.95, 0.95, 0.6), 5.0, 1)),
      Plane((0.0, 0.0, -7.0), (0.0, 0.0, 1.0), None,
            _stripes((0.35, 0.45, 0.3), (0.7, 0.75, 0.6), 3.0, 0)),
  )
  return Scene('forward', objects, Effects(near_camera_content=True), rigs.ForwardRig())


# name -> factory of the scene (factories keep module import cheap and scenes immutable).
SCENES = {
    'spheres': _spheres,  # Blender-like: transparent background, Lambertian
    'shiny': _shiny,  # as spheres, with Blinn-Phong highlights on the spheres
    'table': _table,  # DTU-like: object on a table plane, dark background, shadows
    'forward': _forward,  # LLFF-like: forward-facing, content at several depths, back wall
}


def get_scene(name):
  """The registered scene `name`; raises ValueError naming the known scenes."""
  if name not in SCENES:
    raise ValueError(f'unknown scene {name!r}; known scenes: {", ".join(sorted(SCENES))}')
  return SCENES[name]()
