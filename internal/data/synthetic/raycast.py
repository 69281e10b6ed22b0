"""Vectorized numpy ray casting of procedural scenes: all rays of an image at once.

Depth convention: `depth` is the ray parameter t of the nearest hit, in units of the given
directions. Camera rays from `internal.geometry.camera.rays_from_camera` have camera-space z = -1,
so for them t is the z-depth (distance along the optical axis). Depth maps hold 0 where a ray hits
nothing; the analytic `hit_distance` returns inf there instead.

Only the effects a scene declares (`scenes.Effects`) are computed: no specular term, shadow rays,
alpha channel or depth bounds unless the scene asks for them.
"""
import dataclasses
from typing import Optional, Tuple

import numpy as np

from internal.data.synthetic import scenes
from internal.geometry import camera

# Shadow rays start this far off the surface along its normal.
SHADOW_OFFSET = 1e-4


@dataclasses.dataclass(frozen=True)
class RenderResult:
  """What the ray caster returns for rays with leading dims [...].

  Attributes:
    rgb: [..., 3] float32 colour in [0, 1] (the scene background where nothing is hit).
    alpha: [...] float32, 1 on a hit and 0 elsewhere; None unless effects.background_alpha.
    depth: [...] float32 t of the nearest hit (z-depth for camera rays), 0 where nothing is hit.
    normal: [..., 3] float32 unit world normal facing the ray, 0 where nothing is hit.
    object_mask: [...] bool, the ray hit an object (not the table plane, not the background).
    depth_bounds: (min, max) hit depth; None unless effects.near_camera_content.
  """
  rgb: np.ndarray
  alpha: Optional[np.ndarray]
  depth: np.ndarray
  normal: np.ndarray
  object_mask: np.ndarray
  depth_bounds: Optional[Tuple[float, float]]


def _flat(x):
  """[..., 3] array -> [N, 3] float64."""
  return np.asarray(x, dtype=np.float64).reshape(-1, 3)


def intersect(scene, origins, directions):
  """Nearest hits of flat rays [N, 3] with the scene's surfaces.

  Returns:
    t: [N] ray parameter of the nearest hit (units of `directions`), inf on a miss.
    index: [N] index into `scene.surfaces()` of the surface hit, -1 on a miss.
  """
  all_t = np.stack([s.intersect(origins, directions) for s in scene.surfaces()])
  index = np.argmin(all_t, axis=0)
  t = np.take_along_axis(all_t, index[None], axis=0)[0]
  return t, np.where(np.isfinite(t), index, -1)


def hit_distance(scene, origins, directions):
  """Analytic ray parameter [...] of the nearest hit of rays [..., 3], inf where nothing is hit."""
  shape = np.shape(origins)[:-1]
  return intersect(scene, _flat(origins), _flat(directions))[0].reshape(shape)


def surface_distance(scene, points):
  """Unsigned distance [...] from points [..., 3] to the nearest surface the renderer sees."""
  flat = _flat(points)
  distances = np.stack([s.distance(flat) for s in scene.surfaces()])
  return distances.min(axis=0).reshape(np.shape(points)[:-1])


def lambert(normals, light_dir):
  """Lambertian cosine max(0, n . l) [N] for unit normals [N, 3] and light direction [3]."""
  return np.maximum(normals @ light_dir, 0.0)


def blinn_phong(normals, view_dirs, light_dir, strength, shininess):
  """Blinn-Phong highlight [N] = strength * max(0, n . h)^shininess, h = unit(view + light).

  normals and view_dirs (towards the viewer) are unit [N, 3]; light_dir is unit [3]; strength and
  shininess are per ray [N].
  """
  half = camera.unit(view_dirs + light_dir)
  cosine = np.maximum(np.sum(normals * half, axis=-1), 0.0)
  return strength * cosine**shininess * (normals @ light_dir > 0.0)


def shadow_visibility(scene, points, normals, light_dir):
  """1 where points [N, 3] see the directional light past every object, else 0; [N]."""
  origins = points + SHADOW_OFFSET * normals
  directions = np.broadcast_to(light_dir, points.shape)
  blocked = np.zeros(len(points), dtype=bool)
  for obj in scene.objects:
    blocked |= np.isfinite(obj.intersect(origins, directions))
  return (~blocked).astype(np.float64)


def depth_bounds(depth, hit):
  """(min, max) of the hit depths [N] (LLFF-style per-view bounds); (0, 0) without hits."""
  if not hit.any():
    return 0.0, 0.0
  return float(depth[hit].min()), float(depth[hit].max())


def _surface_attributes(scene, points, index):
  """Per hit: albedo [M, 3], normal [M, 3], specular strength [M], shininess [M].

  points [M, 3] are hit points and index [M] their surface indices.
  """
  albedo, normals = np.zeros_like(points), np.zeros_like(points)
  strength, shininess = np.zeros(len(points)), np.ones(len(points))
  for k, surface in enumerate(scene.surfaces()):
    sel = index == k
    if not sel.any():
      continue
    normals[sel] = surface.normal_at(points[sel])
    albedo[sel] = scenes.texture(surface.material, surface.local(points[sel]))
    strength[sel] = surface.material.specular
    shininess[sel] = surface.material.shininess
  return albedo, normals, strength, shininess


def _shade(scene, points, directions, index):
  """Colour [M, 3] and viewer-facing normals [M, 3] of hits along unit-less directions [M, 3]."""
  albedo, normals, strength, shininess = _surface_attributes(scene, points, index)
  to_viewer = -camera.unit(directions)
  normals = np.where(np.sum(normals * to_viewer, -1, keepdims=True) < 0.0, -normals, normals)
  light = scene.light
  light_dir = camera.unit(np.asarray(light.direction, dtype=np.float64))
  direct = light.intensity * lambert(normals, light_dir)
  if scene.effects.shadows:
    visible = shadow_visibility(scene, points, normals, light_dir)
    direct = direct * visible
  rgb = albedo * (light.ambient + direct)[:, None]
  if scene.effects.specular:
    highlight = blinn_phong(normals, to_viewer, light_dir, strength, shininess)
    if scene.effects.shadows:
      highlight = highlight * visible
    rgb = rgb + highlight[:, None]
  return np.clip(rgb, 0.0, 1.0), normals


def render(scene, origins, directions):
  """Ray casts rays with origins/directions [..., 3] (directions need not be unit length).

  Returns a `RenderResult` with leading dims [...] (see there and the module's depth convention).
  """
  shape = np.shape(origins)[:-1]
  o, d = _flat(origins), _flat(directions)
  t, index = intersect(scene, o, d)
  hit = index >= 0
  rgb = np.broadcast_to(np.asarray(scene.background, dtype=np.float64), o.shape).copy()
  normal = np.zeros_like(o)
  points = o[hit] + t[hit, None] * d[hit]
  rgb[hit], normal[hit] = _shade(scene, points, d[hit], index[hit])
  depth = np.where(hit, t, 0.0)
  effects = scene.effects
  return RenderResult(
      rgb=rgb.reshape(shape + (3,)).astype(np.float32),
      alpha=hit.reshape(shape).astype(np.float32) if effects.background_alpha else None,
      depth=depth.reshape(shape).astype(np.float32),
      normal=normal.reshape(shape + (3,)).astype(np.float32),
      object_mask=((index >= 0) & (index < len(scene.objects))).reshape(shape),
      depth_bounds=depth_bounds(depth, hit) if effects.near_camera_content else None)


def render_view(scene, c2w, h, w, focal):
  """Renders an h x w pinhole view (c2w [3 or 4, 4], OpenGL axes); depth is z-depth."""
  origins, directions = camera.world_rays(c2w, h, w, focal)
  return render(scene, origins, directions)
