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
from brax.training.acme import running_statistics

from harness import cli, report
from harness.errors import UsageError
from mpqjax.mjx_patch import import_mjx

import_mjx(warp=False)  # the first MJX import of a script: without the Warp backend it never runs
from mpqjax import checkpoint, evaluate, mppi, train  # noqa: E402


@dataclasses.dataclass
class SavedRun:
    """One trajectory (grid point x seed) of a finished run, ready to plan."""

    config: dict          # results.json's config (run.py's settings)
    env: Any
    true_model: Any
    biased_model: Any
    starts: Any           # the run's validation starts, leaves [E, ...]
    lambda_final: float   # λ at the end of training (the grid point's)
    params: Any           # (Q's parameters, Q's input statistics or None)
    q_of: Callable        # params -> q_fn; so a program can take the parameters as an
    #                       argument and compile once for several snapshots of one run
    ready: bool = True    # adaptive λ: whether the rule had started (else λ = 1 everywhere)

    @property
    def q_fn(self) -> Callable:
        """(model, s, a) -> Qhat (or a QEstimate: adaptive λ), as the planner called it."""
        return self.q_of(self.params)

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


def load(folder: str, row: int = 0, step: int | None = None) -> SavedRun:
    """Trajectory ``row`` of the finished run in ``folder``; UsageError if it keeps no Q.

    The planner's Q is rebuilt by the trainer itself (``train.Trainer.q_fn`` of the run's own
    settings): a single network, an ensemble's mean, or with the adaptive λ the estimate whose
    errors set λ per horizon step, from the parameters ``q_final.msgpack`` keeps, or with
    ``step`` the snapshot after that env step's validation (a ``--keep-q-history`` run's
    ``q_history/STEP.msgpack``)."""
    paths = [os.path.join(folder, n) for n in ("results.json", report.Q_FILE)]
    for path in paths[:1] + ([paths[1]] if step is None else []):
        if not os.path.isfile(path):
            raise UsageError(f"{path}: no such file (a finished run folder, made since runs keep "
                             "their learned Q in q_final.msgpack)")
    if step is not None:
        check_history(folder, [step])
        paths[1] = os.path.join(folder, report.Q_HISTORY, f"{step}.msgpack")
    config = json.load(open(paths[0]))["config"]
    saved = checkpoint.load_q(paths[1])
    adaptive = config.get("lambda_rule", "schedule") == "adaptive"
    if adaptive and saved["error_params"] is None:
        raise UsageError(f"{paths[1]}: an adaptive-λ run from before q_final.msgpack kept the "
                         "error network, so its planner cannot be rebuilt; run it again")
    if not 0 <= row < len(saved["rows"]):
        raise UsageError(f"--row {row}: the run kept {len(saved['rows'])} trajectories")
    env = cli.make_env(config["env"], physics=config.get("physics") or "mjx")
    pick = lambda tree: jax.tree.map(lambda x: jnp.asarray(x[row]), tree)  # noqa: E731
    trainer = train.make_train(env, train.TrainConfig(
        mppi=mppi.MPPIConfig(horizon=config["horizon"], num_particles=config["particles"],
                             action_dim=env.action_dim),
        q_hidden=tuple(saved["hidden"]), buffer_size=config["buffer_size"],
        batch_size=config["batch_size"], total_steps=config["steps"],
        eval_every=config["eval_every"], eval_episodes=config["eval_episodes"],
        episode_length=config["episode_length"], normalize_obs=saved["obs_mean"] is not None,
        lambda_rule=config.get("lambda_rule", "schedule"), ensemble=saved["ensemble"],
        pessimistic_q=config.get("pessimistic_q", False),
        clip_q=saved["q_range"] is not None))
    params = pick(saved["params"])
    if adaptive:
        params = (params, pick(saved["error_params"]), jnp.asarray(saved["ready"][row]))
    if saved["q_range"] is not None:  # --clip-q: Q as the planner clipped it
        low, high = jnp.asarray(saved["q_range"][row])
        params = (params, (low, high))
    obs_stats = None
    if saved["obs_mean"] is not None:  # all that running_statistics.normalize reads
        mean, std = jnp.asarray(saved["obs_mean"][row]), jnp.asarray(saved["obs_std"][row])
        obs_stats = running_statistics.RunningStatisticsState(
            mean=mean, std=std, count=jnp.zeros(()), summed_variance=jnp.zeros_like(mean))
    q_of = lambda p: trainer.q_fn(*p)  # noqa: E731
    planner = (params, obs_stats)

    grid = config["grid"]
    point = grid[min(row // max(config["seeds"], 1), len(grid) - 1)]
    true_model, biased = env.make_models(env.nominal_model(), jnp.float32(point["bias"]))
    starts = evaluate.validation_starts(env, config["eval_episodes"], config["validation_seed"])
    ready = bool(saved["ready"][row]) if adaptive else True
    return SavedRun(config, env, true_model, biased, starts, point["lambda_final"], planner,
                    q_of, ready)


def check_history(folder: str, steps) -> None:
    """UsageError naming the first of ``steps`` (env steps) the run kept no Q snapshot at."""
    kept = history_steps(folder)
    gone = [s for s in steps if s not in kept]
    if gone:
        raise UsageError(f"{folder}: no Q kept at env step {gone[0]} (" + (
            f"kept: {', '.join(map(str, kept))}" if kept else
            "the run kept none: run it with --keep-q-history") + ")")


history_steps = report.q_history_steps
