#!/usr/bin/env python
"""A figure's sweep as one program: cost per trajectory-step of G grid points x S seeds against
the S-seed program and against C MuJoCo's floor, all timed round-robin in one process.

experiments/figures.py runs a panel's curves (G traced λ / b values) vmapped with the seeds, as
harness/runner.py builds them: HParams with a leading [G x S] axis. This times, for each G of
--grid (G = 1 is the plain 3-seed run), on cartpole at K, H:

- ``traj_step_ms``: one real env step of MPQ(λ) (plan on the biased model with Q at every
  horizon step, act, store the target, one Adam step), from a scan of --scan-steps steps, divided
  by the steps and by the G x S trajectories;
- ``traj_validation_s``: one validation (--eval-episodes x 100 steps) per trajectory;
- ``floor``: ``mujoco.rollout`` (2 threads) of the same model steps (G x S x K sequences of H).

Every program and every floor is timed interleaved (``planner_step.interleaved``), so the ratios
hold on this shared machine. Particles split over --devices (default: all cores).

    python benchmarks/grid.py                       # G = 1, 5, 7; S = 3; K = 60; H = 32
    python benchmarks/grid.py --grid 1 7 --horizon 64
"""

from __future__ import annotations

import argparse
import os
import sys
import time


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--grid", type=int, nargs="+", default=[1, 5, 7], help="grid points G")
    p.add_argument("--seeds", type=int, default=3, help="seeds S per grid point")
    p.add_argument("--particles", type=int, default=60, help="particles K")
    p.add_argument("--horizon", type=int, default=32, help="horizon H")
    p.add_argument("--scan-steps", type=int, default=100, help="real steps per timed call")
    p.add_argument("--eval-episodes", type=int, default=30, help="episodes per validation")
    p.add_argument("--repeats", type=int, default=3, help="timed repeats (median reported)")
    p.add_argument("--devices", type=int, default=None,
                   help="devices to split the particles over [default: all cores]")
    p.add_argument("--out", default="results/benchmarks/grid.json", help="JSON output")
    args = p.parse_args(argv)
    if min(args.grid + [args.seeds, args.particles, args.horizon, args.scan_steps,
                        args.repeats, args.devices or 1]) < 1:
        print("grid.py: error: sizes must be >= 1", file=sys.stderr)
        return 2

    import jax
    from planner_step import (c_floor_fn, interleaved, split_variants, warm_until_learning,
                               write_json)
    variants, _ = split_variants(jax, args.devices)
    axis, wrap = variants.get("split", variants["one"])
    import jax.numpy as jnp
    import mpqjax.envs as envs
    from mpqjax import evaluate, mppi, train

    env = envs.make("cartpole")
    starts = evaluate.validation_starts(env, args.eval_episodes)
    S, K, H = args.seeds, args.particles, args.horizon
    cfg = train.TrainConfig(mppi=mppi.MPPIConfig(horizon=H, num_particles=K, particle_axis=axis),
                            total_steps=100_000, eval_every=4000, eval_episodes=args.eval_episodes)
    trainer = train.make_train(env, cfg)
    progs, evals, floors, pools, rows = {}, {}, {}, [], {}
    for G in args.grid:
        N = G * S
        finals = [0.95 - 0.45 * g / max(G - 1, 1) for g in range(G)]
        hp = jax.tree.map(lambda *x: jnp.stack(x), *[
            train.make_hparams(lambda_final=f) for f in finals for _ in range(S)])
        keys = jnp.concatenate([jax.random.split(jax.random.PRNGKey(0), S)] * G)
        state = jax.jit(wrap(jax.vmap(trainer.init)))(keys, hp)

        def steps(st, h):  # the training loop's own scan
            return trainer.train_steps(st, h, args.scan_steps)[0]

        t0 = time.perf_counter()
        run = jax.jit(wrap(jax.vmap(steps))).lower(state, hp).compile()
        compile_s = time.perf_counter() - t0
        state = warm_until_learning(run, state, hp, cfg.batch_size)  # at an episode's start
        fn = jax.vmap(lambda k, q, h: trainer.evaluate(k, q, jnp.float32(0.8), h, starts))
        t0 = time.perf_counter()
        ev = jax.jit(wrap(fn)).lower(keys, state.q.params, hp).compile()
        ev_compile_s = time.perf_counter() - t0
        jax.block_until_ready(ev(keys, state.q.params, hp))
        progs[G] = lambda run=run, state=state, hp=hp: run(state, hp)
        evals[G] = lambda ev=ev, keys=keys, q=state.q.params, hp=hp: ev(keys, q, hp)
        call, pool = c_floor_fn(env, N * K, H, 2)
        pools.append(pool)
        reps = max(1, args.scan_steps // 20)
        floors[G] = lambda call=call, reps=reps: [call() for _ in range(reps)]
        rows[G] = {"grid": G, "seeds": S, "trajectories": N, "particles": K, "horizon": H,
                   "compile_s": compile_s, "validation_compile_s": ev_compile_s, "reps": reps}
        print(f"G={G}: compiled in {compile_s:.1f} s (+ validation {ev_compile_s:.1f} s)",
              flush=True)
    calls = {f"train{G}": progs[G] for G in args.grid}
    calls.update({f"floor{G}": floors[G] for G in args.grid})
    med = interleaved(calls, args.repeats)
    val = interleaved({f"val{G}": evals[G] for G in args.grid}, max(1, args.repeats - 1))
    for pool in pools:
        pool.close()
    base = args.grid[0]
    for G in args.grid:
        r, N = rows[G], rows[G]["trajectories"]
        step_s = med[f"train{G}"] / args.scan_steps
        floor_s = med[f"floor{G}"] / r["reps"]
        r.update(step_ms=1e3 * step_s, traj_step_ms=1e3 * step_s / N, floor_step_ms=1e3 * floor_s,
                 step_over_floor=step_s / floor_s, validation_s=val[f"val{G}"],
                 traj_validation_s=val[f"val{G}"] / N)
    for G in args.grid:
        r, b = rows[G], rows[base]
        r["traj_step_vs_base"] = r["traj_step_ms"] / b["traj_step_ms"]
        r["traj_validation_vs_base"] = r["traj_validation_s"] / b["traj_validation_s"]
        print(f"G={G} ({r['trajectories']} trajectories): {r['traj_step_ms']:.2f} ms per "
              f"trajectory-step ({r['traj_step_vs_base']:.2f}x G={base}; {r['step_over_floor']:.2f}x "
              f"the C floor), validation {r['traj_validation_s']:.2f} s per trajectory "
              f"({r['traj_validation_vs_base']:.2f}x G={base}), compile {r['compile_s']:.1f} s")
    write_json(args.out, {"split": "split" in variants, "rows": list(rows.values())})
    return 0


if __name__ == "__main__":
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    sys.exit(main())
