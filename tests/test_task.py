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
