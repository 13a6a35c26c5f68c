"""The learned Q-function Qhat_theta(s, a) and its regression update (paper Alg. 1, eq. 12).

An MLP on the concatenated (observation, action), ReLU hidden layers (the paper: 2 x 100), one
linear output. Trained with Adam (optax) on the squared error to the MPC targets y:

    L(theta) = 1/K sum_k (y_k - Qhat_theta(s_k, a_k))^2.
"""

from __future__ import annotations

from typing import Any, NamedTuple, Sequence

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp
import optax


class QNetwork(nn.Module):
    """Qhat(obs, action) -> scalar. hidden: widths of the ReLU layers; outputs: linear outputs
    (1, the Q-network, returns [...]; more, e.g. ``model_error``'s two error scales, [..., n])."""

    hidden: Sequence[int] = (100, 100)
    outputs: int = 1

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        """obs: [..., O], action: [..., A] -> [...] (or [..., outputs])."""
        x = jnp.concatenate([obs, action], axis=-1)
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        out = nn.Dense(self.outputs)(x)
        return out[..., 0] if self.outputs == 1 else out


def make_optimizer(learning_rate: chex.Numeric) -> optax.GradientTransformation:
    """Adam with a traced learning rate (kept in the optimiser state, so a sweep is one compile)."""
    return optax.inject_hyperparams(optax.adam)(learning_rate=learning_rate)


class QTrainState(NamedTuple):
    """Parameters and optimiser state of Qhat."""

    params: Any
    opt_state: Any


def init(key: chex.PRNGKey, network: QNetwork, obs_dim: int, action_dim: int,
         learning_rate: chex.Numeric) -> QTrainState:
    """Initialises Qhat and its Adam state. key is consumed."""
    params = network.init(key, jnp.zeros((obs_dim,)), jnp.zeros((action_dim,)))
    return QTrainState(params, make_optimizer(learning_rate).init(params))


def loss(params: Any, network: QNetwork, obs: jax.Array, action: jax.Array,
         target: jax.Array) -> jax.Array:
    """Mean squared error (eq. 12). obs [B, O], action [B, A], target [B] -> []."""
    chex.assert_rank([obs, action, target], [2, 2, 1])
    pred = network.apply(params, obs, action)
    return jnp.mean((jax.lax.stop_gradient(target) - pred) ** 2)


def update(state: QTrainState, network: QNetwork, obs: jax.Array, action: jax.Array,
           target: jax.Array) -> tuple[QTrainState, jax.Array]:
    """One Adam step on eq. 12. Returns the new state and the loss before the step."""
    value, grads = jax.value_and_grad(loss)(state.params, network, obs, action, target)
    # The learning rate lives in opt_state (inject_hyperparams); the value given here is unused.
    updates, opt_state = make_optimizer(0.0).update(grads, state.opt_state, state.params)
    return QTrainState(optax.apply_updates(state.params, updates), opt_state), value
