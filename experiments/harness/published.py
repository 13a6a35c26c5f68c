"""Published learning curves to set beside ours: TD-MPC2's and its repository's DreamerV3 and SAC
on DeepMind Control (``experiments/data/dmc_published.json``: each entry's file and commit).

Their step axis is agent steps with an action repeat of 2 (the file's ``step_unit``), so
``control_steps`` converts it to the task's control steps, the unit our runs count. JSON only: no
JAX, no plotting.
"""

from __future__ import annotations

import json
import os

from harness.report import mean_se

PATH = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "data",
                    "dmc_published.json")
ACTION_REPEAT = 2
METHODS = ("TD-MPC2", "DreamerV3", "SAC")


def load() -> dict:
    with open(PATH) as f:
        return json.load(f)


def control_steps(agent_steps: int) -> int:
    """Their agent steps as the task's control steps (each agent step repeats its action)."""
    return ACTION_REPEAT * agent_steps


def summary(task: str, data: dict | None = None) -> dict:
    """{method: [(agent steps, mean, s.e.) at each published step]} of one task (TD-MPC2's
    name, e.g. ``cartpole-swingup``); a method the data lacks for it is absent. A seed's value
    is null where its file has no row at that step: the mean is over the seeds that have one."""
    data = data or load()
    out = {}
    for method, entry in data["tasks"].get(task, {}).items():
        seeds = list(entry["seeds"].values())
        out[method] = [(step, *mean_se([s[i] for s in seeds if s[i] is not None]))
                       for i, step in enumerate(data["steps"])]
    return out
