"""A fusion barrier between the levels of MJX's kinematic tree (mujoco-mjx 3.17, XLA CPU).

MJX computes kinematics, com, inertia and bias forces with ``scan.body_tree``, one level of the
body tree after the other. XLA's CPU backend fuses a whole chain of levels into one loop fusion
and then recomputes every producer per element of every consumer: each level's quaternion is
rebuilt for each of the 4 components of the next, so the cost grows about 4x per level of depth.
Measured here for our 7-DOF peg arm (10 bodies deep), one ``mjx.step`` of a batch of 100 took
2149 ms; with an ``optimization_barrier`` on the carry between levels, 2.3 ms (and the
kinematics alone of 10 states 89 ms -> 0.22 ms). Shallow trees (the cartpole) are unaffected.

The barrier is an identity, so results are bit-identical; it only stops XLA fusing across levels.
``apply()`` is idempotent and is called by ``mpqjax.envs.base.import_mjx``.
"""

from __future__ import annotations

import jax

_APPLIED = False


def apply() -> None:
    """Wraps ``mujoco.mjx._src.scan.body_tree`` so each level's carry passes a fusion barrier."""
    global _APPLIED
    if _APPLIED:
        return
    from mujoco.mjx._src import scan

    original = scan.body_tree

    def body_tree(m, f, in_types, out_types, *args, **kwargs):
        def level(carry, *a):
            if carry is not None:
                carry = jax.lax.optimization_barrier(carry)
            return f(carry, *a)

        return original(m, level, in_types, out_types, *args, **kwargs)

    body_tree.__doc__ = original.__doc__
    scan.body_tree = body_tree
    _APPLIED = True
