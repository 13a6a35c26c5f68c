"""The C MuJoCo backend (``physics="c"``): against mj_step on the same biased MjModel, against
the MJX backend, under vmap (one host call), inside the planner, and on bad input."""

import copy

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import mpqjax.envs as envs
from mpqjax import c_physics, mppi
from mpqjax.envs import peg as peg_mod

# the peg's earlier model: the C backend's mechanics through a contact it reaches in a few steps
# (test_peg checks the authors' model against mj_step and MJX)
TASKS = ("cartpole", "peg-mass:model=v0", "pen")
# the contact tasks' cases are slow (their models build and compile for seconds): the fast
# subset keeps the cartpole's
_SLOW = {n: () if n == "cartpole" else pytest.mark.slow for n in TASKS}
PARAMS = [pytest.param(n, marks=_SLOW[n]) for n in TASKS]


def _actions(name, env, steps, seed=0):
    """Actions that reach contacts where the task has them (peg: press onto the table)."""
    rng = np.random.default_rng(seed)
    a = rng.uniform(-1, 1, (steps, env.action_dim)).astype(np.float32)
    if name.startswith("peg"):
        a[:] = 0.0
        a[:, 1] = 1.0
    return a


def _start(name, env, model):
    if name.startswith("peg"):
        q = jnp.asarray(env.geometry.start_qpos, jnp.float32)
        hole = jnp.array([0.65, 0.0, -0.9], jnp.float32)
        return peg_mod.PegState(q, jnp.zeros(7), hole, hole, env._tip(model, q),
                                jax.random.PRNGKey(0))
    s = env.reset(jax.random.PRNGKey(3), model)
    if name == "cartpole":
        s = s._replace(qvel=jnp.array([0.5, -1.0]))
    return s


def _ctrl(name, env, a):
    if name == "pen":
        return np.asarray(env._act_mean + np.clip(a, -1, 1) * env._act_half)
    return np.clip(a, -1, 1)


def _host_model(env, mjx_model):
    """The nominal MjModel with the traced fields of ``mjx_model`` written in on the host."""
    m = copy.copy(env.mj_model)
    for f in env.c_fields:
        getattr(m, f)[...] = np.asarray(getattr(mjx_model, f))
    return m


def _task(name):
    env_c, env_x = envs.make(name, physics="c"), envs.make(name)
    true, biased = env_c.make_models(env_c.nominal_model(), env_c.defaults.bias)
    phys = (lambda m: m.mjx) if name.startswith("peg") else (lambda m: m)
    return dict(c=env_c, mjx=env_x, true=true, biased=biased, phys=phys,
                rollout=jax.jit(env_c.rollout), step_c=jax.jit(jax.vmap(
                    env_c.step, in_axes=(None, 0, 0))),
                scan_x=jax.jit(lambda m, s, a, e=env_x: jax.lax.scan(
                    lambda c, x: (e.step(m, c, x)[0],) * 2, s, a)[1]))


class _Tasks(dict):
    """Each task built on first use, once per module (the fast subset builds only cartpole)."""

    def __missing__(self, name):
        self[name] = _task(name)
        return self[name]


@pytest.fixture(scope="module")
def tasks():
    return _Tasks()


@pytest.mark.parametrize("name", PARAMS)
def test_c_rollout_equals_mj_step_on_the_biased_model(tasks, name):
    """One T-step host call = mj_step on a host-modified MjModel, to float32 rounding, through
    contacts (peg: the peg pressed onto the table; pen: fingers on the pen); and the bias really
    reaches C: the biased rollout differs from the true one by as much as mj_step's do."""
    t = tasks[name]
    env, steps = t["c"], 30 if name.startswith("peg") else 20
    acts = _actions(name, env, steps)
    ends = {}
    for which in ("true", "biased"):
        model = t[which]
        s0 = _start(name, env, model)
        states, _ = t["rollout"](model, s0, jnp.asarray(acts))
        m = _host_model(env, t["phys"](model))
        d = mujoco.MjData(m)
        d.qpos[:], d.qvel[:] = np.asarray(s0.qpos), np.asarray(s0.qvel)
        if name.startswith("peg"):
            d.mocap_pos[:] = np.asarray(env.mocap(s0.hole))
        contacts, ref_q, ref_v = 0, [], []
        for a in acts:
            d.ctrl[:] = _ctrl(name, env, a)
            for _ in range(env.substeps):
                mujoco.mj_step(m, d)
                contacts += d.ncon
            ref_q.append(d.qpos.copy())
            ref_v.append(d.qvel.copy())
        scale = max(1.0, np.abs(ref_v).max())
        np.testing.assert_allclose(states.qpos[1:], np.array(ref_q, np.float32), atol=2e-6)
        np.testing.assert_allclose(states.qvel[1:], np.array(ref_v, np.float32),
                                   atol=2e-6 * scale)
        if name != "cartpole":
            assert contacts > 0
        ends[which] = (np.asarray(states.qpos[-1]), ref_q[-1])
    moved_c = np.abs(ends["true"][0] - ends["biased"][0]).max()
    moved_ref = np.abs(ends["true"][1] - ends["biased"][1]).max()
    assert moved_c > 1e-4 and moved_c == pytest.approx(moved_ref, rel=1e-3, abs=1e-5)


@pytest.mark.parametrize("name, atol_q, vel_frac", [
    pytest.param(n, a, v, marks=_SLOW[n]) for n, a, v in
    (("cartpole", 1e-5, 1e-5), ("peg-mass:model=v0", 2e-3, 0.05), ("pen", 5e-3, 0.05))])
def test_c_step_matches_the_mjx_backend(tasks, name, atol_q, vel_frac):
    """From every state of an MJX trajectory (biased model, contacts included), one control step
    of each backend: within the task tests' MJX-vs-C tolerances (test_peg, test_pen). All T
    steps of C go as one vmapped host call."""
    t = tasks[name]
    env, model = t["c"], t["biased"]
    acts = jnp.asarray(_actions(name, env, 24, seed=1))
    s0 = _start(name, env, model)
    traj = t["scan_x"](model, s0, acts)  # s_1..s_T from MJX
    before = jax.tree.map(lambda x0, xs: jnp.concatenate([x0[None], xs[:-1]]), s0, traj)
    calls = env._c.calls
    nxt, _ = t["step_c"](model, before, acts)
    assert env._c.calls == calls + 1
    np.testing.assert_allclose(nxt.qpos, traj.qpos, atol=atol_q)
    speed = float(np.abs(np.asarray(traj.qvel)).max())
    np.testing.assert_allclose(nxt.qvel, traj.qvel, atol=max(vel_frac * speed, 1e-5))


@pytest.mark.parametrize("name", PARAMS)
def test_horizon_rollout_equals_scanned_steps(tasks, name):
    """The whole-horizon fast path is the same function as H calls of ``step`` (states and
    costs), for each backend: exactly for MJX, to float32 rounding for C (one call keeps float64
    between control steps; pen's solver warm start also carries over inside one call)."""
    t = tasks[name]
    acts = jnp.asarray(_actions(name, t["c"], 8, seed=2))
    s0 = _start(name, t["c"], t["biased"])
    # MJX's peg and pen rollouts are not used by the planner (it scans their step): C only there
    backends = [(t["c"], 5e-3 if name == "pen" else 1e-5)]
    if name == "cartpole":
        backends.append((t["mjx"], 0.0))
    for env, tol in backends:
        def scanned(m, s, a, env=env):
            return jax.lax.scan(lambda c, x: (lambda o: (o[0], o))(env.step(m, c, x)), s, a)[1]
        states, costs = jax.jit(scanned)(t["biased"], s0, acts)
        r_states, r_costs = jax.jit(env.rollout)(t["biased"], s0, acts)
        for a, b in zip(jax.tree.leaves(r_states), jax.tree.leaves(states)):
            np.testing.assert_allclose(np.asarray(a)[1:], np.asarray(b), atol=tol)
        np.testing.assert_allclose(r_costs, costs, atol=max(tol, 1e-6) * 10)


def test_vmap_over_seeds_and_a_bias_sweep_is_one_host_call(tasks):
    """vmap(bias) x vmap(start) x vmap(particle) of the C rollout: one host call, each row equal
    to its own unbatched call, one C model copy per distinct bias."""
    env = tasks["cartpole"]["c"]
    nominal = env.nominal_model()
    biases = jnp.array([-0.5, 0.0, 0.7])
    starts = jax.vmap(env.reset, (0, None))(jax.random.split(jax.random.PRNGKey(1), 2), nominal)
    acts = jax.random.uniform(jax.random.PRNGKey(2), (5, 6, 1), minval=-1, maxval=1)

    def one(b, s, a):
        return env.rollout(env.make_models(nominal, b)[1], s, a)[0].qpos

    batched = jax.jit(jax.vmap(lambda b: jax.vmap(lambda s: jax.vmap(
        lambda a: one(b, s, a))(acts))(starts)))
    calls, models = env._c.calls, len(env._c._models)
    out = np.asarray(batched(biases))
    assert env._c.calls == calls + 1 and out.shape == (3, 2, 5, 7, 2)
    assert len(env._c._models) <= models + 3
    single = jax.jit(one)
    for i, b in enumerate(biases):
        for j in range(2):
            s = jax.tree.map(lambda x: x[j], starts)
            np.testing.assert_array_equal(out[i, j, 4], single(b, s, acts[4]))
    assert np.abs(out[0] - out[2]).max() > 1e-3  # the bias reaches every row


def test_replay_floor_steps_exactly_the_backends_physics(tasks):
    """benchmarks' replay floor (the denominator of our published overhead ratios) records every
    mujoco.rollout call of one program call and replays the same physics: as many calls, and
    states equal to the ones the backend returned (float32 of the same float64 rollout)."""
    import os
    import sys
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), os.pardir, "benchmarks"))
    from planner_step import replay_floor_fn

    env = tasks["cartpole"]["c"]
    biased = tasks["cartpole"]["biased"]
    starts = jax.vmap(env.reset, (0, None))(jax.random.split(jax.random.PRNGKey(4), 3), biased)
    acts = jax.random.uniform(jax.random.PRNGKey(5), (3, 8, 1), minval=-1, maxval=1)
    prog = jax.jit(jax.vmap(lambda s, a: env.rollout(biased, s, a)[0].qpos))
    want = np.asarray(prog(starts, acts))  # starts the pool
    calls = env._c.calls
    pool = env._c._pool
    replayed = []
    floor, r = replay_floor_fn(env._c, lambda: prog(starts, acts))
    try:
        assert env._c.calls == calls + 1 and env._c._pool is pool  # one call, pool restored
        orig = r.rollout
        r.rollout = lambda *a, **k: replayed.append(orig(*a, **k))
        floor()
    finally:
        r.close()
    assert len(replayed) == 1
    state = replayed[0][0]  # [rows, steps, nstate]
    at = c_physics._offset(env._c.mj_model, c_physics._FULL, int(mujoco.mjtState.mjSTATE_QPOS))
    np.testing.assert_array_equal(state[:, :, at:at + 2].astype(np.float32), want[:, 1:])


def test_planner_on_c_dynamics_matches_mjx_and_compiles_once(tasks):
    """mppi.plan with the task's ``dynamics`` (the whole-horizon C rollout) plans what it plans
    on MJX, to float rounding; a second call with new traced values compiles nothing."""
    env_c, env_x = tasks["cartpole"]["c"], tasks["cartpole"]["mjx"]
    assert isinstance(env_c.dynamics, mppi.Dynamics) and env_x.dynamics == env_x.step
    cfg = mppi.MPPIConfig(horizon=16, num_particles=32)
    params = mppi.make_params(1)
    _, biased = env_c.make_models(env_c.nominal_model(), -0.5)
    s = env_c.reset(jax.random.PRNGKey(4), biased)

    def planner(dyn):
        return jax.jit(lambda k, m, s: mppi.plan(k, cfg, params, mppi.init(cfg), m, s, dyn,
                                                 lambda m, s, a: -jnp.sum(s.qpos ** 2)))

    plan_c, plan_x = planner(env_c.dynamics), planner(env_x.step)
    a_c, _, info_c = plan_c(jax.random.PRNGKey(0), biased, s)
    a_x, _, info_x = plan_x(jax.random.PRNGKey(0), biased, s)
    np.testing.assert_allclose(a_c, a_x, atol=1e-4)
    assert float(info_c.value) == pytest.approx(float(info_x.value), rel=1e-4)
    plan_c(jax.random.PRNGKey(1), env_c.make_models(env_c.nominal_model(), 0.3)[1], s)
    assert plan_c._cache_size() == 1


def test_nan_state_is_a_divergence_not_a_reset(tasks):
    """C MuJoCo would silently reset a NaN state to qpos0; the backend returns NaN instead, so
    the planner sees invalid particles (the MJX divergence path) and keeps its mean."""
    t = tasks["cartpole"]
    env = t["c"]
    s = env.reset(jax.random.PRNGKey(0), t["true"])._replace(qpos=jnp.array([jnp.nan, 0.0]))
    states, costs = t["rollout"](t["biased"], s, jnp.zeros((4, 1)))
    assert bool(jnp.all(jnp.isnan(states.qpos[1:]))) and bool(jnp.all(jnp.isnan(costs)))
    cfg = mppi.MPPIConfig(horizon=4, num_particles=8)
    _, _, info = jax.jit(lambda s: mppi.plan(jax.random.PRNGKey(0), cfg, mppi.make_params(1),
                                             mppi.init(cfg), t["biased"], s, env.dynamics))(s)
    assert bool(info.all_invalid)


def test_a_failing_callback_raises_instead_of_hanging(monkeypatch):
    """An exception inside the host call surfaces at the jitted call with its message."""
    env = envs.make("cartpole")
    phys = c_physics.CPhysics(env.mj_model, ("body_mass",), nthread=1)

    def boom(*args):
        raise RuntimeError("the C pool is gone")

    monkeypatch.setattr(phys, "_simulate", boom)
    f = jax.jit(lambda q: phys.rollout({"body_mass": jnp.asarray(env.mj_model.body_mass)},
                                       q, jnp.zeros(2), jnp.zeros((3, 1))))
    with pytest.raises(Exception, match="the C pool is gone"):
        jax.block_until_ready(f(jnp.zeros(2)))


def test_bad_arguments_are_named():
    env = envs.make("cartpole")
    with pytest.raises(ValueError, match="physics must be one of"):
        envs.make("cartpole", physics="warp")
    phys = c_physics.CPhysics(env.mj_model, ("body_mass",))
    with pytest.raises(ValueError, match="fields must be exactly"):
        phys.rollout({}, jnp.zeros(2), jnp.zeros(2), jnp.zeros((3, 1)))
    with pytest.raises(ValueError, match="expected qpos"):
        phys.rollout({"body_mass": jnp.zeros(3)}, jnp.zeros(3), jnp.zeros(2), jnp.zeros((3, 1)))
