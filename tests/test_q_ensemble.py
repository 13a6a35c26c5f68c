"""The Q ensemble (mpqjax.q_ensemble): E = 1 is the single Q-network exactly; E heads differ by
their initialisation; the bootstrap mask weights each head's loss; a sweep of E compiles once
per E."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mpqjax import q_ensemble, q_network

OBS, ACT, B = 5, 2, 16


@pytest.fixture(scope="module")
def data():
    k = jax.random.split(jax.random.PRNGKey(0), 3)
    return (jax.random.normal(k[0], (B, OBS)), jax.random.normal(k[1], (B, ACT)),
            jax.random.normal(k[2], (B,)) * 10)


def test_one_head_is_the_single_network_exactly(data):
    obs, act, target = data
    single = q_network.QNetwork(hidden=(32, 32))
    state = q_network.init(jax.random.PRNGKey(1), single, OBS, ACT, 1e-3)
    ens = q_ensemble.QEnsemble(hidden=(32, 32), ensemble=1)
    params = q_ensemble.from_single(state.params)
    e_state = q_network.QTrainState(params, q_network.make_optimizer(1e-3).init(params))
    np.testing.assert_array_equal(ens.apply(params, obs, act)[:, 0], single.apply(state.params, obs, act))
    ones = jnp.ones((1, B))
    step1 = jax.jit(lambda s: q_network.update(s, single, obs, act, target))
    stepE = jax.jit(lambda s: q_ensemble.update(s, ens, obs, act, target, ones))
    for _ in range(3):  # three Adam steps, the same to the bit
        state, l1 = step1(state)
        e_state, lE = stepE(e_state)
        assert float(l1) == float(lE)
    for a, b in zip(jax.tree.leaves(q_ensemble.from_single(state.params)),
                    jax.tree.leaves(e_state.params)):
        np.testing.assert_array_equal(a, b)


def test_heads_start_apart_and_mask_weights_the_loss(data):
    obs, act, target = data
    ens = q_ensemble.QEnsemble(hidden=(16,), ensemble=4)
    state = q_ensemble.init(jax.random.PRNGKey(2), ens, OBS, ACT, 1e-3)
    values = ens.apply(state.params, obs, act)
    assert values.shape == (B, 4)
    assert float(jnp.min(q_ensemble.spread(values))) > 0  # own initialisations
    np.testing.assert_allclose(q_ensemble.mean(values), values.mean(-1), rtol=1e-6)
    # the loss by hand: head e weighs sample k by m_ek
    mask = q_ensemble.bootstrap_mask(jax.random.PRNGKey(3), 4, B)
    assert mask.shape == (4, B) and float(mask.min()) >= 0 and float(mask.mean()) > 0.5
    err2 = (np.asarray(target)[:, None] - np.asarray(values)) ** 2
    m = np.asarray(mask).T
    want = np.mean((m * err2).sum(0) / np.maximum(m.sum(0), 1e-12))
    got = q_ensemble.loss(state.params, ens, obs, act, target, mask)
    np.testing.assert_allclose(float(got), want, rtol=1e-5)
    # a head with an all-zero mask does not move
    mask0 = mask.at[0].set(0.0)
    new, _ = q_ensemble.update(state, ens, obs, act, target, mask0)
    head0 = lambda p: jax.tree.map(lambda x: x[0], p)  # noqa: E731
    for a, b in zip(jax.tree.leaves(head0(new.params)), jax.tree.leaves(head0(state.params))):
        np.testing.assert_array_equal(a, b)
    moved = [not np.array_equal(a[1], b[1]) for a, b in
             zip(jax.tree.leaves(new.params), jax.tree.leaves(state.params))]
    assert all(moved)


def test_training_fits_and_the_spread_shrinks_where_the_data_is(data):
    obs, act, target = data
    ens = q_ensemble.QEnsemble(hidden=(32, 32), ensemble=5)
    state = q_ensemble.init(jax.random.PRNGKey(4), ens, OBS, ACT, 3e-3)
    step = jax.jit(lambda s, k: q_ensemble.update(
        s, ens, obs, act, target, q_ensemble.bootstrap_mask(k, 5, B)))
    keys = jax.random.split(jax.random.PRNGKey(5), 300)
    first = None
    for k in keys:
        state, l = step(state, k)
        first = float(l) if first is None else first
    assert float(l) < 0.05 * first  # every head fits the minibatch
    far = ens.apply(state.params, obs * 8.0, act * 8.0)  # far from the data: the heads disagree
    near = ens.apply(state.params, obs, act)
    assert float(q_ensemble.spread(far).mean()) > 3 * float(q_ensemble.spread(near).mean())
