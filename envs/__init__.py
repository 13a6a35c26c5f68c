"""Task registry: ``mpqjax.envs.make("cartpole")``.

The source lives in the repository's top-level ``envs/`` folder and installs as ``mpqjax.envs``.
"""

from __future__ import annotations

from typing import Callable

from mpqjax.envs.base import Env, TaskDefaults

_REGISTRY: dict[str, Callable[[], Env]] = {}
_CACHE: dict[str, Env] = {}


def register(name: str, factory: Callable[[], Env]) -> None:
    """Adds a task under ``name`` (a factory, so heavy models load only when asked for)."""
    _REGISTRY[name] = factory


def names() -> list[str]:
    """Registered task names, sorted."""
    return sorted(_REGISTRY)


def make(name: str) -> Env:
    """The task called ``name`` (one shared instance per name, so jit caches are reused).

    Raises:
      KeyError: with the list of valid names, for an unknown name.
    """
    if name not in _REGISTRY:
        raise KeyError(f"unknown env {name!r}; valid names: {', '.join(names())}")
    if name not in _CACHE:
        _CACHE[name] = _REGISTRY[name]()
    return _CACHE[name]


def _cartpole() -> Env:
    from mpqjax.envs.cartpole import CartpoleSwingup
    return CartpoleSwingup()


def _peg(bias: str) -> Callable[[], Env]:
    def factory() -> Env:
        from mpqjax.envs.peg import PegInsertion
        return PegInsertion(bias)
    return factory


def _pen() -> Env:
    from mpqjax.envs.pen import InHandPen
    return InHandPen()


register("cartpole", _cartpole)
register("pen", _pen)
register("peg", _peg("sensor"))
register("peg-mass", _peg("mass"))

__all__ = ["Env", "TaskDefaults", "make", "names", "register"]
