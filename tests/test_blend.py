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
