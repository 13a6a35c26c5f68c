"""Spreading the planner's particles over devices (``MPPIConfig.particle_axis``).

Every part of a run except the particle rollouts is small (one true-world step, one Adam step on
a minibatch), so the simplest split that uses every device is to run the whole program on each
device, replicated, and divide only the K particles of every planning step between them. One
``psum`` of the K scores per MPPI iteration is the only communication, and every device then
holds the same scores, weights, action and Q-update: the results are the single-device run's
(to float rounding, since XLA may fuse the two programs differently; tests/test_sharding.py).

On a CPU, XLA runs each program on one thread's worth of small ops; JAX's
``jax_num_cpu_devices`` (set before JAX starts) turns the cores into devices, and this split
puts them all to work (the experiments and benchmarks do this).

    sharding.use_cpu_cores()                              # first thing, on a CPU
    mesh = sharding.particle_mesh()                       # all devices
    cfg = train.TrainConfig(mppi=mppi.MPPIConfig(..., particle_axis=sharding.AXIS))
    block = jax.jit(sharding.replicated(jax.vmap(trainer.train_block, ...), mesh))
"""

from __future__ import annotations

import os
from typing import Any, Callable, Optional, Sequence

import jax
import numpy as np
from jax.sharding import Mesh, PartitionSpec

AXIS = "particles"


def available_cores() -> int:
    """CPU cores this process may run on."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return max(1, cores or 1)


def use_cpu_cores(n: Optional[int] = None) -> None:
    """Makes ``n`` (default: every available core) JAX CPU devices.

    Call it before anything starts JAX's backends (before the first array is made); JAX raises
    otherwise. It changes only the CPU platform's device count; a GPU's devices stay as they are.
    """
    jax.config.update("jax_num_cpu_devices", n or available_cores())


def particle_mesh(devices: Optional[Sequence[Any]] = None, axis: str = AXIS) -> Mesh:
    """A 1-D mesh over ``devices`` (default: all of this process's devices) named ``axis``."""
    return Mesh(np.asarray(devices if devices is not None else jax.local_devices()), (axis,))


def replicated(fn: Callable, mesh: Mesh) -> Callable:
    """``fn`` under ``jax.shard_map`` with every input and output replicated over ``mesh``.

    Inside, ``mppi.plan`` with ``config.particle_axis`` set to the mesh's axis name splits its
    particles over the devices. The caller jits the result.
    """
    # check_vma=False: MJX's constraint solver (a lax.cond over constants inside the line search)
    # is not typed for shard_map's varying-axis checks; the outputs are replicated by
    # construction (the only per-device values are the psum'd scores).
    return jax.shard_map(fn, mesh=mesh, in_specs=PartitionSpec(), out_specs=PartitionSpec(),
                         check_vma=False)
