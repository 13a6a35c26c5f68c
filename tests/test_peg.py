"""SawyerPegInsertion: MJX against C MuJoCo (through a contact), the sensor bias, success logic."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import mpqjax.envs as envs
from mpqjax import evaluate
from mpqjax.envs import peg as peg_mod


@pytest.fixture(scope="module")
def peg():
    env = envs.make("peg")
    return env, jax.jit(env.step), jax.jit(env.reset), jax.jit(env.make_models)


def test_reset_and_step_under_jit(peg):
    env, step, reset, models = peg
    true_model, biased = models(env.nominal_model(), -1.0)
    s = reset(jax.random.PRNGKey(0), true_model)
    assert s.qpos.shape == (7,) and s.hole.shape == (3,) and s.ee.shape == (3,)
    s2, cost = step(true_model, s, jnp.zeros(7))
    obs = env.observe(true_model, s2)
    assert obs.shape == (25,) and bool(jnp.all(jnp.isfinite(obs))) and bool(jnp.isfinite(cost))
    d = s.ee - s.target
    assert float(cost) == pytest.approx(float(jnp.sum(jnp.abs(d)) + 5 * jnp.linalg.norm(d)), rel=1e-5)
    # the paper's 25 dims: qpos, qvel, ee, target, ee - target, L1, L2
    np.testing.assert_allclose(obs[14:17], s2.ee)
    np.testing.assert_allclose(obs[17:20], s2.target)
    assert float(obs[24]) == pytest.approx(float(jnp.linalg.norm(s2.ee - s2.target)), rel=1e-5)
    # the nominal model and a jitted make_models' output are the same kind of argument: one
    # compile serves both (its two scalars were once uncommitted and compiled step twice)
    step(env.nominal_model(), s, jnp.zeros(7))
    assert step._cache_size() == 1


def test_mjx_matches_c_mujoco_through_contact(peg):
    """60 control steps pressing the peg onto the table (contact from step 14) and 30 of random
    torques: joint state and peg tip agree with mj_step within 2e-3 (float32 vs float64 through
    contacts), 1e-4 before the first contact."""
    env, step, reset, _ = peg
    model = env.nominal_model()
    m = env.mj_model
    d = mujoco.MjData(m)
    hole = np.array([0.65, 0.0, -0.9])
    d.qpos[:] = peg_mod.START_QPOS
    d.mocap_pos[0] = hole
    mujoco.mj_forward(m, d)
    tip = jnp.asarray(d.site("peg_tip").xpos, jnp.float32)  # C MuJoCo's, checked every step below
    s = peg_mod.PegState(jnp.asarray(peg_mod.START_QPOS), jnp.zeros(7), jnp.asarray(hole, jnp.float32),
                         jnp.asarray(hole, jnp.float32), tip, jax.random.PRNGKey(0))
    rng = np.random.default_rng(0)
    contacts, worst_free, worst = 0, 0.0, 0.0
    for t in range(90):
        a = np.array([0, 1, 0, 0, 0, 0, 0], np.float32) if t < 60 else rng.uniform(-1, 1, 7).astype(np.float32)
        d.ctrl[:] = a
        for _ in range(peg_mod.SUBSTEPS):
            mujoco.mj_step(m, d)
            contacts += d.ncon
        s, _ = step(model, s, jnp.asarray(a))
        err = float(np.max(np.abs(np.concatenate([s.qpos - d.qpos, s.qvel - d.qvel]))))
        worst = max(worst, err)
        if contacts == 0:
            worst_free = max(worst_free, err)
        mujoco.mj_forward(m, d)
        np.testing.assert_allclose(s.ee, d.site("peg_tip").xpos, atol=2e-3)
    assert contacts > 0
    assert worst_free < 1e-4 and worst < 2e-3


def test_sensor_noise_only_in_the_true_world(peg):
    env, step, reset, models = peg
    true_model, biased = models(env.nominal_model(), -1.0)
    _, exact = models(env.nominal_model(), 0.0)
    starts = jax.vmap(reset, (0, None))(jax.random.split(jax.random.PRNGKey(1), 4000), true_model)
    noise = np.asarray(starts.target - starts.hole)
    assert np.std(noise) == pytest.approx(peg_mod.SENSOR_SIGMA, rel=0.05)
    assert abs(np.mean(noise)) < 0.01
    s = jax.tree.map(lambda x: x[0], starts)
    a = jnp.zeros(7)
    s_true, _ = step(true_model, s, a)
    s_bias, _ = step(biased, s, a)
    s_exact, _ = step(exact, s, a)
    # the world keeps the hole and draws a fresh noisy reading
    np.testing.assert_array_equal(s_true.hole, s.hole)
    assert float(jnp.linalg.norm(s_true.target - s.target)) > 1e-3
    # the noiseless-sensor model puts the hole at the reading, and reads it exactly there
    np.testing.assert_allclose(s_bias.hole, s.target)
    np.testing.assert_allclose(s_bias.target, s.target)
    # b = 0: the exact hole, read exactly
    np.testing.assert_allclose(s_exact.target, s.hole)
    # physics of the arm is the same in every model (only perception is biased)
    np.testing.assert_allclose(s_bias.qpos, s_true.qpos, atol=1e-6)
    for leaf_t, leaf_b in zip(jax.tree.leaves(true_model.mjx), jax.tree.leaves(biased.mjx)):
        np.testing.assert_array_equal(np.asarray(leaf_t), np.asarray(leaf_b))


def test_peg_mass_variant_changes_only_the_peg():
    env = envs.make("peg-mass")
    nominal = env.nominal_model()
    true_model, biased = env.make_models(nominal, 1.0)
    assert float(true_model.sensor_sigma) == 0.0 and float(biased.sensor_sigma) == 0.0
    m = env.mj_model
    p = m.body("peg").id
    changed = set()
    for (path, n), b in zip(jax.tree_util.tree_flatten_with_path(nominal.mjx)[0],
                            jax.tree.leaves(biased.mjx)):
        if not np.array_equal(np.asarray(n), np.asarray(b)):
            changed.add(jax.tree_util.keystr(path).strip("."))
    assert changed == {"body_mass", "body_inertia", "body_subtreemass"}
    mass = np.asarray(biased.mjx.body_mass)
    np.testing.assert_allclose(mass[p], 2 * m.body_mass[p], rtol=1e-6)
    np.testing.assert_allclose(np.delete(mass, p), np.delete(m.body_mass, p), rtol=1e-6)
    # subtree masses stay sums of the (biased) masses below
    sub = np.zeros(m.nbody)
    for b in range(m.nbody - 1, -1, -1):
        sub[b] += mass[b]
        if b:
            sub[m.body_parentid[b]] += sub[b]
    np.testing.assert_allclose(np.asarray(biased.mjx.body_subtreemass), sub, rtol=1e-5)


def test_success_needs_five_consecutive_steps_in_the_hole(peg):
    env = peg[0]
    model = env.nominal_model()
    hole = jnp.array([0.65, 0.1, -0.9])
    base = peg_mod.PegState(jnp.zeros(7), jnp.zeros(7), hole, hole, hole, jax.random.PRNGKey(0))
    inside = base._replace(ee=hole + jnp.array([0.01, 0.0, 0.03]))
    above = base._replace(ee=hole + jnp.array([0.0, 0.0, 0.07]))
    assert bool(env.in_success(model, inside)) and not bool(env.in_success(model, above))
    # the criterion uses the true hole, not the (noisy) reading
    assert bool(env.in_success(model, inside._replace(target=hole + 0.3)))
    flags = jnp.array([[1, 1, 1, 1, 0, 1, 1, 1, 1, 0],    # runs of 4: no
                       [0, 1, 1, 1, 1, 1, 0, 0, 0, 0],    # a run of 5: yes
                       [1, 0, 1, 0, 1, 0, 1, 0, 1, 1]], bool)
    runs = evaluate.longest_run(flags)
    np.testing.assert_array_equal(runs, [4, 5, 2])
    np.testing.assert_array_equal(runs >= env.success_steps, [False, True, False])
