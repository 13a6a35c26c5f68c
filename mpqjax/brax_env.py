"""Any ``mpqjax.envs`` task as a Brax ``Env``, so ``brax.training.agents.ppo.train`` runs on it unchanged.

The adapter holds the task and the *true* model (model-free baselines never see the biased one)
and calls the task's own ``reset`` / ``step`` / ``observe``: there is no second copy of the
environment code. Conventions:

- ``State.pipeline_state`` is the task's state; ``State.obs`` its observation; ``State.reward`` is
  ``-c(s, a)`` for the step just taken; ``State.done`` is always 0: our episodes end only by a time
  limit, which Brax's ``EpisodeWrapper`` (``episode_length``) applies and marks as truncation.
- Actions: Brax PPO's policy acts in [-1, 1]^A (tanh-squashed); ``to_env_action`` maps that box
  affinely onto the task's actuator range (the identity for cartpole).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from mpqjax.mjx_patch import import_mjx

import_mjx()  # brax imports MJX: first our quiet import (no warp line on stdout)
from brax.envs import base as brax_base  # noqa: E402


def to_env_action(env: Any, action: jax.Array) -> jax.Array:
    """[-1, 1]^A -> [low, high]^A."""
    low, high = jnp.asarray(env.action_low), jnp.asarray(env.action_high)
    return low + 0.5 * (jnp.clip(action, -1.0, 1.0) + 1.0) * (high - low)


class BraxEnv(brax_base.Env):
    """Brax view of ``env`` stepping ``model`` (pass the true model)."""

    def __init__(self, env: Any, model: Any):
        self.env = env
        self.model = model

    def reset(self, rng: jax.Array) -> brax_base.State:
        s = self.env.reset(rng, self.model)
        zero = jnp.zeros((), jnp.float32)
        return brax_base.State(pipeline_state=s, obs=self.env.observe(self.model, s), reward=zero,
                               done=zero, metrics={}, info={})

    def step(self, state: brax_base.State, action: jax.Array) -> brax_base.State:
        s, cost = self.env.step(self.model, state.pipeline_state, to_env_action(self.env, action))
        return state.replace(pipeline_state=s, obs=self.env.observe(self.model, s),
                             reward=self.env.reward(cost).astype(jnp.float32),
                             done=jnp.zeros((), jnp.float32))

    @property
    def observation_size(self) -> int:
        return self.env.obs_dim

    @property
    def action_size(self) -> int:
        return self.env.action_dim

    @property
    def backend(self) -> str:
        return "mjx"
