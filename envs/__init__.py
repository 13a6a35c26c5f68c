"""Task registry: ``mpqjax.envs.make("cartpole")``.

The source lives in the repository's top-level ``envs/`` folder and installs as ``mpqjax.envs``.
"""

from __future__ import annotations

from typing import Callable

from mpqjax.envs.base import PHYSICS, Env, TaskDefaults

_REGISTRY: dict[str, Callable[..., Env]] = {}
_CACHE: dict[tuple[str, str], Env] = {}


def register(name: str, factory: Callable[..., Env]) -> None:
    """Adds a task under ``name`` (a factory taking ``physics=``, so heavy models load only when
    asked for)."""
    _REGISTRY[name] = factory


def names() -> list[str]:
    """Registered task names, sorted."""
    return sorted(_REGISTRY)


def make(name: str, physics: str = "mjx") -> Env:
    """The task called ``name`` on the ``physics`` backend: "mjx" (MJX-JAX, any device) or "c"
    (C MuJoCo on the host's CPUs, through ``mpqjax.c_physics``). One shared instance per (name,
    physics), so jit caches are reused.

    Raises:
      KeyError: with the list of valid names, for an unknown name.
      ValueError: for an unknown physics.
    """
    if name not in _REGISTRY:
        raise KeyError(f"unknown env {name!r}; valid names: {', '.join(names())}")
    if physics not in PHYSICS:
        raise ValueError(f"physics must be one of {PHYSICS}, got {physics!r}")
    if (name, physics) not in _CACHE:
        _CACHE[name, physics] = _REGISTRY[name](physics=physics)
    return _CACHE[name, physics]


def _cartpole(physics: str) -> Env:
    from mpqjax.envs.cartpole import CartpoleSwingup
    return CartpoleSwingup(physics=physics)


def _peg(bias: str) -> Callable[..., Env]:
    def factory(physics: str) -> Env:
        from mpqjax.envs.peg import PegInsertion
        return PegInsertion(bias, physics=physics)
    return factory


def _pen(physics: str) -> Env:
    from mpqjax.envs.pen import InHandPen
    return InHandPen(physics=physics)


register("cartpole", _cartpole)
register("pen", _pen)
register("peg", _peg("sensor"))
register("peg-mass", _peg("mass"))

__all__ = ["PHYSICS", "Env", "TaskDefaults", "make", "names", "register"]
