"""Procedural test scenes with exact ground truth (colour, alpha, z-depth, normals, masks).

- `scenes`: primitives, materials, effects flags, camera rigs and the `SCENES` registry.
- `raycast`: the vectorized numpy ray caster (`render`, `render_view`) and analytic queries
  (`hit_distance`, `surface_distance`).
- `writers`: dataset layouts on disk (`write_scene`, `WRITERS`: Blender, LLFF, and DTU in
  RegNeRF's or the released FreeNeRF configs' tree).
Command line: `python -m internal.synthetic --out DIR --scene spheres --res 64`.
"""
from internal.synthetic.raycast import hit_distance
from internal.synthetic.raycast import render
from internal.synthetic.raycast import render_view
from internal.synthetic.raycast import RenderResult
from internal.synthetic.raycast import surface_distance
from internal.synthetic.scenes import Effects
from internal.synthetic.scenes import get_scene
from internal.synthetic.scenes import Scene
from internal.synthetic.scenes import SCENES
from internal.synthetic.writers import write_scene
from internal.synthetic.writers import WRITERS
