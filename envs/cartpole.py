"""CartpoleSwingup (paper sec. 5 and appendix): swing a pole up by pushing its cart along a rail.

- State: ``CartpoleState(qpos [2], qvel [2])`` = (cart x, pole theta), (cart v, pole omega); the
  model has no constraints or activations, so (qpos, qvel) is the whole MuJoCo state and the scan
  carry of a planning rollout stays four numbers per particle.
- Observation: ``[x, theta, v, omega]`` with theta wrapped to [-pi, pi), 0 = upright.
- Cost: ``c(s, a) = x^2 + theta^2 + 0.01 v^2 + 0.01 omega^2 + 0.01 a^2``; reward = -cost.
- Action: one number in [-1, 1] (motor gear 10 N on the cart).
- Starts: cart x ~ U(-0.5, 0.5), theta ~ U(-pi, pi), at rest.
- Control step 0.05 s (one Euler physics step); validation episodes of 100 steps.
- Bias: the cart's and the pole's masses x (1 + b). Their rotational inertias and the subtree masses
  are scaled by the same factor, i.e. a density change of the same geometry (mass alone would
  make the pole's inertia inconsistent with its mass). MuJoCo's compile-time constants derived from
  masses (``dof_invweight0``, ``body_invweight0``, used only for constraint softness) stay nominal;
  this model has no constraints, so they play no part.
"""

from __future__ import annotations

import os
from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mpqjax.envs import base
from mpqjax.envs import defaults as task_defaults
from mpqjax.envs.base import Env, import_mjx

mjx = import_mjx()

XML_PATH = os.path.join(os.path.dirname(__file__), "assets", "cartpole.xml")

# Fields of mjx.Model that the bias multiplies by (1 + b); everything else is shared.
BIASED_FIELDS = ("body_mass", "body_inertia", "body_subtreemass")


class CartpoleState(NamedTuple):
    """qpos: [2] (x, theta); qvel: [2] (v, omega)."""

    qpos: jax.Array
    qvel: jax.Array


def wrap_angle(theta: jax.Array) -> jax.Array:
    """Angle in [-pi, pi)."""
    return (theta + jnp.pi) % (2 * jnp.pi) - jnp.pi


class CartpoleSwingup(Env):
    """The cartpole swing-up task on MJX (impl="jax")."""

    name = "cartpole"
    obs_dim = 4
    action_dim = 1
    action_low = np.array([-1.0], np.float32)
    action_high = np.array([1.0], np.float32)
    defaults, episode_length = task_defaults.TASKS["cartpole"]

    c_fields = BIASED_FIELDS
    # No contacts: MJX's training program, particles split over the cores, beats C MuJoCo's
    # callback here (benchmarks/protocol.py --physics mjx c; docs/performance.md)
    cpu_physics = "mjx"

    def __init__(self, xml_path: str = XML_PATH, physics: str = "mjx"):
        self.mj_model = mujoco.MjModel.from_xml_path(xml_path)
        self._nominal = base.put_model(self.mj_model)
        # Template for the fields of mjx.Data that (qpos, qvel, ctrl) do not determine; MJX
        # recomputes every derived quantity in each step.
        self._data = base.make_data(self.mj_model)
        self._init_physics(physics, self.mj_model)

    def nominal_model(self) -> mjx.Model:
        return self._nominal

    def make_models(self, nominal: mjx.Model, bias: chex.Numeric) -> tuple[mjx.Model, mjx.Model]:
        scale = 1.0 + jnp.asarray(bias, jnp.float32)
        biased = nominal.tree_replace({f: getattr(nominal, f) * scale for f in BIASED_FIELDS})
        return nominal, biased

    def reset(self, key: chex.PRNGKey, model: mjx.Model) -> CartpoleState:
        del model
        k_x, k_theta = jax.random.split(key)
        x = jax.random.uniform(k_x, (), minval=-0.5, maxval=0.5)
        theta = jax.random.uniform(k_theta, (), minval=-jnp.pi, maxval=jnp.pi)
        return CartpoleState(qpos=jnp.stack([x, theta]), qvel=jnp.zeros((2,)))

    def cost(self, state: CartpoleState, action: jax.Array) -> jax.Array:
        """c(s, a) = x^2 + theta^2 + 0.01 v^2 + 0.01 omega^2 + 0.01 a^2 (paper appendix)."""
        x, theta = state.qpos[0], wrap_angle(state.qpos[1])
        v, omega = state.qvel[0], state.qvel[1]
        return x ** 2 + theta ** 2 + 0.01 * (v ** 2 + omega ** 2 + jnp.sum(action ** 2))

    def step(self, model: mjx.Model, state: CartpoleState,
             action: jax.Array) -> tuple[CartpoleState, jax.Array]:
        chex.assert_shape(action, (self.action_dim,))
        action = jnp.clip(action, self.action_low, self.action_high)
        qpos, qvel = self.advance(model, state.qpos, state.qvel, action)
        return CartpoleState(qpos, qvel), self.cost(state, action)

    def rollout(self, model: mjx.Model, state: CartpoleState,
                actions: jax.Array) -> tuple[CartpoleState, jax.Array]:
        actions = jnp.clip(actions, self.action_low, self.action_high)
        qpos, qvel, _ = self.advance_many(model, state.qpos, state.qvel, actions)
        states = CartpoleState(jnp.concatenate([state.qpos[None], qpos]),
                               jnp.concatenate([state.qvel[None], qvel]))
        costs = jax.vmap(self.cost)(jax.tree.map(lambda x: x[:-1], states), actions)
        return states, costs

    def observe(self, model: mjx.Model, state: CartpoleState) -> jax.Array:
        del model
        return jnp.stack([state.qpos[0], wrap_angle(state.qpos[1]), state.qvel[0], state.qvel[1]])
