#!/usr/bin/env python
"""Cost of the MPQ(λ) training program per real env step and of one validation, against the floor.

For each setting (seeds S, particles K, horizon H on cartpole) it compiles the vmapped training
program once (reported as compile time), then times, median of --repeats:

- ``step_ms``: one real env step of MPQ(λ) for all S seeds (plan on the biased model with Q at
  every horizon step, act in the true world, store the target, one Adam step), from a scan of
  --scan-steps steps, divided by their number;
- ``validation_s``: one validation of --eval-episodes episodes x 100 steps for all seeds;
- ``floor``: C MuJoCo ``mujoco.rollout`` (2 threads) of the same number of model steps (random
  controls from ``qpos0``), timed round-robin with the training program;
- ``replay_floor`` (``c`` variant; ``c_adaptive`` has its own, of its training program):
  ``mujoco.rollout`` (2 threads) replaying every physics call
  the timed program and validation make, with their own states and controls
  (``planner_step.replay_floor_fn``): the floor of the same physics steps to the letter. On
  peg the two differ: the planner's states touch the hole and its walls, where C MuJoCo's solver
  works harder than for an arm in free space.
- ``mjx_floor`` (``one`` variant): the MJX physics of the planning alone, the same S x K x H
  rollouts from the training's own states on the biased model, --scan-steps times under one
  scan, without Q, MPPI's update or learning (``mjx_floor_fn``): an MJX task's "rollout alone".
- ``q_floor`` (each variant, ``<variant>_q_floor_step_ms``): the planner's Q alone, Qhat (with
  its observation function) at the S x K x (H + 1) planned states of one real step, with the
  trained parameters, --scan-steps times under one scan (``q_floor_fn``): the part of the step
  that eq. 10 asks for at every horizon step, whatever the physics. Physics floor plus Q floor
  is what a step could cost with MPPI's update, the true-world step and the learning free.
- ``learn_floor`` (``<variant>_learn_floor_step_ms``): the step's learning alone, the trainer's
  own update (``updates_per_step`` Adam steps of Qhat on minibatches of the trained state's
  buffer; with the adaptive λ the error network's too), chained --scan-steps times under one
  scan (``learn_floor_fn``).
- ``world_floor`` (``<variant>_world_floor_step_ms``): the true-world step alone, each seed's
  state stepped by its env (``env.step`` on the true model and ``env.observe``, as the step
  does) with random actions, chained --scan-steps times under one scan (``world_floor_fn``).
  With C MuJoCo that is one host call per step, so its dispatch is in it (its physics, S steps,
  is also in the replayed floor, a 1/(K H) share of it). The step over the sum of the four
  floors (``<variant>_step_over_floors``) is what MPPI's sampling, weights and update, the
  buffer, the episode bookkeeping and the program's own overheads add.

From these it predicts the wall time of the default protocol (100k steps + 26 validations) and
compares it with the floor for its model steps. Peak RSS of the process is reported at the end.

Variants, each timed in the same round-robin: with ``--physics mjx``, ``one`` (one device)
and, where the machine has more than one core (or GPU), ``split`` with each planning step's
particles split over --devices devices (``mpqjax.sharding``; on a CPU the cores are made JAX
devices); with ``--physics c``, ``c``: C MuJoCo through one host callback per planned horizon
(``mpqjax.c_physics``, its thread pool on every core, one device). With --stock-linalg, each
MJX variant also as ``<variant>_stock``: the same program traced with MJX's own small linear
algebra (batched dots, a LAPACK Cholesky per particle) instead of ``mpqjax.small_linalg``'s
elementwise arithmetic, and ``one_stock``'s MJX floor (``mjx_stock_floor_step_ms``): what the
rewrite buys a training step, in one run (on a CPU; elsewhere the two are the same program).

    python benchmarks/protocol.py                        # S = 1, 3, 8 at the paper's K = 60, H = 32
    python benchmarks/protocol.py --seeds 3 --particles 30 60 120 240 480 --horizon 32
    python benchmarks/protocol.py --seeds 3 --particles 60 --horizon 16 32 64
    python benchmarks/protocol.py --env peg --seeds 3 --physics mjx c    # the paper's K, H per task
    python benchmarks/protocol.py --seeds 3 --physics mjx --devices 1 --lambda-rules schedule adaptive
    python benchmarks/protocol.py --env playground:CartpoleSwingup --seeds 3 --particles 60 \
        --horizon 8 --physics mjx --devices 1 --stock-linalg --no-validation
"""

from __future__ import annotations

import argparse
import contextlib
import os
import resource
import sys
import time


def mjx_floor_fn(env, states, hparams, seeds, particles, horizon, steps):
    """A zero-argument callable: ``steps`` times the MJX rollouts one planning step makes,
    ``seeds`` x ``particles`` action sequences of ``horizon`` steps on the biased model from
    each seed's training state (``states``, batched over seeds), fresh random actions each
    time and every cost consumed, under one ``lax.scan`` as the training program runs them; no
    Q, no MPPI update, no learning. The floor of the "MJX rollout alone" for MJX tasks."""
    import jax
    import jax.numpy as jnp
    from mpqjax import mppi

    dyn = mppi.planner_dynamics(env)
    shape = (seeds, particles, horizon, env.action_dim)

    def floor(starts, bias):  # the model and the states traced, as in the training program
        _, biased = env.make_models(env.nominal_model(), bias)

        def one(total, i):
            a = jax.random.uniform(jax.random.fold_in(jax.random.PRNGKey(0), i), shape,
                                   minval=-1.0, maxval=1.0)
            roll = lambda s, acts: mppi.rollout(biased, s, acts, dyn, None)[0]
            costs = jax.vmap(lambda s, acts: jax.vmap(lambda x: roll(s, x))(acts))(starts, a)
            return total + jnp.sum(costs), None

        return jax.lax.scan(one, jnp.float32(0.0), jnp.arange(steps))[0]

    run = jax.jit(floor).lower(states.env_state, hparams.bias).compile()
    jax.block_until_ready(run(states.env_state, hparams.bias))  # warm
    return lambda: run(states.env_state, hparams.bias)


def q_floor_fn(trainer, env, states, hparams, seeds, particles, horizon, steps):
    """A zero-argument callable: ``steps`` times the Q evaluations one planning step makes,
    ``trainer.q_fn`` (the observation, its normalisation, Qhat or the adaptive rule's estimate)
    at ``seeds`` x ``particles`` x (``horizon`` + 1) states with random actions, under one
    ``lax.scan``; no physics, no MPPI update, no learning. The states are each seed's training
    state copied, every float made distinct by a traced zero, so XLA cannot observe a state
    once for all its copies (the planner's states are all different)."""
    import jax
    import jax.numpy as jnp

    q_params = jax.vmap(trainer.planner_q)(states)

    def floor(q_params, obs_stats, env_state, bias, eps):
        _, biased = env.make_models(env.nominal_model(), bias)

        def copies(x):
            x = jnp.broadcast_to(x, (particles, horizon + 1) + x.shape)
            if jnp.issubdtype(x.dtype, jnp.floating):
                x = x + eps * jnp.arange(x.size, dtype=x.dtype).reshape(x.shape)
            return x

        def per_seed(qp, stats, s, key):
            q_fn = jax.vmap(jax.vmap(trainer.q_fn(qp, stats), (None, 0, 0)), (None, 0, 0))
            a = jax.random.uniform(key, (particles, horizon + 1, env.action_dim),
                                   minval=-1.0, maxval=1.0)
            q = q_fn(biased, jax.tree.map(copies, s), a)
            return sum(jnp.sum(x) for x in jax.tree.leaves(q))

        def one(total, i):
            keys = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(1), i), seeds)
            return total + jnp.sum(jax.vmap(per_seed)(q_params, obs_stats, env_state,
                                                      keys)), None

        return jax.lax.scan(one, jnp.float32(0.0), jnp.arange(steps))[0]

    args = (q_params, states.obs_stats, states.env_state, hparams.bias, jnp.float32(0.0))
    run = jax.jit(floor).lower(*args).compile()
    jax.block_until_ready(run(*args))  # warm
    return lambda: run(*args)


def learn_floor_fn(trainer, states, hparams, steps):
    """A zero-argument callable: ``steps`` times the learning one real step does, the
    trainer's own ``_update_q`` (Qhat's Adam steps on minibatches of each seed's buffer and,
    with the adaptive λ, the error network's), each update from the last one's parameters,
    under one ``lax.scan``, vmapped over the seeds of ``states``; no planning, no physics."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    rows = int(np.min(states.buffer.size))
    if rows < trainer.config.batch_size:  # the update would be skipped: a floor of nothing
        raise ValueError(f"the buffer holds {rows} rows, fewer than a minibatch "
                         f"({trainer.config.batch_size}): run the training program until it does")

    def floor(states, hp):
        def per_seed(st):
            lam = trainer.lambda_at(st.step, hp)

            def one(carry, k):
                carry, loss, _ = trainer._update_q(k, carry, st.buffer, hp, lam, st.obs_stats)
                return carry, loss

            carry, losses = jax.lax.scan(one, (st.q, st.err), jax.random.split(st.key, steps))
            return jnp.sum(losses) + sum(jnp.sum(x) for x in jax.tree.leaves(carry[0].params))

        return jnp.sum(jax.vmap(per_seed)(states))

    run = jax.jit(floor).lower(states, hparams).compile()
    jax.block_until_ready(run(states, hparams))  # warm
    return lambda: run(states, hparams)


def world_floor_fn(env, states, hparams, steps):
    """A zero-argument callable: ``steps`` true-world steps of each seed's training state
    (``env.step`` on the true model with random actions in [-1, 1], then ``env.observe``, as
    the training step does), chained under one ``lax.scan``, the seeds batched as the training
    program batches them; every cost and observation consumed."""
    import jax
    import jax.numpy as jnp

    seeds = jax.tree.leaves(states.env_state)[0].shape[0]

    def floor(env_state, bias):
        true, _ = env.make_models(env.nominal_model(), bias)

        def one(carry, i):
            s, total = carry
            a = jax.random.uniform(jax.random.fold_in(jax.random.PRNGKey(2), i),
                                   (seeds, env.action_dim), minval=-1.0, maxval=1.0)
            s, cost = jax.vmap(lambda x, u: env.step(true, x, u))(s, a)
            obs = jax.vmap(lambda x: env.observe(true, x))(s)
            return (s, total + jnp.sum(cost) + jnp.sum(obs)), None

        return jax.lax.scan(one, (env_state, jnp.float32(0.0)), jnp.arange(steps))[0][1]

    args = (states.env_state, hparams.bias)
    run = jax.jit(floor).lower(*args).compile()
    jax.block_until_ready(run(*args))  # warm
    return lambda: run(*args)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 3, 8], help="seed batch sizes S")
    p.add_argument("--env", default="cartpole",
                   help="task (cartpole, peg, peg-mass, pen, or playground:NAME)")
    p.add_argument("--physics", nargs="+", default=["mjx", "c"], choices=["mjx", "c"],
                   help="physics backends to time")
    p.add_argument("--particles", type=int, nargs="+", default=None,
                   help="particles K [default: the task's, cartpole 60]")
    p.add_argument("--horizon", type=int, nargs="+", default=None,
                   help="horizons H [default: the task's, cartpole 32]")
    p.add_argument("--scan-steps", type=int, default=200, help="real steps per timed call")
    p.add_argument("--eval-episodes", type=int, default=30, help="episodes per validation")
    p.add_argument("--repeats", type=int, default=3, help="timed repeats (median reported)")
    p.add_argument("--devices", type=int, default=None,
                   help="also time the particles split over this many devices (CPU: cores "
                        "made devices) [default: all cores]; 1 = one device only")
    p.add_argument("--lambda-rules", nargs="+", default=["schedule"],
                   choices=["schedule", "adaptive"],
                   help="λ rules to time, each variant with each (adaptive: an --ensemble of "
                        "Q-heads, the error network and the biased model's extra step per real "
                        "step; its variants are named <variant>_adaptive)")
    p.add_argument("--ensemble", type=int, default=5, help="Q-heads with --lambda-rules adaptive")
    p.add_argument("--no-validation", action="store_true", help="skip timing validations")
    p.add_argument("--stock-linalg", action="store_true",
                   help="also time each MJX variant traced with MJX's own small linear algebra "
                        "(LAPACK Cholesky, batched dots) instead of mpqjax.small_linalg's "
                        "(variants <variant>_stock, in the same round-robin)")
    p.add_argument("--out", default="results/benchmarks/protocol.json", help="JSON output")
    args = p.parse_args(argv)
    import mpqjax.envs as envs
    if not envs.known(args.env):
        print(f"protocol.py: error: {envs.unknown_message(args.env)}", file=sys.stderr)
        return 2
    sizes = (args.seeds + (args.particles or []) + (args.horizon or [])
             + [args.scan_steps, args.repeats, args.ensemble])
    if min(sizes + [args.devices or 1]) < 1:
        print("protocol.py: error: sizes must be >= 1", file=sys.stderr)
        return 2

    import jax
    from planner_step import (c_floor_fn, interleaved, replay_floor_fn, split_variants,
                               warm_until_learning, write_json)
    import jax.numpy as jnp
    from mpqjax import evaluate, mppi, small_linalg, train

    splits = split_variants(jax, args.devices)[0]  # before any model touches JAX's backend
    d = envs.make(args.env).defaults
    args.particles = args.particles or [d.particles]
    args.horizon = args.horizon or [d.horizon]
    variants = {}  # name: (env, particle axis, wrap, λ rule, MJX's own linear algebra)
    for rule in args.lambda_rules:
        tag = "" if rule == "schedule" else "_" + rule
        if "mjx" in args.physics:
            for name, (axis, wrap) in splits.items():
                variants[name + tag] = (envs.make(args.env), axis, wrap, rule, False)
                if args.stock_linalg:
                    variants[name + "_stock" + tag] = (envs.make(args.env), axis, wrap, rule,
                                                       True)
        if "c" in args.physics and "c" in envs.make(args.env).physics_backends:
            variants["c" + tag] = (envs.make(args.env, physics="c"), None, lambda f: f, rule,
                                   False)

    def linalg(stock):  # what every trace of a variant's programs runs on (read at trace time)
        return (small_linalg.forced(False) if stock and small_linalg.enabled()
                else contextlib.nullcontext())
    env = envs.make(args.env)
    hp = train.make_hparams(lambda_0=d.lambda_0, lambda_final=d.lambda_final,
                            discount=d.discount, temperature=d.temperature, variance=d.variance,
                            step_size=d.step_size, filter_coeffs=d.filter_coeffs, bias=d.bias,
                            env=env)
    starts = evaluate.validation_starts(env, args.eval_episodes)
    substeps = env.substeps
    rows = []
    for S in args.seeds:
        for K in args.particles:
            for H in args.horizon:
                row = {"seeds": S, "particles": K, "horizon": H}
                progs, evals, progs_state, part_floors = {}, {}, {}, {}
                for name, (v_env, axis, wrap, rule, stock) in variants.items():
                    with linalg(stock):
                        cfg = train.TrainConfig(
                            mppi=mppi.MPPIConfig(horizon=H, num_particles=K, particle_axis=axis,
                                                 action_dim=env.action_dim),
                            buffer_size=d.buffer_size, batch_size=d.batch_size,
                            total_steps=d.total_steps, eval_every=d.eval_every,
                            eval_episodes=args.eval_episodes, episode_length=env.episode_length,
                            lambda_rule=rule, ensemble=args.ensemble if rule == "adaptive" else 1)
                        trainer = train.make_train(v_env, cfg)
                        keys = jax.random.split(jax.random.PRNGKey(0), S)
                        state = jax.jit(wrap(jax.vmap(trainer.init, (0, None))))(keys, hp)

                        def steps(st, h, trainer=trainer):  # the training loop's own scan
                            return trainer.train_steps(st, h, args.scan_steps)[0]

                        t0 = time.perf_counter()
                        run = jax.jit(wrap(jax.vmap(steps, (0, None)))).lower(state, hp).compile()
                        row[f"{name}_compile_s"] = time.perf_counter() - t0
                        # at an episode's first step, every buffer holding a minibatch
                        state = warm_until_learning(run, state, hp, cfg.batch_size)
                        progs[name] = (lambda run=run, state=state: run(state, hp))
                        progs_state[name] = state
                        part_floors[name + "_q_floor"] = q_floor_fn(trainer, v_env, state, hp, S, K,
                                                                    H, args.scan_steps)
                        part_floors[name + "_learn_floor"] = learn_floor_fn(trainer, state, hp,
                                                                            args.scan_steps)
                        part_floors[name + "_world_floor"] = world_floor_fn(v_env, state, hp,
                                                                            args.scan_steps)
                        if not args.no_validation:
                            fn = jax.vmap(lambda k, q, trainer=trainer: trainer.evaluate(
                                k, q, jnp.float32(0.8), hp, starts))
                            t0 = time.perf_counter()
                            q = jax.vmap(trainer.planner_q)(state)
                            ev = jax.jit(wrap(fn)).lower(keys, q).compile()
                            row[f"{name}_validation_compile_s"] = time.perf_counter() - t0
                            jax.block_until_ready(ev(keys, q))
                            evals[name] = (lambda ev=ev, keys=keys, q=q: ev(keys, q))
                # Round-robin with the C floor for the same model steps, so load drift on this
                # shared machine hits every variant alike.
                floor_call, pool = c_floor_fn(env, S * K, H * substeps, 2)
                pools = [pool]
                reps = max(1, args.scan_steps // 20)
                calls = dict(progs, floor=lambda: [floor_call() for _ in range(reps)],
                             **part_floors)
                val_calls = dict(evals)
                if "c" in progs:  # and the floor of the very physics the c program steps
                    c_phys = variants["c"][0]._c
                    calls["replay_floor"], pool = replay_floor_fn(c_phys, progs["c"])
                    pools.append(pool)
                    if "c" in evals:
                        val_calls["replay_floor"], pool = replay_floor_fn(c_phys, evals["c"])
                        pools.append(pool)
                if "c_adaptive" in progs:  # its own states: the rule's actions are not the
                    # schedule's, and on peg the states decide what the solver pays
                    calls["adaptive_replay_floor"], pool = replay_floor_fn(
                        variants["c_adaptive"][0]._c, progs["c_adaptive"])
                    pools.append(pool)
                # and the MJX physics of the planning alone (the same S x K x H rollouts from
                # the training's own states, no Q, no learning), with each linear algebra timed
                mjx_floors = {"one": "mjx_floor", "one_stock": "mjx_stock_floor"}
                for name, floor in mjx_floors.items():
                    if name in progs:
                        with linalg(variants[name][4]):
                            calls[floor] = mjx_floor_fn(variants[name][0], progs_state[name],
                                                        hp, S, K, H, args.scan_steps)
                medians = interleaved(calls, args.repeats)
                floor_step = medians["floor"] / reps
                for name, floor in mjx_floors.items():
                    if floor in medians:
                        mjx_step = medians[floor] / args.scan_steps
                        row.update({f"{floor}_step_ms": 1e3 * mjx_step,
                                    f"{name}_step_over_{floor}": medians[name] / args.scan_steps
                                    / mjx_step})
                if "one_stock" in medians:  # what the rewrite buys the whole training step
                    row["one_over_one_stock"] = medians["one"] / medians["one_stock"]
                row["floor_step_ms"] = 1e3 * floor_step
                val = interleaved(val_calls, 2) if val_calls else {}
                for pool in pools:
                    pool.close()
                if "replay_floor" in medians:
                    replay_step = medians["replay_floor"] / args.scan_steps
                    row.update(c_replay_floor_step_ms=1e3 * replay_step,
                               c_step_over_replay_floor=medians["c"] / args.scan_steps
                               / replay_step)
                if "adaptive_replay_floor" in medians:
                    replay_step = medians["adaptive_replay_floor"] / args.scan_steps
                    row.update(c_adaptive_replay_floor_step_ms=1e3 * replay_step,
                               c_adaptive_step_over_replay_floor=medians["c_adaptive"]
                               / args.scan_steps / replay_step)
                for name in variants:  # what the adaptive λ costs over the schedule
                    base = name.rsplit("_adaptive", 1)[0]
                    if name.endswith("_adaptive") and base in medians:
                        row[f"{name}_over_schedule"] = medians[name] / medians[base]
                msg = f"{args.env} S={S} K={K:4d} H={H:3d}:"
                for name in variants:
                    step_s = medians[name] / args.scan_steps
                    row.update({f"{name}_step_ms": 1e3 * step_s,
                                f"{name}_model_steps_per_s": S * K * H / step_s,
                                f"{name}_step_over_floor": step_s / floor_step})
                    q_step = medians[name + "_q_floor"] / args.scan_steps
                    row[f"{name}_q_floor_step_ms"] = 1e3 * q_step
                    learn_step = medians[name + "_learn_floor"] / args.scan_steps
                    world_step = medians[name + "_world_floor"] / args.scan_steps
                    row.update({f"{name}_learn_floor_step_ms": 1e3 * learn_step,
                                f"{name}_world_floor_step_ms": 1e3 * world_step})
                    msg += (f" [{name}] step {1e3 * step_s:6.2f} ms ({step_s / floor_step:.2f}x "
                            f"C floor; its Q alone {1e3 * q_step:.2f} ms), compile "
                            f"{row[name + '_compile_s']:4.1f} s")
                    physics = {"one": "mjx_floor_step_ms", "one_stock": "mjx_stock_floor_step_ms",
                               "c": "c_replay_floor_step_ms",
                               "c_adaptive": "c_adaptive_replay_floor_step_ms"}
                    if row.get(physics.get(name)):  # what the step adds to its physics and Q
                        row[f"{name}_step_over_physics_plus_q"] = step_s / (
                            row[physics[name]] / 1e3 + q_step)
                        floors = row[physics[name]] / 1e3 + q_step + learn_step + world_step
                        row[f"{name}_step_over_floors"] = step_s / floors
                        msg += (f", {row[name + '_step_over_physics_plus_q']:.2f}x its "
                                f"physics + Q, {row[name + '_step_over_floors']:.2f}x its "
                                f"physics + Q + learning ({1e3 * learn_step:.2f} ms) + "
                                f"true-world step ({1e3 * world_step:.2f} ms)")
                    if name in val:
                        n_val = cfg.num_blocks + 1
                        model_steps = S * K * H * (cfg.total_steps + n_val * args.eval_episodes
                                                   * env.episode_length)
                        predicted = cfg.total_steps * step_s + n_val * val[name]
                        floor_total = model_steps * floor_step / (S * K * H)
                        row.update({f"{name}_validation_s": val[name],
                                    f"{name}_protocol_predicted_s": predicted,
                                    "protocol_model_steps": model_steps,
                                    "protocol_floor_s": floor_total,
                                    f"{name}_protocol_over_floor": predicted / floor_total})
                        msg += (f", validation {val[name]:5.1f} s, protocol "
                                f"{predicted / 60:5.1f} min = {predicted / floor_total:.2f}x floor")
                    mjx_floor = mjx_floors.get(name)
                    if mjx_floor and f"{mjx_floor}_step_ms" in row:
                        msg += (f"; against its MJX planning rollouts alone "
                                f"({row[mjx_floor + '_step_ms']:.2f} ms): step "
                                f"{row[f'{name}_step_over_{mjx_floor}']:.2f}x")
                    if name == "c_adaptive" and "c_adaptive_replay_floor_step_ms" in row:
                        msg += (f"; against its replayed physics: step "
                                f"{row['c_adaptive_step_over_replay_floor']:.2f}x")
                    if name == "c" and "c_replay_floor_step_ms" in row:
                        msg += (f"; against the replayed physics: step "
                                f"{row['c_step_over_replay_floor']:.2f}x")
                        if "replay_floor" in val:
                            replay_total = (cfg.total_steps * row["c_replay_floor_step_ms"] / 1e3
                                            + n_val * val["replay_floor"])
                            row.update(c_replay_floor_validation_s=val["replay_floor"],
                                       c_validation_over_replay_floor=val["c"]
                                       / val["replay_floor"],
                                       c_protocol_over_replay_floor=predicted / replay_total)
                            msg += (f", validation {row['c_validation_over_replay_floor']:.2f}x, "
                                    f"protocol {predicted / replay_total:.2f}x")
                if "one_over_one_stock" in row:
                    msg += (f"; one over one_stock (small_linalg's over MJX's own linear "
                            f"algebra): step {row['one_over_one_stock']:.2f}x")
                rows.append(row)
                print(msg, flush=True)
    rss_gib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20
    print(f"peak RSS {rss_gib:.2f} GiB")
    write_json(args.out, {"env": args.env, "backend": jax.default_backend(),
                          "variants": list(variants), "peak_rss_gib": rss_gib, "rows": rows})
    return 0


if __name__ == "__main__":
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    sys.exit(main())
