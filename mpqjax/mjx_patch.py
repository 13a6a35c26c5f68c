"""A fusion barrier between the levels of MJX's kinematic tree (mujoco-mjx 3.17, XLA CPU).

MJX computes kinematics, com, inertia and bias forces with ``scan.body_tree``, one level of the
body tree after the other. XLA's CPU backend fuses a whole chain of levels into one loop fusion
and then recomputes every producer per element of every consumer: each level's quaternion is
rebuilt for each of the 4 components of the next, so the cost grows about 4x per level of depth
(for our 7-DOF peg arm, 10 bodies deep, a planning batch's ``mjx.step`` about 1000x; the
measurement is in docs/performance.md, "Deep kinematic trees"). With an ``optimization_barrier``
on the carry between levels XLA cannot fuse across them. Trees shallower than ``MIN_DEPTH`` are
left as they are (for the cartpole, depth 2, the barriers are within timing noise).

The barrier is an identity, so results are bit-identical; it only changes what XLA may fuse.
It acts only where it is asked for: ``level_barriers()`` is a context manager that swaps the
wrapped ``body_tree`` into MJX while a function is *traced* and puts MJX's own back after, and
``barriered(fn)`` runs ``fn`` inside it. The tasks' physics functions are built with it
(``envs.base.mjx_step``, the peg's kinematics, Playground's reset and step), so a library user
calling a task's ``step`` gets the compiled program the project runs, and importing a task, or
this module, changes nothing in MJX.
"""

from __future__ import annotations

import contextlib
import functools
import io
import sys
import threading
from typing import Any, Callable

import jax

# Below this depth the recomputation is small (it grows ~4^depth), so shallow models (cartpole,
# depth 2) keep MJX's own code path untouched.
MIN_DEPTH = 4

_LOCK = threading.RLock()
_DEPTH = [0]  # nesting of level_barriers() (a barriered function may call another)


def tree_depth(m) -> int:
    """Levels of the body tree below the world (``body_parentid`` is static NumPy)."""
    import numpy as np
    parent = np.asarray(m.body_parentid)
    depth = np.zeros(len(parent), int)
    for b in range(1, len(parent)):
        depth[b] = depth[parent[b]] + 1
    return int(depth.max(initial=0))


def _with_barriers(original: Callable) -> Callable:
    """``scan.body_tree`` with a fusion barrier on each level's carry (models >= MIN_DEPTH)."""

    def body_tree(m, f, in_types, out_types, *args, **kwargs):
        if tree_depth(m) < MIN_DEPTH:
            return original(m, f, in_types, out_types, *args, **kwargs)

        def level(carry, *a):
            if carry is not None:
                carry = jax.lax.optimization_barrier(carry)
            return f(carry, *a)

        return original(m, level, in_types, out_types, *args, **kwargs)

    body_tree.__doc__ = original.__doc__
    body_tree.__wrapped__ = original
    return body_tree


@contextlib.contextmanager
def level_barriers():
    """While active, MJX's ``scan.body_tree`` puts a fusion barrier between tree levels.

    Only tracing sees it: a function traced (jitted, vmapped, scanned) inside keeps the barriers
    in its program; on leaving, MJX's own ``body_tree`` is back. A jitted function JAX traced
    before, outside it, keeps its cached program (JAX caches traces by function identity). Re-entrant; the swap is guarded
    by a lock, so a thread tracing MJX elsewhere at the same moment may see the barriers too
    (they never change a result, only XLA's fusion)."""
    from mujoco.mjx._src import scan
    with _LOCK:
        if _DEPTH[0] == 0:
            original = scan.body_tree
            scan.body_tree = _with_barriers(original)
        _DEPTH[0] += 1
    try:
        yield
    finally:
        with _LOCK:
            _DEPTH[0] -= 1
            if _DEPTH[0] == 0:
                scan.body_tree = scan.body_tree.__wrapped__


def barriered(fn: Callable[..., Any]) -> Callable[..., Any]:
    """``fn`` traced inside ``level_barriers()`` (same arguments, same results)."""

    @functools.wraps(fn)
    def wrapped(*args, **kwargs):
        with level_barriers():
            return fn(*args, **kwargs)

    return wrapped


def import_mjx(warp: bool = True):
    """``mujoco.mjx``, imported without the "Failed to import warp" line mujoco-mjx prints on
    stdout when warp-lang is absent (we build every model with ``impl="jax"``; a second process
    of a run must write nothing). MJX itself is left as it is (``level_barriers``).

    ``warp=False``, where this call is MJX's first import in the process, also leaves out MJX's
    optional Warp backend (warp-lang and ``mujoco.mjx.third_party.mujoco_warp``): where warp-lang
    is installed (the playground extra pulls it in) importing them defines the backend's GPU
    kernels, about half of MJX's import time on a CPU. MJX then works as it does without
    warp-lang (``impl="warp"`` is refused); the experiment scripts and the tests pass it, since
    they run ``impl="jax"`` only. A library import keeps the default, so it never takes the Warp
    backend from a user's process."""
    if "mujoco.mjx" in sys.modules:
        return sys.modules["mujoco.mjx"]
    blocked = () if warp else ("warp", "mujoco.mjx.third_party.mujoco_warp")
    saved = {name: sys.modules.get(name, _ABSENT) for name in blocked}
    try:
        for name in blocked:
            sys.modules[name] = None  # an import of it raises ImportError, which MJX expects
        with contextlib.redirect_stdout(io.StringIO()):
            from mujoco import mjx
    finally:
        for name, module in saved.items():  # a later import of it works as usual
            if module is _ABSENT:
                sys.modules.pop(name, None)
            else:
                sys.modules[name] = module
    return mjx


_ABSENT = object()
