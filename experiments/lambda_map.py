#!/usr/bin/env python
"""Where the adaptive λ trusts the model and where the learned Q: a map over the state space.

For a finished adaptive-λ run (``--lambda-rule adaptive``; a run.py folder or a program folder of
a figure, made since ``q_final.msgpack`` keeps the error network), this evaluates the planner's
λ_i = σ_Q² / (σ_Q² + σ_M² + γ² V_{i+1}) (``mpqjax.adaptive_lambda.lambdas``) exactly as a
planning step computes it, from the rollout of a plan on the run's biased model, at every state
of a grid over one joint's angle and angular velocity (the other joints at rest at qpos0):

    λ_0 (the first step's weight: how much of the estimate is the model's), and the mean of λ_i
    over the horizon,

for the plan of zero actions (the planner's zero warm start). Writes a PNG of the two maps and
the grid's numbers as JSON beside it. With ``--steps``, the maps at several points of training,
one row each, from the Q a ``run.py --keep-q-history`` run kept after each validation (one
compile serves every snapshot: the parameters are the program's argument).

    python experiments/lambda_map.py results/adaptive-lambda-s0.2/h32-adaptive --out map.png
    python experiments/lambda_map.py RUN --steps 4000,12000,20000 --out maps.png

For the cartpole the default joint (the last) is the pole: θ = 0 upright, ±π hanging.
"""

from __future__ import annotations

import json
import os
import sys

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from harness import cli, errors  # noqa: E402  (light)


def grid_program(run, joint: int):
    """A compiled ``(planner params, angles [A], velocities [V]) -> (λ_0 [V, A], mean λ [V, A])``
    of the zero plan from each grid state, on ``run``'s biased model; ``run.params`` (or a
    snapshot's of the same run) is the argument."""
    import jax
    import jax.numpy as jnp
    from mpqjax import adaptive_lambda, mppi

    env = run.env
    config, params = run.mppi(run.lambda_final)
    start = jax.tree.map(lambda x: x[0], run.starts)
    zeros = jnp.zeros((config.horizon, env.action_dim), jnp.float32)

    def at(planner, angle, velocity):
        s = start._replace(qpos=jnp.zeros_like(start.qpos).at[joint].set(angle),
                           qvel=jnp.zeros_like(start.qvel).at[joint].set(velocity))
        _, est = mppi.rollout(run.biased_model, s, zeros, mppi.planner_dynamics(env),
                              run.q_of(planner))
        lam = adaptive_lambda.lambdas(est.log_var_q, est.log_var_m[:-1], params.discount)
        return lam[0], jnp.mean(lam)

    return jax.jit(jax.vmap(jax.vmap(at, (None, 0, None)), (None, None, 0)))


def lambda_grid(program, planner, angles, velocities):
    """(λ_0 [V, A], mean λ [V, A]) as NumPy, from ``grid_program``'s program."""
    import jax.numpy as jnp
    import numpy as np
    first, mean = program(planner, jnp.asarray(angles, jnp.float32),
                          jnp.asarray(velocities, jnp.float32))
    return np.asarray(first), np.asarray(mean)


def draw(path, angles, velocities, maps, title):
    """One row of two heat maps (λ_0, the horizon's mean λ) per entry of ``maps``: a list of
    (row title, λ_0 [V, A], mean λ [V, A])."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    height = 0.6 + 3.9 * len(maps)
    fig, axes = plt.subplots(len(maps), 2, figsize=(11, height), dpi=120, squeeze=False)
    extent = (angles[0], angles[-1], velocities[0], velocities[-1])
    for (label, first, mean), row in zip(maps, axes):
        for ax, values, name in ((row[0], first, "λ_0 (first step)"),
                                 (row[1], mean, "mean of λ_i over the horizon")):
            im = ax.imshow(values, origin="lower", aspect="auto", extent=extent, cmap="viridis",
                           vmin=0.0, vmax=1.0)
            ax.set_xlabel("joint angle (rad; 0 = upright for the cartpole's pole)")
            ax.set_ylabel("joint angular velocity (rad/s)")
            ax.set_title(f"{label}: {name}" if label else name, fontsize=10)
            fig.colorbar(im, ax=ax, label="λ: 1 = the model's estimate, 0 = the learned Q's")
    fig.suptitle(title, fontsize=9.5)
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.45 / height))  # the title above the first row's
    fig.savefig(path)
    plt.close(fig)


def main(argv=None) -> int:
    """Bad input (flags, a run that is not an adaptive one): one line, exit 2."""
    return errors.guard("lambda_map.py", _main, argv)


def _main(argv) -> int:
    p = cli.Parser(prog="lambda_map.py", description=__doc__.split("\n\n")[0])
    p.add_argument("run", help="a finished adaptive-λ run folder with q_final.msgpack")
    p.add_argument("--out", required=True, help="the PNG to write (must not exist); its numbers "
                   "go to the same name with .json")
    p.add_argument("--row", type=int, default=0,
                   help="which trajectory (grid point x seed) of the kept Q [default: 0]")
    p.add_argument("--joint", type=int, default=-1,
                   help="the joint whose angle and velocity span the map [default: the last]")
    p.add_argument("--size", type=int, default=61, help="grid points per axis [default: 61]")
    p.add_argument("--max-velocity", type=float, default=10.0,
                   help="the velocity axis spans ± this (rad/s) [default: 10]")
    p.add_argument("--steps", default=None, metavar="N,N,...|all",
                   help="maps at these env steps of training, a row each, from the Q the run "
                        "kept after those validations (run.py --keep-q-history), or 'all' of "
                        "them; a snapshot from before the rule started maps λ = 1 [default: the "
                        "final Q only]")
    args = p.parse_args(argv)
    data_path = os.path.splitext(args.out)[0] + ".json"
    for path in (args.out, data_path):
        if os.path.exists(path):
            raise cli.UsageError(f"{path} exists; refusing to overwrite it")
    if args.size < 2 or not args.max_velocity > 0:
        raise cli.UsageError("--size must be >= 2 and --max-velocity > 0")
    steps = parse_steps(args.steps)
    from harness import saved
    if steps == "all":
        steps = saved.history_steps(args.run)
        if not steps:
            raise cli.UsageError(f"{args.run}: the run kept no Q during training: run it with "
                                 "--keep-q-history")
    elif steps:
        saved.check_history(args.run, steps)  # all of them, before the first map is computed
    run = saved.load(args.run, args.row, steps[0] if steps else None)
    if run.config.get("lambda_rule") != "adaptive":
        raise cli.UsageError(f"{args.run}: not an adaptive-λ run (--lambda-rule "
                             f"{run.config.get('lambda_rule', 'schedule')}): its λ is the "
                             "schedule's, the same in every state")
    if not steps and not run.ready:
        raise cli.UsageError(f"{args.run}: the rule had not started when the run ended (its "
                             "buffer was never full), so λ = 1 in every state")
    state = joint_count(run)
    if state is None:
        raise cli.UsageError(f"{args.run}: the task's state has no qpos/qvel to set")
    import numpy as np
    joint = args.joint % state
    angles = np.linspace(-np.pi, np.pi, args.size)
    velocities = np.linspace(-args.max_velocity, args.max_velocity, args.size)
    program = grid_program(run, joint)
    head = {"run": args.run, "row": args.row, "joint": joint, "angles": angles.tolist(),
            "velocities": velocities.tolist()}
    what = (f"{run.config['env']}, H = {run.config['horizon']}, b = "
            f"{run.config['grid'][0]['bias']:g}, trajectory {args.row}: the adaptive λ of a "
            f"zero plan from each state (joint {joint}; the others at rest)")
    if not steps:
        first, mean = lambda_grid(program, run.params, angles, velocities)
        draw(args.out, angles, velocities, [("", first, mean)],
             f"{what}, after {run.config['steps']:,} training steps")
        with open(data_path, "w") as f:
            json.dump({**head, **summary(first, mean)}, f)
        print(f"λ_0 in [{first.min():.3f}, {first.max():.3f}], mean λ in [{mean.min():.3f}, "
              f"{mean.max():.3f}]; wrote {args.out} and {data_path}")
        return 0
    maps, rows = [], []
    for step in steps:
        snap = run if step == steps[0] else saved.load(args.run, args.row, step)
        first, mean = lambda_grid(program, snap.params, angles, velocities)
        label = f"env step {step:,}" + ("" if snap.ready else " (rule not started: λ = 1)")
        maps.append((label, first, mean))
        rows.append({"step": step, "ready": snap.ready, **summary(first, mean)})
        print(f"env step {step}: λ_0 in [{first.min():.3f}, {first.max():.3f}], mean λ in "
              f"[{mean.min():.3f}, {mean.max():.3f}]")
    draw(args.out, angles, velocities, maps, f"{what}, over training")
    with open(data_path, "w") as f:
        json.dump({**head, "maps": rows}, f)
    print(f"wrote {args.out} and {data_path}")
    return 0


def summary(first, mean) -> dict:
    """One map's numbers for the JSON: the two grids and their ranges."""
    return {"lambda_0": first.tolist(), "lambda_mean": mean.tolist(),
            "lambda_0_range": [float(first.min()), float(first.max())],
            "lambda_mean_range": [float(mean.min()), float(mean.max())]}


def parse_steps(text):
    """--steps: None (the final Q), "all", or ascending distinct env steps; UsageError else."""
    if text is None or text == "all":
        return text
    try:
        steps = [int(t) for t in text.split(",")]
    except ValueError:
        raise cli.UsageError(f"--steps {text}: env steps separated by commas, or 'all'") from None
    if any(s < 0 for s in steps) or len(set(steps)) != len(steps):
        raise cli.UsageError(f"--steps {text}: distinct env steps >= 0")
    return sorted(steps)


def joint_count(run):
    """The number of joints of the task's state (its qpos), or None if it has none."""
    import jax
    first = jax.tree.map(lambda x: x[0], run.starts)
    return int(first.qpos.shape[0]) if hasattr(first, "qpos") and hasattr(first, "qvel") else None


if __name__ == "__main__":
    sys.exit(main())
