"""Ray containers shared by loaders, the model and rendering.

Every array has leading batch dimensions `[...]` (e.g. `[H, W]` for an image or `[N]` for a batch).
"""
import flax.struct
import numpy as np


@flax.struct.dataclass
class Rays:
  """A bundle of rays; a JAX pytree, so it passes through `jax.jit` and sharding as is.

  Attributes:
    origins: [..., 3] ray origins in world space.
    directions: [..., 3] ray directions, NOT normalized: t along them is the loader's depth unit
      (z-depth for pinhole cameras with a unit camera-space z component).
    viewdirs: [..., 3] directions fed to the view branch of the model (unit length for Blender and
      DTU; the release feeds LLFF's world directions un-normalized).
    radii: [..., 1] base radius of the cone at t = 1 (pixel footprint), mip-NeRF style.
    near: [..., 1] near bound along `directions`.
    far: [..., 1] far bound along `directions`.
    lossmult: [..., 1] per-ray loss weight (1 for every pixel unless a loader says otherwise).
  """
  origins: np.ndarray
  directions: np.ndarray
  viewdirs: np.ndarray
  radii: np.ndarray
  near: np.ndarray
  far: np.ndarray
  lossmult: np.ndarray


@flax.struct.dataclass
class Batch:
  """Rays plus their target colours.

  Attributes:
    rays: a `Rays` bundle with leading dims `[...]`.
    rgb: [..., 3] target colours in [0, 1].
  """
  rays: Rays
  rgb: np.ndarray
