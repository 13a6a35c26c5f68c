"""An ensemble of E Q-heads: the learned Q's uncertainty, for a state-adaptive λ.

E copies of ``q_network.QNetwork``, each with its own initialisation, as **one** flax module
(``nn.vmap`` over the parameters' leading axis), so the ensemble is one compiled program with E
static. Every head regresses on the same planner targets (eq. 12), each on its own bootstrap
resample of the minibatch, drawn as Poisson(1) weights per (head, sample) (Osband et al. 2016's
online bootstrap): head e minimises

    L_e(theta_e) = sum_k m_ek (y_k - Qhat_e(s_k, a_k))^2 / sum_k m_ek,

and the ensemble's loss is the mean of the L_e. The heads' mean is the planner's Q, their spread
(``spread``) an estimate of how far Q can be trusted at (s, a) (POLO's and STEVE's use of an
ensemble). ``pessimistic`` is the other choice: the largest of the E costs-to-go, the clipped
double Q of TD3 (Fujimoto et al. 2018; E = 2 is theirs exactly) over all heads. The planner's
value is a soft-min over particles of scores that end in Q, so it picks whichever particle Q
is most wrong about in its favour, and every stored target (eq. 12) feeds that back into Q
through γ^H; the largest head counters the pick with the heads' disagreement.

With E = 1 (the network itself, not a vmap of one), the single network's parameters
(``from_single``) and an all-ones mask, values, loss and Adam updates are ``q_network``'s exactly
(tests/test_q_ensemble.py).
"""

from __future__ import annotations

from typing import Any, Sequence

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp
import optax

from mpqjax import q_network


class QEnsemble(nn.Module):
    """E heads Qhat_e(obs, action): obs [..., O], action [..., A] -> [..., E].

    hidden: widths of each head's ReLU layers; ensemble: E (static)."""

    hidden: Sequence[int] = (100, 100)
    ensemble: int = 5

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        if self.ensemble == 1:  # the single network itself: its values to the bit
            return q_network.QNetwork(hidden=self.hidden, name="head")(obs, action)[..., None]
        heads = nn.vmap(q_network.QNetwork, variable_axes={"params": 0},
                        split_rngs={"params": True}, in_axes=None, out_axes=-1,
                        axis_size=self.ensemble)
        return heads(hidden=self.hidden, name="heads")(obs, action)


def init(key: chex.PRNGKey, network: QEnsemble, obs_dim: int, action_dim: int,
         learning_rate: chex.Numeric) -> q_network.QTrainState:
    """Initialises the E heads (each from its own key) and one Adam state. key is consumed."""
    params = network.init(key, jnp.zeros((obs_dim,)), jnp.zeros((action_dim,)))
    return q_network.QTrainState(params, q_network.make_optimizer(learning_rate).init(params))


def from_single(params: Any) -> Any:
    """A one-head ensemble's parameters from ``q_network.QNetwork``'s (E = 1 holds the network
    as it is, under "head"; E > 1 holds the heads stacked on a leading axis under "heads")."""
    return {"params": {"head": params["params"]}}


def bootstrap_mask(key: chex.PRNGKey, ensemble: int, batch: int) -> jax.Array:
    """Online-bootstrap weights m [E, B] ~ Poisson(1), one resample of the minibatch per head.
    key is consumed."""
    return jax.random.poisson(key, 1.0, (ensemble, batch)).astype(jnp.float32)


def loss(params: Any, network: QEnsemble, obs: jax.Array, action: jax.Array,
         target: jax.Array, mask: jax.Array) -> jax.Array:
    """Mean over heads of each head's mask-weighted squared error (module docstring).

    obs [B, O], action [B, A], target [B], mask [E, B] (non-negative) -> []. A head whose mask is
    all zero contributes 0 (it sat this minibatch out)."""
    chex.assert_rank([obs, action, target, mask], [2, 2, 1, 2])
    chex.assert_equal(mask.shape, (network.ensemble, target.shape[0]))
    pred = network.apply(params, obs, action)  # [B, E]
    err2 = (jax.lax.stop_gradient(target)[:, None] - pred) ** 2
    weight = mask.T.astype(err2.dtype)  # [B, E]
    per_head = jnp.sum(weight * err2, axis=0) / jnp.maximum(jnp.sum(weight, axis=0), 1e-12)
    return jnp.mean(per_head)


def update(state: q_network.QTrainState, network: QEnsemble, obs: jax.Array, action: jax.Array,
           target: jax.Array, mask: jax.Array) -> tuple[q_network.QTrainState, jax.Array]:
    """One Adam step of every head on ``loss``. Returns the new state and the loss before it."""
    value, grads = jax.value_and_grad(loss)(state.params, network, obs, action, target, mask)
    updates, opt_state = q_network.make_optimizer(0.0).update(grads, state.opt_state,
                                                              state.params)
    return q_network.QTrainState(optax.apply_updates(state.params, updates), opt_state), value


def mean(values: jax.Array) -> jax.Array:
    """The planner's Q: the heads' mean. values [..., E] -> [...]."""
    return jnp.mean(values, axis=-1)


def pessimistic(values: jax.Array) -> jax.Array:
    """The planner's Q with pessimism: the heads' largest cost-to-go, max_e Qhat_e (clipped
    double Q over E heads; module docstring). values [..., E] -> [...]."""
    return jnp.max(values, axis=-1)


def spread(values: jax.Array) -> jax.Array:
    """The heads' standard deviation (population, ddof 0; 0 for E = 1). [..., E] -> [...]."""
    return jnp.std(values, axis=-1)
