#!/usr/bin/env python
"""Where the C physics backend's time goes: one K x H batch of a task, timed piecewise.

Each part adds to the one before it, all called from Python (no JAX), medians of --repeats:

- ``pool``: ``mujoco.rollout.Rollout.rollout`` with the backend's own pool, datas, initial states
  and control layout (the floor the backend can reach; one model for every row);
- ``simulate``: ``CPhysics._simulate``: the pool plus our NumPy preparation of its inputs;
- ``host``: ``CPhysics._host``, the whole host callback: plus broadcasting, finiteness checks,
  the model cache and the output arrays;
- ``callback``: ``jit(vmap(CPhysics.rollout))``: plus the ``pure_callback`` dispatch;
- ``rollout``: ``jit(vmap(env.rollout))`` from the task's reset state, what the planner calls:
  plus the task's JAX side (costs, observations);
- ``rollout_args``: the same with the model and the start state passed as arguments of the
  compiled call, as ``benchmarks/task_step.py``'s ``c`` row calls it (the planner's own program
  holds them inside its scan: it does not pay the flattening of a whole ``mjx.Model`` per call);
- ``rollout_in_scan``: the same R = 10 times inside one compiled ``lax.scan`` with the model an
  argument, per batch: how the training program calls it (one callback per planning step);
- ``floor_2t``: ``mujoco.rollout`` of the same K x H x substeps physics steps on 2 threads (task_step's
  ``c_2t``, the target's floor).

All parts are timed round-robin (``planner_step.interleaved``), so the machine's drifting load
hits them alike; the ratios to ``floor_2t`` are printed and written.

    python benchmarks/c_backend_parts.py --env peg
"""

from __future__ import annotations

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from task_step import PAPER  # noqa: E402  (the paper's K, H per task)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--env", default="peg", choices=sorted(PAPER), help="task")
    p.add_argument("--particles", type=int, default=None, help="K [default: the paper's]")
    p.add_argument("--horizon", type=int, default=None, help="H [default: the paper's]")
    p.add_argument("--repeats", type=int, default=20, help="timed calls per part (median)")
    p.add_argument("--out", default=None,
                   help="JSON output [default: results/benchmarks/c_backend_parts-ENV.json]")
    args = p.parse_args(argv)
    import mujoco
    import numpy as np
    import mpqjax.envs as envs
    from mpqjax.c_physics import model_fields

    K = args.particles or PAPER[args.env][0]
    H = args.horizon or PAPER[args.env][1]
    env = envs.make(args.env, physics="c")
    c = env._c
    fields = model_fields(env.nominal_model(), env.c_fields)
    flat = np.concatenate([np.zeros(0, np.float32)]
                          + [np.ravel(np.asarray(v, np.float32)) for v in fields.values()])
    d = mujoco.MjData(c.mj_model)
    q = np.tile(d.qpos.astype(np.float32), (K, 1))
    v = np.zeros((K, c.nv), np.float32)
    ctrl = np.random.default_rng(0).uniform(-1, 1, (K, H, c.nu)).astype(np.float32)
    mocap = np.tile(c._mocap0.reshape(1, 1, -1).astype(np.float32), (K, H, 1))
    model = c._model_for(flat)
    c._simulate(model, q[:1], v[:1], ctrl[:1], mocap[:1])  # starts the pool
    steps = H * c.substeps + (1 if c.nsensordata else 0)
    init = np.tile(c._state0, (K, 1))
    control = np.zeros((K, steps, c._ncontrol))
    calls = {
        "pool": lambda: c._pool.rollout(model, c._datas, init, control, control_spec=c._spec,
                                        initial_warmstart=np.zeros((K, c.nv))),
        "simulate": lambda: c._simulate(model, q, v, ctrl, mocap),
        "host": lambda: c._host(flat[None], q, v, ctrl, mocap),
    }
    import jax
    import jax.numpy as jnp
    from planner_step import c_floor_fn, interleaved

    m = env.nominal_model()
    cb = jax.jit(jax.vmap(lambda q_, v_, a_, mo_: c.rollout(fields, q_, v_, a_, mo_)))
    cb_args = (jnp.asarray(q), jnp.asarray(v), jnp.asarray(ctrl),
               jnp.asarray(mocap).reshape(K, H, -1, 3))
    calls["callback"] = lambda: cb(*cb_args)
    s0 = env.reset(jax.random.PRNGKey(0), m)
    acts = jax.random.uniform(jax.random.PRNGKey(1), (K, H, env.action_dim), minval=-1, maxval=1)
    full = jax.jit(jax.vmap(lambda a: env.rollout(m, s0, a)))
    calls["rollout"] = lambda: full(acts)
    with_args = jax.jit(lambda m_, s_, a_: jax.vmap(lambda a: env.rollout(m_, s_, a))(a_))
    calls["rollout_args"] = lambda: with_args(m, s0, acts)
    # As inside the training program: the model an argument, R batches in one scan, per batch.
    R = 10
    acts_r = jax.random.uniform(jax.random.PRNGKey(2), (R, K, H, env.action_dim),
                                minval=-1, maxval=1)
    in_scan = jax.jit(lambda m_, s_, a_: jax.lax.scan(
        lambda tot, a: (tot + jnp.sum(jax.vmap(lambda x: env.rollout(m_, s_, x)[1])(a)), None),
        0.0, a_)[0])
    calls["rollout_in_scan"] = lambda: in_scan(m, s0, acts_r)
    calls["floor_2t"], floor = c_floor_fn(env, K, H * c.substeps, 2)
    for call in calls.values():  # compile and warm up
        jax.block_until_ready(call())
    parts = {k: 1e3 * v for k, v in interleaved(calls, args.repeats).items()}
    parts["rollout_in_scan"] /= R
    floor.close()
    ratios = {k: ms / parts["floor_2t"] for k, ms in parts.items() if k != "floor_2t"}
    print(f"{args.env} K={K} H={H} x{c.substeps} substeps, {c.nthread} threads: "
          + ", ".join(f"{k} {ms:.2f} ms" for k, ms in parts.items()))
    print("over floor_2t: " + ", ".join(f"{k} {r:.2f}x" for k, r in ratios.items()))
    out = args.out or os.path.join("results", "benchmarks", f"c_backend_parts-{args.env}.json")
    os.makedirs(os.path.dirname(out) or ".", exist_ok=True)
    with open(out, "w") as fh:
        json.dump({"env": args.env, "particles": K, "horizon": H, "substeps": c.substeps,
                   "threads": c.nthread, "cpu_count": os.cpu_count(), "repeats": args.repeats,
                   "ms": parts, "over_floor_2t": ratios}, fh, indent=2)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
