"""MPPI: weight invariants, the noise filter against a NumPy loop, warm start, and a toy problem."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mpqjax import mppi
from toy_env import PointMass


def test_weights_sum_to_one_and_low_temperature_picks_best():
    scores = jnp.array([3.0, 1.0, 2.0, 1.5, 10.0])
    for beta in (100.0, 1.0, 0.1):
        w = mppi.weights(scores, beta)
        assert float(jnp.sum(w)) == pytest.approx(1.0, abs=1e-6)
        assert bool(jnp.all(w >= 0))
        assert int(jnp.argmax(w)) == 1
    w = mppi.weights(scores, 1e-4)
    np.testing.assert_allclose(w, [0, 1, 0, 0, 0], atol=1e-6)
    # huge temperature: uniform
    np.testing.assert_allclose(mppi.weights(scores, 1e6), np.full(5, 0.2), atol=1e-5)
    # shift invariance, and finite for large costs (the min is subtracted first)
    np.testing.assert_allclose(mppi.weights(scores + 1e4, 0.1), mppi.weights(scores, 0.1), atol=1e-6)


def test_soft_min_between_min_and_mean():
    scores = jnp.array([3.0, 1.0, 2.0, 1.5])
    for beta in (0.01, 0.5, 5.0):
        v = float(mppi.soft_min(scores, beta))
        assert 1.0 - 1e-5 <= v <= float(jnp.mean(scores)) + 1e-5
    assert float(mppi.soft_min(scores, 1e-4)) == pytest.approx(1.0, abs=1e-3)
    # brute force: -beta log mean exp(-S / beta)
    beta = 0.7
    want = -beta * np.log(np.mean(np.exp(-np.asarray(scores) / beta)))
    assert float(mppi.soft_min(scores, beta)) == pytest.approx(want, rel=1e-5)


def test_filter_matches_numpy_loop():
    rng = np.random.default_rng(0)
    eps = rng.normal(size=(4, 9, 2)).astype(np.float32)
    b = (0.25, 0.8, 0.1)
    want = eps.copy()
    for i in range(2, eps.shape[1]):  # the authors' in-place recursion
        want[:, i] = b[0] * want[:, i] + b[1] * want[:, i - 1] + b[2] * want[:, i - 2]
    got = mppi.filter_noise(jnp.asarray(eps), jnp.asarray(b))
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(mppi.filter_noise(jnp.asarray(eps), jnp.array([1.0, 0, 0])), eps)


def test_shift_appends_zero():
    mean = jnp.arange(6.0).reshape(3, 2)
    np.testing.assert_array_equal(mppi.shift(mppi.MPPIState(mean)).mean,
                                  [[2, 3], [4, 5], [0, 0]])


# A dynamics whose cost is (a - target)^2 summed: the best sequence is known exactly.
def _tracking_step(model, s, a):
    return s, jnp.sum((a - model) ** 2)


@pytest.fixture(scope="module")
def plan_tracking():
    cfg = mppi.MPPIConfig(horizon=4, num_particles=256, action_dim=2, iterations=3,
                          zero_particle=True)

    @jax.jit
    def run(key, target, temperature, variance):
        params = mppi.make_params(2, variance=variance, temperature=temperature, lambda_=1.0,
                                  discount=1.0)
        return mppi.plan(key, cfg, params, mppi.init(cfg), target, jnp.zeros(()), _tracking_step)

    return cfg, run


def test_zero_particle_and_low_temperature(plan_tracking):
    cfg, run = plan_tracking
    # target 0: the extra all-zero particle is optimal and, at low temperature, is picked exactly
    action, state, info = run(jax.random.PRNGKey(0), jnp.zeros(2), 1e-6, 0.3)
    np.testing.assert_allclose(action, 0.0, atol=1e-6)
    np.testing.assert_allclose(state.mean, 0.0, atol=1e-6)
    assert float(info.min_cost) == pytest.approx(0.0, abs=1e-9)
    assert float(info.ess) == pytest.approx(1.0, abs=1e-3)
    assert float(info.value) == pytest.approx(float(info.min_cost), abs=1e-3)


def test_clipped_and_converges_to_target(plan_tracking):
    cfg, run = plan_tracking
    action, _, info = run(jax.random.PRNGKey(1), jnp.array([0.5, -0.3]), 0.05, 0.3)
    np.testing.assert_allclose(action, [0.5, -0.3], atol=0.15)
    assert 1.0 <= float(info.ess) <= cfg.num_particles + 1
    # targets outside the actuator range: every particle is clipped, the answer is the bound
    action, _, _ = run(jax.random.PRNGKey(2), jnp.array([-3.0, 3.0]), 0.05, 4.0)
    assert bool(jnp.all(jnp.abs(action) <= 1.0))
    np.testing.assert_allclose(action, [-1.0, 1.0], atol=0.1)


def test_solves_point_mass():
    """Closed loop on the true model: MPPI brings the point mass to rest at the origin."""
    env = PointMass()
    cfg = mppi.MPPIConfig(horizon=15, num_particles=64, action_dim=1)
    params = mppi.make_params(1, variance=0.5, temperature=0.05, discount=0.99)
    model = env.nominal_model()

    @jax.jit
    def episode(key, s0):
        def body(carry, k):
            s, ps = carry
            a, ps, _ = mppi.plan(k, cfg, params, ps, model, s, env.step)
            s, c = env.step(model, s, a)
            return (s, ps), c
        (s, _), costs = jax.lax.scan(body, (s0, mppi.init(cfg)), jax.random.split(key, 60))
        return s, costs

    s0 = jnp.array([1.0, 0.0])
    s, costs = episode(jax.random.PRNGKey(0), s0)
    # doing nothing costs x^2 = 1 every step
    assert float(jnp.sum(costs)) < 0.35 * 60
    assert abs(float(s[0])) < 0.1 and abs(float(s[1])) < 0.2


def test_validation_traces_each_scan_body_once():
    """Under vmap, a scan whose carry starts shared and becomes batched has its whole body batched
    again (scan's batching fixpoint). Validation vmaps episodes of MPPI, which vmaps particle
    rollouts: each rollout's state and each episode's warm start go in already batched, so no
    scan of the episode, the MPPI iterations or the rollouts is batched twice."""
    from jax._src.interpreters import batching
    from jax._src.lax.control_flow import loops

    from mpqjax import evaluate
    env = PointMass()
    cfg = mppi.MPPIConfig(horizon=3, num_particles=4, action_dim=1)
    params = mppi.make_params(1, variance=0.5, temperature=0.05, discount=0.99)
    model = env.nominal_model()
    starts = jnp.stack([jnp.array([1.0, 0.0]), jnp.array([-0.5, 0.0])])
    promoted = []
    rule = batching.fancy_primitive_batchers[loops.scan_p]

    def counting(axis_data, args, dims, **p):
        outs, out_dims = rule(axis_data, args, dims, **p)
        carry = slice(p["num_consts"], p["num_consts"] + p["num_carry"])
        was = [d is batching.not_mapped for d in dims[carry]]
        now = [d is not batching.not_mapped for d in out_dims[:p["num_carry"]]]
        promoted.append(sum(w and n for w, n in zip(was, now)))
        return outs, out_dims

    batching.fancy_primitive_batchers[loops.scan_p] = counting
    try:
        jax.make_jaxpr(lambda k: evaluate.run_episodes(k, env, cfg, params, model, model, starts,
                                                       5).reward)(jax.random.PRNGKey(0))
    finally:
        batching.fancy_primitive_batchers[loops.scan_p] = rule
    # the episode scan and, inside it, the rollout scan (the single MPPI iteration's scan holds it)
    assert len(promoted) >= 2 and promoted == [0] * len(promoted)
