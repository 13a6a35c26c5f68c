"""The blended Q-estimate Q^lambda of MPQ(lambda) (paper sec. 3.2, eqs. 8-10).

Along one sampled trajectory with costs c_0..c_{T-1} and learned values q_i = Qhat(s_i, a_i) for
i = 0..T, the blended estimate is defined by the recursion (eq. 8)

    Q^lam_i = (1 - lam) q_i + lam (c_i + gamma Q^lam_{i+1}),     Q^lam_T = q_T,

which unrolls (eq. 9) into an exponentially weighted average of the k-step estimates
Q_k = sum_{i<k} gamma^i c_i + gamma^k q_k:

    Q^lam_0 = (1 - lam) sum_{k=0}^{T-1} lam^k Q_k + lam^T Q_T,

and telescopes into the cheap form we compute, with disadvantages A_i = c_i + gamma q_{i+1} - q_i:

    Q^lam_0 = q_0 + lam sum_{i=0}^{T-1} (gamma lam)^i A_i.

The leading ``lam`` is absent from eq. 10 as printed; eqs. 8 and 9 imply it (check T = 1:
(1-lam) q_0 + lam (c_0 + gamma q_1) = q_0 + lam A_0), and the authors' code has it.
Limits: lam = 0 gives q_0 (greedy in Qhat); lam = 1 gives MPC with a terminal value,
sum_{i<T} gamma^i c_i + gamma^T q_T.

**A lambda per step** (a state-adaptive blend): with lam_i at horizon step i, eq. 8 becomes
Q^lam_i = (1 - lam_i) q_i + lam_i (c_i + gamma Q^lam_{i+1}), and the same telescoping gives

    Q^lam_0 = q_0 + sum_{i=0}^{T-1} (prod_{j<=i} lam_j) gamma^i A_i,

which is the form above when every lam_i = lam (``blended_q`` takes either; a scalar keeps the
scalar form's arithmetic).
"""

from __future__ import annotations

import chex
import jax.numpy as jnp


def blended_q(cost_t: chex.Array, q_t: chex.Array, discount: chex.Numeric,
              lambda_: chex.Numeric) -> chex.Array:
    """Blended Q-estimate of one trajectory (eq. 10 with the leading lambda).

    Args:
      cost_t: [T] costs c_0..c_{T-1} along the trajectory.
      q_t: [T+1] learned values q_0..q_T at (s_i, a_i).
      discount: scalar gamma in [0, 1] (may be traced).
      lambda_: scalar lambda in [0, 1], or [T] lambda_0..lambda_{T-1}, one per horizon step
        (module docstring); traced, so a sweep is one compile.

    Returns:
      Scalar Q^lambda(s_0, a_0). Batch over trajectories with ``jax.vmap``.
    """
    chex.assert_rank(cost_t, 1)
    chex.assert_rank(q_t, 1)
    chex.assert_equal(q_t.shape[0], cost_t.shape[0] + 1)
    dtype = jnp.result_type(cost_t, q_t, float)
    cost_t = cost_t.astype(dtype)
    q_t = q_t.astype(dtype)
    discount = jnp.asarray(discount, dtype)
    lambda_ = jnp.asarray(lambda_, dtype)
    disadvantage = cost_t + discount * q_t[1:] - q_t[:-1]
    if lambda_.ndim == 1:  # one lambda per step: weights prod_{j<=i} lam_j gamma^i
        chex.assert_equal(lambda_.shape[0], cost_t.shape[0])
        weights = jnp.cumprod(jnp.concatenate([lambda_[:1], discount * lambda_[1:]]))
        return q_t[0] + jnp.dot(weights, disadvantage)
    chex.assert_rank(lambda_, 0)
    # (gamma lam)^i by cumulative product: stays exact at gamma lam = 0, where 0^0 must be 1.
    horizon = cost_t.shape[0]
    weights = jnp.cumprod(jnp.concatenate(
        [jnp.ones((1,), dtype), jnp.full((horizon - 1,), discount * lambda_, dtype)]))
    return q_t[0] + lambda_ * jnp.dot(weights, disadvantage)
