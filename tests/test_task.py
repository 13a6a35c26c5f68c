"""The task interface (mpqjax.task): the built-in tasks implement it, and make_train refuses a
task that lacks a member or a config whose action dimension is not the task's, in one line,
before anything traces."""

import numpy as np
import pytest

from mpqjax import mppi, task, train
from toy_env import PointMass


def _config(action_dim):
    return train.TrainConfig(mppi=mppi.MPPIConfig(horizon=2, num_particles=4,
                                                  action_dim=action_dim),
                             buffer_size=8, batch_size=4, total_steps=4, eval_every=2,
                             eval_episodes=1, episode_length=4)


def test_a_task_is_anything_with_the_members():
    env = PointMass()
    assert isinstance(env, task.Task)
    task.check(env, 1)
    train.make_train(env, _config(1))  # accepted


def test_a_wrong_action_dimension_is_refused_up_front():
    with pytest.raises(ValueError, match="MPPIConfig.action_dim = 3, but PointMass has action_dim = 1"):
        train.make_train(PointMass(), _config(3))


def test_missing_members_and_bad_bounds_are_named():
    class Half:
        obs_dim, action_dim, success_steps = 2, 1, None
        action_low, action_high = np.zeros(1), np.ones(1)

        def step(self, model, s, a):
            return s, 0.0

    with pytest.raises(TypeError, match="lacks nominal_model, make_models, reset, observe, "
                                        "reward, in_success"):
        task.check(Half())
    env = PointMass()
    env.action_low = np.zeros(2)
    with pytest.raises(ValueError, match=r"action_low has shape \(2,\)"):
        task.check(env)


def _mass_error(nominal, p):
    """The paper's model error written as a user's: masses and inertia x p["scale"]."""
    return nominal.tree_replace({f: getattr(nominal, f) * p["scale"]
                                 for f in ("body_mass", "body_inertia", "body_subtreemass")})


def test_a_model_error_function_of_traced_parameters_is_the_papers_case_generalised():
    """with_model_error(cartpole, f) with f the (1 + b) scaling gives the task's own biased
    model exactly, the true world untouched; its parameters travel in HParams as a float32
    pytree, and a sweep over them compiles once."""
    import jax
    import mpqjax.envs as envs
    env = envs.make("cartpole", physics="mjx")
    wrapped = task.with_model_error(env, _mass_error)
    assert isinstance(wrapped, task.Task) and wrapped.action_dim == env.action_dim
    hp = train.make_hparams(bias={"scale": 0.5}, env=wrapped)
    assert hp.bias["scale"].dtype == np.float32
    nominal = env.nominal_model()
    fn = jax.jit(wrapped.make_models)
    true, biased = fn(nominal, hp.bias)
    _, paper = env.make_models(nominal, -0.5)
    for f in ("body_mass", "body_inertia", "body_subtreemass"):
        np.testing.assert_array_equal(getattr(biased, f), getattr(paper, f))
        np.testing.assert_array_equal(getattr(true, f), getattr(nominal, f))
    fn(nominal, train.make_hparams(bias={"scale": 2.0}).bias)
    assert fn._cache_size() == 1


def test_a_model_error_c_physics_would_not_see_is_refused():
    import jax.numpy as jnp
    import mpqjax.envs as envs
    env = envs.make("cartpole", physics="c")
    friction = lambda nominal, p: nominal.tree_replace(  # noqa: E731
        {"geom_friction": nominal.geom_friction * p})
    with pytest.raises(ValueError, match="changes geom_friction, which C physics does not"):
        task.with_model_error(env, friction).make_models(env.nominal_model(), jnp.float32(2.0))
    task.with_model_error(env, _mass_error).make_models(env.nominal_model(),
                                                        {"scale": jnp.float32(2.0)})


def test_traced_once_keeps_a_steps_trace_and_its_numbers():
    """envs.base.traced_once (Playground's step and reset): two call sites of the same types in
    one vmapped program trace the function once, the program computes what the direct calls
    compute, to the bit (the jaxpr is inlined), and a call on concrete arrays runs it as is."""
    import jax
    import jax.numpy as jnp

    from mpqjax.envs import base
    calls = []

    def step(m, s, a):
        calls.append(1)
        return jnp.sin(s * m) + a * jnp.cos(s), jnp.sum(s ** 2)

    kept = base.traced_once(step)
    m, s, a = jnp.float32(1.3), jnp.linspace(-1.0, 1.0, 12).reshape(4, 3), jnp.float32(0.2)
    twice = lambda fn: jax.jit(jax.vmap(lambda x: fn(m, fn(m, x, a)[0], a)))  # noqa: E731
    got = twice(kept)(s)
    assert len(calls) == 1
    want = twice(step)(s)
    for x, y in zip(got, want):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    calls.clear()
    eager = kept(m, s[0], a)
    assert len(calls) == 1 and isinstance(eager[1], jax.Array)
    np.testing.assert_array_equal(np.asarray(eager[1]), np.asarray(step(m, s[0], a)[1]))
