"""Lambda schedules (paper appendix, "Learning Details").

Sublinear decay ``lam_t = lam_0 / (1 + kappa sqrt(t))`` with kappa chosen so that lam reaches
lam_F after T training steps: ``kappa = (lam_0 / lam_F - 1) / sqrt(T)``. ``lam_F = lam_0`` gives a
constant schedule. lam_0 and lam_F are traced (a sweep over them is one compile); T is static.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp


def decay_rate(lambda_0: chex.Numeric, lambda_final: chex.Numeric, total_steps: int) -> jax.Array:
    """kappa such that lam_T = lam_F. Zero when lam_F >= lam_0 (constant) or lam_0 = 0."""
    lambda_0 = jnp.asarray(lambda_0, jnp.float32)
    lambda_final = jnp.asarray(lambda_final, jnp.float32)
    safe_final = jnp.where(lambda_final > 0, lambda_final, 1.0)
    kappa = (lambda_0 / safe_final - 1.0) / jnp.sqrt(jnp.maximum(total_steps, 1))
    # lam_F = 0 with lam_0 > 0 cannot be reached by this schedule; configs reject it upstream.
    return jnp.where((lambda_final > 0) & (lambda_0 > lambda_final), kappa, 0.0)


def lambda_at(step: chex.Numeric, lambda_0: chex.Numeric, lambda_final: chex.Numeric,
              total_steps: int) -> jax.Array:
    """lam_t for training step t (0-based; scalar or array)."""
    kappa = decay_rate(lambda_0, lambda_final, total_steps)
    t = jnp.asarray(step, jnp.float32)
    return jnp.asarray(lambda_0, jnp.float32) / (1.0 + kappa * jnp.sqrt(t))
