"""The progress record of a run and the names in it (no JAX: the scripts' checks and the
figures' totals read it before anything loads).

A run has one static setting (the program) and a grid of traced values (``GridPoint``: λ0, λF,
b). Its progress record (``new_progress``), saved in every checkpoint, holds the settings, the
grid, each finished method's summary, the MPQ(λ) validation history and the PPO seeds done; the
rows of curves.csv are read from it (``mpq_rows``, ``ppo_rows``), so a resumed run and an
uninterrupted one write the same numbers.
"""

from __future__ import annotations

import dataclasses
from typing import Optional

from harness.config import SCHEMA, RunConfig

# λ at a validation's states, per MPQ(λ) trajectory: the mean and the 10th, 50th and 90th
# percentiles over every step of its episodes (the adaptive rule's one-step λ, or the frozen λ_t
# of the schedule four times); validations recorded before they were logged have none
VAL_LAMBDA = ("val_lambda", "val_lambda_p10", "val_lambda_p50", "val_lambda_p90")
# a training block's planner value V(s_t) (mean) and largest |Q target| (max)
TRAIN_DIAGNOSTICS = ("train_value", "target_abs_max")
LABELS = {"mpq": "MPQ(λ)", "mppi-true": "MPPI (true model)", "mppi-biased": "MPPI (biased model)",
          "ppo": "PPO (true world)"}


@dataclasses.dataclass(frozen=True)
class GridPoint:
    """Traced values of one curve of a sweep; ``label`` names it (None: the run's only point)."""

    label: Optional[str]
    lambda_0: float
    lambda_final: float
    bias: float

    def as_dict(self):
        return dataclasses.asdict(self)


def default_grid(args) -> list[GridPoint]:
    return [GridPoint(None, args.lambda_0, args.lambda_final, args.bias)]


def mpq_key(point: GridPoint) -> str:
    return "mpq" if point.label is None else f"mpq:{point.label}"


def baseline_label(key: str, bias: float) -> str:
    """A baseline's label: it names b where the key does (several b in the grid)."""
    return LABELS[key.split(":")[0]] + ("" if ":" not in key else f", b = {bias:g}")


def baseline_specs(methods, grid) -> list[tuple[str, float]]:
    """[(method key, planner bias)] of the MPPI baselines: the true model once, the biased model
    at every distinct b of the grid."""
    out = []
    if "mppi-true" in methods:
        out.append(("mppi-true", 0.0))
    if "mppi-biased" in methods:
        biases = list(dict.fromkeys(p.bias for p in grid))
        for b in biases:
            out.append(("mppi-biased" if len(biases) == 1 else f"mppi-biased:b={b:g}", b))
    return out


def method_order(methods, grid) -> list[str]:
    """The method keys of a run in the order its results list them."""
    return ([k for k, _ in baseline_specs(methods, grid)]
            + ([mpq_key(p) for p in grid] if "mpq" in methods else [])
            + (["ppo"] if "ppo" in methods else []))


def new_progress(config: RunConfig, grid, has_success) -> dict:
    """A new run's progress record, schema ``config.SCHEMA`` (what ``harness.config.migrate``
    reads back, older records too)."""
    return {"format": SCHEMA, "config": config.to_dict(), "grid": [p.as_dict() for p in grid],
            "methods": {}, "rows": [], "timing": {}, "mpq_history": [], "ppo_done": {},
            "diverged": {}, "ckpt": 0, "has_success": has_success}


def grid_of(prog) -> list[GridPoint]:
    return [GridPoint(**p) for p in prog["grid"]]


def model_steps_validation(args, n_traj):
    """Model steps of one validation of ``n_traj`` trajectories (every episode plans each step)."""
    plan = (args.particles + 1) * args.horizon * args.iterations
    return n_traj * plan * args.eval_episodes * args.episode_length


def model_steps_mpq_block(args, n_traj):
    """Model steps of one training block and its validation (what the time is spent on)."""
    plan = (args.particles + 1) * args.horizon * args.iterations
    return n_traj * plan * args.eval_every + model_steps_validation(args, n_traj)


def model_steps_total(args, grid) -> float:
    """Model steps of the whole run (MPPI baselines + MPQ(λ)); PPO is not counted."""
    n_traj = args.seeds * len(grid)
    total = 0.0
    if "mpq" in args.methods:
        blocks = args.steps // args.eval_every
        total += model_steps_mpq_block(args, n_traj) * blocks + model_steps_validation(args, n_traj)
    n_base = len(baseline_specs(args.methods, grid))
    return total + model_steps_validation(args, n_base * args.seeds)


def model_steps_done(args, grid, prog) -> float:
    """Model steps of what a checkpoint's progress record ``prog`` holds as done: the finished
    baselines and MPQ(λ)'s validations (the first at step 0, each later one with its block)."""
    n_base = sum(k in prog["methods"] for k, _ in baseline_specs(args.methods, grid))
    done = model_steps_validation(args, n_base * args.seeds)
    history = prog["mpq_history"]
    if history:
        n_traj = args.seeds * len(grid)
        done += (model_steps_validation(args, n_traj)
                 + model_steps_mpq_block(args, n_traj) * (len(history) - 1))
    return done


def mpq_rows(prog):
    S = prog["config"]["seeds"]
    seeds = range(prog["config"]["seed"], prog["config"]["seed"] + S)
    rows = []
    for g, point in enumerate(grid_of(prog)):
        key = mpq_key(point)
        if key not in prog["methods"]:
            continue
        for h in prog["mpq_history"]:
            for si, seed in enumerate(seeds):
                i = g * S + si
                row = {"method": key, "seed": seed, "env_step": h["step"],
                       "reward": h["reward"][i], "lambda": h["lambda"][i],
                       "q_loss": h["q_loss"][i], "ess": h["ess"][i],
                       "train_cost": h["train_cost"][i]}
                for k in ("val_ess", *TRAIN_DIAGNOSTICS) + VAL_LAMBDA:  # absent from older records
                    if k in h:
                        row[k] = h[k][i]
                if prog.get("has_success"):
                    row["success_rate"] = h["success"][i]
                rows.append(row)
    return rows


def ppo_rows(prog):
    if "ppo" not in prog["methods"]:
        return []
    rows = [{"method": "ppo", "seed": int(seed), "env_step": st, "reward": r}
            for seed, run in prog["ppo_done"].items() for st, r in zip(run["steps"], run["reward"])]
    if prog.get("has_success"):
        rates = [r for run in prog["ppo_done"].values() for r in run["success"]]
        for row, rate in zip(rows, rates):
            row["success_rate"] = rate
    return rows
