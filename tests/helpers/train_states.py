"""Shared by the train-step tests: a ray batch with a smooth target, a train state created under
jit, and comparison of pytrees."""
import jax
import numpy as np

from internal.geometry.rays import Batch, Rays
from internal.run import train_utils

NUM_RAYS = 256


def sphere_batch(seed=0, n=NUM_RAYS):
  """`n` rays from a sphere of radius 4 towards the origin; colours a smooth function of
  direction."""
  rng = np.random.default_rng(seed)
  origins = rng.normal(size=(n, 3))
  origins = 4 * origins / np.linalg.norm(origins, axis=-1, keepdims=True)
  directions = rng.normal(size=(n, 3)) * 0.3 - origins
  directions /= np.linalg.norm(directions, axis=-1, keepdims=True)
  ones = np.ones((n, 1))
  f = lambda a: np.asarray(a, np.float32)
  rays = Rays(origins=f(origins), directions=f(directions), viewdirs=f(directions),
              radii=f(ones * 0.002), near=f(ones * 2), far=f(ones * 6), lossmult=f(ones))
  return Batch(rays=rays, rgb=f(0.5 + 0.3 * directions))


def create_state(model, config, batch):
  """create_train_state under jit (eager init is slow on CPU); same result."""
  example = jax.tree_util.tree_map(lambda a: a[:4], batch.rays)
  return jax.jit(lambda rays: train_utils.create_train_state(model, config, rays))(example)


def leaves(tree):
  """The leaves of `tree` as numpy arrays."""
  return [np.asarray(a) for a in jax.tree_util.tree_leaves(tree)]


def trees_equal(a, b):
  """Whether `a` and `b` have the same leaves, bit for bit (NaN equal to NaN)."""
  la, lb = leaves(a), leaves(b)
  return len(la) == len(lb) and all(np.array_equal(x, y, equal_nan=True) for x, y in zip(la, lb))
