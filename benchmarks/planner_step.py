#!/usr/bin/env python
"""One MPQ(λ) planning step against the bare MJX rollout of the same batch and C MuJoCo's floor.

For each batch (seeds S x particles K x horizon H on cartpole) it times, side by side in one process:

- ``mjx_rollout``: ``jit(vmap(scan(env.step)))`` over the S*K action sequences (physics + cost only);
- ``mppi``: one planning step without Q (sampling, rollout, weights, mean update), vmapped over S;
- ``mpq``: the same with the Q-network evaluated at every horizon step and the blended return;
- ``c_rollout_1t`` / ``c_rollout_2t``: ``mujoco.rollout`` of the same S*K*H model steps, 1 and 2 threads;
- ``mjx_data_rollout``: the bare rollout again, carrying the whole ``mjx.Data`` through the scan
  instead of the env's (qpos, qvel) state;
- ``mjx_rollout_stock`` / ``mpq_stock``: the bare rollout and the MPQ step with MJX's own small
  linear algebra (batched dots, LAPACK Cholesky) instead of ``mpqjax.small_linalg``'s
  elementwise arithmetic (on a CPU; elsewhere the two are the same program).

Every variant is timed round-robin (``interleaved``), so drifting load on a shared machine hits
them alike and the ratios stay meaningful.

Compile time (lower + compile) is reported apart from the steady state (median of --repeats).
Prints a table and writes JSON (--out).

    python benchmarks/planner_step.py                      # S = 1, 3; K = 60; H = 32
    python benchmarks/planner_step.py --seeds 1 3 8 --particles 60 240 --horizon 32
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time


def compile_all(fns):
    """{name: (fn, args)} -> {name: (compiled, args)} and {name: compile seconds}. A name
    ending in ``_stock`` is traced with MJX's own linear algebra (``mpqjax.small_linalg`` off)."""
    import jax
    from mpqjax import small_linalg
    out, secs = {}, {}
    for name, (fn, args) in fns.items():
        t0 = time.perf_counter()
        with small_linalg.forced(small_linalg.enabled() and not name.endswith("_stock")):
            compiled = jax.jit(fn).lower(*args).compile()
        secs[name] = time.perf_counter() - t0
        jax.block_until_ready(compiled(*args))  # warm-up
        out[name] = (compiled, args)
    return out, secs


def write_json(path: str, data: dict) -> None:
    """Writes a benchmark's result with the machine that made it (the CPU model from the OS, the
    core count, JAX's backend and devices), so that every timing names its machine."""
    import jax
    from mpqjax import sharding
    data = dict(data, machine={"cpu": sharding.cpu_model(), "cpu_count": os.cpu_count(),
                               "backend": jax.default_backend(),
                               "devices": [str(d) for d in jax.devices()]})
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w") as f:
        json.dump(data, f, indent=2)
    print(f"wrote {path}")


def warm_until_learning(run, state, hparams, batch_size):
    """The state to time the compiled training program ``run(state, hparams)`` (a scan of real
    steps, vmapped over seeds) from: its first run's (the warm-up), put back at an episode's
    first step, the phase ``train_steps`` compiled for (the episode under way just runs on: the
    same cost per step), with the learning state (buffer, Qhat, the error network, the
    observation statistics) of as many further runs as every seed's buffer needs to hold
    ``batch_size`` rows. The train step skips Qhat's update below a minibatch, so a program
    timed from an emptier buffer would time steps without their Adam step; the env's states
    stay those of one episode's first steps, as in training (peg's episodes are 75 steps: a
    run of 90 would time states past its episode's end, which training never visits)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    def again(st):
        st = jax.block_until_ready(run(st, hparams))
        return st._replace(episode_step=jnp.zeros_like(st.episode_step))

    first = state = again(state)
    while int(np.min(state.buffer.size)) < batch_size:
        state = again(state)
    return first._replace(buffer=state.buffer, q=state.q, err=state.err,
                          obs_stats=state.obs_stats)


def interleaved(calls, repeats):
    """Median seconds of each zero-argument callable, timed round-robin so that the machine's
    drifting load hits every variant alike (this CPU is shared: ratios, not absolutes)."""
    import jax
    times = {name: [] for name in calls}
    for _ in range(repeats):
        for name, call in calls.items():
            t0 = time.perf_counter()
            jax.block_until_ready(call())
            times[name].append(time.perf_counter() - t0)
    return {name: statistics.median(t) for name, t in times.items()}


def split_variants(jax, devices):
    """({"one": (None, identity)} plus, with more than one device, {"split": (axis, wrap)}: the
    particle axis name for ``MPPIConfig`` and the ``shard_map`` wrapper of ``mpqjax.sharding``;
    the split's mesh, or None).

    Call before JAX starts its backends: on a CPU it makes ``devices`` (default: all cores) JAX
    devices.
    """
    from mpqjax import sharding
    sharding.use_cpu_cores(devices)
    n = min(devices or len(jax.local_devices()), len(jax.local_devices()))
    variants, mesh = {"one": (None, lambda fn: fn)}, None
    if n > 1:
        mesh = sharding.particle_mesh(jax.local_devices()[:n])
        variants["split"] = (sharding.AXIS, lambda fn: sharding.replicated(fn, mesh))
    return variants, mesh


def c_floor_fn(env, n_seq, horizon, nthread):
    """A zero-argument callable running ``mujoco.rollout`` of n_seq x horizon model steps, and
    the Rollout object to close afterwards."""
    import mujoco
    import numpy as np
    from mujoco import rollout

    m = env.mj_model
    datas = [mujoco.MjData(m) for _ in range(nthread)]
    nstate = mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    state0 = np.zeros((n_seq, nstate))
    mujoco.mj_getState(m, datas[0], state0[0], mujoco.mjtState.mjSTATE_FULLPHYSICS)
    state0[:] = state0[0]
    ctrl = np.random.default_rng(0).uniform(-1, 1, (n_seq, horizon, m.nu))
    r = rollout.Rollout(nthread=nthread)
    call = lambda: r.rollout(m, datas, state0, ctrl)
    call()
    return call, r


def replay_floor_fn(cphysics, run, nthread=2):
    """The floor of exactly the physics a C-backend program simulates: ``run()`` once while
    recording every ``mujoco.rollout`` call that ``cphysics`` (an ``mpqjax.c_physics.CPhysics``
    whose pool has started) makes, then a zero-argument callable replaying all of them on a
    fresh ``nthread`` pool (same models, initial states, controls and warm starts), and that
    pool to close afterwards.

    A generic floor (``c_floor_fn``: random controls from ``qpos0``) misses the cost of the
    states a policy actually visits: a peg in contact with the hole's walls costs C MuJoCo's
    solver more than an arm swinging in free space. This one is "mujoco.rollout of the same
    physics steps" to the letter; what it leaves out of the program's time is our overhead.
    """
    import jax
    import mujoco
    from mujoco import rollout

    pool, records = cphysics._pool, []
    if pool is None:
        raise ValueError("call the program once first: the C thread pool starts lazily")

    class Recorder:  # stands in for the pool during one call
        def rollout(self, models, datas, init, control, **kw):
            records.append((models, init.copy(), control.copy(), kw))
            return pool.rollout(models, datas, init, control, **kw)

    cphysics._pool = Recorder()
    try:
        jax.block_until_ready(run())
    finally:
        cphysics._pool = pool
    r = rollout.Rollout(nthread=nthread)
    datas = [mujoco.MjData(cphysics.mj_model) for _ in range(nthread)]

    def call():
        for models, init, control, kw in records:
            r.rollout(models, datas, init, control, **kw)

    call()
    return call, r


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 3], help="seed batch sizes S")
    p.add_argument("--particles", type=int, nargs="+", default=[60], help="particles K")
    p.add_argument("--horizon", type=int, nargs="+", default=[32], help="horizons H")
    p.add_argument("--repeats", type=int, default=30, help="timed repeats (median reported)")
    p.add_argument("--devices", type=int, default=None,
                   help="also time the MPQ step and the bare rollout with the particles split "
                        "over this many devices (CPU: cores made devices) [default: all cores]; "
                        "1 = one device only")
    p.add_argument("--out", default="results/benchmarks/planner_step.json", help="JSON output")
    args = p.parse_args(argv)
    if min(args.seeds + args.particles + args.horizon + [args.repeats, args.devices or 1]) < 1:
        print("planner_step.py: error: sizes must be >= 1", file=sys.stderr)
        return 2

    import jax
    variants, mesh = split_variants(jax, args.devices)
    import dataclasses
    import jax.numpy as jnp
    import mpqjax.envs as envs
    from mpqjax import mppi, q_network
    from mpqjax.envs.base import mjx_step

    env = envs.make("cartpole")
    true_model, biased = env.make_models(env.nominal_model(), -0.5)
    net = q_network.QNetwork()
    q_params = net.init(jax.random.PRNGKey(0), jnp.zeros(4), jnp.zeros(1))
    q_fn = lambda model, s, a: net.apply(q_params, env.observe(model, s), a)
    rows = []
    for S in args.seeds:
        for K in args.particles:
            for H in args.horizon:
                cfg = mppi.MPPIConfig(horizon=H, num_particles=K, action_dim=1)
                params = mppi.make_params(1, lambda_=0.9)
                starts = jax.vmap(lambda k: env.reset(k, None))(jax.random.split(jax.random.PRNGKey(1), S))
                plan_states = jax.vmap(lambda _: mppi.init(cfg))(jnp.arange(S))
                keys = jax.random.split(jax.random.PRNGKey(2), S)
                actions = jax.random.uniform(jax.random.PRNGKey(3), (S, K, H, 1), minval=-1, maxval=1)

                def bare(states, acts):
                    def one(s, a_seq):
                        return jax.lax.scan(lambda c, a: env.step(biased, c, a), s, a_seq)[1]
                    return jax.vmap(lambda s, a: jax.vmap(one, (None, 0))(s, a))(states, acts)

                data0 = env._data

                def bare_data(states, acts):
                    step = mjx_step()

                    def one(s, a_seq):
                        d = data0.replace(qpos=s.qpos, qvel=s.qvel)

                        def body(d, a):
                            return step(biased, d.replace(ctrl=a)), d.qpos[0]
                        return jax.lax.scan(body, d, a_seq)[1]
                    return jax.vmap(lambda s, a: jax.vmap(one, (None, 0))(s, a))(states, acts)

                def plan(use_q, c=cfg):
                    def f(ks, ps, states):
                        return jax.vmap(lambda k, p_, s: mppi.plan(
                            k, c, params, p_, biased, s, env.step, q_fn if use_q else None))(
                                ks, ps, states)
                    return f

                fns = {
                    "mjx_rollout": (bare, (starts, actions)),
                    # a new function object: JAX caches a trace per function, not per switch
                    "mjx_rollout_stock": (lambda *a: bare(*a), (starts, actions)),
                    "mjx_data_rollout": (bare_data, (starts, actions)),
                    "mppi": (plan(False), (keys, plan_states, starts)),
                    "mpq": (plan(True), (keys, plan_states, starts)),
                    "mpq_stock": (plan(True), (keys, plan_states, starts))}
                if "split" in variants:
                    from jax.sharding import PartitionSpec as P
                    axis, wrap = variants["split"]
                    # The bare rollout, its K sequences divided between the devices.
                    fns["mjx_rollout_split"] = (jax.shard_map(
                        bare, mesh=mesh, in_specs=(P(), P(None, axis)),
                        out_specs=P(None, axis), check_vma=False), (starts, actions))
                    fns["mpq_split"] = (wrap(plan(True, dataclasses.replace(
                        cfg, particle_axis=axis))), (keys, plan_states, starts))

                row = {"seeds": S, "particles": K, "horizon": H, "model_steps": S * K * H}
                compiled, secs = compile_all(fns)
                calls = {n: (lambda c=c, a=a: c(*a)) for n, (c, a) in compiled.items()}
                pools = []
                for nt in (1, 2):
                    call, pool = c_floor_fn(env, S * K, H, nt)
                    calls[f"c_rollout_{nt}t"] = lambda call=call: call()
                    pools.append(pool)
                medians = interleaved(calls, args.repeats)
                for pool in pools:
                    pool.close()
                for name, t in medians.items():
                    row[f"{name}_ms"] = 1e3 * t
                for name, c in secs.items():
                    row[f"{name}_compile_s"] = c
                row["mpq_over_rollout"] = row["mpq_ms"] / row["mjx_rollout_ms"]
                row["rollout_over_stock"] = row["mjx_rollout_ms"] / row["mjx_rollout_stock_ms"]
                row["mpq_over_stock"] = row["mpq_ms"] / row["mpq_stock_ms"]
                row["mpq_over_c_1t"] = row["mpq_ms"] / row["c_rollout_1t_ms"]
                split_msg = ""
                if "mpq_split_ms" in row:
                    row["mpq_split_over_rollout_split"] = (row["mpq_split_ms"]
                                                           / row["mjx_rollout_split_ms"])
                    row["mpq_split_over_c_2t"] = row["mpq_split_ms"] / row["c_rollout_2t_ms"]
                    split_msg = (f" | split: rollout {row['mjx_rollout_split_ms']:.2f} ms, mpq "
                                 f"{row['mpq_split_ms']:.2f} ms "
                                 f"({row['mpq_split_over_rollout_split']:.2f}x, "
                                 f"{row['mpq_split_over_c_2t']:.2f}x C 2t)")
                rows.append(row)
                print(f"S={S:2d} K={K:4d} H={H:3d}: rollout {row['mjx_rollout_ms']:7.2f} ms | "
                      f"mppi {row['mppi_ms']:7.2f} | mpq {row['mpq_ms']:7.2f} "
                      f"({row['mpq_over_rollout']:.2f}x rollout) | C 1t {row['c_rollout_1t_ms']:6.2f} "
                      f"2t {row['c_rollout_2t_ms']:6.2f} ({row['mpq_over_c_1t']:.2f}x C 1t) | "
                      f"compile mpq {row['mpq_compile_s']:.1f} s | full-Data rollout "
                      f"{row['mjx_data_rollout_ms']:.2f} ms | MJX's own linalg: rollout "
                      f"{row['mjx_rollout_stock_ms']:.2f} ms ({row['rollout_over_stock']:.2f}x), "
                      f"mpq {row['mpq_stock_ms']:.2f} ms ({row['mpq_over_stock']:.2f}x)"
                      f"{split_msg}", flush=True)
    write_json(args.out, {"rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
