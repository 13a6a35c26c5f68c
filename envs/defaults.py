"""The tasks' settings (the paper's MPPI table and learning details) as plain data.

Read without importing JAX or MuJoCo: the scripts check their input against these and print them
in ``--help`` before anything heavy loads; each task's class takes its ``defaults`` and
``episode_length`` from here, so the numbers are written once.
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class TaskDefaults:
    """The paper's per-task settings (MPPI table and learning details)."""

    horizon: int
    particles: int
    variance: float
    temperature: float
    filter_coeffs: tuple[float, float, float]
    step_size: float
    discount: float
    buffer_size: int
    batch_size: int
    bias: float
    lambda_0: float
    lambda_final: float
    total_steps: int
    eval_every: int
    eval_episodes: int
    ppo_steps: int
    ppo_eval_every: int
    ppo_preset: str = "mpqjax"  # a key of mpqjax.ppo.PRESETS
    # what the bias factor b does to the planner's model, and its valid range (low, high; None
    # = unbounded; low excluded unless bias_low_inclusive, as where it would zero a mass)
    bias_meaning: str = "the planner's masses x (1 + b)"
    bias_range: tuple = (-1.0, None)
    bias_low_inclusive: bool = False


CARTPOLE = TaskDefaults(
    horizon=32, particles=60, variance=0.45, temperature=0.1,
    filter_coeffs=(1.0, 0.0, 0.0), step_size=1.0, discount=0.99,
    buffer_size=1500, batch_size=64, bias=-0.5, lambda_0=1.0, lambda_final=0.75,
    total_steps=100_000, eval_every=4000, eval_episodes=30,
    ppo_steps=20_000_000, ppo_eval_every=40_000,
    bias_meaning="the planner's cart and pole masses x (1 + b)")

# peg with a noisy target sensor (b = -1: the planner's target at its reading); peg-mass and
# peg-v0 differ only where named in TASKS
PEG = TaskDefaults(
    horizon=20, particles=100, variance=0.25, temperature=0.1,
    filter_coeffs=(0.25, 0.8, 0.0), step_size=0.9, discount=0.99,
    buffer_size=3000, batch_size=64, bias=-1.0,
    lambda_0=1.0, lambda_final=0.85, total_steps=75_000, eval_every=3000,
    eval_episodes=30, ppo_steps=20_000_000, ppo_eval_every=40_000,
    bias_meaning="the planner's cost target sits at hole + (-b)(reading - hole); -1 = "
                 "noiseless-sensor model, 0 = exact target",
    bias_range=(-1.0, 0.0), bias_low_inclusive=True)

PEN = TaskDefaults(
    horizon=32, particles=100, variance=0.3, temperature=0.15,
    filter_coeffs=(0.25, 0.8, 0.0), step_size=1.0, discount=0.99,
    buffer_size=3000, batch_size=64, bias=1.0, lambda_0=1.0, lambda_final=0.85,
    total_steps=75_000, eval_every=3000, eval_episodes=30,
    ppo_steps=20_000_000, ppo_eval_every=40_000,
    bias_meaning="the planner's pen mass, inertia and friction x (1 + b)")

PEG_EPISODE_LENGTH = 75

# every registered task: (its defaults, its episode length)
TASKS = {
    "cartpole": (CARTPOLE, 100),
    "peg": (PEG, PEG_EPISODE_LENGTH),
    "peg-v0": (PEG, PEG_EPISODE_LENGTH),
    "peg-mass": (dataclasses.replace(  # a wrong peg mass x 2
        PEG, bias=1.0, bias_meaning="the planner's peg mass and inertia x (1 + b)",
        bias_range=(-1.0, None), bias_low_inclusive=False), PEG_EPISODE_LENGTH),
    "pen": (PEN, 75),
}


def of(name: str):
    """(TaskDefaults, episode length) of a registered task, options and all (``peg:walls=...``
    has peg's); None for a task that is not registered here (a Playground env's come with it)."""
    return TASKS.get(name.partition(":")[0])


def help_text(field: str) -> str:
    """``[task: cartpole 100000; peg, pen 75000]``: one field's default per task, equal values
    grouped, for ``--help``."""
    groups: dict = {}
    for name, (d, length) in TASKS.items():
        if name in ("peg-v0", "peg-mass"):
            continue  # peg's own, but for peg-mass's bias (in --bias's own help)
        value = length if field == "episode_length" else getattr(d, field)
        groups.setdefault(value, []).append(name)
    if len(groups) == 1:
        return f"[task: {next(iter(groups))}]"
    return "[task: " + "; ".join(f"{', '.join(n)} {v}" for v, n in groups.items()) + "]"


def bias_help() -> str:
    """``--bias``'s help: what b means on each task, its range and default."""
    def span(d):
        low, high = d.bias_range
        if high is None:
            return f"b {'>=' if d.bias_low_inclusive else '>'} {low:g}"
        return f"b in {'[' if d.bias_low_inclusive else '('}{low:g}, {high:g}]"
    return "; ".join(f"{name}: {d.bias_meaning}, {span(d)} [{d.bias:g}]"
                     for name, (d, _) in TASKS.items() if name != "peg-v0")
