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

Across processes (``jax.distributed``) the independent trajectories of a run (grid points x
seeds) are what is split: ``trajectory_mesh`` makes a 2-D mesh (TRAJ, AXIS) whose rows are
groups of one process's devices; ``split_trajectories`` runs a vmapped program on each row's
share of the trajectories, and each row still divides its particles over its own devices. No
communication crosses rows inside the program: a trajectory's numbers are the one-process run's.

    mesh = sharding.trajectory_mesh(per_group=1)           # one row per device of every process
    block = jax.jit(sharding.split_trajectories(jax.vmap(trainer.train_block, ...), mesh,
                                                (True, True, False, False)))
    state = block(*[sharding.to_global(x, mesh, b) for x, b in ...])
    metrics = sharding.gather(metrics)                     # numpy on every process
"""

from __future__ import annotations

import os
from typing import Any, Callable, Optional, Sequence

import jax
import numpy as np
from jax.sharding import Mesh, PartitionSpec

AXIS = "particles"
TRAJ = "trajectories"


def cpu_model() -> str:
    """The host CPU's model name as the OS reports it (e.g. "AMD EPYC 7B13"), so that every
    timing and result can name its machine; "" where the OS does not say."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    try:  # macOS
        import subprocess
        return subprocess.run(["sysctl", "-n", "machdep.cpu.brand_string"], capture_output=True,
                              text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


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


def trajectory_mesh(per_group: int = 1, devices: Optional[Sequence[Any]] = None) -> Mesh:
    """A 2-D mesh (TRAJ, AXIS): every process's devices cut into groups of ``per_group``.

    Rows never span two processes, so the particle split (``AXIS``, one ``psum`` per planning
    step) stays inside one host. Devices beyond a multiple of ``per_group`` are left out.
    """
    devices = list(devices if devices is not None else jax.devices())
    by_process: dict = {}
    for d in devices:
        by_process.setdefault(d.process_index, []).append(d)
    rows = []
    for p in sorted(by_process):
        own = sorted(by_process[p], key=lambda d: d.id)
        rows += [own[i:i + per_group] for i in range(0, len(own) - per_group + 1, per_group)]
    if not rows:
        raise ValueError(f"no process has {per_group} devices for one trajectory group")
    return Mesh(np.asarray(rows), (TRAJ, AXIS))


def split_trajectories(fn: Callable, mesh: Mesh, batched: Sequence[bool]) -> Callable:
    """``fn`` under ``jax.shard_map``: argument i split along its leading axis over the mesh's
    TRAJ rows if ``batched[i]``, else replicated; every output split along its leading axis.

    The leading size of the batched arguments must be a multiple of the rows (``pad``). Inside,
    ``mppi.plan`` with ``particle_axis=AXIS`` splits its particles over a row's devices.
    """
    in_specs = tuple(PartitionSpec(TRAJ) if b else PartitionSpec() for b in batched)
    # check_vma=False: as in ``replicated`` (MJX's solver is not typed for varying-axis checks).
    return jax.shard_map(fn, mesh=mesh, in_specs=in_specs, out_specs=PartitionSpec(TRAJ),
                         check_vma=False)


def pad(tree: Any, rows: int) -> Any:
    """Pads every leaf's leading axis to a multiple of ``rows`` with copies of its last entry
    (work that is done and thrown away, so any trajectory count splits)."""
    def one(x):
        n = x.shape[0]
        extra = -n % rows
        return x if not extra else np.concatenate([x, np.repeat(x[-1:], extra, axis=0)])
    return jax.tree.map(lambda x: one(np.asarray(x)), tree)


def to_global(tree: Any, mesh: Mesh, batched: bool) -> Any:
    """Host values (the same on every process) as global arrays on ``mesh``: split along the
    leading axis over TRAJ rows if ``batched``, else replicated. Each process makes only its own
    devices' shards."""
    from jax.sharding import NamedSharding
    sharding = NamedSharding(mesh, PartitionSpec(TRAJ) if batched else PartitionSpec())

    def one(x):
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])
    return jax.tree.map(one, tree)


def gather(tree: Any) -> Any:
    """Every leaf of a (possibly multi-process) array pytree as one NumPy array on every process
    (one all-gather; a plain ``device_get`` when the arrays are all this process's)."""
    leaves = jax.tree.leaves(tree)
    if all(getattr(x, "is_fully_addressable", True) for x in leaves):
        return jax.device_get(tree)
    from jax.experimental import multihost_utils
    return multihost_utils.process_allgather(tree, tiled=True)
