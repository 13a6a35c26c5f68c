"""The experiment machinery shared by ``experiments/run.py`` and ``experiments/figures.py``.

One module per concern, each importing only modules above it (none of them loads JAX but
``runner`` and ``saved``, and ``status`` once it reads a checkpoint, which the scripts import once their input is checked):

- ``errors``: ``UsageError``, bad input (one line, exit code 2);
- ``cluster``: a run as several cooperating processes, and their supervisor;
- ``cli``: arguments, task defaults and every check of the input (before anything compiles);
- ``config``: ``RunConfig``, a run's settings frozen and typed once checked, and the migration
  of older progress records (the schema ``--resume`` reads);
- ``progress``: the progress record every checkpoint saves, grid points, method keys, curve rows;
- ``store``: output folders, checkpoints (with digests) and resume;
- ``report``: results.json, curves.csv, plots and the printed table;
- ``published``: published learning curves to set beside ours (JSON only);
- ``status``: how far a run or figure has got, read from its checkpoints (changing nothing);
- ``panels``: the paper's figures as programs of runs;
- ``figure_report``, ``parts``: a figure's files, and the merge of its parts;
- ``runner``: a run's ``Session`` (its ``Placement`` on devices, its ``Program``'s sizes and
  traced inputs, its ``Display``) and the methods (MPPI baselines, MPQ(λ) over seeds or a
  traced grid, PPO);
- ``saved``: a finished run's planner and learned Q read back, for diagnostics and rendering.

A *run* is one static setting (task, horizon, particles, sizes) and a *grid* of traced values
(λ0, λF, b), each run for every seed: all (grid x seeds) trajectories are one vmapped program.
``run.py`` is a run with a one-point grid; a figure is a list of runs.
"""
