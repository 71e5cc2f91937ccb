"""Data parallelism: one ``jax.jit`` program over a 1-D device mesh, batch sharded on ``data``, state replicated.

The same code runs on 1 or N local devices and, after ``jax.distributed.initialize()``, on several hosts (each
process feeds its own slice of the global batch through ``make_array_from_process_local_data``). BatchNorm
statistics are then computed over the global batch by XLA's collectives.
"""
import jax
import numpy as np
from jax.sharding import AxisType, NamedSharding, PartitionSpec

DATA_AXIS = "data"


def make_mesh(devices=None) -> jax.sharding.Mesh:
  """A 1-D ``data`` mesh over ``devices`` (default: every device of every process)."""
  devices = jax.devices() if devices is None else list(devices)
  return jax.make_mesh((len(devices),), (DATA_AXIS,), axis_types=(AxisType.Auto,), devices=devices)


def replicated(mesh) -> NamedSharding:
  return NamedSharding(mesh, PartitionSpec())


def data_sharded(mesh) -> NamedSharding:
  return NamedSharding(mesh, PartitionSpec(DATA_AXIS))


def check_batch_size(global_batch: int, mesh) -> None:
  if global_batch % mesh.devices.size:
    raise ValueError(f"train.batch_size={global_batch} is not divisible by the {mesh.devices.size} devices of the "
                     f"mesh; choose a multiple of {mesh.devices.size}")


def shard_batch(batch: dict, mesh) -> dict:
  """Process-local numpy batch -> global arrays sharded on the leading (batch) axis."""
  sharding = data_sharded(mesh)
  return {k: jax.make_array_from_process_local_data(sharding, np.asarray(v)) for k, v in batch.items()}
