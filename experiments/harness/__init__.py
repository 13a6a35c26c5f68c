"""The experiment machinery shared by ``experiments/run.py`` and ``experiments/figures.py``.

One module per concern:

- ``cli``: arguments, task defaults and every check of the input (before anything compiles);
- ``runner``: running the methods (MPPI baselines, MPQ(λ) over seeds or a traced grid, PPO);
- ``store``: output folders, checkpoints (with digests) and resume;
- ``report``: results.json, curves.csv, plots and the printed table.

A *run* is one static setting (task, horizon, particles, sizes) and a *grid* of traced values
(λ0, λF, b), each run for every seed: all (grid x seeds) trajectories are one vmapped program.
``run.py`` is a run with a one-point grid; a figure is a list of runs.
"""
