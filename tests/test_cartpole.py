"""CartpoleSwingup on MJX against C MuJoCo, the bias, starts, cost and observation."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mpqjax.envs import cartpole as cp


@pytest.fixture(scope="module")
def env_fns(cartpole):
    step = jax.jit(cartpole.step)
    models = jax.jit(cartpole.make_models)
    return step, models


def test_mjx_matches_c_mujoco(cartpole, env_fns):
    """200 steps (10 s) of random pushes from a random start: MJX and mj_step agree."""
    step, _ = env_fns
    model = cartpole.nominal_model()
    m = cartpole.mj_model
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    qpos = np.array([0.3, 2.5])
    d.qpos[:] = qpos
    state = cp.CartpoleState(jnp.asarray(qpos, jnp.float32), jnp.zeros(2))
    worst = 0.0
    for t in range(200):
        a = rng.uniform(-1, 1, 1).astype(np.float32)
        d.ctrl[:] = a
        want_cost = (d.qpos[0] ** 2 + cp.wrap_angle(d.qpos[1]) ** 2
                     + 0.01 * (d.qvel[0] ** 2 + d.qvel[1] ** 2 + a[0] ** 2))
        mujoco.mj_step(m, d)
        state, cost = step(model, state, jnp.asarray(a))
        worst = max(worst, float(np.max(np.abs(np.concatenate([state.qpos - d.qpos,
                                                                 state.qvel - d.qvel])))))
        assert float(cost) == pytest.approx(float(want_cost), rel=1e-3, abs=1e-3)
        # re-sync to C so float32 round-off cannot compound through the chaotic swing
        state = cp.CartpoleState(jnp.asarray(d.qpos, jnp.float32), jnp.asarray(d.qvel, jnp.float32))
    assert worst < 1e-4


def test_bias_changes_exactly_the_intended_fields(cartpole, env_fns):
    _, models = env_fns
    nominal = cartpole.nominal_model()
    true_model, biased = models(nominal, -0.5)
    flat_n = jax.tree_util.tree_flatten_with_path(nominal)[0]
    flat_t = jax.tree.leaves(true_model)
    flat_b = jax.tree.leaves(biased)
    changed = set()
    for (path, n), t, b in zip(flat_n, flat_t, flat_b):
        name = jax.tree_util.keystr(path).strip(".")
        np.testing.assert_array_equal(np.asarray(t), np.asarray(n))  # true model = nominal
        if not np.array_equal(np.asarray(b), np.asarray(n)):
            changed.add(name)
            np.testing.assert_allclose(np.asarray(b), 0.5 * np.asarray(n), rtol=1e-6)
    assert changed == set(cp.BIASED_FIELDS)
    m = cartpole.mj_model
    cart, pole = m.body("cart").id, m.body("pole").id
    assert float(biased.body_mass[cart]) == pytest.approx(0.5 * m.body_mass[cart])
    assert float(biased.body_mass[pole]) == pytest.approx(0.5 * m.body_mass[pole])
    # numpy (static) fields are shared objects: biasing never forces a recompile
    assert biased.nq == nominal.nq and biased.opt.timestep == nominal.opt.timestep


def test_biased_model_pushes_further(cartpole, env_fns):
    """The same push accelerates the lighter (biased) cart more: the planner over-estimates control."""
    step, models = env_fns
    true_model, biased = models(cartpole.nominal_model(), -0.5)
    s = cp.CartpoleState(jnp.zeros(2), jnp.zeros(2))
    a = jnp.ones(1)
    v_true = float(step(true_model, s, a)[0].qvel[0])
    v_biased = float(step(biased, s, a)[0].qvel[0])
    assert v_true > 0 and v_biased == pytest.approx(2 * v_true, rel=1e-3)


def test_reset_ranges_and_observation(cartpole):
    keys = jax.random.split(jax.random.PRNGKey(0), 256)
    starts = jax.vmap(lambda k: cartpole.reset(k, None))(keys)
    x, th = np.asarray(starts.qpos[:, 0]), np.asarray(starts.qpos[:, 1])
    assert np.all(np.abs(x) <= 0.5) and np.all(np.abs(th) <= np.pi)
    assert x.std() > 0.2 and th.std() > 1.5  # really random
    np.testing.assert_array_equal(starts.qvel, 0.0)
    s = cp.CartpoleState(jnp.array([0.1, 2 * np.pi + 0.2]), jnp.array([0.3, -0.4]))
    np.testing.assert_allclose(cartpole.observe(None, s), [0.1, 0.2, 0.3, -0.4], atol=1e-5)
    cost = cartpole.cost(s, jnp.array([0.5]))
    assert float(cost) == pytest.approx(0.01 + 0.04 + 0.01 * (0.09 + 0.16 + 0.25), rel=1e-4)


def test_registry_lists_names():
    import mpqjax.envs as envs
    assert "cartpole" in envs.names()
    with pytest.raises(KeyError, match="valid names: cartpole"):
        envs.make("nope")
