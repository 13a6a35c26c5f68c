"""How wrong the biased model and the learned Q are where the data is: two learned error scales.

For the adaptive λ (``mpqjax.adaptive_lambda``) both errors must be in the same units, value
units, so that their ratio is free of the task's cost scale. From each real transition
(s, a, c, s', a'), with a' the action taken next at s' and the planner's target y of (s, a):

- the **model's one-step error**: the biased model's step from the same s with the same a gives
  (ŝ', ĉ); its error in value units is what using it instead of the world changes in the
  one-step estimate c + γ Q(s', a'):

      e_M = (ĉ - c) + γ (Qbar(ŝ', a') - Qbar(s', a')),

  with Qbar the ensemble mean (stop-gradient). This is the per-state quantity the paper's b
  stands in for: it is 0 where the model is right and grows where masses, friction or the sensor
  matter, measured only where the real data is;
- **Q's residual**: e_Q = y - Qbar(s, a), how far Q is from the targets it is fitted to.

One small network (the Q-network's shape, two outputs) regresses the two log-magnitudes
log|e_Q| and log|e_M| on (observation, action) with a squared error, trained by Adam on the same
minibatches as Q. In logs, because the errors span orders of magnitude across a task's states and
across tasks, and because a log regression learns a value scale of 100 as fast as one of 1 (its
targets shift, its gradients do not grow with the scale): exp of the fit is the errors' geometric
mean at (s, a), the same statistic for both, so their ratio stays fair. Learned rather than
kernel-smoothed because the planner asks for them at K x (H + 1) states per step: one batched
forward pass, like Q's, instead of a distance to every buffer row. The planner's variances are
the squares: σ_M² = ê_M², and σ_Q² = ê_Q² + the ensemble's variance across heads
(``q_ensemble``), which covers where no data is and so no residual was learned.
"""

from __future__ import annotations

from typing import Any, Sequence

import chex
import jax
import jax.numpy as jnp
import optax

from mpqjax import q_network


def error_network(hidden: Sequence[int] = (100, 100)) -> q_network.QNetwork:
    """The Q-network's MLP with two outputs: (obs [..., O], action [..., A]) -> [..., 2], the
    log error scales (log ê_Q, log ê_M) at (s, a)."""
    return q_network.QNetwork(hidden=hidden, outputs=2)


def init(key: chex.PRNGKey, network: q_network.QNetwork, obs_dim: int, action_dim: int,
         learning_rate: chex.Numeric) -> q_network.QTrainState:
    """Parameters and Adam state of the error network. key is consumed."""
    params = network.init(key, jnp.zeros((obs_dim,)), jnp.zeros((action_dim,)))
    return q_network.QTrainState(params, q_network.make_optimizer(learning_rate).init(params))


def targets(q_mean, target: chex.Array, cost: chex.Array, model_cost: chex.Array,
            obs: chex.Array, action: chex.Array, next_obs: chex.Array, next_action: chex.Array,
            model_next_obs: chex.Array, discount: chex.Numeric) -> jax.Array:
    """[B, 2] regression targets (log|e_Q|, log|e_M|) of a minibatch (module docstring).

    q_mean: ``(obs [B, O], action [B, A]) -> [B]``, the planner's Q (its gradient is stopped);
    target [B] the planner's y of (s, a); cost [B] c = the world's cost of (s, a); model_cost [B]
    the biased model's ĉ of (s, a); obs, next_obs, model_next_obs [B, O] of s, s', ŝ'; action,
    next_action [B, A] of a, a'."""
    chex.assert_rank([target, cost, model_cost], 1)
    chex.assert_equal_shape([obs, next_obs, model_next_obs])
    q = lambda o, a: jax.lax.stop_gradient(q_mean(o, a))  # noqa: E731
    e_q = target - q(obs, action)
    e_m = (model_cost - cost) + discount * (q(model_next_obs, next_action) - q(next_obs, next_action))
    # log(0) guard relative to the batch's value scale (1e-4 of its mean |y|), so that it too
    # scales with the costs
    floor = 1e-4 * jnp.mean(jnp.abs(target)) + 1e-30
    return jax.lax.stop_gradient(jnp.log(jnp.abs(jnp.stack([e_q, e_m], axis=-1)) + floor))


def loss(params: Any, network: q_network.QNetwork, obs: jax.Array, action: jax.Array,
         target: jax.Array) -> jax.Array:
    """Mean squared error of both log outputs. obs [B, O], action [B, A], target [B, 2] -> []."""
    chex.assert_rank([obs, action, target], [2, 2, 2])
    return jnp.mean(jnp.sum((network.apply(params, obs, action) - target) ** 2, axis=-1))


def log_variances(params: Any, network: q_network.QNetwork, obs: jax.Array,
                  action: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(log ê_Q², log ê_M²) at (s, a): obs [..., O], action [..., A] -> two [...]."""
    log_var = 2.0 * network.apply(params, obs, action)
    return log_var[..., 0], log_var[..., 1]


def update(state: q_network.QTrainState, network: q_network.QNetwork, obs: jax.Array,
           action: jax.Array, target: jax.Array) -> tuple[q_network.QTrainState, jax.Array]:
    """One Adam step on ``loss``. Returns the new state and the loss before it."""
    value, grads = jax.value_and_grad(loss)(state.params, network, obs, action, target)
    updates, opt_state = q_network.make_optimizer(0.0).update(grads, state.opt_state,
                                                              state.params)
    return q_network.QTrainState(optax.apply_updates(state.params, updates), opt_state), value
