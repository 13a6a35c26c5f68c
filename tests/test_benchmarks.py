"""The benchmarks' floors: the denominators of the overhead ratios docs/performance.md publishes.
(The replayed C MuJoCo floor is checked in test_c_physics.py.)"""

import os
import sys

import jax
import numpy as np
import pytest

from mpqjax import mppi, train

sys.path.insert(0, os.path.join(os.path.dirname(__file__), os.pardir, "benchmarks"))


S, K, H = 2, 3, 2


@pytest.fixture(scope="module")
def trained(cartpole):
    """A tiny trainer and its seeds' state after a few real steps, the buffer holding a
    minibatch (as protocol.py times from)."""
    from planner_step import warm_until_learning

    cfg = train.TrainConfig(mppi=mppi.MPPIConfig(horizon=H, num_particles=K), buffer_size=8,
                            batch_size=4, total_steps=8, eval_every=4, eval_episodes=1,
                            episode_length=4)
    trainer, hp = train.make_train(cartpole, cfg), train.make_hparams()
    state = jax.jit(jax.vmap(trainer.init, (0, None)))(
        jax.random.split(jax.random.PRNGKey(0), S), hp)
    outs = []
    run = jax.jit(jax.vmap(lambda st, h: trainer.train_steps(st, h, 2)[0], (0, None)))
    state = warm_until_learning(lambda *a: outs.append(run(*a)) or outs[-1], state, hp,
                                cfg.batch_size)
    return trainer, hp, state, outs


def test_warm_up_runs_until_every_buffer_holds_a_minibatch(trained):
    """2 real steps per call and a minibatch of 4: the first step stores no target (it has no
    successor yet), so 5 steps = 3 calls are needed; 2 calls would leave 3 rows and time steps
    that skip their Adam step. The env's state is the first call's (an episode's first steps,
    as training sees them), the learning state the last call's, the phase an episode start."""
    _, _, state, outs = trained
    assert len(outs) == 3
    np.testing.assert_array_equal(np.asarray(state.buffer.size), [5, 5])
    same = lambda a, b: jax.tree.map(np.testing.assert_array_equal, a, b)
    same(state.env_state, outs[0].env_state)
    same(state.buffer, outs[-1].buffer)
    same(state.q.params, outs[-1].q.params)
    np.testing.assert_array_equal(np.asarray(state.episode_step), [0, 0])


def test_learn_floor_is_the_trainers_update_chained(trained):
    """protocol.py's learn floor runs the trainer's own update ``steps`` times per seed, each from
    the last one's parameters: the same losses and parameters as calling it one step at a time
    (the oracle), the updates not skipped (positive losses) and the parameters moved."""
    from protocol import learn_floor_fn

    trainer, hp, state, _ = trained
    steps = 3
    total = float(learn_floor_fn(trainer, state, hp, steps)())
    update = jax.jit(lambda k, c, st: trainer._update_q(
        k, c, st.buffer, hp, trainer.lambda_at(st.step, hp), st.obs_stats))
    expected = 0.0
    for s in range(S):
        seed = jax.tree.map(lambda x: x[s], state)
        carry = (seed.q, seed.err)
        for k in jax.random.split(seed.key, steps):
            carry, loss, _ = update(k, carry, seed)
            assert float(loss) > 0.0
            expected += float(loss)
        moved = jax.tree.map(lambda a, b: float(np.max(np.abs(a - b))), carry[0].params,
                             seed.q.params)
        assert max(jax.tree.leaves(moved)) > 0.0
        expected += sum(float(np.sum(x)) for x in jax.tree.leaves(carry[0].params))
    np.testing.assert_allclose(total, expected, rtol=1e-5)


def test_world_floor_steps_each_seed_in_the_true_world(cartpole, trained):
    """protocol.py's world floor: ``steps`` chained true-world steps of each seed (its cost and
    observation consumed); the oracle steps the true model one seed and one step at a time."""
    from protocol import world_floor_fn

    _, hp, state, _ = trained
    steps = 3
    total = float(world_floor_fn(cartpole, state, hp, steps)())
    true, _ = cartpole.make_models(cartpole.nominal_model(), hp.bias)
    step = jax.jit(lambda x, a: (lambda y, c: (y, c, cartpole.observe(true, y)))(
        *cartpole.step(true, x, a)))
    expected = 0.0
    for s in range(S):
        x = jax.tree.map(lambda v: v[s], state.env_state)
        for i in range(steps):
            a = jax.random.uniform(jax.random.fold_in(jax.random.PRNGKey(2), i),
                                   (S, cartpole.action_dim), minval=-1.0, maxval=1.0)[s]
            x, cost, obs = step(x, a)
            expected += float(cost) + float(np.sum(obs))
    np.testing.assert_allclose(total, expected, rtol=1e-5)


def test_q_floor_evaluates_q_once_at_every_planned_state(cartpole, trained):
    """protocol.py's q_floor sums Qhat over S x K x (H + 1) states per step with the trained
    parameters: the same sum as the trainer's own q_fn called once per (seed, particle, horizon
    step), so the floor neither skips nor folds an evaluation (its traced zero leaves the states
    as they are)."""
    from protocol import q_floor_fn

    trainer, hp, state, _ = trained
    steps = 2
    total = float(q_floor_fn(trainer, cartpole, state, hp, S, K, H, steps)())
    _, biased = cartpole.make_models(cartpole.nominal_model(), hp.bias)
    values = []
    for i in range(steps):  # the floor's own draws, evaluated one at a time
        keys = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(1), i), S)
        for s in range(S):
            seed = jax.tree.map(lambda x: x[s], state)
            q_fn = trainer.q_fn(trainer.planner_q(seed), seed.obs_stats)
            acts = jax.random.uniform(keys[s], (K, H + 1, cartpole.action_dim), minval=-1.0,
                                      maxval=1.0)
            values += [float(q_fn(biased, seed.env_state, acts[k, h]))
                       for k in range(K) for h in range(H + 1)]
    assert len(set(values)) == len(values) == steps * S * K * (H + 1)  # all distinct
    np.testing.assert_allclose(total, sum(values), rtol=1e-5)


def test_c_physics_ab_loads_the_backend_of_an_earlier_commit():
    """c_physics_ab.py's baseline is mpqjax/c_physics.py as committed at --ref, loaded as a
    module of its own (not the installed one); a revision git does not know is named."""
    import c_physics_ab
    from mpqjax import c_physics

    ref = c_physics_ab.load_ref("HEAD")
    assert ref.CPhysics is not c_physics.CPhysics and ref.__name__ == "c_physics_ref"
    assert callable(ref.CPhysics.rollout) and callable(ref.model_fields)
    assert len(ref.COMMIT) == 40 and int(ref.COMMIT, 16) >= 0
    with pytest.raises(ValueError, match="'no-such-revision'"):
        c_physics_ab.load_ref("no-such-revision")
