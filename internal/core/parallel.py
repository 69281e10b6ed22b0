"""Data-parallel training and rendering on JAX's own sharding (jax.sharding, jax.distributed).

The global batch is split along one mesh axis ('data') across every device of every host; the
train state is replicated. XLA's SPMD partitioner turns the batch means of the loss into
all-reduces, so the math is that of one device with the whole batch.
"""
import os

import jax
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec

DATA_AXIS = 'data'


def initialize_distributed(coordinator_address=None, num_processes=None, process_id=None):
  """Starts multi-host JAX when asked by arguments or by the JAX_COORDINATOR_ADDRESS,
  JAX_NUM_PROCESSES and JAX_PROCESS_ID environment variables; a no-op for one host.

  Must run before any other JAX call that touches devices.
  """
  coordinator_address = coordinator_address or os.environ.get('JAX_COORDINATOR_ADDRESS')
  if not coordinator_address:
    return False
  num_processes = int(num_processes or os.environ.get('JAX_NUM_PROCESSES', 1))
  process_id = int(process_id if process_id is not None else os.environ.get('JAX_PROCESS_ID', 0))
  jax.distributed.initialize(coordinator_address=coordinator_address,
                             num_processes=num_processes, process_id=process_id)
  return True


def make_mesh(devices=None):
  """A 1-D mesh over all (global) devices, axis 'data'."""
  devices = jax.devices() if devices is None else devices
  return jax.sharding.Mesh(devices, (DATA_AXIS,))


def batch_sharding(mesh):
  """Leading (ray) dimension split across the data axis."""
  return NamedSharding(mesh, PartitionSpec(DATA_AXIS))


def replicated(mesh):
  return NamedSharding(mesh, PartitionSpec())


def check_divisible(global_size, mesh, what='Config.batch_size'):
  """Raises ValueError unless `global_size` splits evenly over the mesh's devices."""
  count = mesh.devices.size
  if global_size % count:
    raise ValueError(f'{what} = {global_size} does not divide over {count} devices; pick a '
                     f'multiple of {count}.')


def local_batch_size(global_size, mesh):
  """Rays this host loads per step (the global batch divided over the hosts)."""
  check_divisible(global_size, mesh)
  return global_size // jax.process_count()


def shard_batch(local_batch, mesh):
  """Places this host's rows of the global batch (numpy pytree, leading dim local) on the mesh."""
  sharding = batch_sharding(mesh)
  return jax.tree_util.tree_map(
      lambda x: jax.make_array_from_process_local_data(sharding, x), local_batch)


def replicate(tree, mesh):
  """Copies a pytree (e.g. the TrainState) to every device of the mesh."""
  return jax.device_put(tree, replicated(mesh))


def jit_train_step(train_step, mesh, num_extra_args=0):
  """jit of `(state, batch, *extra) -> (state, stats)`: the state replicated (and donated), the
  batch sharded along the data axis, `num_extra_args` further arguments (e.g. RegNeRF's pose
  pool) replicated."""
  rep = replicated(mesh)
  return jax.jit(train_step, in_shardings=(rep, batch_sharding(mesh)) + (rep,) * num_extra_args,
                 out_shardings=(rep, rep), donate_argnums=0)


def jit_render_fn(render_fn, mesh):
  """jit of `(params, step, rays) -> outputs` with the rays' chunk sharded over the data axis."""
  return jax.jit(render_fn, in_shardings=(replicated(mesh), replicated(mesh), batch_sharding(mesh)),
                 out_shardings=batch_sharding(mesh))
