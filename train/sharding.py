"""Data parallelism over all devices with `jax.sharding`.

One 1-D mesh with axis "data" spans every device of every process. Parameters,
optimiser state and datasets are replicated; each training batch is split along its
leading axis over the mesh, so gradients are averaged by XLA's all-reduce. Several hosts
join through `jax.distributed` when `JAX_COORDINATOR_ADDRESS`, `JAX_NUM_PROCESSES` and
`JAX_PROCESS_ID` are set (call `maybe_initialize_distributed` before any other jax call).
"""

from __future__ import annotations

import os
from typing import Any, Sequence

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

DATA_AXIS = "data"
DISTRIBUTED_ENV = ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID")


def maybe_initialize_distributed(environ: dict | None = None) -> bool:
    """Calls `jax.distributed.initialize` when its environment variables are set.

    Returns True when it initialised a multi-process run, False when none of
    `DISTRIBUTED_ENV` is set (single process). Raises ValueError when only some are set.
    """
    environ = os.environ if environ is None else environ
    present = [name for name in DISTRIBUTED_ENV if environ.get(name)]
    if not present:
        return False
    missing = [name for name in DISTRIBUTED_ENV if name not in present]
    if missing:
        raise ValueError(f"multi-process run needs {DISTRIBUTED_ENV}; missing {missing}")
    if jax.distributed.is_initialized():
        return True
    jax.distributed.initialize(
        coordinator_address=environ["JAX_COORDINATOR_ADDRESS"],
        num_processes=int(environ["JAX_NUM_PROCESSES"]),
        process_id=int(environ["JAX_PROCESS_ID"]),
    )
    return True


def set_host_device_count(count: int) -> None:
    """Makes jax's CPU backend expose `count` host devices (XLA's forced host platform
    device count); a computation sharded over them runs each device's part on its own
    thread. Call it before jax's first computation: the backends start then, and
    afterwards jax raises a RuntimeError. Raises ValueError for count < 1."""
    if count < 1:
        raise ValueError(f"host device count {count} must be at least 1")
    jax.config.update("jax_num_cpu_devices", count)


def first_devices(count: int, batch_size: int) -> list[jax.Device]:
    """The first `count` devices of the default backend, for a batch of `batch_size`.

    Raises ValueError when count < 1, when the backend has fewer devices, or when
    `batch_size` does not split evenly over them.
    """
    devices = jax.devices()
    if count < 1:
        raise ValueError(f"device count {count} must be at least 1")
    if count > len(devices):
        raise ValueError(f"device count {count} exceeds the {len(devices)} "
                         f"{jax.default_backend()} devices available")
    if batch_size % count:
        raise ValueError(f"batch size {batch_size} does not split evenly over "
                         f"{count} devices")
    return devices[:count]


def data_mesh(devices: Sequence[jax.Device] | None = None) -> Mesh:
    """A 1-D mesh with axis "data" over `devices` (default: all devices of all hosts)."""
    devices = jax.devices() if devices is None else list(devices)
    if not devices:
        raise ValueError("data_mesh needs at least one device")
    return Mesh(np.asarray(devices), (DATA_AXIS,))


def replicated(mesh: Mesh) -> NamedSharding:
    """Sharding that keeps a full copy on every device of `mesh`."""
    return NamedSharding(mesh, PartitionSpec())


def batch_sharded(mesh: Mesh) -> NamedSharding:
    """Sharding that splits the leading (batch) axis over the mesh's devices."""
    return NamedSharding(mesh, PartitionSpec(DATA_AXIS))


def check_batch_size(batch_size: int, mesh: Mesh) -> None:
    """Raises ValueError unless `batch_size` splits evenly over the mesh."""
    if batch_size < 1 or batch_size % mesh.size:
        raise ValueError(
            f"batch size {batch_size} must be a positive multiple of the {mesh.size} devices"
        )


def put_replicated(tree: Any, mesh: Mesh) -> Any:
    """Copies a pytree of host arrays onto every device of `mesh` (works multi-host).

    Every process must pass the same values.
    """
    sharding = replicated(mesh)

    def put(x):
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])

    return jax.tree_util.tree_map(put, tree)


def constrain_batch(tree: Any, mesh: Mesh) -> Any:
    """Inside jit: lays a pytree of [B, ...] arrays out split over the batch axis."""
    return jax.lax.with_sharding_constraint(tree, batch_sharded(mesh))


def to_host(tree: Any) -> Any:
    """Fetches a pytree of (replicated) arrays as numpy arrays."""

    def fetch(x):
        if isinstance(x, jax.Array) and not x.is_fully_addressable:
            x = x.addressable_data(0)
        return np.asarray(jax.device_get(x))

    return jax.tree_util.tree_map(fetch, tree)
