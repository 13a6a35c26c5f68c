"""MuJoCo Playground envs as mpqjax tasks (envs/playground.py): the adapter against the Playground
env itself, the bias against mujoco.mj_step on a host-modified MjModel, a tiny CLI run. Skipped
(with the reason) where the optional extra is not installed."""

import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mpqjax.envs as envs
from mpqjax.envs import playground

pytestmark = pytest.mark.slow  # the optional extra's envs: each builds and compiles for seconds

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NAME = "playground:CartpoleSwingup"
needs_extra = pytest.mark.skipif(not playground.available(),
                                 reason="the optional extra is not installed "
                                        "(pip install \".[playground]\")")


def test_without_the_extra_the_name_says_how_to_get_it(monkeypatch):
    monkeypatch.setattr(playground, "available", lambda: False)
    assert not envs.known(NAME)
    assert "pip install" in envs.unknown_message(NAME)
    with pytest.raises(KeyError, match="optional extra"):
        envs.make("playground:NoSuchEnvAnywhere")


@pytest.fixture(scope="module")
def task():
    if not playground.available():
        pytest.skip("the optional extra is not installed (pip install \".[playground]\")")
    return envs.make(NAME)


@needs_extra
def test_adapter_equals_the_playground_env_under_jit_and_vmap(task):
    pg = task.playground_env
    model = task.nominal_model()
    keys = jax.random.split(jax.random.PRNGKey(3), 3)
    actions = jax.random.uniform(jax.random.PRNGKey(4), (3, 200, 1), minval=-1, maxval=1)

    def ours(k, acts):
        def body(s, a):
            s, c = task.step(model, s, a)
            return s, (s.data.qpos, s.data.qvel, -c)
        return jax.lax.scan(body, task.reset(k, model), acts)[1]

    def theirs(k, acts):
        def body(s, a):
            s = pg.step(s, a)
            return s, (s.data.qpos, s.data.qvel, s.reward)
        return jax.lax.scan(body, pg.reset(k), acts)[1]

    from mpqjax import small_linalg
    with small_linalg.forced(False):  # MJX's own linear algebra, as Playground steps it
        a = jax.jit(jax.vmap(ours))(keys, actions)
    with small_linalg.forced(True):  # the rewrite (the CPU default): float rounding apart
        fast = jax.jit(jax.vmap(lambda k, acts: ours(k, acts)))(keys, actions)
    b = jax.jit(jax.vmap(theirs))(keys, actions)
    for x, y, z in zip(a, b, fast):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(np.asarray(z), np.asarray(y), rtol=1e-4, atol=1e-5)
    assert float(jnp.abs(a[2]).sum()) > 0  # real rewards, not zeros
    assert task.obs_dim == pg.observation_size and task.episode_length == 1000
    np.testing.assert_array_equal(task.action_low, [-1.0])


@needs_extra
def test_the_mjx_step_is_small_linalgs_and_without_it_playgrounds_own(task):
    """On XLA:CPU the adapter steps Playground's physics through ``base.mjx_step``
    (``mpqjax.small_linalg``): its compiled step has no LAPACK call, where Playground's own has a
    Cholesky and solves per particle; with the rewrite off, the step is Playground's to the bit."""
    from mpqjax import small_linalg
    pg = task.playground_env
    model = task.nominal_model()
    keys = jax.random.split(jax.random.PRNGKey(5), 4)
    actions = jax.random.uniform(jax.random.PRNGKey(6), (4, 1), minval=-1, maxval=1)
    states = jax.vmap(pg.reset)(keys)
    args = (states, actions)

    def compiled(f):
        return jax.jit(jax.vmap(f)).lower(*args).compile()

    theirs = compiled(lambda s, a: pg.step(s, a).data.qacc)
    with small_linalg.forced(False):
        stock = compiled(lambda s, a: task.step(model, s, a)[0].data.qacc)
    with small_linalg.forced(True):
        rewritten = compiled(lambda s, a: task.step(model, s, a)[0].data.qacc)
    if jax.default_backend() == "cpu":  # elsewhere small_linalg is off and both are MJX's
        assert "lapack" in theirs.as_text() and "lapack" not in rewritten.as_text()
    want = np.asarray(theirs(*args))
    np.testing.assert_array_equal(np.asarray(stock(*args)), want)
    np.testing.assert_allclose(np.asarray(rewritten(*args)), want, rtol=1e-5, atol=1e-5)
    assert float(np.abs(want).max()) > 1e-3  # real accelerations


@needs_extra
def test_bias_scales_the_fields_and_reaches_the_physics(task):
    import mujoco
    nominal = task.nominal_model()
    true, biased = task.make_models(nominal, 0.8)
    for f in playground.BIASED_FIELDS:
        np.testing.assert_allclose(np.asarray(getattr(biased, f)),
                                   1.8 * np.asarray(getattr(nominal, f)), rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(biased.geom_size), np.asarray(nominal.geom_size))
    s0 = task.reset(jax.random.PRNGKey(0), true)
    a = jnp.asarray([0.9])
    step = jax.jit(task.step)
    (s_t, _), (s_b, _) = step(true, s0, a), step(biased, s0, a)

    def c_step(scale):
        m = task.mj_model.__copy__()
        m.body_mass[:] *= scale
        m.body_inertia[:] *= scale
        d = mujoco.MjData(m)
        d.qpos[:], d.qvel[:], d.ctrl[:] = np.asarray(s0.data.qpos), np.asarray(s0.data.qvel), 0.9
        for _ in range(task.substeps):
            mujoco.mj_step(m, d)
        return d.qvel.copy()

    v_true, v_biased = c_step(1.0), c_step(1.8)
    assert np.abs(v_biased - v_true).max() > 1e-3  # the bias matters to the physics
    np.testing.assert_allclose(np.asarray(s_t.data.qvel), v_true, atol=1e-5)
    np.testing.assert_allclose(np.asarray(s_b.data.qvel), v_biased, atol=1e-5)


@needs_extra
def test_tiny_cli_run_end_to_end(tmp_path):
    out = str(tmp_path / "run")
    r = subprocess.run([sys.executable, os.path.join(ROOT, "experiments", "run.py"),
                        # MPQ(λ) alone (its program plans with MPPI on this task; the
                        # baselines' runner code is every task's, and test_cli runs it)
                        "--env", NAME, "--methods", "mpq", "--steps", "8",
                        "--eval-every", "4", "--seeds", "2", "--eval-episodes", "2",
                        # 16 particles: the default splits them over every core (the path
                        # where Playground's committed reset states once met the mesh)
                        "--horizon", "4", "--particles", "16", "--episode-length", "10",
                        "--batch-size", "4", "--no-progress", "--out", out],
                       capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-2000:]
    res = json.load(open(os.path.join(out, "results.json")))
    assert res["config"]["env"] == NAME and res["config"]["physics"] == "mjx"
    assert np.isfinite(res["methods"]["mpq"]["final_mean"])


def test_unknown_playground_name_is_one_line_exit_2(tmp_path):
    for script, args in (("run.py", []), ("figures.py", ["decay-h32"])):
        r = subprocess.run([sys.executable, os.path.join(ROOT, "experiments", script), *args,
                            "--env", "playground:NoSuchEnv", "--out", str(tmp_path / script)],
                           capture_output=True, text=True, timeout=120, cwd=ROOT)
        assert r.returncode == 2, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1 and "NoSuchEnv" in r.stderr
        assert not os.path.exists(tmp_path / script)


@needs_extra
def test_the_playground_ppo_preset_is_playgrounds_tuned_cartpole_config(task):
    from brax.training.agents.ppo import networks as ppo_networks
    from mujoco_playground.config import dm_control_suite_params
    import inspect

    from mpqjax import ppo
    theirs = dm_control_suite_params.brax_ppo_config("CartpoleSwingup")
    ours = ppo.preset(task.defaults.ppo_preset)
    assert task.defaults.ppo_preset == "playground"
    for field, key in [("num_envs", "num_envs"), ("batch_size", "batch_size"),
                       ("num_minibatches", "num_minibatches"), ("unroll_length", "unroll_length"),
                       ("discount", "discounting"), ("learning_rate", "learning_rate"),
                       ("entropy_cost", "entropy_cost"), ("reward_scaling", "reward_scaling"),
                       ("num_updates_per_batch", "num_updates_per_batch"),
                       ("normalize_observations", "normalize_observations")]:
        assert getattr(ours, field) == theirs[key], field
    assert "network_factory" not in theirs  # so Brax's default networks, as ours
    sig = inspect.signature(ppo_networks.make_ppo_networks).parameters
    assert ours.policy_hidden == tuple(sig["policy_hidden_layer_sizes"].default)
    assert ours.value_hidden == tuple(sig["value_hidden_layer_sizes"].default)
    assert theirs.action_repeat == 1 and theirs.episode_length == task.episode_length
    # the task's PPO budget is Playground's to within one iteration, validated on a whole grid
    assert abs(task.defaults.ppo_steps - theirs.num_timesteps) <= ours.samples_per_iteration
    assert task.defaults.ppo_eval_every % ours.samples_per_iteration == 0
    assert task.defaults.ppo_steps % task.defaults.ppo_eval_every == 0


@needs_extra
def test_both_reachers_build_with_the_pinned_mujoco():
    """Playground 0.2.0's reacher calls MjSpec.find_body on MuJoCo 3.17 (a version-string
    comparison); ours builds both with the target sizes Playground means."""
    import mpqjax.envs as envs
    from mujoco_playground._src.dm_control_suite import reacher
    for name, size in (("ReacherEasy", reacher.BIG_TARGET), ("ReacherHard", reacher.SMALL_TARGET)):
        task = envs.make("playground:" + name)
        m = task.mj_model
        target = m.body("target").id
        geom = [g for g in range(m.ngeom) if m.geom_bodyid[g] == target][0]
        assert m.geom_size[geom, 0] == pytest.approx(size)
        assert (task.obs_dim, task.action_dim) == (6, 2)


@needs_extra
def test_ball_in_cup_starts_where_dm_control_draws_them():
    """Playground 0.2's BallInCup resets to one state whatever the key; ours draws dm_control's
    (ball_x ~ U(-0.2, 0.2), ball_z ~ U(0.2, 0.5), redrawn while it touches anything): every start
    in that box, none touching by C MuJoCo's own contacts, each key its own, the data forwarded
    at it; the closed-form touch test equals C MuJoCo's ``ncon > 0`` on random draws (touching
    ones among them); and ``dm_control_starts=False`` keeps Playground's one start."""
    import mujoco
    task = envs.make("playground:BallInCup", physics="c")
    m, model = task.mj_model, task.nominal_model()
    starts = jax.jit(jax.vmap(task.reset, in_axes=(0, None)))(
        jax.random.split(jax.random.PRNGKey(0), 64), model)
    q = np.asarray(starts.data.qpos)
    ball = m.jnt_qposadr[[m.joint("ball_x").id, m.joint("ball_z").id]]
    np.testing.assert_array_equal(np.delete(q, ball, axis=1), 0.0)  # the cup at rest
    assert (np.abs(q[:, ball[0]]) <= 0.2).all() and (q[:, ball[0]] ** 2).mean() > 0.005
    assert ((q[:, ball[1]] >= 0.2) & (q[:, ball[1]] <= 0.5)).all()
    assert len(np.unique(q[:, ball[0]])) == 64
    np.testing.assert_array_equal(np.asarray(starts.obs), np.concatenate(
        [q, np.asarray(starts.data.qvel)], axis=1))
    d = mujoco.MjData(m)
    for qpos, xpos in zip(q, np.asarray(starts.data.xpos)):
        d.qpos[:] = qpos
        mujoco.mj_forward(m, d)
        assert d.ncon == 0
        np.testing.assert_allclose(xpos, d.xpos, atol=1e-5)  # poses of the drawn start

    touch = jax.jit(jax.vmap(playground.ball_touch_distances(m)))
    xz = np.random.default_rng(0).uniform([-0.2, 0.2], [0.2, 0.5], (600, 2))
    ncon = []
    for x, z in xz:
        d.qpos[:] = 0.0
        d.qpos[ball] = x, z
        mujoco.mj_forward(m, d)
        ncon.append(d.ncon)
    theirs = np.array(ncon) > 0
    assert 0.1 < theirs.mean() < 0.3  # both kinds among the draws
    np.testing.assert_array_equal(np.asarray((touch(xz) < 0).any(axis=1)), theirs)

    pg = playground.PlaygroundTask("BallInCup", physics="c", dm_control_starts=False)
    one = jax.jit(jax.vmap(pg.reset, in_axes=(0, None)))(
        jax.random.split(jax.random.PRNGKey(0), 2), model)
    np.testing.assert_array_equal(np.asarray(one.data.qpos), 0.0)


def test_an_env_that_fails_to_build_is_one_line_exit_2(tmp_path, monkeypatch):
    """Any error while a task's model builds becomes one line naming the env and the cause."""
    import mpqjax.envs as envs
    sys.path.insert(0, os.path.join(ROOT, "experiments"))
    from harness import cli

    def broken(physics):
        raise AttributeError("'MjSpec' object has no attribute 'find_body'")
    monkeypatch.setitem(envs._REGISTRY, "broken", broken)
    with pytest.raises(cli.UsageError) as e:
        cli.make_env("broken")
    assert str(e.value) == ("env 'broken' could not be built: AttributeError: 'MjSpec' object "
                            "has no attribute 'find_body'")


# C MuJoCo under Playground envs: one env whose substep is its control step and whose reward is
# a sensor (the cheetah), one with 4 substeps, mocap target and 22 sensor values (the finger).
C_ENVS = ("CheetahRun", "FingerSpin")


@pytest.fixture(scope="module")
def c_pairs():
    if not playground.available():
        pytest.skip("the optional extra is not installed (pip install \".[playground]\")")
    return {n: (envs.make(playground.PREFIX + n, physics="mjx"),
                envs.make(playground.PREFIX + n, physics="c")) for n in C_ENVS}


@needs_extra
@pytest.mark.parametrize("name", C_ENVS)
def test_c_physics_steps_as_the_mjx_env_from_the_same_states(c_pairs, name):
    """Driven by the MJX env, at every state one step of each backend: the same next state,
    reward, observation and sensors to float32 rounding (the C step starts from the MJX data's
    warm start, as MJX's own step does), and the same state as ``mujoco.mj_step`` from there.
    Trajectories through contacts diverge, so the oracle is one step from a shared state. (MJX's
    and C's solvers can part at a contact's onset when the env allows few iterations: the walker,
    2 of them, moved one of 30 steps' qvel by 0.08; these two envs agree at every step.)"""
    import mujoco
    tm, tc = c_pairs[name]
    assert (tm.cpu_physics, tc.cpu_physics) == ("c", "c")  # both have geoms that touch
    m = tm.nominal_model()
    n = 40
    acts = jax.random.uniform(jax.random.PRNGKey(1), (n, tm.action_dim), minval=-1, maxval=1)

    def both(state, a):
        nxt_m, cost_m = tm.step(m, state, a)
        nxt_c, cost_c = tc.step(m, state, a)
        start = (state.data.qpos, state.data.qvel, state.data.qacc_warmstart,
                 state.data.mocap_pos)
        return nxt_m, (start, *[(x.data.qpos, x.data.qvel, x.obs, c, x.data.sensordata)
                                for x, c in ((nxt_m, cost_m), (nxt_c, cost_c))])

    s0 = jax.jit(tm.reset)(jax.random.PRNGKey(0), m)
    _, (starts, ours_m, ours_c) = jax.jit(lambda s, a: jax.lax.scan(both, s, a))(s0, acts)
    for x, y, what in zip(ours_m, ours_c, ("qpos", "qvel", "obs", "cost", "sensors")):
        np.testing.assert_allclose(np.asarray(y), np.asarray(x), atol=2e-4, rtol=1e-4,
                                   err_msg=what)
    qvel_m = np.asarray(ours_m[1])
    assert np.abs(qvel_m[1:] - qvel_m[:-1]).max() > 0.1  # it moved
    # C MuJoCo itself from the states the MJX env visited, with their warm starts
    qpos0, qvel0, warm0, mocap0 = (np.asarray(x) for x in starts)
    mm, d = tm.mj_model, mujoco.MjData(tm.mj_model)
    for t in range(n):
        d.qpos[:], d.qvel[:], d.qacc_warmstart[:] = qpos0[t], qvel0[t], warm0[t]
        d.ctrl[:], d.mocap_pos[:] = np.asarray(acts[t]), mocap0[t]
        for _ in range(tc.substeps):
            mujoco.mj_step(mm, d)
        np.testing.assert_allclose(np.asarray(ours_c[1][t]), d.qvel, atol=2e-5, rtol=1e-5)


@needs_extra
@pytest.mark.parametrize("name", C_ENVS)
def test_c_rollout_is_one_call_equal_to_its_steps(c_pairs, name):
    """The planner's whole-horizon rollout on C physics (one host call) against H calls of the
    step, from a reset made on C physics: the same states, costs and observations."""
    _, tc = c_pairs[name]
    _, biased = tc.make_models(tc.nominal_model(), -0.5)
    s0 = jax.jit(tc.reset)(jax.random.PRNGKey(2), biased)
    acts = jax.random.uniform(jax.random.PRNGKey(3), (3, 6, tc.action_dim), minval=-1, maxval=1)

    def steps(acts):
        def body(s, a):
            s2, c = tc.step(biased, s, a)
            return s2, (s2, c)
        return jax.lax.scan(body, s0, acts)[1]

    calls = tc._c.calls
    states, costs = jax.jit(jax.vmap(lambda a: tc.rollout(biased, s0, a)))(acts)
    jax.block_until_ready(costs)
    assert tc._c.calls == calls + 1  # the 3 x 6 steps and their substeps in one host call
    ref_states, ref_costs = jax.jit(jax.vmap(steps))(acts)
    np.testing.assert_allclose(np.asarray(costs), np.asarray(ref_costs), atol=1e-5)
    for a, b in ((states.obs[:, 1:], ref_states.obs), (states.data.qpos[:, 1:],
                                                      ref_states.data.qpos)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-4)
    np.testing.assert_array_equal(np.asarray(states.obs[:, 0]), np.broadcast_to(s0.obs, (3,) +
                                                                                s0.obs.shape))


@needs_extra
def test_contact_free_envs_and_the_acrobot_stay_on_mjx_by_default(task):
    assert task.cpu_physics == "mjx" and not playground.has_contacts(task.mj_model)
    acrobot = envs.make("playground:AcrobotSwingup")  # contacts possible, never made
    assert playground.has_contacts(acrobot.mj_model) and acrobot.cpu_physics == "mjx"


# Stepped by the tests above already: CartpoleSwingup (the module's task), CheetahRun and
# FingerSpin (C against MJX), BallInCup (its dm_control starts, stepped on C MuJoCo).
STEPPED_ABOVE = {"CartpoleSwingup", "CheetahRun", "FingerSpin", "BallInCup"}


def _suite_tasks():
    sys.path.insert(0, os.path.join(ROOT, "experiments"))
    from harness import panels
    return [name for name, _ in panels.DMC_TASKS if name not in STEPPED_ABOVE]


@needs_extra
@pytest.mark.parametrize("name", _suite_tasks())
def test_every_suite_task_builds_and_steps_through_the_adapter(name):
    """Each other task of the dmc panels, on its default physics here (C MuJoCo for contact
    tasks on a CPU): a reset and one step with the true and one with the biased model, in one
    compiled function. dm_control's rewards are in [0, 1] (our cost is minus the reward), the
    observation is Playground's, the episode its 1000 steps, and half the masses move the
    state another way."""
    task = envs.make(playground.PREFIX + name)
    true_model, biased = task.make_models(task.nominal_model(), -0.5)
    act = jnp.full((task.action_dim,), 0.5)

    @jax.jit
    def run(key):
        s = task.reset(key, true_model)
        out = []
        for model in (true_model, biased):
            s1, c = task.step(model, s, act)
            out.append((task.observe(model, s1), c, s1.data.qvel))
        return out

    (obs, cost, qvel), (_, cost_b, qvel_b) = run(jax.random.PRNGKey(0))
    assert obs.shape == (task.obs_dim,) == (task.playground_env.observation_size,)
    assert np.all(np.isfinite(obs)) and np.all(np.isfinite(qvel))
    for c in (cost, cost_b):
        assert 0.0 <= -float(c) <= 1.0, c
    assert task.episode_length == 1000
    assert float(jnp.max(jnp.abs(qvel - qvel_b))) > 0.0  # half the masses: another motion
