#!/usr/bin/env python
"""Where the C physics backend's time goes: one K x H batch of a task, timed piecewise.

Every part simulates the same physics: the backend's host inputs for one planning batch (from
the task's reset state, K random action sequences), recorded from a first call of the planner's
program. Each part adds to the one before it, medians of --repeats:

- ``pool``: ``mujoco.rollout`` replaying the backend's own call on a fresh pool of its threads (its
  models, initial states, controls and warm starts; ``planner_step.replay_floor_fn``): the floor
  of these physics steps, what task_step.py's ``c_replay`` and protocol.py's ``replay_floor``
  time;
- ``simulate``: ``CPhysics._simulate``: the pool plus our NumPy preparation of its inputs;
- ``host``: ``CPhysics._host``, the whole host callback: plus broadcasting, finiteness checks,
  the model cache and the output arrays;
- ``callback``: ``jit(vmap(CPhysics.rollout))``: plus the ``pure_callback`` dispatch;
- ``rollout``: ``jit(vmap(env.rollout))`` from the task's reset state, what the planner calls:
  plus the task's JAX side (costs, the sensor's readings);
- ``rollout_args``: the same with the model and the start state passed as arguments of the
  compiled call, as ``benchmarks/task_step.py``'s ``c`` row calls it (the planner's own program
  holds them inside its scan);
- ``rollout_in_scan``: the same batch R = 10 times inside one compiled ``lax.scan`` with the
  model an argument, per batch: how the training program calls it (one callback per planning
  step);
- ``dispatch_in_scan``: JAX's host-call layer alone, a ``pure_callback`` with the batch's inputs
  and outputs whose host function only returns ready arrays, R = 10 times inside one compiled
  ``lax.scan``, per call: what ``rollout_in_scan`` pays besides the host function;
- ``floor_2t``: the generic floor, ``mujoco.rollout`` of as many physics steps with random
  controls from ``qpos0`` on 2 threads (task_step's ``c_2t``).

All parts are timed round-robin (``planner_step.interleaved``), so the machine's drifting load
hits them alike; the ratios to ``pool`` and to ``floor_2t`` are printed and written.

    python benchmarks/c_backend_parts.py --env peg
    python benchmarks/c_backend_parts.py --env playground:CheetahRun --particles 180  # 3 seeds x K
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from task_step import DMC, PAPER, PLAYGROUND  # noqa: E402  (the K, H per task)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--env", default="peg",
                   help=f"task: {', '.join(sorted(PAPER))} or {PLAYGROUND}<Name>")
    p.add_argument("--particles", type=int, default=None,
                   help="K [default: the paper's; a Playground task's: the dmc panel's]")
    p.add_argument("--horizon", type=int, default=None,
                   help="H [default: the paper's; a Playground task's: the dmc panel's]")
    p.add_argument("--repeats", type=int, default=20, help="timed calls per part (median)")
    p.add_argument("--out", default=None,
                   help="JSON output [default: results/benchmarks/c_backend_parts-ENV.json]")
    args = p.parse_args(argv)
    if args.env not in PAPER and not args.env.startswith(PLAYGROUND):
        p.error(f"unknown env {args.env}; valid: {', '.join(sorted(PAPER))}, {PLAYGROUND}<Name>")
    import jax
    import jax.numpy as jnp
    import numpy as np
    import mpqjax.envs as envs
    from mpqjax.c_physics import model_fields
    from planner_step import c_floor_fn, interleaved, replay_floor_fn, write_json

    K = args.particles or PAPER.get(args.env, DMC)[0]
    H = args.horizon or PAPER.get(args.env, DMC)[1]
    env = envs.make(args.env, physics="c")
    c = env._c
    m = env.nominal_model()
    fields = model_fields(m, env.c_fields)
    s0 = jax.jit(env.reset)(jax.random.PRNGKey(0), m)  # arrays (Playground's has floats)
    acts = jax.random.uniform(jax.random.PRNGKey(1), (K, H, env.action_dim), minval=-1, maxval=1)
    # Every part simulates the same physics: the host inputs of this one planning batch, recorded
    # from a program traced while the callback is wrapped (the timed programs are traced after).
    seen = {}
    host, simulate = c._host, c._simulate

    def record_host(*a, **kw):
        seen["host"] = ([np.array(x) for x in a], kw)
        return host(*a, **kw)

    def record_simulate(*a):
        seen["simulate"] = a
        return simulate(*a)

    c._host = record_host
    jax.block_until_ready(jax.jit(jax.vmap(lambda a: env.rollout(m, s0, a)))(acts))
    c._host, c._simulate = host, record_simulate
    host_args, host_kw = seen["host"]  # (fields, packed rows), leading batch axes
    host(*host_args, **host_kw)
    c._simulate = simulate
    sim_call = lambda: c._simulate(*seen["simulate"])  # noqa: E731
    pool, replay = replay_floor_fn(c, sim_call, c.nthread)
    calls = {
        "pool": pool,
        "simulate": sim_call,
        "host": lambda: c._host(*host_args, **host_kw),
    }
    # the batch's own start state, controls and mocap positions, unpacked from its host rows
    row = host_args[1].reshape(-1, host_args[1].shape[-1])
    steps, nq, nv = host_kw["steps"], c.nq, c.nv
    ctrl = row[:, nq + 2 * nv:nq + 2 * nv + steps * c.nu].reshape(-1, steps, c.nu)
    cb = jax.jit(jax.vmap(lambda a_, q_, v_, mo_: c.rollout(fields, q_, v_, a_, mo_),
                          in_axes=(0, None, None, None)))
    cb_args = (jnp.asarray(ctrl), jnp.asarray(row[0, :nq]), jnp.asarray(row[0, nq:nq + nv]),
               jnp.asarray(row[0, nq + 2 * nv + steps * c.nu:]).reshape(steps, c.nmocap, 3))
    calls["callback"] = lambda: cb(*cb_args)
    full = jax.jit(jax.vmap(lambda a: env.rollout(m, s0, a)))
    calls["rollout"] = lambda: full(acts)
    with_args = jax.jit(lambda m_, s_, a_: jax.vmap(lambda a: env.rollout(m_, s_, a))(a_))
    calls["rollout_args"] = lambda: with_args(m, s0, acts)
    # As inside the training program: the model an argument, R batches in one scan, per batch
    # (the same batch R times, so the physics stays the same).
    R = 10
    acts_r = jnp.broadcast_to(acts, (R,) + acts.shape)
    in_scan = jax.jit(lambda m_, s_, a_: jax.lax.scan(
        lambda tot, a: (tot + jnp.sum(jax.vmap(lambda x: env.rollout(m_, s_, x)[1])(a)), None),
        0.0, a_)[0])
    calls["rollout_in_scan"] = lambda: in_scan(m, s0, acts_r)
    # the real host call's inputs and output, the host function only returning a ready array
    ready = np.zeros(host(*host_args, **host_kw).shape, np.float32)
    out = jax.ShapeDtypeStruct(ready.shape, jnp.float32)
    dispatch = jax.jit(lambda *a: jax.lax.scan(  # inputs changed per call: none is hoisted
        lambda tot, i: (tot + jnp.sum(jax.pure_callback(
            lambda *_: ready, out, *[x + i for x in a])), None),
        0.0, jnp.arange(R, dtype=jnp.float32))[0])
    dispatch_args = [jnp.asarray(x) for x in host_args]
    calls["dispatch_in_scan"] = lambda: dispatch(*dispatch_args)
    calls["floor_2t"], floor = c_floor_fn(env, K, H * c.substeps, 2)
    for call in calls.values():  # compile and warm up
        jax.block_until_ready(call())
    parts = {k: 1e3 * v for k, v in interleaved(calls, args.repeats).items()}
    parts["rollout_in_scan"] /= R
    parts["dispatch_in_scan"] /= R
    floor.close()
    replay.close()
    ratios = {k: ms / parts["floor_2t"] for k, ms in parts.items() if k != "floor_2t"}
    over_pool = {k: ms / parts["pool"] for k, ms in parts.items() if k != "pool"}
    print(f"{args.env} K={K} H={H} x{c.substeps} substeps, {c.nthread} threads: "
          + ", ".join(f"{k} {ms:.2f} ms" for k, ms in parts.items()))
    print("over pool (the same physics): "
          + ", ".join(f"{k} {r:.2f}x" for k, r in over_pool.items()))
    print("over floor_2t: " + ", ".join(f"{k} {r:.2f}x" for k, r in ratios.items()))
    out = args.out or os.path.join("results", "benchmarks", f"c_backend_parts-{args.env}.json")
    write_json(out, {"env": args.env, "particles": K, "horizon": H, "substeps": c.substeps,
                     "threads": c.nthread, "repeats": args.repeats, "ms": parts,
                     "over_pool": over_pool, "over_floor_2t": ratios})
    return 0


if __name__ == "__main__":
    sys.exit(main())
