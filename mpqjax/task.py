"""The task interface: what the planner, the trainer and the evaluator use of a task.

Any object with these members is a task (``typing.Protocol``: no base class needed);
``mpqjax.envs.base.Env`` implements them for MuJoCo models. The model error is the task's
``make_models(nominal, b)``: a function of the nominal model and a traced parameter, returning
the true world and the planner's model (the paper's case: masses scaled by (1 + b));
``with_model_error`` gives any task another model error, a function of the nominal model and a
pytree of traced parameters. ``check``
is what ``train.make_train`` calls, so that a task missing a member or a config whose action
dimension is not the task's fails at once, in one line, not inside a traced ``plan``.
"""

from __future__ import annotations

from typing import Any, Callable, Optional, Protocol, runtime_checkable

import chex
import jax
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


class WithModelError:
    """``task`` with the planner's model ``model_error(nominal, params)``; see ``with_model_error``."""

    def __init__(self, task: Any, model_error: Callable[[Any, Any], Any]):
        self.task = task
        self.model_error = model_error

    def __getattr__(self, name):  # everything else is the task's own
        return getattr(self.task, name)

    def make_models(self, nominal: Any, params: Any) -> tuple[Any, Any]:
        biased = self.model_error(nominal, params)
        if getattr(self.task, "physics", "mjx") == "c":
            _check_c_fields(nominal, biased, tuple(getattr(self.task, "c_fields", ())))
        return nominal, biased


def with_model_error(task: Any, model_error: Callable[[Any, Any], Any]) -> WithModelError:
    """``task`` whose true world is its nominal model and whose planner's model is
    ``model_error(nominal, params)``: any traceable function of the nominal model and a pytree
    of float parameters, which ``train.make_hparams(bias=params)`` carries traced (so a sweep
    over them is one compile). The paper's model error is the special case of the tasks' own
    ``make_models``: one scalar b scaling masses by (1 + b). For example, masses and friction
    wrong by their own factors::

        def wrong(nominal, p):
            return nominal.tree_replace({
                "body_mass": nominal.body_mass * p["mass"],
                "body_subtreemass": nominal.body_subtreemass * p["mass"],
                "geom_friction": nominal.geom_friction * p["friction"]})

        task = with_model_error(task, wrong)
        hparams = train.make_hparams(bias={"mass": 0.5, "friction": 2.0})

    With C physics (``physics="c"``) only the task's ``c_fields`` reach C MuJoCo, so a model
    error that changes another ``mjx.Model`` field raises ValueError when traced instead of
    being silently ignored (fields are compared by identity: change them with
    ``tree_replace`` and leave the others as they are).
    """
    return WithModelError(task, model_error)


def _check_c_fields(nominal: Any, biased: Any, c_fields: tuple) -> None:
    import dataclasses
    from mujoco import mjx
    model_fields = {f.name for f in dataclasses.fields(mjx.Model)}
    changed = set()
    for (path, a), b in zip(jax.tree_util.tree_leaves_with_path(nominal),
                            jax.tree_util.tree_leaves(biased)):
        name = next((k.name for k in reversed(path) if isinstance(k, jax.tree_util.GetAttrKey)),
                    None)
        if a is not b and name in model_fields and name not in c_fields:
            changed.add(name)
    if changed:
        raise ValueError(f"the model error changes {', '.join(sorted(changed))}, which C physics "
                         f"does not receive (the task sends {', '.join(c_fields) or 'nothing'}); "
                         "use physics='mjx' or a task whose c_fields include them")
