"""The Brax adapter steps exactly like our env, and a tiny Brax PPO run validates on the shared starts."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mpqjax import brax_env, evaluate, ppo


def test_adapter_steps_identically(cartpole):
    model = cartpole.nominal_model()
    adapter = brax_env.BraxEnv(cartpole, model)
    assert adapter.observation_size == 4 and adapter.action_size == 1
    key = jax.random.PRNGKey(3)
    b_state = jax.jit(adapter.reset)(key)
    ours = cartpole.reset(key, model)
    np.testing.assert_array_equal(b_state.pipeline_state.qpos, ours.qpos)
    step_b, step_ours = jax.jit(adapter.step), jax.jit(cartpole.step)
    rng = np.random.default_rng(0)
    for _ in range(20):
        a = jnp.asarray(rng.uniform(-1, 1, 1), jnp.float32)
        b_state = step_b(b_state, a)
        ours, cost = step_ours(model, ours, a)
        np.testing.assert_array_equal(b_state.pipeline_state.qpos, ours.qpos)
        np.testing.assert_allclose(b_state.obs, cartpole.observe(model, ours), rtol=1e-6, atol=1e-7)
        assert float(b_state.reward) == pytest.approx(-float(cost))
        assert float(b_state.done) == 0.0


def test_action_map_covers_the_actuator_range():
    class Box:
        action_low = np.array([-2.0, 0.0])
        action_high = np.array([2.0, 1.0])
    np.testing.assert_allclose(brax_env.to_env_action(Box, jnp.array([-1.0, 1.0])), [-2.0, 1.0])
    np.testing.assert_allclose(brax_env.to_env_action(Box, jnp.array([0.0, 0.0])), [0.0, 0.5])


@pytest.mark.slow  # a subprocess run or a learning check
def test_tiny_ppo_run_uses_the_shared_starts(cartpole):
    starts = evaluate.validation_starts(cartpole, 3)
    cfg = ppo.PPOConfig(num_envs=8, unroll_length=5, batch_size=8, num_minibatches=2)
    seen, validators = [], {}
    first = ppo.train(cartpole, cfg, 0, 160, 80, starts, 10, validators=validators)
    # a second seed of the run reuses the first one's traced validation
    res = ppo.train(cartpole, cfg, 1, 160, 80, starts, 10,
                    on_validation=lambda step, r: seen.append((step, r)), validators=validators)
    assert len(validators) == 1 and not np.array_equal(first.reward, res.reward)
    assert res.steps.tolist() == [0, 80, 160] and [s for s, _ in seen] == [0, 80, 160]
    assert res.reward.shape == (3, 3) and np.all(np.isfinite(res.reward))
    # the same validation code path as the planners: rerun it by hand on the final policy
    from brax.training.acme import running_statistics
    from brax.training.agents.ppo import networks as ppo_networks
    nets = ppo_networks.make_ppo_networks(
        4, 1, preprocess_observations_fn=running_statistics.normalize,  # normalize_observations
        policy_hidden_layer_sizes=cfg.policy_hidden, value_hidden_layer_sizes=cfg.value_hidden)
    policy = ppo_networks.make_inference_fn(nets)(res.params, deterministic=True)
    model = cartpole.nominal_model()
    ctrl = lambda k, c, s: (brax_env.to_env_action(cartpole, policy(cartpole.observe(model, s), k)[0]), c)
    again = evaluate.run_controller(jax.random.PRNGKey(0), cartpole, model, starts, 10, ctrl, ())
    np.testing.assert_allclose(again.reward, res.reward[-1], rtol=1e-4)  # deterministic policy
    assert ppo.asymptotic(res.reward.mean(-1), last=2) == pytest.approx(res.reward.mean(-1)[-2:].mean())
