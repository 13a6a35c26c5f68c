"""A pure-JAX point mass (no MJX) implementing the Env interface, for fast planner/learning tests.

State [x, v]; action [1] in [-1, 1] is a force; model = PointMassModel(mass); explicit Euler with
dt = 0.1. Cost x^2 + 0.1 v^2 + 0.01 a^2 does not depend on the action's effect until the next
step, so a one-step planner without a learned value cannot do better than doing nothing.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mpqjax.envs.base import Env, TaskDefaults


class PointMassModel(NamedTuple):
    mass: jax.Array


class PointMass(Env):
    name = "pointmass"
    obs_dim = 2
    action_dim = 1
    episode_length = 40
    action_low = np.array([-1.0], np.float32)
    action_high = np.array([1.0], np.float32)
    defaults = TaskDefaults(
        horizon=2, particles=32, variance=0.5, temperature=0.05, filter_coeffs=(1.0, 0.0, 0.0),
        step_size=1.0, discount=0.9, buffer_size=500, batch_size=32, bias=-0.5, lambda_0=1.0,
        lambda_final=1.0, total_steps=2000, eval_every=1000, eval_episodes=8,
        ppo_steps=8000, ppo_eval_every=4000)
    dt = 0.1

    def nominal_model(self):
        return PointMassModel(mass=jnp.asarray(1.0, jnp.float32))

    def make_models(self, nominal, bias):
        return nominal, PointMassModel(mass=nominal.mass * (1.0 + bias))

    def reset(self, key, model):
        return jax.random.uniform(key, (2,), minval=-1.0, maxval=1.0) * jnp.array([1.0, 0.0])

    def step(self, model, state, action):
        a = jnp.clip(action, self.action_low, self.action_high)
        x, v = state[0], state[1]
        v_next = v + self.dt * 2.0 * a[0] / model.mass
        cost = x ** 2 + 0.1 * v ** 2 + 0.01 * jnp.sum(a ** 2)
        return jnp.stack([x + self.dt * v_next, v_next]), cost

    def observe(self, model, state):
        return state
