"""The benchmarks' floors: the denominators of the overhead ratios docs/performance.md publishes.
(The replayed C MuJoCo floor is checked in test_c_physics.py.)"""

import os
import sys

import jax
import numpy as np

from mpqjax import mppi, train

sys.path.insert(0, os.path.join(os.path.dirname(__file__), os.pardir, "benchmarks"))


def test_q_floor_evaluates_q_once_at_every_planned_state(cartpole):
    """protocol.py's q_floor sums Qhat over S x K x (H + 1) states per step with the trained
    parameters: the same sum as the trainer's own q_fn called once per (seed, particle, horizon
    step), so the floor neither skips nor folds an evaluation (its traced zero leaves the states
    as they are)."""
    from protocol import q_floor_fn

    S, K, H, steps = 2, 3, 2, 2
    cfg = train.TrainConfig(mppi=mppi.MPPIConfig(horizon=H, num_particles=K), buffer_size=8,
                            batch_size=4, total_steps=8, eval_every=4, eval_episodes=1,
                            episode_length=4)
    trainer, hp = train.make_train(cartpole, cfg), train.make_hparams()
    state = jax.jit(jax.vmap(trainer.init, (0, None)))(
        jax.random.split(jax.random.PRNGKey(0), S), hp)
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
