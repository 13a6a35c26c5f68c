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


PLAYGROUND = "playground:"  # + any MuJoCo Playground env name (the optional extra)


def known(name: str) -> bool:
    """Whether ``make(name)`` can build it: a registered task, or ``playground:<Name>`` for a
    Playground env when the ``playground`` extra is installed."""
    if name in _REGISTRY:
        return True
    if name.startswith(PLAYGROUND):
        from mpqjax.envs import playground
        return name[len(PLAYGROUND):] in playground.env_names()
    return False


def unknown_message(name: str) -> str:
    """One line for a name ``make`` cannot build."""
    if name.startswith(PLAYGROUND):
        from mpqjax.envs import playground
        if not playground.available():
            return (f"env {name!r} needs the optional extra: pip install "
                    "'mpqjax[playground]' (or pip install \".[playground]\" in a clone)")
        return (f"unknown Playground env {name[len(PLAYGROUND):]!r}; valid: "
                f"{', '.join(playground.env_names())}")
    return (f"unknown env {name!r}; valid names: {', '.join(names())}, or "
            f"{PLAYGROUND}<Name> for a MuJoCo Playground env")


def make(name: str, physics: str = "mjx") -> Env:
    """The task called ``name`` on the ``physics`` backend: "mjx" (MJX-JAX, any device) or "c"
    (C MuJoCo on the host's CPUs, through ``mpqjax.c_physics``). One shared instance per (name,
    physics), so jit caches are reused.

    ``"playground:<Name>"`` wraps MuJoCo Playground's env ``<Name>`` (``envs/playground.py``;
    the optional extra, MJX only).

    Raises:
      KeyError: with the list of valid names, for an unknown name.
      ValueError: for an unknown physics.
    """
    if not known(name):
        raise KeyError(unknown_message(name))
    if physics not in PHYSICS:
        raise ValueError(f"physics must be one of {PHYSICS}, got {physics!r}")
    if (name, physics) not in _CACHE:
        if name.startswith(PLAYGROUND):
            from mpqjax.envs.playground import PlaygroundTask
            _CACHE[name, physics] = PlaygroundTask(name[len(PLAYGROUND):], physics=physics)
        else:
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

__all__ = ["PHYSICS", "PLAYGROUND", "Env", "TaskDefaults", "known", "make", "names",
           "register"]
