"""The task interface: what the planner, the trainer and the evaluator use of a task.

Any object with these members is a task (``typing.Protocol``: no base class needed);
``mpqjax.envs.base.Env`` implements them for MuJoCo models. The model error is the task's
``make_models(nominal, b)``: a function of the nominal model and a traced parameter, returning
the true world and the planner's model (the paper's case: masses scaled by (1 + b)). ``check``
is what ``train.make_train`` calls, so that a task missing a member or a config whose action
dimension is not the task's fails at once, in one line, not inside a traced ``plan``.
"""

from __future__ import annotations

from typing import Any, Optional, Protocol, runtime_checkable

import chex
import numpy as np


@runtime_checkable
class Task(Protocol):
    """Members (shapes: O = obs_dim, A = action_dim):

    obs_dim, action_dim: ints; action_low, action_high: [A] bounds of an action;
    success_steps: None (reward only) or the success condition's step count;
    nominal_model() -> model pytree; make_models(nominal, b) -> (true, biased), traceable in b;
    reset(key, model) -> state; step(model, state, action [A]) -> (state', cost []);
    observe(model, state) -> obs [O]; reward(cost) -> reward; in_success(model, state) -> bool [].
    Optional: ``dynamics`` (an ``mppi.Dynamics`` the planner prefers to ``step``) and
    ``success_rule`` ("consecutive" or "count").
    """

    obs_dim: int
    action_dim: int
    action_low: Any
    action_high: Any
    success_steps: Optional[int]

    def nominal_model(self) -> Any: ...

    def make_models(self, nominal: Any, bias: chex.Numeric) -> tuple[Any, Any]: ...

    def reset(self, key: chex.PRNGKey, model: Any) -> Any: ...

    def step(self, model: Any, state: Any, action: chex.Array) -> tuple[Any, chex.Array]: ...

    def observe(self, model: Any, state: Any) -> chex.Array: ...

    def reward(self, cost: chex.Array) -> chex.Array: ...

    def in_success(self, model: Any, state: Any) -> chex.Array: ...


MEMBERS = ("obs_dim", "action_dim", "action_low", "action_high", "success_steps",
           "nominal_model", "make_models", "reset", "step", "observe", "reward", "in_success")


def check(task: Any, action_dim: Optional[int] = None) -> None:
    """Raises TypeError naming the members ``task`` lacks, or ValueError for action bounds that
    are not [A] or an ``action_dim`` (a config's) that is not the task's."""
    missing = [m for m in MEMBERS if not hasattr(task, m)]
    if missing:
        raise TypeError(f"{type(task).__name__} is not a task: it lacks {', '.join(missing)} "
                        "(mpqjax.task.Task lists the members)")
    a = int(task.action_dim)
    for name in ("action_low", "action_high"):
        shape = np.shape(getattr(task, name))
        if shape != (a,):
            raise ValueError(f"{type(task).__name__}.{name} has shape {shape}; the task's "
                             f"action_dim is {a}, so it must be ({a},)")
    if action_dim is not None and int(action_dim) != a:
        raise ValueError(f"MPPIConfig.action_dim = {action_dim}, but {type(task).__name__} has "
                         f"action_dim = {a}")
