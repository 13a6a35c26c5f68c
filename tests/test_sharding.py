"""Particles split over devices (``MPPIConfig.particle_axis``, ``mpqjax.sharding``) give the
plan and the training step of one device; the test process has 2 CPU devices (conftest)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mpqjax import mppi, q_network, sharding, train
from toy_env import PointMass


@pytest.fixture(scope="module")
def mesh():
    assert len(jax.devices()) >= 2, "conftest sets jax_num_cpu_devices = 2"
    return sharding.particle_mesh(jax.devices()[:2])


def _close(a, b, tol):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_allclose(np.asarray(x, np.float64), np.asarray(y, np.float64),
                                   rtol=tol, atol=tol)


@pytest.mark.parametrize("particles,zero", [(60, False), (61, False), (60, True)])
def test_split_plan_equals_one_device(cartpole, mesh, particles, zero):
    """Cartpole with a Q-network, lambda 0.9: even shares, a padded share (61 and 60 + the zero
    particle over 2 devices), 2 iterations; action, warm start and diagnostics."""
    _, biased = cartpole.make_models(cartpole.nominal_model(), -0.5)
    net = q_network.QNetwork()
    q_params = net.init(jax.random.PRNGKey(0), jnp.zeros(4), jnp.zeros(1))
    q_fn = lambda m, s, a: net.apply(q_params, cartpole.observe(m, s), a)
    cfg = mppi.MPPIConfig(horizon=8, num_particles=particles, zero_particle=zero, iterations=2)
    params = mppi.make_params(1, lambda_=0.9, temperature=0.5)
    start = cartpole.reset(jax.random.PRNGKey(1), None)

    def planner(c):
        return lambda k, s: mppi.plan(k, c, params, mppi.init(c), biased, s, cartpole.step, q_fn)

    one = jax.jit(planner(cfg))(jax.random.PRNGKey(2), start)
    split_cfg = dataclasses.replace(cfg, particle_axis=sharding.AXIS)
    split = jax.jit(sharding.replicated(planner(split_cfg), mesh))(jax.random.PRNGKey(2), start)
    _close(one, split, 1e-6)
    assert float(one[2].ess) > 1.5  # the weights are not degenerate, so the scores matter
    assert split[0].sharding.is_fully_replicated and len(split[0].sharding.device_set) == 2


def test_split_training_equals_one_device(mesh):
    """Five MPQ(lambda) steps on the point mass (plan, store, Adam step), 2 seeds vmapped."""
    env = PointMass()
    cfg = train.TrainConfig(mppi=mppi.MPPIConfig(horizon=3, num_particles=16), buffer_size=32,
                            batch_size=4, total_steps=20, eval_every=10, eval_episodes=2,
                            episode_length=10)
    hp = train.make_hparams(temperature=0.05, variance=0.5, discount=0.9, lambda_final=0.5)
    keys = jax.random.split(jax.random.PRNGKey(0), 2)

    def run(c, wrap):
        trainer = train.make_train(env, c)

        def steps(k):
            state = trainer.init(k, hp)
            return jax.lax.scan(lambda s, _: trainer.train_step(s, hp), state, None, length=5)

        return jax.jit(wrap(jax.vmap(steps)))(keys)

    one = run(cfg, lambda f: f)
    split_cfg = dataclasses.replace(
        cfg, mppi=dataclasses.replace(cfg.mppi, particle_axis=sharding.AXIS))
    split = run(split_cfg, lambda f: sharding.replicated(f, mesh))
    _close(one, split, 1e-5)
    assert float(np.max(np.asarray(one[1].loss))) > 0  # the Q-network was updated


def test_unbound_axis_is_an_error(cartpole):
    cfg = mppi.MPPIConfig(horizon=2, num_particles=4, particle_axis=sharding.AXIS)
    with pytest.raises(ValueError, match="particle_axis='particles'.*shard_map"):
        mppi.plan(jax.random.PRNGKey(0), cfg, mppi.make_params(1), mppi.init(cfg),
                  cartpole.nominal_model(), cartpole.reset(jax.random.PRNGKey(1), None),
                  cartpole.step)
