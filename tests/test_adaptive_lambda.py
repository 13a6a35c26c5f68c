"""The state-adaptive λ: the inverse-variance recursion against a NumPy brute force, its limits and
scale invariance, the planner with a QEstimate, the model-error targets, and a tiny run."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mpqjax import adaptive_lambda, evaluate, model_error, mppi, train
from toy_env import PointMass


def _blend_variance(lam, vq, vm, g):
    """Var Q^λ_0 for given λ [T] (independent errors): V_i = λ_i² (vm_i + γ² V_{i+1})
    + (1 - λ_i)² vq_i, V_T = vq_T."""
    v = vq[-1]
    for i in reversed(range(len(vm))):
        v = lam[i] ** 2 * (vm[i] + g * g * v) + (1 - lam[i]) ** 2 * vq[i]
    return v


def _numpy_lambdas(vq, vm, g):
    lam, v = np.zeros(len(vm)), vq[-1]
    for i in reversed(range(len(vm))):
        m = vm[i] + g * g * v
        lam[i] = vq[i] / (vq[i] + m) if vq[i] + m > 0 else 1.0
        v = vq[i] * m / (vq[i] + m) if vq[i] + m > 0 else 0.0
    return lam


# in variances (the library takes their logs: log 0 = -inf is an exact estimate)
lambdas = jax.jit(lambda vq, vm, g: adaptive_lambda.lambdas(jnp.log(vq), jnp.log(vm), g))


def test_lambdas_match_numpy_and_minimise_the_blends_variance():
    rng = np.random.default_rng(0)
    for T, g in ((1, 0.99), (6, 0.9), (20, 0.99)):
        vq = rng.lognormal(0, 2, T + 1)
        vm = rng.lognormal(0, 2, T)
        got = np.asarray(lambdas(jnp.asarray(vq, jnp.float32), jnp.asarray(vm, jnp.float32), g))
        np.testing.assert_allclose(got, _numpy_lambdas(vq, vm, g), rtol=2e-5)
        assert np.all((got >= 0) & (got <= 1))
        best = _blend_variance(got.astype(np.float64), vq, vm, g)
        for _ in range(200):  # every other λ (nearby or anywhere in [0, 1]^T) does no better
            other = np.clip(got + rng.normal(0, 0.05, T), 0, 1) if _ % 2 else rng.uniform(0, 1, T)
            assert _blend_variance(other, vq, vm, g) >= best * (1 - 1e-5)


def test_limits_and_scale_invariance():
    vq = jnp.array([1.0, 4.0, 0.5, 2.0])
    vm = jnp.array([0.3, 2.0, 1.0])
    # a perfect model and an exact terminal value: MPC with it (λ = 1); a perfect model alone
    # still carries the terminal Q's error, discounted, so λ < 1 and growing towards the start
    np.testing.assert_array_equal(lambdas(vq.at[-1].set(0.0), jnp.zeros(3), 0.99), 1.0)
    no_model_error = np.asarray(lambdas(vq, jnp.zeros(3), 0.99))
    assert np.all(no_model_error < 1.0) and no_model_error[0] > no_model_error[-1] * 0.5
    lam0 = np.asarray(lambdas(jnp.zeros(4), vm, 0.99))  # a perfect Q: greedy in Q
    np.testing.assert_array_equal(lam0, 0.0)
    np.testing.assert_array_equal(lambdas(jnp.zeros(4), jnp.zeros(3), 0.99), 1.0)
    base = np.asarray(lambdas(vq, vm, 0.99))
    for k in (1e-3, 7.0, 1e4):  # costs x k: variances x k², λ unchanged
        np.testing.assert_allclose(lambdas(vq * k * k, vm * k * k, 0.99), base, rtol=1e-5)
    # more model error, less trust in the model at that step
    more = np.asarray(lambdas(vq, vm.at[1].mul(10.0), 0.99))
    assert more[1] < base[1]
    # magnitudes float32 variances could not hold, and Q not trusted at all (+inf): λ = 1
    logs = jax.jit(adaptive_lambda.lambdas)
    big = np.asarray(logs(jnp.log(vq) + 200.0, jnp.log(vm) + 200.0, 0.99))
    np.testing.assert_allclose(big, base, rtol=1e-5)
    np.testing.assert_array_equal(logs(jnp.full(4, jnp.inf), jnp.log(vm), 0.99), 1.0)
    np.testing.assert_array_equal(logs(jnp.full(4, jnp.inf), jnp.zeros(3), 0.0), 1.0)


def _toy_dynamics(model, s, a):
    return s + model * a, jnp.sum(s ** 2) + 0.1 * jnp.sum(a ** 2)


def test_one_step_lambda_limits():
    """σ_Q² / (σ_Q² + σ_M²) in logs: an exact Q gives 0, an exact model 1, both unknown 1."""
    est = lambda q, m: adaptive_lambda.QEstimate(jnp.zeros(()), jnp.float32(q), jnp.float32(m))
    assert float(adaptive_lambda.one_step(est(np.log(3.0), np.log(1.0)))) == pytest.approx(0.75)
    assert float(adaptive_lambda.one_step(est(-np.inf, 0.0))) == 0.0
    assert float(adaptive_lambda.one_step(est(0.0, -np.inf))) == 1.0
    assert float(adaptive_lambda.one_step(est(np.inf, np.inf))) == 1.0


def test_is_adaptive_reads_the_output_type_without_running_q():
    """None and a scalar Q are the schedule's; a QEstimate is the rule's; q_fn is only traced."""
    calls = []

    def scalar(m, s, a):
        calls.append(type(s))
        return jnp.sum(s) + jnp.sum(a)

    est = lambda m, s, a: adaptive_lambda.QEstimate(scalar(m, s, a), jnp.zeros(()), jnp.zeros(()))  # noqa: E731
    s0 = jnp.array([1.5])
    assert not adaptive_lambda.is_adaptive(None, None, s0, 1)
    assert not adaptive_lambda.is_adaptive(scalar, None, s0, 2)
    assert adaptive_lambda.is_adaptive(est, None, s0, 2)
    assert calls and all(issubclass(t, jax.core.Tracer) for t in calls)


def test_plan_with_a_q_estimate():
    """A QEstimate with no error anywhere plans as λ = 1 (MPC with the terminal Q); with an exact
    Q and a wrong model, as λ = 0 (greedy in Q); scores use the estimate's Q."""
    cfg = mppi.MPPIConfig(horizon=5, num_particles=16, action_dim=1)
    params = mppi.make_params(1, lambda_=1.0, discount=0.9, temperature=0.5)
    plan = jax.jit(mppi.plan, static_argnums=(1, 6, 7))
    key, s0, state = jax.random.PRNGKey(0), jnp.array([1.5]), mppi.init(cfg)
    q = lambda m, s, a: 3.0 * jnp.sum(s ** 2)  # noqa: E731
    est = lambda vq, vm: lambda m, s, a: adaptive_lambda.QEstimate(  # noqa: E731
        q(m, s, a), jnp.log(jnp.float32(vq)), jnp.log(jnp.float32(vm)))
    a1, _, i1 = plan(key, cfg, params, state, jnp.float32(0.5), s0, _toy_dynamics, q)
    a2, _, i2 = plan(key, cfg, params, state, jnp.float32(0.5), s0, _toy_dynamics, est(0.0, 0.0))
    np.testing.assert_allclose(a2, a1, rtol=1e-5)
    np.testing.assert_allclose(i2.value, i1.value, rtol=1e-5)
    greedy = params._replace(lambda_=jnp.float32(0.0))
    a0, _, i0 = plan(key, cfg, greedy, state, jnp.float32(0.5), s0, _toy_dynamics, q)
    a3, _, i3 = plan(key, cfg, params, state, jnp.float32(0.5), s0, _toy_dynamics, est(0.0, 1.0))
    np.testing.assert_allclose(i3.value, i0.value, rtol=1e-5)  # the model not trusted: greedy
    np.testing.assert_allclose(a3, a0, rtol=1e-5)


def test_model_error_targets_by_hand():
    q_mean = lambda o, a: jnp.sum(o, axis=-1) + 2.0 * a[..., 0]  # noqa: E731
    obs = jnp.array([[1.0, 0.0], [0.0, 0.0]])
    act = jnp.array([[0.5], [0.0]])
    nxt = jnp.array([[2.0, 0.0], [1.0, 1.0]])
    model_nxt = jnp.array([[2.0, 0.0], [1.0, 2.0]])  # row 0: the model is right
    nact = jnp.array([[0.0], [1.0]])
    target = jnp.array([3.0, -1.0])
    cost = jnp.array([1.0, 1.0])
    model_cost = jnp.array([1.0, 1.5])
    got = model_error.targets(q_mean, target, cost, model_cost, obs, act, nxt, nact, model_nxt,
                              0.9)
    floor = 1e-4 * 2.0
    e_q = np.abs(np.array([3.0 - 2.0, -1.0 - 0.0]))
    e_m = np.abs(np.array([0.0, 0.5 + 0.9 * (5.0 - 4.0)]))
    np.testing.assert_allclose(got, np.log(np.stack([e_q, e_m], -1) + floor), rtol=1e-5,
                               atol=1e-6)
    # the floor scales with the values: the same targets x 10 are the same logs + log 10
    got10 = model_error.targets(lambda o, a: 10 * q_mean(o, a), 10 * target, 10 * cost,
                                10 * model_cost, obs, act, nxt, nact, model_nxt, 0.9)
    np.testing.assert_allclose(got10, got + np.log(10.0), rtol=1e-5, atol=1e-5)


@pytest.fixture(scope="module")
def adaptive_run():
    env = PointMass()
    cfg = train.TrainConfig(mppi=mppi.MPPIConfig(horizon=3, num_particles=16), buffer_size=40,
                            batch_size=8, total_steps=60, eval_every=30, eval_episodes=3,
                            episode_length=20, lambda_rule="adaptive", ensemble=3)
    trainer = train.make_train(env, cfg)
    hp = train.make_hparams(lambda_0=1.0, lambda_final=1.0, discount=0.9, temperature=0.05,
                            variance=0.5, bias=-0.5)
    starts = evaluate.validation_starts(env, cfg.eval_episodes)
    return env, trainer, hp, starts, jax.jit(trainer.train_step), jax.jit(trainer.train_block)


def test_a_tiny_adaptive_run(adaptive_run):
    """The buffer keeps the model's one-step prediction of each real transition; λ is 1 until the
    buffer is full, then the rule's; the heads and the error network learn; a sweep of the run's
    floats compiles nothing more."""
    env, trainer, hp, starts, step, block = adaptive_run
    s = trainer.init(jax.random.PRNGKey(0), hp)
    assert s.err is not None and jax.tree.leaves(s.q.params)[0].shape[0] == 3  # 3 heads
    true_model, biased = trainer.models(hp)
    s0 = s
    s, m = step(s, hp)
    want_next, want_cost = env.step(biased, s0.env_state, m_action := s.pending.action)
    np.testing.assert_allclose(s.pending.model_cost, want_cost, rtol=1e-6)
    np.testing.assert_allclose(s.pending.model_next_obs, env.observe(biased, want_next), rtol=1e-6)
    assert m_action.shape == (1,)
    lams, full = [], []
    for _ in range(50):
        full.append(int(s.buffer.size) == 40)  # before the step: what the planner sees
        s, m = step(s, hp)
        lams.append(float(m.lambda_))
        for leaf in jax.tree.leaves((s.q.params, s.err.params)):
            assert bool(jnp.all(jnp.isfinite(leaf)))
    first = int(np.argmax(np.array(lams) < 1.0))  # λ = 1 until the buffer is full
    assert 30 < first == full.index(True) and all(0.0 < x < 1.0 for x in lams[first:])
    row = s.buffer.data
    np.testing.assert_allclose(row.next_obs[0], row.obs[1], atol=1e-6)  # s' is the next row's s
    state, b1 = block(trainer.init(jax.random.PRNGKey(1), hp), hp, starts, jnp.bool_(True))
    n = block._cache_size()
    other = hp._replace(discount=jnp.float32(0.8), learning_rate=jnp.float32(3e-4))
    _, b2 = block(state, other, starts, jnp.bool_(True))
    assert block._cache_size() == n == 1
    assert b2.eval_reward.shape == (3,) and bool(jnp.all(jnp.isfinite(b2.eval_reward)))
    assert 0.0 < float(b2.eval_lambda) <= 1.0
    # λ at the validation's states: 1 everywhere before the rule started (30 steps, buffer of
    # 40), then the rule's, spread over the states (mean, 10th, 50th, 90th percentile)
    np.testing.assert_array_equal(b1.eval_lambda_states, np.ones(4))
    mean, p10, p50, p90 = (float(v) for v in b2.eval_lambda_states)
    assert 0.0 < p10 <= p50 <= p90 <= 1.0 and p10 < 1.0 and p10 <= mean <= 1.0


def test_config_checks():
    with pytest.raises(ValueError, match="lambda_rule"):
        train.TrainConfig(mppi=mppi.MPPIConfig(horizon=2, num_particles=4), lambda_rule="nope")
    with pytest.raises(ValueError, match="exact_targets"):
        train.TrainConfig(mppi=mppi.MPPIConfig(horizon=2, num_particles=4),
                          lambda_rule="adaptive", exact_targets=True)
    with pytest.raises(ValueError, match="ensemble"):
        train.TrainConfig(mppi=mppi.MPPIConfig(horizon=2, num_particles=4), ensemble=0)


@pytest.mark.slow  # a subprocess run or a learning check
def test_an_adaptive_run_keeps_what_its_lambda_map_needs(tmp_path):
    """A tiny adaptive-λ run.py run whose buffer fills (so the rule starts) keeps the error
    network in q_final.msgpack; lambda_map.py rebuilds its planner from it and maps λ over the
    pole's angle and velocity: every λ in (0, 1], the first step's not 1 everywhere; a second
    call refuses to overwrite the picture. --keep-q-history keeps the Q after each validation
    (sealed; the last one is q_final.msgpack to the byte), and lambda_map.py --steps maps them:
    λ = 1 before the rule started, the last one the final map exactly."""
    import json
    import os
    import subprocess
    import sys
    import commands
    out = str(tmp_path / "run")
    r = commands.run("--env", "cartpole", "--lambda-rule", "adaptive", "--ensemble", "3",
                     "--steps", "40", "--eval-every", "20", "--seeds", "1", "--eval-episodes", "2",
                     "--horizon", "4", "--particles", "8", "--episode-length", "10",
                     "--batch-size", "4", "--buffer-size", "8", "--methods", "mpq",
                     "--physics", "c", "--no-progress", "--keep-q-history", "--out", out)
    assert r.returncode == 0, r.stderr[-2000:]
    # curves.csv carries λ at each validation's states; curves.png draws it beside the reward
    import csv
    from PIL import Image
    rows = list(csv.DictReader(open(os.path.join(out, "curves.csv"))))
    stats = [[float(row[k]) for k in ("val_lambda_p10", "val_lambda_p50", "val_lambda_p90")]
             for row in rows]
    assert [row["env_step"] for row in rows] == ["0", "20", "40"]
    assert stats[0] == [1.0, 1.0, 1.0]  # step 0: the rule has not started
    assert all(0.0 < lo <= med <= hi <= 1.0 for lo, med, hi in stats) and stats[2][0] < 1.0
    assert Image.open(os.path.join(out, "curves.png")).size[0] > 1200  # two panels
    tool = os.path.join(commands.EXPERIMENTS, "lambda_map.py")
    png = str(tmp_path / "map.png")
    m = subprocess.run([sys.executable, tool, out, "--out", png, "--size", "5"],
                       capture_output=True, text=True, timeout=600, env=commands.env())
    assert m.returncode == 0, m.stderr[-2000:]
    grid = json.load(open(str(tmp_path / "map.json")))
    first, mean = np.array(grid["lambda_0"]), np.array(grid["lambda_mean"])
    assert first.shape == mean.shape == (5, 5) and os.path.getsize(png) > 10000
    assert np.all((first > 0) & (first <= 1)) and np.all((mean > 0) & (mean <= 1))
    assert first.min() < 1.0
    again = subprocess.run([sys.executable, tool, out, "--out", png], capture_output=True,
                           text=True, timeout=120, env=commands.env())
    assert again.returncode == 2 and "exists" in again.stderr
    kept = sorted(os.listdir(os.path.join(out, "q_history")))
    assert kept == ["0.msgpack", "20.msgpack", "40.msgpack"]
    assert open(os.path.join(out, "q_history", "40.msgpack"), "rb").read() == \
        open(os.path.join(out, "q_final.msgpack"), "rb").read()
    assert "q_history/20.msgpack" in open(os.path.join(out, "SHA256SUMS")).read()
    maps_png = str(tmp_path / "maps.png")
    h = subprocess.run([sys.executable, tool, out, "--out", maps_png, "--size", "5", "--steps",
                        "all"], capture_output=True, text=True, timeout=600, env=commands.env())
    assert h.returncode == 0, h.stderr[-2000:]
    maps = json.load(open(str(tmp_path / "maps.json")))["maps"]
    assert [m["step"] for m in maps] == [0, 20, 40] and [m["ready"] for m in maps] == \
        [False, True, True]
    assert np.all(np.array(maps[0]["lambda_0"]) == 1.0)
    np.testing.assert_allclose(maps[2]["lambda_0"], first, rtol=1e-6)
    np.testing.assert_allclose(maps[2]["lambda_mean"], mean, rtol=1e-6)
    missing = subprocess.run([sys.executable, tool, out, "--out", str(tmp_path / "x.png"),
                              "--steps", "30"], capture_output=True, text=True, timeout=120,
                             env=commands.env())
    assert missing.returncode == 2 and "kept: 0, 20, 40" in missing.stderr


def test_a_figure_with_the_adaptive_rule_draws_lambda_over_training(tmp_path):
    """figure_report draws a λ column beside the reward when a program runs the adaptive rule
    and its rows carry λ at the validation's states; a figure of rows from before that has none."""
    import os
    import sys
    from types import SimpleNamespace as NS
    from PIL import Image
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(__file__)), "experiments"))
    from harness import figure_report

    def rows(method, with_lambda):
        out = []
        for seed in (0, 1):
            for step, lam in ((0, 1.0), (4, 0.9), (8, 0.8)):
                r = {"method": method, "seed": seed, "env_step": step, "reward": -100.0 + step,
                     "lambda": lam, "val_lambda": None, "val_lambda_p10": None,
                     "val_lambda_p50": None, "val_lambda_p90": None}
                if with_lambda:
                    r.update(val_lambda=lam, val_lambda_p10=lam - 0.2, val_lambda_p50=lam,
                             val_lambda_p90=min(lam + 0.05, 1.0))
                out.append(r)
        return out

    def results(label):
        return {"methods": {"mpq": {"label": label, "curve_steps": [0, 4, 8]}}}

    panel = NS(kind="curves", name="adaptive-lambda", paper="beyond the paper", reference=None,
               env="cartpole")
    grid = [NS(bias=-0.5)]
    plan = [(NS(name="h32", grid=grid, methods=["mpq"]), NS(horizon=32, lambda_rule="schedule",
                                                             eval_episodes=2)),
            (NS(name="h32-adaptive", grid=grid, methods=["mpq"]),
             NS(horizon=32, lambda_rule="adaptive", eval_episodes=2))]
    fig_results = {"summary": [], "steps": 8, "protocol": "tiny", "seeds": 2}
    sizes = []
    for logged in (True, False):
        finished = {"h32": (results("MPQ(λ), λ 1→0.75"), rows("mpq", logged)),
                    "h32-adaptive": (results("MPQ(λ), adaptive λ"), rows("mpq", logged))}
        path = str(tmp_path / f"fig-{logged}.png")
        figure_report.draw(panel, fig_results, plan, finished, path)
        sizes.append(Image.open(path).size[0])
    assert sizes[0] > 1.5 * sizes[1]  # the λ column, only where λ was logged
