"""InHandManipulation (Adroit pen): MJX against C MuJoCo, DAPG's reward as oracle, the bias."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import mpqjax.envs as envs
from mpqjax.envs import pen as pen_mod


@pytest.fixture(scope="module")
def pen():
    env = envs.make("pen")
    return env, jax.jit(env.step), jax.jit(env.make_models)


@pytest.fixture(scope="module")
def observe(pen):
    return jax.jit(pen[0].observe)  # eagerly, its MJX kinematics is hundreds of dispatches


def _c_reward_and_obs(env, d, goal_euler):
    """DAPG pen-v0's reward and observation, computed the way gymnasium-robotics does, from a C
    MuJoCo model whose target body is rotated with its own euler2quat."""
    from gymnasium_robotics.utils.rotations import euler2quat
    m = env.mj_model
    m.body_quat[m.body("target").id] = euler2quat(np.array([*goal_euler, 0.0]))
    mujoco.mj_forward(m, d)
    obj_pos = d.xpos[m.body("Object").id]
    desired = d.site_xpos[m.site("eps_ball").id]
    orien = (d.site_xpos[m.site("object_top").id] - d.site_xpos[m.site("object_bottom").id]) / 0.13
    goal = (d.site_xpos[m.site("target_top").id] - d.site_xpos[m.site("target_bottom").id]) / 0.13
    dist = np.linalg.norm(obj_pos - desired)
    sim = orien @ goal
    r = -dist + sim + 10 * (dist < 0.075 and sim > 0.9) + 50 * (dist < 0.075 and sim > 0.95)
    r -= 5 * (obj_pos[2] < 0.075)
    obs = np.concatenate([d.qpos[:-6], obj_pos, d.qvel[-6:], orien, goal, obj_pos - desired,
                          orien - goal])
    return r, obs, goal


@pytest.mark.slow  # a contact task against C MuJoCo: seconds of model building and compiling
def test_mjx_matches_c_mujoco_and_dapg_reward(pen, observe):
    """20 control steps (100 physics steps) of random hand motion from the start, fingers
    touching the pen from step 5: reward and observation equal DAPG's computed on C MuJoCo, and
    each control step agrees with mj_step's on the same patched model: to float32 round-off
    before the first contact, and within 5e-3 in qpos and 5% of the largest joint speed in qvel
    through contacts (the two solvers' contact solutions differ slightly: qacc differences of
    0.04-0.1 at identical contact sets were measured, with the same 20 solver iterations).

    C MuJoCo is re-synced to MJX (state and a zero solver warm start, as MJX starts each control
    step) before every step: with 2 solver iterations the contact solve is not converged, so the
    two solvers' warm starts, not the physics, would otherwise decide the difference."""
    env, step, _ = pen
    model = env.nominal_model()
    m = env.mj_model
    d = mujoco.MjData(m)
    euler = (0.4, -0.7)
    s = env.reset(jax.random.PRNGKey(0), model)
    s = s._replace(goal=pen_mod.quat_z_axis(pen_mod.euler_to_quat(jnp.array([*euler, 0.0]))))
    d.qpos[:] = np.asarray(s.qpos)
    rng = np.random.default_rng(0)
    worst_q = worst_v = 0.0
    touched = False
    for t in range(20):
        r_c, obs_c, goal_c = _c_reward_and_obs(env, d, euler)
        np.testing.assert_allclose(s.goal, goal_c, atol=1e-5)
        np.testing.assert_allclose(observe(model, s), obs_c, atol=1e-4)
        a = rng.uniform(-1, 1, 24).astype(np.float32)
        d.ctrl[:] = np.asarray(env._act_mean + a * env._act_half)
        d.qacc_warmstart[:] = 0.0
        contacts = 0
        for _ in range(pen_mod.SUBSTEPS):
            mujoco.mj_step(m, d)
            contacts += d.ncon
        s, cost = step(model, s, jnp.asarray(a))
        assert float(-cost) == pytest.approx(r_c, abs=2e-3)
        err_q = float(np.max(np.abs(s.qpos - d.qpos)))
        err_v = float(np.max(np.abs(s.qvel - d.qvel)) / max(1.0, np.max(np.abs(d.qvel))))
        touched = touched or contacts > 0
        if not touched:
            assert err_q < 1e-5 and err_v < 1e-4
        worst_q, worst_v = max(worst_q, err_q), max(worst_v, err_v)
        # re-sync, so that each control step is compared from the same state
        d.qpos[:], d.qvel[:] = np.asarray(s.qpos), np.asarray(s.qvel)
    print(f"worst qpos {worst_q:.2e}, worst relative qvel {worst_v:.2e}")
    assert touched and worst_q < 5e-3 and worst_v < 0.05


def test_patched_model_is_mjx_friendly():
    m = envs.make("pen").mj_model
    assert m.nmesh == 0 and m.nsensor == 0
    assert m.geom_type[m.geom("pen").id] == mujoco.mjtGeom.mjGEOM_CAPSULE
    assert np.all(m.geom_contype == 0) and np.all(m.geom_conaffinity == 0)  # explicit pairs only
    pen_geom = m.geom("pen").id
    assert np.all((m.pair_geom1 == pen_geom) | (m.pair_geom2 == pen_geom))
    # the pen body keeps the shipped mass and inertia
    shipped = mujoco.MjModel.from_xml_path(pen_mod.asset_path())
    b, sb = m.body("Object").id, shipped.body("Object").id
    np.testing.assert_allclose(m.body_mass[b], shipped.body_mass[sb])
    np.testing.assert_allclose(m.body_inertia[b], shipped.body_inertia[sb])
    # only provably inactive tendon limits were dropped; the finger couplings stay
    kept = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_TENDON, t) for t in range(m.ntendon)
            if m.tendon_limited[t]}
    assert {"T_FFJ1c", "T_MFJ1c", "T_RFJ1c", "T_LFJ1c"} <= kept


def test_bias_scales_pen_mass_inertia_friction(pen):
    env, _, models = pen
    nominal = env.nominal_model()
    true_model, biased = models(nominal, 1.0)
    m = env.mj_model
    p, g = m.body("Object").id, m.geom("pen").id
    changed = set()
    for (path, n), t, b in zip(jax.tree_util.tree_flatten_with_path(nominal)[0],
                               jax.tree.leaves(true_model), jax.tree.leaves(biased)):
        np.testing.assert_array_equal(np.asarray(t), np.asarray(n))
        if not np.array_equal(np.asarray(n), np.asarray(b)):
            changed.add(jax.tree_util.keystr(path).strip("."))
    assert changed == {"body_mass", "body_inertia", "body_subtreemass", "pair_friction",
                       "geom_friction"}
    np.testing.assert_allclose(biased.body_mass[p], 2 * m.body_mass[p], rtol=1e-6)
    np.testing.assert_allclose(np.delete(np.asarray(biased.body_mass), p),
                               np.delete(m.body_mass, p), rtol=1e-6)
    np.testing.assert_allclose(biased.body_inertia[p], 2 * m.body_inertia[p], rtol=1e-6)
    np.testing.assert_allclose(biased.pair_friction, 2 * m.pair_friction, rtol=1e-6)
    np.testing.assert_allclose(biased.geom_friction[g], 2 * m.geom_friction[g], rtol=1e-6)
    assert float(biased.body_subtreemass[0]) == pytest.approx(m.body_subtreemass[0] + m.body_mass[p], rel=1e-5)


def test_success_is_dapgs_goal_achieved_in_more_than_20_steps(pen):
    env = pen[0]
    model = env.nominal_model()
    s = env.reset(jax.random.PRNGKey(3), model)
    axis = env.pen_pose(s)[1]
    assert bool(env.in_success(model, s._replace(goal=axis)))
    side = jnp.cross(axis, jnp.array([0.0, 1.0, 0.0]))
    side = side / jnp.linalg.norm(side)
    for angle, inside in ((0.30, True), (0.33, False)):  # cos 0.30 = 0.955, cos 0.33 = 0.946
        goal = jnp.cos(angle) * axis + jnp.sin(angle) * side
        assert bool(env.in_success(model, s._replace(goal=goal))) == inside
    # and the pen near its desired position: 10 cm off in x, aligned, is no success
    away = s._replace(goal=axis, qpos=s.qpos.at[24].add(0.1))
    assert not bool(env.in_success(model, away))
    assert env.success_rule == "count" and env.success_steps == 21
