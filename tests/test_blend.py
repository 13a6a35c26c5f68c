"""blended_q against NumPy brute force of eq. 9 and the recursion of eq. 8, and its limits."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mpqjax.blend import blended_q

blended = jax.jit(blended_q)


def eq9_brute_force(c, q, gamma, lam):
    """(1 - lam) sum_{k<T} lam^k Q_k + lam^T Q_T with Q_k = sum_{i<k} gamma^i c_i + gamma^k q_k."""
    T = len(c)
    Qk = [sum(gamma ** i * c[i] for i in range(k)) + gamma ** k * q[k] for k in range(T + 1)]
    return (1 - lam) * sum(lam ** k * Qk[k] for k in range(T)) + lam ** T * Qk[T]


def eq8_recursion(c, q, gamma, lam):
    out = q[-1]
    for i in reversed(range(len(c))):
        out = (1 - lam) * q[i] + lam * (c[i] + gamma * out)
    return out


@pytest.mark.parametrize("T", [1, 2, 5, 32])
@pytest.mark.parametrize("lam", [0.0, 0.3, 0.75, 0.95, 1.0])
def test_matches_eq9_and_eq8(T, lam):
    rng = np.random.default_rng(T * 100 + int(lam * 10))
    c = rng.uniform(0, 10, T)
    q = rng.normal(50, 20, T + 1)
    gamma = 0.99
    want = eq9_brute_force(c, q, gamma, lam)
    np.testing.assert_allclose(eq8_recursion(c, q, gamma, lam), want, rtol=1e-10)
    got = blended(jnp.asarray(c, jnp.float32), jnp.asarray(q, jnp.float32), gamma, lam)
    np.testing.assert_allclose(float(got), want, rtol=2e-5, atol=1e-3)


def test_literal_case():
    # T = 2, gamma = 0.5, lam = 0.5: Q_0 = 4, Q_1 = 1 + 0.5*2 = 2, Q_2 = 1 + 0.5*3 + 0.25*8 = 4.5
    # (1-lam)(Q_0 + lam Q_1) + lam^2 Q_2 = 0.5 (4 + 1) + 0.25 * 4.5 = 3.625
    got = blended(jnp.array([1.0, 3.0]), jnp.array([4.0, 2.0, 8.0]), 0.5, 0.5)
    assert float(got) == pytest.approx(3.625)


def test_limits():
    rng = np.random.default_rng(0)
    c = rng.uniform(0, 5, 16).astype(np.float32)
    q = rng.normal(0, 10, 17).astype(np.float32)
    g = 0.9
    # lam = 0: model-free, greedy in Qhat
    assert float(blended(c, q, g, 0.0)) == pytest.approx(q[0], rel=1e-6)
    # lam = 1: MPC with terminal value
    mpc = sum(g ** i * c[i] for i in range(16)) + g ** 16 * q[16]
    assert float(blended(c, q, g, 1.0)) == pytest.approx(mpc, rel=1e-5)
    # gamma = 0: only one step of model: q_0 + lam (c_0 - q_0)
    lam = 0.4
    assert float(blended(c, q, 0.0, lam)) == pytest.approx(q[0] + lam * (c[0] - q[0]), rel=1e-5)


def test_vmaps_over_lambda_and_trajectories():
    rng = np.random.default_rng(1)
    c = jnp.asarray(rng.uniform(0, 1, (7, 8)), jnp.float32)
    q = jnp.asarray(rng.uniform(0, 1, (7, 9)), jnp.float32)
    lams = jnp.linspace(0, 1, 5)
    out = jax.jit(jax.vmap(jax.vmap(blended_q, (0, 0, None, None)), (None, None, None, 0)))(
        c, q, 0.99, lams)
    assert out.shape == (5, 7)
    for li, lam in enumerate(np.asarray(lams)):
        for k in range(7):
            want = eq9_brute_force(np.asarray(c[k], np.float64), np.asarray(q[k], np.float64),
                                   0.99, float(lam))
            assert float(out[li, k]) == pytest.approx(want, rel=1e-4, abs=1e-4)


def test_shape_errors():
    with pytest.raises(AssertionError):
        blended_q(jnp.zeros(4), jnp.zeros(4), 0.99, 0.5)


def eq8_recursion_per_step(c, q, gamma, lams):
    """Eq. 8 with a lambda per horizon step: Q_i = (1 - lam_i) q_i + lam_i (c_i + gamma Q_{i+1})."""
    out = q[-1]
    for i in reversed(range(len(c))):
        out = (1 - lams[i]) * q[i] + lams[i] * (c[i] + gamma * out)
    return out


def eq9_brute_force_per_step(c, q, gamma, lams):
    """The per-step unrolling: Q_k weighted by (1 - lam_k) prod_{j<k} lam_j, Q_T by prod lam."""
    T = len(c)
    Qk = [sum(gamma ** i * c[i] for i in range(k)) + gamma ** k * q[k] for k in range(T + 1)]
    return (sum((1 - lams[k]) * np.prod(lams[:k]) * Qk[k] for k in range(T))
            + np.prod(lams) * Qk[T])


@pytest.mark.parametrize("T", [1, 3, 16])
def test_per_step_lambda_matches_its_recursion(T):
    rng = np.random.default_rng(7 + T)
    c, q = rng.uniform(0, 10, T), rng.normal(50, 20, T + 1)
    lams = rng.uniform(0.0, 1.0, T)
    want = eq8_recursion_per_step(c, q, 0.97, lams)
    np.testing.assert_allclose(eq9_brute_force_per_step(c, q, 0.97, lams), want, rtol=1e-10)
    got = blended(jnp.asarray(c, jnp.float32), jnp.asarray(q, jnp.float32), 0.97,
                  jnp.asarray(lams, jnp.float32))
    np.testing.assert_allclose(float(got), want, rtol=2e-5, atol=1e-3)


def test_constant_per_step_lambda_is_the_scalar_blend():
    rng = np.random.default_rng(3)
    c = jnp.asarray(rng.uniform(0, 10, 20), jnp.float32)
    q = jnp.asarray(rng.normal(50, 20, 21), jnp.float32)
    for lam in (0.0, 0.6, 1.0):
        one = float(blended(c, q, 0.99, lam))
        per_step = float(blended(c, q, 0.99, jnp.full((20,), lam, jnp.float32)))
        assert per_step == pytest.approx(one, rel=1e-6, abs=1e-4)
    # zero from step i on: the plan trusts the model up to i, then Q alone
    lams = jnp.array([1.0, 1.0, 0.0] + [0.5] * 17, jnp.float32)
    want = float(c[0] + 0.99 * c[1] + 0.99 ** 2 * q[2])
    assert float(blended(c, q, 0.99, lams)) == pytest.approx(want, rel=1e-5)


def test_per_step_lambda_must_match_the_horizon():
    with pytest.raises(AssertionError):
        blended_q(jnp.zeros(4), jnp.zeros(5), 0.9, jnp.zeros(3))
