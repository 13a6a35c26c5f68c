"""A finished run's planner, read back from its folder: the task, the models, the validation
starts and the learned Q that ``q_final.msgpack`` keeps, so diagnostics and rendered episodes
need no retraining (``experiments/weights.py``, ``experiments/render.py``)."""

from __future__ import annotations

import dataclasses
import json
import os
from typing import Any, Callable

import jax
import jax.numpy as jnp

from harness import cli
from harness.errors import UsageError
from mpqjax import checkpoint, evaluate, mppi, q_network


@dataclasses.dataclass
class SavedRun:
    """One trajectory (grid point x seed) of a finished run, ready to plan."""

    config: dict          # results.json's config (run.py's settings)
    env: Any
    true_model: Any
    biased_model: Any
    starts: Any           # the run's validation starts, leaves [E, ...]
    lambda_final: float   # λ at the end of training (the grid point's)
    q_fn: Callable        # (model, s, a) -> Qhat, as the planner called it

    def mppi(self, lambda_: float) -> tuple[mppi.MPPIConfig, mppi.MPPIParams]:
        """The run's MPPI configuration and parameters at ``lambda_``."""
        c, env = self.config, self.env
        config = mppi.MPPIConfig(horizon=c["horizon"], num_particles=c["particles"],
                                 action_dim=env.action_dim, iterations=c.get("iterations", 1),
                                 value_mode=c.get("value_mode", "softmin"))
        params = mppi.make_params(env.action_dim, variance=c["variance"],
                                  temperature=c["temperature"], step_size=c["step_size"],
                                  filter_coeffs=tuple(c["filter_coeffs"]), discount=c["discount"],
                                  lambda_=lambda_, action_low=env.action_low,
                                  action_high=env.action_high)
        return config, params


def load(folder: str, row: int = 0) -> SavedRun:
    """Trajectory ``row`` of the finished run in ``folder``; UsageError if it keeps no Q."""
    paths = [os.path.join(folder, n) for n in ("results.json", "q_final.msgpack")]
    for path in paths:
        if not os.path.isfile(path):
            raise UsageError(f"{path}: no such file (a finished run folder, made since runs keep "
                             "their learned Q in q_final.msgpack)")
    config = json.load(open(paths[0]))["config"]
    if config.get("lambda_rule", "schedule") != "schedule" or config.get("ensemble", 1) != 1:
        raise UsageError(f"{folder}: a run with --lambda-rule {config.get('lambda_rule')} and "
                         f"--ensemble {config.get('ensemble')} keeps a Q ensemble; this reads the "
                         "single-network runs of the paper's λ schedule")
    saved = checkpoint.load_q(paths[1])
    if not 0 <= row < len(saved["rows"]):
        raise UsageError(f"--row {row}: the run kept {len(saved['rows'])} trajectories")
    env = cli.make_env(config["env"], physics=config.get("physics") or "mjx")
    params = jax.tree.map(lambda x: jnp.asarray(x[row]), saved["params"])
    mean, std = saved["obs_mean"], saved["obs_std"]
    mean = None if mean is None else jnp.asarray(mean[row])
    std = None if std is None else jnp.asarray(std[row])
    network = q_network.QNetwork(hidden=saved["hidden"])

    def q_fn(model, s, a):
        obs = env.observe(model, s)
        return network.apply(params, obs if mean is None else (obs - mean) / std, a)

    grid = config["grid"]
    point = grid[min(row // max(config["seeds"], 1), len(grid) - 1)]
    true_model, biased = env.make_models(env.nominal_model(), jnp.float32(point["bias"]))
    starts = evaluate.validation_starts(env, config["eval_episodes"], config["validation_seed"])
    return SavedRun(config, env, true_model, biased, starts, point["lambda_final"], q_fn)
