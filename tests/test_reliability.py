"""Checkpoint/resume after SIGKILL and SIGINT, determinism, NaN particles, divergence, bad configs."""

import os
import random
import signal
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mpqjax import evaluate, mppi, train
from commands import EXPERIMENTS, FLAGS, results, run, start_and_wait
from toy_env import PointMass


@pytest.mark.slow  # a subprocess run or a learning check
def test_sigkill_then_resume_gives_identical_results(reference_run, tmp_path):
    """Also same-seed determinism across processes: the killed process's checkpointed state is
    what the resumed run goes on from, so any difference from the uninterrupted run's would show
    in the final numbers (bit for bit, timings aside)."""
    out = str(tmp_path / "killed")
    rng = random.Random(os.getpid())
    proc = start_and_wait(out, rng.randint(2, 6))
    time.sleep(rng.uniform(0.0, 1.0))  # anywhere inside a block, or inside a save
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not os.path.exists(os.path.join(out, "results.json"))
    r = run("--resume", out, "--no-progress")
    assert r.returncode == 0, r.stderr[-2000:]
    assert results(out) == reference_run


@pytest.mark.slow  # a subprocess run or a learning check
def test_sigint_checkpoints_and_exits_cleanly(reference_run, tmp_path):
    out = str(tmp_path / "interrupted")
    proc = start_and_wait(out, 3)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err[-2000:]
    assert "checkpoint saved" in err and "--resume" in err and "Traceback" not in err
    r = run("--resume", out, "--no-progress")
    assert r.returncode == 0, r.stderr[-2000:]
    assert results(out) == reference_run
    again = run("--resume", out)
    assert again.returncode == 2 and "has finished" in again.stderr




@pytest.mark.slow  # a subprocess run or a learning check
def test_a_folder_in_use_is_refused(reference_run, tmp_path):
    """A --resume (or a new run) on the folder of a run that is still going exits 2 naming the
    holder, before it reads a checkpoint: it would take the live run's half-written checkpoint
    for a damaged one and move it away. The lock goes with the process (here: it finishes)."""
    out = str(tmp_path / "live")
    proc = start_and_wait(out, 2)
    proc.send_signal(signal.SIGSTOP)  # holds the folder, whatever the machine's speed
    try:
        r = run("--resume", out, "--no-progress")
        assert r.returncode == 2, r.stderr[-2000:]
        assert f"in use by pid {proc.pid}" in r.stderr and "Traceback" not in r.stderr
        assert len(r.stderr.strip().splitlines()) == 1
        assert not os.path.exists(os.path.join(out, "damaged-checkpoints"))
        r = run(*FLAGS, "--out", out)
        assert r.returncode == 2 and "refusing to overwrite" in r.stderr
    finally:
        proc.send_signal(signal.SIGCONT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err[-2000:]
    assert results(out) == reference_run
    again = run("--resume", out)
    assert again.returncode == 2 and "has finished" in again.stderr


@pytest.mark.slow  # a subprocess run or a learning check
def test_second_signal_stops_at_once(reference_run, tmp_path):
    """End to end: two SIGTERMs give exit code 143, no traceback, and a run that resumes from its
    last good checkpoint to the uninterrupted run's numbers (where the second lands in the block
    depends on the machine's speed: the handler itself is checked below)."""
    out = str(tmp_path / "twice")
    proc = start_and_wait(out, 2)
    proc.send_signal(signal.SIGTERM)
    time.sleep(0.02)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 143, err[-2000:]
    assert "Traceback" not in err
    r = run("--resume", out, "--no-progress")
    assert r.returncode == 0, r.stderr[-2000:]
    assert results(out) == reference_run


SECOND_SIGNAL = """
import ctypes, os, signal, sys, threading, time, types
sys.path.insert(0, {experiments!r})
from harness import runner
s = types.SimpleNamespace(stop=None, script="run.py", resume_root=None, out="runs/x")
runner.install_signal_handlers(s)
libc = ctypes.CDLL(None)
mutex = ctypes.create_string_buffer(64)  # a pthread_mutex_t, zeroed: PTHREAD_MUTEX_INITIALIZER
held = threading.Event()
def hold():
    libc.pthread_mutex_lock(mutex)
    held.set()
    time.sleep(30)
def signal_twice():
    held.wait()
    print("signalled at", time.time(), file=sys.stderr, flush=True)
    os.kill(os.getpid(), signal.SIGTERM)
    for _ in range(500):
        if s.stop is not None:
            break
        time.sleep(0.01)
    print("first answered:", s.stop == signal.SIGTERM, file=sys.stderr, flush=True)
    os.kill(os.getpid(), signal.SIGTERM)
threading.Thread(target=hold, daemon=True).start()
threading.Thread(target=signal_twice, daemon=True).start()
held.wait()
libc.pthread_mutex_lock(mutex)  # the main thread waits inside C, as it does in XLA in a block
print("not stopped")
"""


@pytest.mark.slow  # a subprocess run or a learning check
def test_second_signal_handler_exits_with_one_line():
    """The handler alone, in a process of its own whose main thread waits inside C code (as it
    does inside XLA for a whole block with C physics, where a Python-level handler ran only when
    the block ended): the first signal is answered at once and asks for a stop after the block,
    the second exits at once (128 + signum) with one line that says how to resume."""
    code = SECOND_SIGNAL.format(experiments=EXPERIMENTS)
    r = subprocess.run([sys.executable, "-P", "-c", code], capture_output=True, text=True, timeout=120)
    done = time.time()
    assert r.returncode == 143, r.stderr
    t0 = float(r.stderr.split("signalled at ", 1)[1].split()[0])
    assert done - t0 < 8 and "not stopped" not in r.stdout  # not the 30 s wait
    assert "first answered: True" in r.stderr
    assert "Traceback" not in r.stderr
    assert "SIGTERM again: stopped now" in r.stderr
    assert "python experiments/run.py --resume runs/x" in r.stderr


@pytest.mark.slow  # a subprocess run or a learning check
def test_resume_bad_input(tmp_path):
    r = run("--resume", str(tmp_path / "nothing"))
    assert r.returncode == 2 and "no such folder" in r.stderr
    r = run("--resume", str(tmp_path))
    assert r.returncode == 2 and "no checkpoint found" in r.stderr
    r = run("--resume", str(tmp_path), "--steps", "10")
    assert r.returncode == 2 and "drop --steps" in r.stderr


# ------------------------------------------------------------------ in-process checks
def test_saved_q_loads_back_exactly(tmp_path):
    from brax.training.acme import running_statistics
    from mpqjax import checkpoint, q_network
    net = q_network.QNetwork(hidden=(5, 3))
    params = jax.vmap(lambda k: net.init(k, jnp.zeros(4), jnp.zeros(2)))(
        jax.random.split(jax.random.PRNGKey(0), 2))
    obs = jax.random.normal(jax.random.PRNGKey(1), (2, 6, 4)) * 3.0 + 1.0
    stats = jax.vmap(lambda o: running_statistics.update(
        running_statistics.init_state(jax.ShapeDtypeStruct((4,), jnp.float32)), o))(obs)
    rows = [{"grid_point": "g", "seed": 0}, {"grid_point": "g", "seed": 1}]
    path = str(tmp_path / "q.msgpack")
    checkpoint.save_q(path, params, net.hidden, rows, stats)
    got = checkpoint.load_q(path)
    assert got["hidden"] == (5, 3) and got["rows"] == rows
    jax.tree.map(lambda a, b: np.testing.assert_array_equal(np.asarray(a), b), params,
                 got["params"])
    x, a = obs[1, 0], jnp.ones(2)
    p1 = jax.tree.map(lambda v: v[1], got["params"])
    want = net.apply(jax.tree.map(lambda v: v[1], params), running_statistics.normalize(
        x, jax.tree.map(lambda v: v[1], stats)), a)
    np.testing.assert_allclose(net.apply(p1, (x - got["obs_mean"][1]) / got["obs_std"][1], a),
                               want, rtol=1e-6)
    np.testing.assert_allclose(got["obs_mean"], obs.mean(1), rtol=1e-5)
    checkpoint.save_q(path, params, net.hidden, rows)  # no normalisation: no statistics
    assert checkpoint.load_q(path)["obs_mean"] is None and checkpoint.load_q(path)["q_range"] is None
    q_range = np.array([[-12.5, 0.25], [-3.0, 1.0]], np.float32)  # --clip-q's, per trajectory
    checkpoint.save_q(path, params, net.hidden, rows, q_range=q_range)
    np.testing.assert_array_equal(checkpoint.load_q(path)["q_range"], q_range)


def test_saved_q_keeps_an_ensemble_and_the_error_network(tmp_path):
    """An adaptive-λ run's file: the heads, E, the error network and whether the rule had
    started, read back as written; a single network's file is as before (no ensemble field)."""
    from flax import serialization
    from mpqjax import checkpoint, model_error, q_ensemble
    ens = q_ensemble.QEnsemble(hidden=(5, 3), ensemble=3)
    err = model_error.error_network((5, 3))
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    params = jax.vmap(lambda k: ens.init(k, jnp.zeros(4), jnp.zeros(2)))(keys)
    err_params = jax.vmap(lambda k: err.init(k, jnp.zeros(4), jnp.zeros(2)))(keys)
    rows = [{"grid_point": "g", "seed": s} for s in (0, 1)]
    path = str(tmp_path / "q.msgpack")
    checkpoint.save_q(path, params, (5, 3), rows, ensemble=3, error_params=err_params,
                      ready=np.array([True, False]))
    got = checkpoint.load_q(path)
    assert got["ensemble"] == 3 and got["ready"].tolist() == [True, False]
    for want, have in ((params, got["params"]), (err_params, got["error_params"])):
        jax.tree.map(lambda a, b: np.testing.assert_array_equal(np.asarray(a), b), want, have)
    single = jax.tree.map(lambda x: x[:, 0], params)  # any [N, ...] tree
    checkpoint.save_q(path, single, (5, 3), rows)
    tree = serialization.msgpack_restore(open(path, "rb").read())
    assert set(tree) == {"params", "hidden", "rows"}
    assert checkpoint.load_q(path)["ensemble"] == 1 and checkpoint.load_q(path)["error_params"] is None


def test_weights_ignore_nan_and_inf_particles():
    s = jnp.array([jnp.nan, 2.0, jnp.inf, 1.0, -jnp.inf])
    w = mppi.weights(s, 0.5)
    assert bool(jnp.all(jnp.isfinite(w))) and float(jnp.sum(w)) == pytest.approx(1.0)
    np.testing.assert_array_equal(np.asarray(w)[[0, 2, 4]], 0.0)
    assert float(w[3]) > float(w[1]) > 0
    np.testing.assert_array_equal(mppi.weights(jnp.full(3, jnp.nan), 0.5), 0.0)
    want = -0.5 * np.log(np.mean(np.exp(-np.array([2.0, 1.0]) / 0.5)))  # finite ones only
    assert float(mppi.soft_min(s, 0.5)) == pytest.approx(want, rel=1e-5)


def _nan_step(model, s, a):
    # particles pushing right (a > 0.2) "blow up": their cost is NaN
    return s, jnp.where(a[0] > 0.2, jnp.nan, (a[0] - model) ** 2)


def test_plan_with_nan_particles():
    cfg = mppi.MPPIConfig(horizon=3, num_particles=64, action_dim=1)
    params = mppi.make_params(1, variance=0.5, temperature=0.05)
    plan = jax.jit(lambda k, m, mean: mppi.plan(k, cfg, params, mppi.MPPIState(mean), m,
                                                jnp.zeros(()), _nan_step))
    action, state, info = plan(jax.random.PRNGKey(0), 0.0, jnp.zeros((3, 1)))
    assert bool(jnp.all(jnp.isfinite(state.mean))) and np.isfinite(float(info.value))
    assert 0 < int(info.invalid) < 64 and not bool(info.all_invalid)
    assert float(action[0]) <= 0.2
    # every particle invalid: the mean is kept (then shifted) and the event is reported
    mean = jnp.full((3, 1), 0.9)
    action, state, info = plan(jax.random.PRNGKey(1), 0.0,
                               mean + 10.0)  # clipped to 1 > 0.2: all NaN
    assert bool(info.all_invalid) and int(info.invalid) == 64 and np.isnan(float(info.value))
    np.testing.assert_allclose(action, [10.9])
    np.testing.assert_allclose(state.mean[:2], 10.9)


def _toy_trainer(total_steps, eval_every):
    cfg = train.TrainConfig(mppi=mppi.MPPIConfig(horizon=2, num_particles=8), buffer_size=20,
                            batch_size=4, total_steps=total_steps, eval_every=eval_every,
                            eval_episodes=2, episode_length=10)
    return train.make_train(PointMass(), cfg)


def test_training_never_stores_a_nan_target():
    trainer = _toy_trainer(10, 5)
    # bias -1 gives the planner a massless point: every rollout divides by zero
    hp = train.make_hparams()._replace(bias=jnp.float32(-1.0))
    step = jax.jit(trainer.train_step)
    s = trainer.init(jax.random.PRNGKey(0), hp)
    for _ in range(6):
        s, m = step(s, hp)
    assert float(m.all_invalid) == 1.0 and int(s.buffer.size) == 0
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(s.q.params))


def _block(loss=1.0, target=10.0, cost=1.0, reward=-5.0):
    z = train.StepMetrics(*(jnp.zeros(2) for _ in train.StepMetrics._fields))
    mean = z._replace(loss=jnp.full(2, loss))
    mx = z._replace(target_abs=jnp.full(2, target), cost=jnp.full(2, cost))
    return train.BlockMetrics(mean, mx, jnp.full((2, 3), reward), jnp.zeros((2, 3), bool),
                              jnp.ones(2), jnp.ones((2, 3)), jnp.full(2, 8), jnp.ones((2, 4)))


def test_divergence_detection():
    assert train.diverged(_block(), 0.99) is None
    assert "loss is not finite" in train.diverged(_block(loss=np.nan), 0.99)
    assert "not finite" in train.diverged(_block(target=np.inf), 0.99)
    assert "validation reward" in train.diverged(_block(reward=np.nan), 0.99)
    # bound: 10 x max cost / (1 - gamma) = 10 x 1 / 0.01 = 1000
    assert train.diverged(_block(target=999.0), 0.99) is None
    assert "beyond" in train.diverged(_block(target=1001.0), 0.99)
    # costs near 0 (a task rewarding in [0, 1], cost = -reward): the task's cost scale is the floor
    assert "beyond" in train.diverged(_block(target=0.3, cost=1e-5), 0.99)
    assert train.diverged(_block(target=0.3, cost=1e-5), 0.99, cost_floor=1.0) is None
    assert "beyond" in train.diverged(_block(target=1001.0, cost=1e-5), 0.99, cost_floor=1.0)


def test_determinism_in_process():
    trainer = _toy_trainer(20, 10)
    hp = train.make_hparams()
    run = jax.jit(trainer.train)
    starts = evaluate.validation_starts(trainer.env, 2)
    a = run(jax.random.PRNGKey(3), hp, starts)
    b = run(jax.random.PRNGKey(3), hp, starts)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("make, words", [
    (lambda: mppi.MPPIConfig(horizon=0), "horizon must be an integer >= 1"),
    (lambda: mppi.MPPIConfig(num_particles=-2), "num_particles"),
    (lambda: mppi.MPPIConfig(value_mode="max"), "value_mode"),
    (lambda: mppi.make_params(1, variance=0.0), "variance must be in (0.0, inf)"),
    (lambda: mppi.make_params(1, temperature=-1.0), "temperature"),
    (lambda: mppi.make_params(1, filter_coeffs=(0.25, 0.8)), "filter_coeffs must have 3"),
    (lambda: mppi.make_params(1, lambda_=1.5), "lambda_ must be in [0.0, 1.0]"),
    (lambda: train.make_hparams(lambda_0=-0.1), "lambda_0 must be in [0.0, 1.0]"),
    (lambda: train.make_hparams(lambda_final=0.9, lambda_0=0.5), "lambda_final"),
    (lambda: train.make_hparams(variance=-1.0), "variance"),
    (lambda: train.make_hparams(filter_coeffs=(1.0,)), "filter_coeffs"),
    (lambda: train.make_hparams(bias=-1.0), "bias must be in (-1.0, inf)"),
    (lambda: train.TrainConfig(mppi=mppi.MPPIConfig(), buffer_size=32, batch_size=64),
     "buffer_size (32) must be >= batch_size (64)"),
    (lambda: train.TrainConfig(mppi=mppi.MPPIConfig(), eval_every=0), "eval_every"),
    (lambda: train.TrainConfig(mppi=mppi.MPPIConfig(), total_steps=10, eval_every=3),
     "multiple of eval_every"),
])
def test_configs_reject_out_of_range_values(make, words):
    with pytest.raises(ValueError) as e:
        make()
    assert words in str(e.value)
