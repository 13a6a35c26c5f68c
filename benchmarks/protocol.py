#!/usr/bin/env python
"""Cost of the MPQ(λ) training program per real env step and of one validation, against the floor.

For each setting (seeds S, particles K, horizon H on cartpole) it compiles the vmapped training
program once (reported as compile time), then times, median of --repeats:

- ``step_ms``: one real env step of MPQ(λ) for all S seeds (plan on the biased model with Q at
  every horizon step, act in the true world, store the target, one Adam step), from a scan of
  --scan-steps steps, divided by their number;
- ``validation_s``: one validation of --eval-episodes episodes x 100 steps for all seeds;
- ``floor``: C MuJoCo ``mujoco.rollout`` (2 threads) of the same model steps, timed round-robin
  with the training program.

From these it predicts the wall time of the default protocol (100k steps + 26 validations) and
compares it with the floor for its model steps. Peak RSS of the process is reported at the end.

    python benchmarks/protocol.py                        # S = 1, 3, 8 at the paper's K = 60, H = 32
    python benchmarks/protocol.py --seeds 3 --particles 30 60 120 240 480 --horizon 32
    python benchmarks/protocol.py --seeds 3 --particles 60 --horizon 16 32 64
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 3, 8])
    p.add_argument("--particles", type=int, nargs="+", default=[60])
    p.add_argument("--horizon", type=int, nargs="+", default=[32])
    p.add_argument("--scan-steps", type=int, default=200, help="real steps per timed call")
    p.add_argument("--eval-episodes", type=int, default=30)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--no-validation", action="store_true", help="skip timing validations")
    p.add_argument("--out", default="benchmarks/results/protocol.json")
    args = p.parse_args(argv)
    if min(args.seeds + args.particles + args.horizon + [args.scan_steps, args.repeats]) < 1:
        print("protocol.py: error: sizes must be >= 1", file=sys.stderr)
        return 2

    import jax
    import jax.numpy as jnp
    import mpqjax.envs as envs
    from mpqjax import evaluate, mppi, train
    from planner_step import c_floor_fn, interleaved

    env = envs.make("cartpole")
    hp = train.make_hparams()
    starts = evaluate.validation_starts(env, args.eval_episodes)
    rows = []
    for S in args.seeds:
        for K in args.particles:
            for H in args.horizon:
                cfg = train.TrainConfig(mppi=mppi.MPPIConfig(horizon=H, num_particles=K),
                                        total_steps=100_000, eval_every=4000,
                                        eval_episodes=args.eval_episodes)
                trainer = train.make_train(env, cfg)
                keys = jax.random.split(jax.random.PRNGKey(0), S)
                state = jax.jit(jax.vmap(trainer.init, (0, None)))(keys, hp)

                def steps(st, h):
                    return jax.lax.scan(lambda c, _: trainer.train_step(c, h), st, None,
                                        length=args.scan_steps)[0]

                t0 = time.perf_counter()
                run = jax.jit(jax.vmap(steps, (0, None))).lower(state, hp).compile()
                compile_s = time.perf_counter() - t0
                state = jax.block_until_ready(run(state, hp))  # warm-up, fills the buffer
                # Round-robin with the C floor for the same model steps, so load drift on this
                # shared machine hits both alike.
                floor_call, pool = c_floor_fn(env, S * K, H, 2)
                reps = max(1, args.scan_steps // 20)
                medians = interleaved({"mpq": lambda: run(state, hp),
                                       "floor": lambda: [floor_call() for _ in range(reps)]},
                                      args.repeats)
                pool.close()
                step_s = medians["mpq"] / args.scan_steps
                floor_step = medians["floor"] / reps
                row = {"seeds": S, "particles": K, "horizon": H, "compile_s": compile_s,
                       "step_ms": 1e3 * step_s,
                       "model_steps_per_s": S * K * H / step_s}
                row["floor_step_ms"] = 1e3 * floor_step
                row["step_over_floor"] = step_s / floor_step
                if not args.no_validation:
                    fn = jax.vmap(lambda k, q: trainer.evaluate(k, q, jnp.float32(0.8), hp, starts))
                    t0 = time.perf_counter()
                    ev = jax.jit(fn).lower(keys, state.q.params).compile()
                    row["validation_compile_s"] = time.perf_counter() - t0
                    jax.block_until_ready(ev(keys, state.q.params))
                    t0 = time.perf_counter()
                    jax.block_until_ready(ev(keys, state.q.params))
                    val_s = time.perf_counter() - t0
                    row["validation_s"] = val_s
                    n_val = cfg.num_blocks + 1
                    model_steps = S * K * H * (cfg.total_steps + n_val * args.eval_episodes * 100)
                    predicted = cfg.total_steps * step_s + n_val * val_s
                    floor_total = model_steps * floor_step / (S * K * H)
                    row.update(protocol_predicted_s=predicted, protocol_model_steps=model_steps,
                               protocol_floor_s=floor_total, protocol_over_floor=predicted / floor_total)
                rows.append(row)
                msg = (f"S={S} K={K:4d} H={H:3d}: step {row['step_ms']:7.2f} ms "
                       f"({row['model_steps_per_s'] / 1e6:.2f} M model steps/s, "
                       f"{row['step_over_floor']:.2f}x C floor) | compile {compile_s:5.1f} s")
                if "validation_s" in row:
                    msg += (f" | validation {row['validation_s']:5.1f} s | protocol "
                            f"{row['protocol_predicted_s'] / 60:5.1f} min = "
                            f"{row['protocol_over_floor']:.2f}x floor")
                print(msg, flush=True)
    rss_gib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20
    print(f"peak RSS {rss_gib:.2f} GiB")
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as f:
        json.dump({"backend": jax.default_backend(), "cpu_count": os.cpu_count(),
                   "peak_rss_gib": rss_gib, "rows": rows}, f, indent=2)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    sys.exit(main())
