"""A fusion barrier between the levels of MJX's kinematic tree (mujoco-mjx 3.17, XLA CPU).

MJX computes kinematics, com, inertia and bias forces with ``scan.body_tree``, one level of the
body tree after the other. XLA's CPU backend fuses a whole chain of levels into one loop fusion
and then recomputes every producer per element of every consumer: each level's quaternion is
rebuilt for each of the 4 components of the next, so the cost grows about 4x per level of depth.
Measured here for our 7-DOF peg arm (10 bodies deep), one ``mjx.step`` of a batch of 100 took
2149 ms; with an ``optimization_barrier`` on the carry between levels, 2.3 ms (and the
kinematics alone of 10 states 89 ms -> 0.22 ms). Trees shallower than ``MIN_DEPTH`` are left
as they are (for the cartpole, depth 2, barriers measured within timing noise: 0.92-1.06x in A/A
and A/B runs).

The barrier is an identity, so results are bit-identical; it only stops XLA fusing across levels.
``apply()`` is idempotent and is called by ``import_mjx``, the one way this project imports MJX
(the tasks, and the library before it imports brax, which imports MJX itself).
"""

from __future__ import annotations

import contextlib
import io

import jax

_APPLIED = False
# Below this depth the recomputation is small (it grows ~4^depth), so shallow models (cartpole,
# depth 2) keep MJX's own code path untouched.
MIN_DEPTH = 4


def tree_depth(m) -> int:
    """Levels of the body tree below the world (``body_parentid`` is static NumPy)."""
    import numpy as np
    parent = np.asarray(m.body_parentid)
    depth = np.zeros(len(parent), int)
    for b in range(1, len(parent)):
        depth[b] = depth[parent[b]] + 1
    return int(depth.max(initial=0))


def apply() -> None:
    """Wraps ``mujoco.mjx._src.scan.body_tree`` so each level's carry passes a fusion barrier."""
    global _APPLIED
    if _APPLIED:
        return
    from mujoco.mjx._src import scan

    original = scan.body_tree

    def body_tree(m, f, in_types, out_types, *args, **kwargs):
        if tree_depth(m) < MIN_DEPTH:
            return original(m, f, in_types, out_types, *args, **kwargs)

        def level(carry, *a):
            if carry is not None:
                carry = jax.lax.optimization_barrier(carry)
            return f(carry, *a)

        return original(m, level, in_types, out_types, *args, **kwargs)

    body_tree.__doc__ = original.__doc__
    scan.body_tree = body_tree
    _APPLIED = True


def import_mjx():
    """``mujoco.mjx`` with ``apply()`` done, imported without the "Failed to import warp" line
    mujoco-mjx prints on stdout when warp-lang is absent (we build every model with
    ``impl="jax"``; a second process of a run must write nothing)."""
    with contextlib.redirect_stdout(io.StringIO()):
        from mujoco import mjx
    apply()  # deep kinematic trees are ~1000x slower on XLA CPU without it
    return mjx
