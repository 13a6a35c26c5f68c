"""The environment interface every task implements (true world and biased model in one env).

An env object is static (hashable by identity, closed over at the jit boundary); its methods are
pure functions over traced pytrees. The *model* is always an argument, never a member, so the same
code steps the true world and the planner's biased copy:

    true_model, biased_model = env.make_models(env.nominal_model(), bias)
    state = env.reset(key, true_model)
    next_state, cost = env.step(true_model, state, action)      # cost = c(state, action)
    obs = env.observe(true_model, state)

``make_models`` is traceable in ``bias`` (only ``jax.Array`` fields of the ``mjx.Model`` change), so
a sweep over the bias factor is one compile.
"""

from __future__ import annotations

import abc
import functools
from typing import Any, Optional

import chex
import jax
import numpy as np

from mpqjax import envs, small_linalg
from mpqjax.envs.defaults import TaskDefaults  # noqa: F401  (plain data; the tasks import it from here)
from mpqjax.mjx_patch import barriered, import_mjx, level_barriers  # noqa: F401  (the tasks import them from here)


PHYSICS = envs.PHYSICS  # the backends, named once with the registry


def put_model(m: Any) -> Any:
    """``mjx.put_model(m, impl="jax")`` on this process's first device. MJX's default is
    ``jax.devices()[0]``, which in a multi-process run is process 0's: every other process
    would hold its models on a device it cannot address."""
    return import_mjx().put_model(m, impl="jax", device=jax.local_devices()[0])


def make_data(m: Any) -> Any:
    """``mjx.make_data(m, impl="jax")`` on this process's first device (see ``put_model``)."""
    return import_mjx().make_data(m, impl="jax", device=jax.local_devices()[0])


def mjx_step() -> Any:
    """``mjx.step`` as the tasks run it: traced with a fusion barrier between the levels of a deep
    body tree (``mpqjax.mjx_patch.barriered``: bit-identical, ~1000x faster for the peg arm on
    XLA:CPU) and, on XLA:CPU, with its small linear algebra as elementwise arithmetic
    (``mpqjax.small_linalg``: the same physics to float rounding, about 0.7x the time for the
    cartpole; decided at trace time, ``MPQJAX_SMALL_LINALG``)."""
    return _mjx_step(small_linalg.enabled())


@functools.lru_cache(maxsize=None)
def _mjx_step(small: bool) -> Any:
    """One function object per choice, so ``elementwise_linalg``'s jaxpr cache serves every
    call site of a process."""
    step = barriered(import_mjx().step)
    return small_linalg.elementwise_linalg(step) if small else step


def traced_once(fn: Any) -> Any:
    """``fn`` (positional pytree arguments) with its trace kept per argument types. Under a
    transformation (an argument is a tracer) it is bound through ``jax.jit(fn, inline=True)``:
    the next call site with the same types (every rollout, planner and validation of a program
    steps a task) reuses the jaxpr, and ``vmap`` its batched form, instead of tracing ``fn``
    again; the equations are inlined into the caller's jaxpr as a direct call would emit them,
    so the program is the same. On concrete arrays ``fn`` runs as it is, op by op. ``fn`` must
    be pure, as under ``jax.jit``."""
    jitted = jax.jit(fn, inline=True)

    @functools.wraps(fn)
    def wrapped(*args):
        if any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(args)):
            return jitted(*args)
        return fn(*args)

    return wrapped


def physics_steps(model: Any, data: Any, n: int) -> Any:
    """``n`` MuJoCo steps (substeps of one control step) under ``lax.scan``; ctrl held."""
    step = mjx_step()
    if n == 1:
        return step(model, data)
    return jax.lax.scan(lambda d, _: (step(model, d), None), data, None, length=n)[0]


class Env(abc.ABC):
    """A task: MJX physics, cost, observation, random starts and how the model is biased.

    Tasks with a success criterion set ``success_steps`` and ``success_rule``: an episode is a
    success when ``in_success`` holds in ``success_steps`` consecutive steps ("consecutive") or in
    that many steps anywhere in it ("count"); ``None`` means the task reports reward only.
    ``bias_range``, ``bias_low_inclusive`` and ``bias_meaning`` (the valid range of the bias
    factor b and what it does, for the checks and the CLI) come from the task's ``defaults``.
    """

    name: str
    obs_dim: int
    action_dim: int
    episode_length: int
    action_low: np.ndarray
    action_high: np.ndarray
    defaults: TaskDefaults
    success_steps: Optional[int] = None
    success_rule: str = "consecutive"  # or "count" (mpqjax.evaluate.succeeded)
    substeps: int = 1  # MuJoCo steps per control step (for benchmarks against C MuJoCo)
    physics: str = "mjx"  # "mjx" (MJX-JAX) or "c" (C MuJoCo through mpqjax.c_physics)
    c_fields: tuple[str, ...] = ()  # mjx.Model fields make_models may change (sent to C)
    _c: Any = None  # the mpqjax.c_physics.CPhysics of physics="c"
    cpu_physics: str = "c"  # the faster backend on a CPU (benchmarks/protocol.py): the CLI's default
    physics_backends: tuple[str, ...] = PHYSICS  # the backends this task can run on
    cost_scale: float = 1e-6  # a typical |cost| per step: the floor of the divergence bound

    @property
    def bias_range(self) -> tuple[Optional[float], Optional[float]]:
        return self.defaults.bias_range

    @property
    def bias_low_inclusive(self) -> bool:
        return self.defaults.bias_low_inclusive

    @property
    def bias_meaning(self) -> str:
        return self.defaults.bias_meaning

    @functools.cached_property
    def state_struct(self) -> Any:
        """One state's shapes and dtypes (``jax.ShapeDtypeStruct`` leaves, no batch axis):
        ``reset`` on the nominal model under ``jax.eval_shape``, traced once per task object."""
        return jax.eval_shape(lambda k: self.reset(k, self.nominal_model()),
                              jax.random.PRNGKey(0))

    def __hash__(self):  # static argument of jitted functions: identity is enough
        return id(self)

    def __eq__(self, other):
        return self is other

    @abc.abstractmethod
    def nominal_model(self) -> Any:
        """The true (unbiased) ``mjx.Model``; built once on the host, not traceable."""

    @abc.abstractmethod
    def make_models(self, nominal: Any, bias: chex.Numeric) -> tuple[Any, Any]:
        """(true_model, biased_model) from the nominal model and bias factor b (traceable)."""

    @abc.abstractmethod
    def reset(self, key: chex.PRNGKey, model: Any) -> Any:
        """A random initial state. key is consumed."""

    @abc.abstractmethod
    def step(self, model: Any, state: Any, action: jax.Array) -> tuple[Any, jax.Array]:
        """(next_state, c(state, action)) for one control step; action [A] in the action bounds."""

    @abc.abstractmethod
    def observe(self, model: Any, state: Any) -> jax.Array:
        """Observation [obs_dim] of a state (the Q-network's input)."""

    # ----------------------------------------------------------------- physics backends
    def _init_physics(self, physics: str, mj_model: Any, **c_options: Any) -> None:
        """Selects the backend; tasks call it from ``__init__`` after building ``_data``.
        ``c_options`` override ``CPhysics``'s arguments (default: the task's ``substeps``)."""
        if physics not in PHYSICS:
            raise ValueError(f"physics must be one of {PHYSICS}, got {physics!r}")
        self.physics = physics
        self._c = None
        if physics == "c":
            from mpqjax.c_physics import CPhysics
            from mpqjax.mppi import Dynamics
            self._c = CPhysics(self.c_model(mj_model), self.c_fields,
                               **{"substeps": self.substeps, **c_options})
            self._dynamics = Dynamics(self.step, self.rollout)

    def c_model(self, mj_model: Any) -> Any:
        """The MjModel C MuJoCo steps: the task's own, or (override) the same system with
        sensors that let the task read quantities from C instead of recomputing them."""
        return mj_model

    def advance(self, model: Any, qpos: jax.Array, qvel: jax.Array, ctrl: jax.Array,
                mocap_pos: Optional[jax.Array] = None) -> tuple[jax.Array, jax.Array]:
        """One control step (``substeps`` MuJoCo steps, ctrl held) of the physics alone.

        model: the ``mjx.Model``; qpos [nq], qvel [nv], ctrl [nu], mocap_pos [nmocap, 3] or None.
        Returns (qpos, qvel) after it, from MJX or from C MuJoCo (``physics``).
        """
        if self._c is None:
            data = self._data.replace(qpos=qpos, qvel=qvel, ctrl=ctrl)
            if mocap_pos is not None:
                data = data.replace(mocap_pos=mocap_pos)
            data = physics_steps(model, data, self.substeps)
            return data.qpos, data.qvel
        q, v, _ = self.advance_many(model, qpos, qvel, ctrl[None],
                                    None if mocap_pos is None else mocap_pos[None])
        return q[0], v[0]

    def advance_many(self, model: Any, qpos: jax.Array, qvel: jax.Array, ctrl: jax.Array,
                     mocap_pos: Optional[jax.Array] = None
                     ) -> tuple[jax.Array, jax.Array, Optional[jax.Array]]:
        """T control steps of open-loop physics: ctrl [T, nu], mocap_pos [T, nmocap, 3] or None
        -> (qpos [T, nq], qvel [T, nv], sensors) after each. With ``physics="c"`` this is one
        host call (C MuJoCo's thread pool; under ``vmap``, one call for the whole batch) and
        sensors [T, nsensordata] are the C model's sensors at those states; None with MJX."""
        if self._c is not None:
            from mpqjax.c_physics import model_fields
            return self._c.rollout(model_fields(model, self.c_fields), qpos, qvel, ctrl, mocap_pos)

        def body(carry, x):
            q, v = self.advance(model, carry[0], carry[1], x[0], x[1])
            return (q, v), (q, v)

        xs = (ctrl, mocap_pos)
        return jax.lax.scan(body, (qpos, qvel), xs)[1] + (None,)

    def rollout(self, model: Any, state: Any, actions: jax.Array) -> tuple[Any, jax.Array]:
        """Whole-horizon rollout: actions [H, A] -> (states s_0..s_H, a pytree with leading
        axis [H + 1], and costs c_0..c_{H-1} [H]), equal to H calls of ``step``.

        The physics runs as one ``advance_many`` (so with ``physics="c"``, one host call per
        planned horizon, which the planner uses through ``dynamics``). Tasks with this fast
        path override it; the default scans ``step``.
        """
        def body(s, a):
            s_next, c = self.step(model, s, a)
            return s_next, (s_next, c)

        _, (states, costs) = jax.lax.scan(body, state, actions)
        return prepend(state, states), costs

    @property
    def dynamics(self) -> Any:
        """What the planner should step: ``step`` itself (MJX), or with ``physics="c"`` a
        ``mpqjax.mppi.Dynamics`` that also offers the whole-horizon ``rollout``."""
        return self.step if self._c is None else self._dynamics

    def in_success(self, model: Any, state: Any) -> jax.Array:
        """[] bool: does ``state`` meet the task's success condition (tasks with success_steps)."""
        del model, state
        return jax.numpy.zeros((), bool)

    def reward(self, cost: jax.Array) -> jax.Array:
        """Per-step reward reported in results: minus the cost."""
        return -cost


def prepend(first: Any, rest: Any) -> Any:
    """Pytree ``first`` (no leading axis) stacked before ``rest`` ([T, ...]) -> [T + 1, ...]."""
    return jax.tree.map(lambda x, xs: jax.numpy.concatenate([x[None], xs], axis=0), first, rest)
