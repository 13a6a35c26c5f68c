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
  plus the task's JAX side (costs, observations).

``benchmarks/task_step.py``'s ``c`` row times that last one round-robin with the MJX variants.

    python benchmarks/c_backend_parts.py --env peg
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from task_step import PAPER  # noqa: E402  (the paper's K, H per task)


def median_ms(fn, repeats):
    import numpy as np
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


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
    parts = {
        "pool": median_ms(lambda: c._pool.rollout(model, c._datas, init, control,
                                                  control_spec=c._spec,
                                                  initial_warmstart=np.zeros((K, c.nv))),
                          args.repeats),
        "simulate": median_ms(lambda: c._simulate(model, q, v, ctrl, mocap), args.repeats),
        "host": median_ms(lambda: c._host(flat[None], q, v, ctrl, mocap), args.repeats),
    }
    import jax
    import jax.numpy as jnp

    def ready(fn, *a):
        return lambda: jax.block_until_ready(fn(*a))

    m = env.nominal_model()
    cb = jax.jit(jax.vmap(lambda q_, v_, a_, mo_: c.rollout(fields, q_, v_, a_, mo_)))
    parts["callback"] = median_ms(ready(cb, jnp.asarray(q), jnp.asarray(v), jnp.asarray(ctrl),
                                        jnp.asarray(mocap).reshape(K, H, -1, 3)), args.repeats)
    s0 = env.reset(jax.random.PRNGKey(0), m)
    acts = jax.random.uniform(jax.random.PRNGKey(1), (K, H, env.action_dim), minval=-1, maxval=1)
    full = jax.jit(jax.vmap(lambda a: env.rollout(m, s0, a)))
    parts["rollout"] = median_ms(ready(full, acts), args.repeats)
    print(f"{args.env} K={K} H={H} x{c.substeps} substeps, {c.nthread} threads: "
          + ", ".join(f"{k} {ms:.2f} ms" for k, ms in parts.items()))
    out = args.out or os.path.join("results", "benchmarks", f"c_backend_parts-{args.env}.json")
    os.makedirs(os.path.dirname(out) or ".", exist_ok=True)
    with open(out, "w") as fh:
        json.dump({"env": args.env, "particles": K, "horizon": H, "substeps": c.substeps,
                   "threads": c.nthread, "cpu_count": os.cpu_count(), "repeats": args.repeats,
                   "ms": parts}, fh, indent=2)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
