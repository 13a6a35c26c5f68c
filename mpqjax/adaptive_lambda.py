"""A state-adaptive λ: at every horizon step, trust the model or the learned Q by their errors.

The paper's closing question (sec. 6): vary λ "in a state-adaptive fashion ... reasoning about
the model and value function uncertainty". At horizon step i, eq. 8 with a λ_i per step,

    Q^λ_i = (1 - λ_i) q_i + λ_i (c_i + γ Q^λ_{i+1}),      Q^λ_T = q_T,

averages two estimates of the same cost-to-go of (s_i, a_i): the learned ``q_i`` and the model's
one step plus the blend after it. If their errors are independent with variances σ_Q²(s_i, a_i)
and σ_M²(s_i, a_i) + γ² V_{i+1} (the model's one-step error, then the blend's own error from
step i + 1 on, discounted), the weight that minimises the blend's variance is the inverse-variance
one (as STEVE, Buckman et al. 2018, weights rollouts of different lengths):

    λ_i = σ_Q²_i / (σ_Q²_i + σ_M²_i + γ² V_{i+1}),
    V_i = σ_Q²_i (σ_M²_i + γ² V_{i+1}) / (σ_Q²_i + σ_M²_i + γ² V_{i+1}),   V_T = σ_Q²_T,

computed backwards along the horizon (``lambdas``). It needs no constant: λ_i depends only on
ratios of variances in the same (value²) units, so scaling the costs by any factor, or a task's
episode length and discount changing the value scale, leaves it as it is. Limits: a perfect
model (σ_M² = 0) with an exact terminal value (σ_Q²_T = 0) gives λ_i = 1 (MPC with a terminal
Q); a perfect model alone still carries the terminal Q's error, discounted by γ^{2(T-i)}, so λ_i
is below 1 and nearest 1 far from the end; σ_Q² = 0 (a perfect Q) gives λ_i = 0 (greedy in Q).
Where both variances are 0 the model is used (λ_i = 1).

Where σ_Q² and σ_M² come from (``mpqjax.train`` with ``lambda_rule="adaptive"``): σ_Q² is the
Q ensemble's variance across heads (``mpqjax.q_ensemble``: where the data is not) plus the square
of Q's learned residual scale (where the data is, how far the targets are from Q); σ_M² is the
square of the model's learned one-step error in value units (``mpqjax.model_error``).
"""

from __future__ import annotations

from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp


class QEstimate(NamedTuple):
    """What an adaptive ``q_fn`` returns at (s, a): the planner's Q and the two error variances,
    as logs (the errors span many orders of magnitude; +inf means "no idea", -inf "exact").

    A ``q_fn`` that returns this instead of a scalar makes ``mppi.plan`` blend with
    ``lambdas(log_var_q, log_var_m, γ)`` per particle instead of its scalar λ."""

    q: jax.Array          # Qhat(s, a): the heads' mean
    log_var_q: jax.Array  # log σ_Q²(s, a)
    log_var_m: jax.Array  # log σ_M²(s, a): the model's one-step error variance from (s, a)


def lambdas(log_var_q: chex.Array, log_var_m: chex.Array, discount: chex.Numeric) -> jax.Array:
    """λ_0..λ_{T-1} of one trajectory by the backward inverse-variance recursion (module docstring),
    in logs: λ_i = sigmoid(log σ_Q²_i - log m_i) with m_i = σ_M²_i + γ² V_{i+1}, and
    log V_i = log m_i - softplus(log m_i - log σ_Q²_i), so no magnitude overflows.

    Args:
      log_var_q: [T+1] log σ_Q² at (s_0, a_0)..(s_T, a_T) (+inf allowed: Q not trusted there).
      log_var_m: [T] log σ_M² at (s_0, a_0)..(s_{T-1}, a_{T-1}) (-inf allowed: an exact model).
      discount: γ in [0, 1] (may be traced).
    Returns:
      [T] λ_i in [0, 1], for ``blended_q(cost_t, q_t, γ, λ)``; 1 where both variances are 0.
    """
    chex.assert_rank([log_var_q, log_var_m], [1, 1])
    chex.assert_equal(log_var_q.shape[0], log_var_m.shape[0] + 1)
    dtype = jnp.result_type(log_var_q, log_var_m, float)
    log_var_q, log_var_m = log_var_q.astype(dtype), log_var_m.astype(dtype)
    two_log_g = 2.0 * jnp.log(jnp.asarray(discount, dtype))  # -inf at γ = 0: then m_i = σ_M²_i

    def back(log_v_next, x):
        lq, lm = x
        log_model = jnp.logaddexp(lm, two_log_g + log_v_next)
        lam = jax.nn.sigmoid(lq - log_model)
        lam = jnp.where(jnp.isnan(lam), 1.0, lam)  # both 0 (or both unknown): use the model
        log_v = log_model - jax.nn.softplus(log_model - lq)
        log_v = jnp.where(jnp.isnan(log_v), jnp.minimum(lq, log_model), log_v)
        return log_v, lam

    _, lam = jax.lax.scan(back, log_var_q[-1], (log_var_q[:-1], log_var_m), reverse=True)
    return lam


def one_step(estimate: QEstimate) -> jax.Array:
    """The one-step weight at (s, a): λ of a horizon of one, σ_Q² / (σ_Q² + σ_M²) (1 where both
    are 0 or both unknown). What the training and validation curves report as the rule's λ at
    the states a run visits (its per-horizon-step λ_i also carry the blend's own error)."""
    lam = jax.nn.sigmoid(estimate.log_var_q - estimate.log_var_m)
    return jnp.where(jnp.isnan(lam), 1.0, lam)


def is_adaptive(q_fn, model, state, action_dim: int, dtype=jnp.float32) -> bool:
    """Whether ``q_fn(model, state, action)`` returns a ``QEstimate`` (the adaptive rule) rather
    than a scalar Q; decided from its output type alone (``jax.eval_shape``: nothing runs).
    ``q_fn`` None (plain MPPI) is not adaptive."""
    if q_fn is None:
        return False
    out = jax.eval_shape(q_fn, model, state, jnp.zeros((action_dim,), dtype))
    return isinstance(out, QEstimate)
