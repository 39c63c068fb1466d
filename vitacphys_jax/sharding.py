"""Sharding of the seed axis over the available devices.

Seeds are independent (no collective crosses them), so a leading seed axis S is split over a
one-axis mesh named "seed" and each device trains its own seeds. The mesh uses the largest number
of devices that divides S (S=3 on 4 devices: 3 devices; one device: a mesh of one). Jitted steps
always name these shardings, so their compiled form does not depend on whether an input array
happens to be committed to a device (a freshly initialised state is not, a restored one is).
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

SEED_AXIS = "seed"


def seed_mesh(num_seeds: int, devices: list[jax.Device] | None = None) -> Mesh:
    """A ("seed",) mesh over the most devices (of `devices`, default all) that divide num_seeds."""
    if not isinstance(num_seeds, int) or num_seeds < 1:
        raise ValueError(f"num_seeds must be a positive int, got {num_seeds!r}")
    devices = list(jax.devices() if devices is None else devices)
    n = max(d for d in range(1, len(devices) + 1) if num_seeds % d == 0)
    return Mesh(np.array(devices[:n]), (SEED_AXIS,))


def seed_sharding(mesh: Mesh) -> NamedSharding:
    """Leading axis split over the mesh's "seed" axis."""
    return NamedSharding(mesh, PartitionSpec(SEED_AXIS))


def replicated_sharding(mesh: Mesh) -> NamedSharding:
    """A full copy on every device of the mesh, e.g. for the shared device dataset."""
    return NamedSharding(mesh, PartitionSpec())


def put_seeds(tree: Any, mesh: Mesh) -> Any:
    """Place a pytree whose leaves have a leading seed axis onto the seed sharding."""
    return jax.device_put(tree, seed_sharding(mesh))


def put_replicated(tree: Any, mesh: Mesh) -> Any:
    """Place a pytree (e.g. the device dataset) on every device of the mesh."""
    return jax.device_put(tree, replicated_sharding(mesh))
