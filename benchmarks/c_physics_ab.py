#!/usr/bin/env python
"""This checkout's C physics backend against an earlier commit's, in one process, round-robin.

A change to ``mpqjax/c_physics.py`` is timed against the same file at ``--ref`` (a git
revision): that file is loaded as a module of its own, and a second instance of the task gets
its ``CPhysics`` class, so both programs are traced from the same task code and run the same
physics (checked: their training states agree to the bit). Timed, each variant's:

- ``step``: the MPQ(λ) training program (``Trainer.train_steps``, --scan-steps real steps of
  --seeds seeds at K x H), per real step, from a state whose buffers hold a minibatch;
- ``world``: the true-world step alone (``protocol.world_floor_fn``: one host call of S rows
  and one control step per real step, where the host call's fixed costs dominate);
- ``replay``: ``mujoco.rollout`` replaying the calls the step made (its physics floor).

Load drift on a shared machine hits the variants alike (``planner_step.interleaved``); a single
variant's run-to-run spread on this 2-core CPU is about 10%, so only these in-run ratios count.

    python benchmarks/c_physics_ab.py --ref HEAD~1
    python benchmarks/c_physics_ab.py --env playground:HopperStand --ref 5be5bf1 --repeats 9
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import subprocess
import sys
import tempfile

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def load_ref(ref: str):
    """``mpqjax/c_physics.py`` at git revision ``ref`` as a module, with its commit's hash as
    ``COMMIT``."""
    try:
        git = lambda *a: subprocess.run(["git", *a], cwd=ROOT, check=True,  # noqa: E731
                                        capture_output=True, text=True).stdout
        src = git("show", f"{ref}:mpqjax/c_physics.py")
        commit = git("rev-parse", "--verify", f"{ref}^{{commit}}").strip()
    except (OSError, subprocess.CalledProcessError) as e:
        raise ValueError(f"cannot read mpqjax/c_physics.py at {ref!r}: "
                         f"{(getattr(e, 'stderr', '') or str(e)).strip()}") from None
    path = os.path.join(tempfile.mkdtemp(), "c_physics_ref.py")
    with open(path, "w") as f:
        f.write(src)
    spec = importlib.util.spec_from_file_location("c_physics_ref", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    module.COMMIT = commit
    return module


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--ref", required=True, help="git revision whose c_physics.py is the baseline")
    p.add_argument("--env", default="playground:CheetahRun", help="a task with C physics")
    p.add_argument("--seeds", type=int, default=3, help="seeds S of the training program")
    p.add_argument("--particles", type=int, default=60, help="particles K")
    p.add_argument("--horizon", type=int, default=8, help="horizon H")
    p.add_argument("--scan-steps", type=int, default=100, help="real steps per timed call")
    p.add_argument("--repeats", type=int, default=7, help="timed repeats (median reported)")
    p.add_argument("--out", default=None, help="JSON output [default: "
                   "results/benchmarks/c_physics_ab-<env>.json]")
    args = p.parse_args(argv)
    if min(args.seeds, args.particles, args.horizon, args.scan_steps, args.repeats) < 1:
        p.error("sizes must be >= 1")
    try:
        ref = load_ref(args.ref)
    except ValueError as e:
        p.error(str(e))
    import mpqjax.envs as envs
    if not envs.known(args.env):
        p.error(envs.unknown_message(args.env))
    if "c" not in envs.make(args.env).physics_backends:
        p.error(f"{args.env} has no C physics")

    import jax
    import numpy as np
    from mpqjax import mppi, train
    import protocol
    from planner_step import interleaved, replay_floor_fn, warm_until_learning, write_json

    S, N = args.seeds, args.scan_steps
    calls, finals, pools = {}, {}, []
    for name in ("this", "ref"):
        envs._CACHE.clear()  # a task instance of its own: its traces are kept per instance
        env = envs.make(args.env, physics="c")
        if name == "ref":
            env._c.__class__ = ref.CPhysics
        d = env.defaults
        hp = train.make_hparams(lambda_0=d.lambda_0, lambda_final=d.lambda_final,
                                discount=d.discount, temperature=d.temperature,
                                variance=d.variance, step_size=d.step_size,
                                filter_coeffs=d.filter_coeffs, bias=d.bias, env=env)
        cfg = train.TrainConfig(
            mppi=mppi.MPPIConfig(horizon=args.horizon, num_particles=args.particles,
                                 action_dim=env.action_dim),
            buffer_size=d.buffer_size, batch_size=d.batch_size, total_steps=d.total_steps,
            eval_every=d.eval_every, eval_episodes=1, episode_length=env.episode_length)
        trainer = train.make_train(env, cfg)
        keys = jax.random.split(jax.random.PRNGKey(0), S)
        state = jax.jit(jax.vmap(trainer.init, (0, None)))(keys, hp)
        run = jax.jit(jax.vmap(lambda st, h, t=trainer: t.train_steps(st, h, N)[0],
                               (0, None))).lower(state, hp).compile()
        state = warm_until_learning(run, state, hp, cfg.batch_size)
        calls[name + "_step"] = lambda run=run, state=state, hp=hp: run(state, hp)
        finals[name] = jax.block_until_ready(calls[name + "_step"]())
        calls[name + "_world"] = protocol.world_floor_fn(env, state, hp, N)
        calls[name + "_replay"], pool = replay_floor_fn(env._c, calls[name + "_step"])
        pools.append(pool)
    same = all(np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True)
               for a, b in zip(jax.tree.leaves(finals["this"]), jax.tree.leaves(finals["ref"])))
    ms = {k: 1e3 * v / N for k, v in interleaved(calls, args.repeats).items()}
    for pool in pools:
        pool.close()
    row = dict(ms_per_real_step=ms, same_to_the_bit=same,
               step_this_over_ref=ms["this_step"] / ms["ref_step"],
               world_this_over_ref=ms["this_world"] / ms["ref_world"],
               step_over_replay={v: ms[v + "_step"] / ms[v + "_replay"] for v in ("this", "ref")})
    print(f"{args.env} S={S} K={args.particles} H={args.horizon} against {args.ref}: "
          + ", ".join(f"{k} {v:.3f} ms" for k, v in ms.items()))
    print(f"this / ref: step {row['step_this_over_ref']:.3f}x, true-world step "
          f"{row['world_this_over_ref']:.3f}x; step over its replayed physics: this "
          f"{row['step_over_replay']['this']:.2f}x, ref {row['step_over_replay']['ref']:.2f}x; "
          f"the same states to the bit: {same}")
    out = args.out or os.path.join("results", "benchmarks",
                                   f"c_physics_ab-{args.env.replace(':', '-')}.json")
    write_json(out, {"env": args.env, "ref": args.ref, "ref_commit": ref.COMMIT, "seeds": S, "particles": args.particles,
                     "horizon": args.horizon, "scan_steps": N, "repeats": args.repeats,
                     "rows": [row]})
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
