"""Procedural test scenes with exact ground truth (colour, alpha, z-depth, normals, masks).

- `scenes`: primitives, materials, effects flags and the `SCENES` registry.
- `rigs`: the camera rigs (`HemisphereRig`, `ForwardRig`).
- `raycast`: the vectorized numpy ray caster (`render`, `render_view`) and analytic queries
  (`hit_distance`, `surface_distance`).
- `writers`: dataset layouts on disk (`write_scene`, `WRITERS`: Blender, LLFF, and DTU in
  RegNeRF's or the released FreeNeRF configs' tree).
Command line: `python -m internal.data.synthetic --out DIR --scene spheres --res 64`.
"""
from internal.data.synthetic.raycast import hit_distance
from internal.data.synthetic.raycast import render
from internal.data.synthetic.raycast import render_view
from internal.data.synthetic.raycast import RenderResult
from internal.data.synthetic.raycast import surface_distance
from internal.data.synthetic.scenes import Effects
from internal.data.synthetic.scenes import get_scene
from internal.data.synthetic.scenes import Scene
from internal.data.synthetic.scenes import SCENES
from internal.data.synthetic.writers import write_scene
from internal.data.synthetic.writers import WRITERS
