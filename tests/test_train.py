"""Buffer, lambda schedule, the training step (practical and exact targets), recompiles, learning."""

import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import commands
from mpqjax import buffer as replay
from mpqjax import evaluate, mppi, schedule, train
from toy_env import PointMass


# ------------------------------------------------------------------ buffer and schedule
def test_buffer_fifo_and_valid_flag():
    buf = replay.init({"x": jnp.zeros(2), "y": jnp.zeros(())}, 3)
    add = jax.jit(replay.add)
    for i in range(5):
        buf = add(buf, {"x": jnp.full(2, i), "y": jnp.asarray(10.0 * i)}, True)
    buf = add(buf, {"x": jnp.full(2, 99.0), "y": jnp.asarray(99.0)}, False)  # skipped
    assert int(buf.size) == 3 and int(buf.insert) == 2
    np.testing.assert_array_equal(buf.data["y"], [30.0, 40.0, 20.0])  # rows 0,1 overwritten
    batch = replay.sample(jax.random.PRNGKey(0), buf, 200)
    assert set(np.asarray(batch["y"]).tolist()) == {20.0, 30.0, 40.0}
    part = replay.add(replay.init(jnp.zeros(()), 10), jnp.asarray(7.0))
    assert set(np.asarray(replay.sample(jax.random.PRNGKey(1), part, 50)).tolist()) == {7.0}


def test_lambda_schedule():
    T = 100_000
    lam = schedule.lambda_at(jnp.array([0, 25_000, T]), 1.0, 0.75, T)
    np.testing.assert_allclose(lam, [1.0, 1.0 / (1 + (1 / 0.75 - 1) * 0.5), 0.75], rtol=1e-6)
    assert bool(jnp.all(jnp.diff(schedule.lambda_at(jnp.arange(0, T, 1000), 1.0, 0.75, T)) <= 0))
    np.testing.assert_allclose(schedule.lambda_at(jnp.arange(5) * 1000, 0.8, 0.8, T), 0.8)
    np.testing.assert_allclose(schedule.lambda_at(jnp.arange(5), 0.0, 0.0, T), 0.0)


# ------------------------------------------------------------------ the training step
@pytest.fixture(scope="module")
def cart_run(cartpole):
    cfg = train.TrainConfig(mppi=mppi.MPPIConfig(horizon=4, num_particles=8), buffer_size=64,
                            batch_size=4, total_steps=24, eval_every=12, eval_episodes=2,
                            episode_length=10)
    trainer = train.make_train(cartpole, cfg)
    hp = train.make_hparams()
    starts = evaluate.validation_starts(cartpole, cfg.eval_episodes)
    fns = dict(init=jax.jit(trainer.init), step=jax.jit(trainer.train_step),
               block=jax.jit(trainer.train_block))
    return trainer, hp, starts, fns


def test_train_step_targets_and_resets(cart_run):
    trainer, hp, starts, fns = cart_run
    state = fns["init"](jax.random.PRNGKey(0), hp)
    s1, m1 = fns["step"](state, hp)
    assert int(s1.buffer.size) == 0  # the first transition waits for V(s_1)
    s2, m2 = fns["step"](s1, hp)
    assert int(s2.buffer.size) == 1
    # practical modification: y_0 = c_0 + gamma V(s_1)
    want = float(m1.cost) + 0.99 * float(m2.value)
    assert float(s2.buffer.data.target[0]) == pytest.approx(want, rel=1e-5)
    np.testing.assert_allclose(s2.buffer.data.obs[0], trainer.env.observe(None, state.env_state))
    for leaf in jax.tree.leaves((s2, m2)):
        assert bool(jnp.all(jnp.isfinite(leaf)))
    s = s2
    for _ in range(8):
        s, m = fns["step"](s, hp)
    # step 10 ended the first episode: new start, fresh warm start, last transition not stored
    assert int(s.episode_step) == 0 and int(s.step) == 10
    np.testing.assert_array_equal(s.env_state.qvel, 0.0)
    np.testing.assert_array_equal(s.plan_state.mean, 0.0)
    assert not bool(s.pending.valid) and int(s.buffer.size) == 9
    assert float(m.loss) > 0  # the Q-net is being trained once a batch is in the buffer
    assert 0.75 <= float(m.lambda_) < 1.0


def test_second_call_compiles_nothing(cart_run):
    trainer, hp, starts, fns = cart_run
    block = fns["block"]
    state = fns["init"](jax.random.PRNGKey(1), hp)
    same, m0 = block(state, hp, starts, jnp.bool_(False))  # the step-0 validation
    assert int(m0.step) == 0 and float(m0.eval_lambda) == 1.0
    for a, b in zip(jax.tree.leaves(same), jax.tree.leaves(state)):
        np.testing.assert_array_equal(a, b)  # no training happened
    state, m = block(state, hp, starts, jnp.bool_(True))
    assert int(m.step) == 12
    n = block._cache_size()
    other = train.make_hparams(lambda_0=0.9, lambda_final=0.8, bias=-0.3, temperature=0.2,
                               learning_rate=3e-4)
    state, m2 = block(state, other, starts, jnp.bool_(True))  # new floats, same program
    assert block._cache_size() == n == 1
    assert int(m2.step) == 24
    assert m2.eval_reward.shape == (2,) and bool(jnp.all(jnp.isfinite(m2.eval_reward)))
    assert float(m2.eval_lambda) == pytest.approx(0.8, rel=1e-5)
    np.testing.assert_array_equal(m2.eval_lambda_states, np.full(4, m2.eval_lambda))  # frozen λ_t


def test_vmap_over_seeds_matches_single_runs(cart_run):
    trainer, hp, starts, fns = cart_run
    keys = jax.random.split(jax.random.PRNGKey(2), 2)
    batched = jax.jit(jax.vmap(trainer.train_step, (0, None)))
    s = jax.vmap(trainer.init, (0, None))(keys, hp)
    sb, mb = batched(s, hp)
    for i in range(2):
        si, mi = fns["step"](jax.tree.map(lambda x: x[i], s), hp)
        np.testing.assert_allclose(mb.value[i], mi.value, rtol=1e-4)
        np.testing.assert_allclose(sb.env_state.qpos[i], si.env_state.qpos, rtol=1e-5, atol=1e-6)


def _count(jaxpr, name):
    """Equations of primitive ``name`` in a jaxpr and every jaxpr nested in it."""
    n = 0
    for eqn in jaxpr.eqns:
        n += eqn.primitive.name == name
        for v in eqn.params.values():
            for sub in (v if isinstance(v, (tuple, list)) else (v,)):
                inner = getattr(sub, "jaxpr", sub)
                if hasattr(inner, "eqns"):
                    n += _count(inner, name)
    return n


_RESET_BITS = """
import jax, numpy as np
import mpqjax.envs as envs
from mpqjax import mppi, train
cfg = train.TrainConfig(mppi=mppi.MPPIConfig(horizon=4, num_particles=8), buffer_size=64,
                        batch_size=4, total_steps=12, eval_every=12, episode_length=10)
trainer, hp = train.make_train(envs.make("cartpole"), cfg), train.make_hparams()
seeds = jax.vmap(trainer.init, (0, None))(jax.random.split(jax.random.PRNGKey(3), 2), hp)
runs = [jax.jit(jax.vmap(lambda s, p=p: trainer.train_steps(s, hp, 12, p)))(seeds)
        for p in (None, 0)]
for a, b in zip(*(jax.tree.leaves(r) for r in runs)):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
print(int(runs[1][0].step[0]), int(runs[1][0].episode_step[0]))
"""


def test_resets_only_at_episode_ends(cart_run):
    """train_steps with a known phase computes the next episode's start at episode ends only, and
    changes no number: 12 steps through an episode end (step 10) equal the every-step reset's
    (to the suite's rounding here, to the bit as runs compile: the next test); under vmap over
    seeds the reset stays a branch (a ``cond`` that the every-step path lacks); a state not at
    the phase it is told gets NaN where its episode ends, not a silent non-reset."""
    trainer, hp, _, fns = cart_run
    state = fns["init"](jax.random.PRNGKey(3), hp)
    want, _ = jax.jit(lambda s, h: trainer.train_steps(s, h, 12, None))(state, hp)
    got, m = jax.jit(lambda s, h: trainer.train_steps(s, h, 12, 0))(state, hp)
    assert m.cost.shape == (12,) and int(got.step) == 12 and int(got.episode_step) == 2
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
        np.testing.assert_allclose(a, b, rtol=1e-3, atol=1e-5)
    seeds = jax.vmap(trainer.init, (0, None))(jax.random.split(jax.random.PRNGKey(4), 2), hp)
    conds = [_count(jax.make_jaxpr(jax.vmap(lambda s, p=p: trainer.train_steps(s, hp, 12, p)))(
        seeds).jaxpr, "cond") for p in (None, 0)]
    assert conds[1] == conds[0] + 1
    off, _ = jax.jit(lambda s, h: trainer.train_steps(s, h, 12, 3))(state, hp)  # really phase 0
    assert bool(jnp.all(jnp.isnan(off.env_state.qpos)))


@pytest.mark.slow  # a subprocess
def test_resets_only_at_episode_ends_bit_identical():
    # as runs compile it: XLA's own fusion emitters (the suite's elemental ones round the
    # branch's and the every-step program's fusions differently)
    r = subprocess.run([sys.executable, "-P", "-c", _RESET_BITS],
                       env=commands.env(run_emitters=True), capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.split() == ["12", "2"]


# ------------------------------------------------------------------ toy env: exact targets, learning
def _toy(steps, **kw):
    env = PointMass()
    cfg = train.TrainConfig(mppi=mppi.MPPIConfig(horizon=2, num_particles=32), buffer_size=500,
                            batch_size=32, total_steps=steps, eval_every=steps // 4,
                            eval_episodes=8, episode_length=40, **kw)
    hp = train.make_hparams(lambda_0=1.0, lambda_final=1.0, discount=0.9, temperature=0.05,
                            variance=0.5, bias=-0.5)
    return env, train.make_train(env, cfg), hp, evaluate.validation_starts(env, 8)


def test_pessimistic_q_plans_with_the_largest_head():
    """--pessimistic-q: the planner's Q is max_e Qhat_e of the same heads (exactly), above their
    mean wherever the heads disagree; one head or the adaptive rule is refused."""
    env, mean_t, hp, _ = _toy(40, ensemble=3)
    _, max_t, _, _ = _toy(40, ensemble=3, pessimistic_q=True)
    params = mean_t.init(jax.random.PRNGKey(0), hp).q.params
    obs = jax.random.normal(jax.random.PRNGKey(1), (7, env.obs_dim))
    act = jax.random.normal(jax.random.PRNGKey(2), (7, env.action_dim))
    heads = mean_t.network.apply(params, obs, act)
    np.testing.assert_array_equal(max_t.q_value(params, obs, act), heads.max(-1))
    np.testing.assert_allclose(mean_t.q_value(params, obs, act), heads.mean(-1), rtol=1e-6)
    assert float(jnp.min(max_t.q_value(params, obs, act) - mean_t.q_value(params, obs, act))) > 0
    for bad in (dict(ensemble=1), dict(ensemble=3, lambda_rule="adaptive")):
        with pytest.raises(ValueError, match="pessimistic_q needs ensemble >= 2"):
            _toy(40, pessimistic_q=True, **bad)


def test_clip_q_plans_within_the_buffers_target_range():
    """--clip-q: the planner's Q is Qhat clipped to [lowest, highest] target among the filled
    rows (unfilled rows' zeros do not count; an empty buffer clips nothing); in a short run no
    target falls below min(the first target, c_min / (1 - γ)), c_min = 0 on the point mass, as
    ``train.target_range``'s docstring proves."""
    env, trainer, hp, _ = _toy(40, clip_q=True)
    s = trainer.init(jax.random.PRNGKey(0), hp)
    low, high = train.target_range(s.buffer)
    assert float(low) == -np.inf and float(high) == np.inf
    data = s.buffer.data._replace(target=s.buffer.data.target.at[:3].set(jnp.array([-4., 2., -1.])))
    low, high = train.target_range(s.buffer._replace(data=data, size=jnp.int32(3)))
    assert (float(low), float(high)) == (-4.0, 2.0)  # row 3's zero is not a target yet
    obs = jax.random.normal(jax.random.PRNGKey(1), (50, env.obs_dim)) * 30.0  # the state itself
    act = jax.random.normal(jax.random.PRNGKey(2), (50, env.action_dim))
    raw = trainer.q_value(s.q.params, obs, act)
    q_fn = trainer.q_fn((s.q.params, (jnp.float32(-0.05), jnp.float32(0.05))))
    np.testing.assert_array_equal(jax.vmap(lambda x, a: q_fn(None, x, a))(obs, act),
                                  jnp.clip(raw, -0.05, 0.05))
    assert float(jnp.max(jnp.abs(raw))) > 0.05  # the clip bites on these inputs
    step = jax.jit(trainer.train_step)
    for _ in range(35):
        s, _ = step(s, hp)
    targets = np.asarray(s.buffer.data.target[:int(s.buffer.size)])
    assert len(targets) > 30 and targets.min() >= min(targets[0], 0.0) - 1e-6
    for bad in (dict(exact_targets=True), dict(ensemble=5, lambda_rule="adaptive")):
        with pytest.raises(ValueError, match="clip_q needs the stored targets"):
            _toy(40, clip_q=True, **bad)


def test_exact_targets_recompute_by_planning():
    env, trainer, hp, starts = _toy(40, exact_targets=True)
    step = jax.jit(trainer.train_step)
    s = trainer.init(jax.random.PRNGKey(0), hp)
    for _ in range(35):
        s, m = step(s, hp)
    assert int(s.buffer.size) == 35  # every transition is stored, episode ends included
    np.testing.assert_allclose(s.buffer.data.next_state[0], s.buffer.data.obs[1], atol=1e-6)
    assert float(m.loss) > 0 and np.isfinite(float(m.loss))


def test_normalized_observations_use_the_running_statistics():
    """normalize_obs: the statistics are those of every true-world observation seen (NumPy mean
    and std of the states stepped through), Qhat reads (obs - mean) / std in the planner and the
    update, and without it the state carries no statistics."""
    env, trainer, hp, _ = _toy(40, normalize_obs=True)
    step = jax.jit(trainer.train_step)
    s = trainer.init(jax.random.PRNGKey(0), hp)
    seen = []
    for _ in range(38):  # one episode (40 steps); the buffer holds a batch from step 33 on
        seen.append(np.asarray(env.observe(trainer.models(hp)[0], s.env_state)))
        s, m = step(s, hp)
    seen = np.array(seen)
    stats = s.obs_stats
    assert int(np.asarray(stats.count)) == 38
    np.testing.assert_allclose(stats.mean, seen.mean(0), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(stats.std, np.maximum(seen.std(0), 1e-6), rtol=1e-3, atol=1e-5)
    obs, a = seen[:3], np.zeros((3, 1), np.float32)
    want = trainer.network.apply(s.q.params, (obs - seen.mean(0)) / seen.std(0), a)
    q = trainer.q_fn(s.q.params, stats)
    got = jax.vmap(lambda o, a: q(None, o, a), in_axes=(0, 0))
    np.testing.assert_allclose(got(jnp.asarray(obs), jnp.asarray(a)), want, rtol=1e-4)
    assert np.isfinite(float(m.loss)) and float(m.loss) > 0
    _, plain, _, _ = _toy(40)
    assert plain.init(jax.random.PRNGKey(0), hp).obs_stats is None


@pytest.mark.slow  # a subprocess run or a learning check
def test_mpq_learns_to_beat_biased_mppi():
    """A 2-step planner on a biased model is myopic; MPQ's learned terminal Q fixes that."""
    env, trainer, hp, starts = _toy(2000)
    _, metrics = jax.jit(jax.vmap(trainer.train, (0, None, None)))(
        jax.random.split(jax.random.PRNGKey(0), 2), hp, starts)
    final = np.asarray(metrics.eval_reward.mean(-1))[:, -1]
    base = train.make_train(env, train.TrainConfig(mppi=trainer.config.mppi, use_q=False,
                                                   eval_episodes=8, episode_length=40))
    biased = float(jax.jit(base.evaluate)(jax.random.PRNGKey(1), None, 1.0, hp, starts).reward.mean())
    assert biased < -3.0  # the baseline really is poor here ...
    assert np.all(final > biased + 0.5), (final, biased)  # ... and every MPQ seed beats it
    first = np.asarray(metrics.train.loss)[:, 1]
    last = np.asarray(metrics.train.loss)[:, -1]
    assert np.all(last < 0.1 * first)  # the Q regression converges
