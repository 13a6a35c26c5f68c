"""SawyerPegInsertion: the authors' semantics (reward against the true hole, the planner's walls
where the world has them, the success count), their physics against C MuJoCo and MJX, the
earlier task's options, and the peg-mass variant."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import mpqjax.envs as envs
from mpqjax import evaluate
from mpqjax.envs import peg as peg_mod

WALL_GEOMS = ("wall_px", "wall_nx", "wall_py", "wall_ny", "table")


@pytest.fixture(scope="module")
def peg():
    env = envs.make("peg", physics="c")
    return env, jax.jit(env.step), jax.jit(env.reset), jax.jit(env.make_models)


def _state(env, hole, target, ee=None, qpos=None):
    q = jnp.zeros(7) if qpos is None else jnp.asarray(qpos, jnp.float32)
    hole = jnp.asarray(hole, jnp.float32)
    return peg_mod.PegState(q, jnp.zeros(7), hole, jnp.asarray(target, jnp.float32),
                            hole if ee is None else jnp.asarray(ee, jnp.float32),
                            jax.random.PRNGKey(0))


def _reach(env, hole, steps=75):
    """A Jacobian-transpose reach into the hole from the start pose, in C MuJoCo: controls whose
    trajectory hits the walls with the palm and the peg (checked by the tests that use it)."""
    m = env.mj_model
    d = mujoco.MjData(m)
    d.mocap_pos[:] = np.asarray(env.mocap(jnp.asarray(hole, jnp.float32)))
    mujoco.mj_forward(m, d)
    tip, jac, acts = m.site("peg_tip").id, np.zeros((3, m.nv)), []
    for t in range(steps):
        mujoco.mj_jacSite(m, d, jac, None, tip)
        goal = np.asarray(hole) + (np.array([0, 0, 0.15]) if t < 40 else 0.0)
        a = np.clip(3 * jac.T @ (goal - d.site_xpos[tip]) - 0.3 * d.qvel, -1, 1)
        d.ctrl[:] = a
        for _ in range(env.substeps):
            mujoco.mj_step(m, d)
        acts.append(a.astype(np.float32))
    return np.stack(acts)


def test_reset_observation_and_cost_against_the_true_hole(peg):
    env, step, reset, models = peg
    true_model, _ = models(env.nominal_model(), -1.0)
    s = reset(jax.random.PRNGKey(0), true_model)
    # the authors' start: the arm at rest at its fixed pose, only the hole's y drawn
    np.testing.assert_array_equal(s.qpos, np.zeros(7))
    assert float(s.hole[0]) == 0.0 and float(s.hole[2]) == -0.5 and 0.3 <= float(s.hole[1]) <= 0.5
    s2, cost = step(true_model, s, jnp.zeros(7))
    d = s.ee - s.hole  # the true hole, not the reading
    assert float(cost) == pytest.approx(float(jnp.sum(jnp.abs(d)) + 5 * jnp.linalg.norm(d)),
                                        rel=1e-5)
    obs = env.observe(true_model, s2)
    # the paper's 25 dims, the target entry (and what derives from it) the noisy reading
    assert obs.shape == (25,) and bool(jnp.all(jnp.isfinite(obs)))
    np.testing.assert_allclose(obs[14:17], s2.ee)
    np.testing.assert_allclose(obs[17:20], s2.target)
    np.testing.assert_allclose(obs[20:23], s2.ee - s2.target, atol=1e-6)
    assert float(obs[24]) == pytest.approx(float(jnp.linalg.norm(s2.ee - s2.target)), rel=1e-5)
    # a fresh reading every step
    assert float(jnp.linalg.norm(s2.target - s.target)) > 1e-3
    step(env.nominal_model(), s, jnp.zeros(7))
    assert step._cache_size() == 1


def test_an_inserted_peg_with_a_reading_10cm_off_earns_the_bonus(peg):
    env, _, _, models = peg
    true_model, biased = models(env.nominal_model(), -1.0)
    hole = np.array([0.0, 0.4, -0.5])
    s = _state(env, hole, hole + [0.1, 0.0, 0.0], ee=hole + [0.0, 0.005, 0.0])
    # true world: against the true hole, 5 mm off: 0.005 + 0.025 - 5
    assert float(env.cost(true_model, s)) == pytest.approx(-4.97, abs=1e-5)
    # the planner believes the reading: 10 cm off, no bonus
    assert float(env.cost(biased, s)) > 0.5
    # the earlier scoring (against the reading) gives the world's reward no bonus either
    old = envs.make("peg:scoring=reading", physics="c")
    assert float(old.cost(old.nominal_model(), s)) > 0.5
    # b = 0: the planner's goal is the true hole
    _, exact = models(env.nominal_model(), 0.0)
    assert float(env.cost(exact, s)) == pytest.approx(-4.97, abs=1e-5)
    # b = -0.5: halfway
    _, half = models(env.nominal_model(), -0.5)
    np.testing.assert_allclose(env.goal(half, s), hole + [0.05, 0.0, 0.0], atol=1e-6)


def test_the_planner_collides_with_the_walls_where_the_world_does(peg):
    """The same controls (a reach that hits the walls with the palm and the peg) from the same
    state: the planner's model (b = -1, its reading 10 cm off in x and y) moves the arm exactly
    as the true world does, and both equal C MuJoCo's mj_step; with the earlier walls option
    the planner's walls sit at the reading and the arm moves differently."""
    env, _, _, models = peg
    hole = np.array([0.0, 0.4, -0.5], np.float32)
    acts = _reach(env, hole)
    true_model, biased = models(env.nominal_model(), -1.0)
    s0 = _state(env, hole, hole + np.array([0.1, 0.1, 0.0], np.float32), ee=[1.001, -0.188, -0.15])
    rollout = jax.jit(env.rollout)
    world, _ = rollout(true_model, s0, jnp.asarray(acts))
    planned, _ = rollout(biased, s0, jnp.asarray(acts))
    np.testing.assert_array_equal(planned.qpos, world.qpos)
    # the reference: mj_step with the walls at the true hole, contacts counted
    m = env.mj_model
    d = mujoco.MjData(m)
    d.mocap_pos[:] = np.asarray(env.mocap(jnp.asarray(hole)))
    walls = {m.geom(n).id for n in WALL_GEOMS}
    touched, ref = set(), []
    for a in acts:
        d.ctrl[:] = a
        for _ in range(env.substeps):
            mujoco.mj_step(m, d)
            touched |= {m.geom(c.geom1 if c.geom2 in walls else c.geom2).name or "arm"
                        for c in d.contact[:d.ncon] if {c.geom1, c.geom2} & walls}
        ref.append(d.qpos.copy())
    assert {"peg", "palm"} <= touched
    np.testing.assert_allclose(world.qpos[1:], np.array(ref, np.float32), atol=2e-6)
    old = envs.make("peg:walls=reading", physics="c")
    _, old_biased = old.make_models(old.nominal_model(), -1.0)
    moved, _ = jax.jit(old.rollout)(old_biased, s0, jnp.asarray(acts))
    assert float(jnp.max(jnp.abs(moved.qpos - world.qpos))) > 1e-2


def test_the_planner_holds_its_reading_and_draws_no_noise(peg):
    env, _, reset, models = peg
    true_model, biased = models(env.nominal_model(), -1.0)
    starts = jax.vmap(reset, (0, None))(jax.random.split(jax.random.PRNGKey(1), 4000), true_model)
    noise = np.asarray(starts.target - starts.hole)
    assert np.std(noise) == pytest.approx(peg_mod.SENSOR_SIGMA, rel=0.05)
    assert abs(np.mean(noise)) < 0.01
    s = jax.tree.map(lambda x: x[0], starts)
    states, costs = jax.jit(env.rollout)(biased, s, jnp.zeros((5, 7)))
    np.testing.assert_array_equal(states.target, np.broadcast_to(s.target, (6, 3)))
    np.testing.assert_array_equal(states.hole, np.broadcast_to(s.hole, (6, 3)))
    world, _ = jax.jit(env.rollout)(true_model, s, jnp.zeros((5, 7)))
    assert float(jnp.min(jnp.linalg.norm(world.target[1:] - s.target, axis=-1))) > 1e-3
    # the physics is the true world's in every model: only the cost target is biased
    for leaf_t, leaf_b in zip(jax.tree.leaves(true_model.mjx), jax.tree.leaves(biased.mjx)):
        np.testing.assert_array_equal(np.asarray(leaf_t), np.asarray(leaf_b))


def test_success_counts_steps_anywhere_in_the_episode(peg):
    """The authors' rule: the peg bottom within 6 cm of the true hole bottom in more than 5
    steps (not necessarily in a row); the earlier task's rule: 5 in a row."""
    env = peg[0]
    model = env.nominal_model()
    hole = np.array([0.0, 0.35, -0.5])
    inside = _state(env, hole, hole + 0.3, ee=hole + [0.01, 0.0, 0.03])
    above = _state(env, hole, hole, ee=hole + [0.0, 0.0, 0.07])
    # judged against the true hole, whatever the reading says
    assert bool(env.in_success(model, inside)) and not bool(env.in_success(model, above))
    flags = jnp.array([[1, 1, 1, 0, 1, 1, 1, 0, 0, 0],    # 6 steps, none 5 in a row
                       [0, 1, 1, 1, 1, 1, 0, 0, 0, 0],    # 5 in a row: 5 steps
                       [1, 0, 1, 0, 1, 0, 1, 0, 1, 0]], bool)
    assert env.success_rule == "count" and env.success_steps == 6
    np.testing.assert_array_equal(evaluate.succeeded(env, flags), [True, False, False])
    v0 = envs.make("peg-v0", physics="c")
    assert v0.success_rule == "consecutive" and v0.success_steps == 5
    np.testing.assert_array_equal(evaluate.succeeded(v0, flags), [False, True, False])


@pytest.mark.slow  # a contact task against C MuJoCo: seconds of model building and compiling
def test_mjx_matches_c_mujoco_in_free_space():
    """The MJX build (the peg a capsule, its inertia the cylinder's) against C MuJoCo on what
    both share: the arm moving under the motors, joint limits and RK4, before any contact."""
    env = envs.make("peg")
    m = env.mj_model
    assert env.mj_model.geom("peg").type == mujoco.mjtGeom.mjGEOM_CYLINDER
    hole = np.array([0.0, 0.4, -0.5], np.float32)
    acts = _reach(env, hole, steps=30)
    model = env.nominal_model()
    np.testing.assert_allclose(np.asarray(model.mjx.body_mass), m.body_mass, rtol=1e-6)
    s = _state(env, hole, hole, ee=[1.001, -0.188, -0.15])
    traj = jax.jit(lambda s, a: jax.lax.scan(
        lambda c, x: (env.step(model, c, x)[0],) * 2, s, a)[1])(s, jnp.asarray(acts))
    d = mujoco.MjData(m)
    d.mocap_pos[:] = np.asarray(env.mocap(jnp.asarray(hole)))
    worst = 0.0
    for t, a in enumerate(acts):
        d.ctrl[:] = a
        for _ in range(env.substeps):
            mujoco.mj_step(m, d)
            assert d.ncon == 0
        worst = max(worst, float(np.max(np.abs(traj.qpos[t] - d.qpos))))
        np.testing.assert_allclose(traj.ee[t], d.site("peg_tip").xpos, atol=1e-4)
    assert worst < 1e-4


def test_the_earlier_task_is_a_named_option_set():
    env = envs.make("peg-v0", physics="c")
    assert env.options == {"scoring": "reading", "walls": "reading", "model": "v0",
                           "success": "consecutive"}
    assert envs.canonical("peg:walls=reading,scoring=true-hole") == "peg:walls=reading"
    assert envs.make("peg:walls=reading,scoring=true-hole", physics="c") is envs.make(
        "peg:walls=reading", physics="c")
    assert not envs.known("peg:walls=nowhere")
    assert "walls=true-hole|reading" in envs.unknown_message("peg:walls=nowhere")
    assert not envs.known("cartpole:walls=reading")
    # the earlier task: the planner moves the whole hole to its reading and scores against it
    true_model, biased = env.make_models(env.nominal_model(), -1.0)
    hole = np.array([0.65, 0.1, -0.9], np.float32)
    s = _state(env, hole, hole + 0.1)
    np.testing.assert_allclose(env.walls(biased, s), hole + 0.1, atol=1e-6)
    np.testing.assert_allclose(env.goal(true_model, s), hole + 0.1, atol=1e-6)
    np.testing.assert_allclose(env.walls(true_model, s), hole)


def test_peg_mass_variant_changes_only_the_peg():
    env = envs.make("peg-mass", physics="c")
    nominal = env.nominal_model()
    true_model, biased = env.make_models(nominal, 1.0)
    assert float(true_model.sensor_sigma) == 0.0 and float(biased.sensor_sigma) == 0.0
    m = env.mj_model
    p = m.body("peg").id
    assert m.body_mass[p] == pytest.approx(2000 * np.pi * 0.028 ** 2 * 0.3, rel=1e-6)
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


def test_the_arms_kinematics_is_traced_with_the_tree_level_barriers(peg):
    # 10 bodies deep: without mjx_patch's barriers XLA:CPU recomputes each level ~4x per depth
    env, _, reset, models = peg
    true_model, _ = models(env.nominal_model(), -1.0)
    s = reset(jax.random.PRNGKey(0), true_model)
    jaxpr = str(jax.make_jaxpr(lambda m, s, a: env.step(m, s, a))(true_model, s, jnp.zeros(7)))
    assert jaxpr.count("optimization_barrier") >= 8
