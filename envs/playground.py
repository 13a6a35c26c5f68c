"""Any MuJoCo Playground env as an mpqjax task: ``mpqjax.envs.make("playground:CartpoleSwingup")``.

Needs the optional extra (``pip install ".[playground]"``: the ``playground`` 0.2.x line). The
Playground env's own model is the true world; the biased model is that model with traced fields
scaled by (1 + b) (default: every body's mass and inertia, with the subtree masses that MJX
precomputes from them, like our cartpole). Cost = -reward, the env's observation, its episode
length, its action bounds (the actuators' control range; Playground writes the action into
``ctrl``). Physics: MJX with ``impl="jax"`` (Playground 0.2 defaults to Warp, which needs a GPU).

Stepping on another ``mjx.Model``: a Playground env has no argument for the model; ``step`` and
``reset`` read ``self.mjx_model`` (the member ``_mjx_model``). ``on_model`` swaps that member for
the duration of one call, which is how Playground's own domain randomisation wrapper
(``mujoco_playground._src.wrapper.BraxDomainRandomizationVmapWrapper``) runs an env on traced,
per-world models. Under ``jit`` / ``vmap`` the swap happens while tracing, so the traced (biased)
model is the one the compiled step uses (tests/test_playground.py checks it against
``mujoco.mj_step`` on a host-modified ``MjModel``).
"""

from __future__ import annotations

import contextlib
from typing import Any

import chex
import jax
import jax.numpy as jnp
import numpy as np

from mpqjax.envs import base
from mpqjax.envs.base import Env, TaskDefaults, level_barriers

PREFIX = "playground:"
BIASED_FIELDS = ("body_mass", "body_inertia", "body_subtreemass")


def available() -> bool:
    """Whether the optional ``playground`` package is installed."""
    import importlib.util
    return importlib.util.find_spec("mujoco_playground") is not None


def env_names() -> list[str]:
    """Every env name Playground registers (empty without the extra)."""
    if not available():
        return []
    from mujoco_playground import registry
    return sorted(registry.ALL_ENVS)


def _reacher_on_this_mujoco() -> None:
    """Playground 0.2.0 builds its reachers with ``MjSpec.find_body`` unless
    ``mujoco.__version__ >= "3.3.0"``, a comparison of strings, false for "3.17.0"; MuJoCo 3.17
    has only ``MjSpec.body``. Its model builder is swapped, in Playground's reacher module only,
    for the same three steps with ``body`` (the target's size set on its first geom, then
    compile), where this MuJoCo lacks ``find_body``."""
    import mujoco
    from mujoco_playground._src.dm_control_suite import reacher
    if hasattr(mujoco.MjSpec, "find_body") or getattr(reacher, "_mpqjax_fixed", False):
        return

    def make_model(xml_path, target_size, assets):
        spec = mujoco.MjSpec.from_string(xml_path.read_text(), assets)
        spec.body("target").first_geom().size[0] = target_size
        return spec.compile()

    reacher._make_model = make_model
    reacher._mpqjax_fixed = True


@contextlib.contextmanager
def on_model(pg_env: Any, model: Any):
    """Within the block, ``pg_env`` (a Playground ``MjxEnv``) steps and resets on ``model``."""
    env = pg_env.unwrapped
    old = env._mjx_model
    env._mjx_model = model
    try:
        yield pg_env
    finally:
        env._mjx_model = old


class PlaygroundTask(Env):
    """A registered Playground env (by name) as an mpqjax ``Env``; MJX physics only.

    The state is Playground's ``State`` (data, obs, reward, done, metrics, info); ``done`` is not
    used (episodes last ``episode_length`` steps, as in the env's own training loops).
    """

    cpu_physics = "mjx"
    physics_backends = ("mjx",)
    cost_scale = 1.0  # dm_control rewards are in [0, 1] per step; the first ones are near 0

    def __init__(self, env_name: str, physics: str = "mjx", fields: tuple = BIASED_FIELDS,
                 config_overrides: dict | None = None):
        if physics != "mjx":
            raise ValueError(f"playground tasks run on MJX only (physics='mjx'), got {physics!r}")
        if not available():
            raise ImportError("Playground tasks need the optional extra: pip install "
                              "'mpqjax[playground]' (or pip install \".[playground]\" in a clone)")
        base.import_mjx()  # our MJX patch first (deep kinematic trees on XLA CPU)
        from mujoco_playground import registry
        if env_name not in registry.ALL_ENVS:
            raise KeyError(f"unknown Playground env {env_name!r}")
        if env_name.startswith("Reacher"):
            _reacher_on_this_mujoco()
        overrides = dict({"impl": "jax"}, **(config_overrides or {}))
        self._pg = registry.load(env_name, config_overrides=overrides)
        # on this process's device (Playground, like MJX, puts it on jax.devices()[0])
        self._pg.unwrapped._mjx_model = base.put_model(self._pg.mj_model)
        self.mj_model = self._pg.mj_model
        self.name = PREFIX + env_name
        self.fields = tuple(fields)
        obs = self._pg.observation_size
        if not isinstance(obs, int):
            raise ValueError(f"{env_name}: only flat observations are supported, got {obs}")
        self.obs_dim = int(obs)
        self.action_dim = int(self._pg.action_size)
        cfg = self._pg._config
        repeat = int(cfg.get("action_repeat", 1))
        self.episode_length = int(cfg.episode_length) // repeat
        m = self.mj_model
        limited = m.actuator_ctrllimited.astype(bool)
        self.action_low = np.where(limited, m.actuator_ctrlrange[:, 0], -1.0).astype(np.float32)
        self.action_high = np.where(limited, m.actuator_ctrlrange[:, 1], 1.0).astype(np.float32)
        self.substeps = int(self._pg.n_substeps)
        from mpqjax import ppo
        ppo_budget = ppo.PRESET_BUDGETS["playground"]
        # MPPI and learning settings as for our cartpole (the paper's); the episode is the env's
        self.defaults = TaskDefaults(
            horizon=32, particles=60, variance=0.45, temperature=0.1,
            filter_coeffs=(1.0, 0.0, 0.0), step_size=1.0, discount=0.99,
            buffer_size=1500, batch_size=64, bias=-0.5, lambda_0=1.0, lambda_final=0.75,
            total_steps=100_000, eval_every=5000, eval_episodes=10,
            # Playground's tuned PPO and its budget (60.9M steps, validated every 2 iterations)
            ppo_steps=ppo_budget[0], ppo_eval_every=ppo_budget[1], ppo_preset="playground",
            bias_meaning="the planner's body masses and inertias x (1 + b)")
        self._init_physics(physics, self.mj_model)

    @property
    def playground_env(self) -> Any:
        """The wrapped Playground env (its true model)."""
        return self._pg

    def nominal_model(self) -> Any:
        return self._pg.unwrapped._mjx_model

    def make_models(self, nominal: Any, bias: chex.Numeric) -> tuple[Any, Any]:
        scale = 1.0 + jnp.asarray(bias, jnp.float32)
        biased = nominal.tree_replace({f: getattr(nominal, f) * scale for f in self.fields})
        return nominal, biased

    def reset(self, key: chex.PRNGKey, model: Any) -> Any:
        with on_model(self._pg, model) as env, level_barriers():
            return env.reset(key)

    def step(self, model: Any, state: Any, action: jax.Array) -> tuple[Any, jax.Array]:
        action = jnp.clip(action, self.action_low, self.action_high)
        # Playground steps MJX itself: its deep trees (walker, cheetah) get the fusion barriers
        with on_model(self._pg, model) as env, level_barriers():
            nxt = env.step(state, action)
        return nxt, -nxt.reward

    def observe(self, model: Any, state: Any) -> jax.Array:
        del model
        return state.obs
