#!/usr/bin/env python
"""Reproduce the paper's comparison on one task: MPQ(lambda) vs MPPI with the true and the biased model.

    python experiments/run.py --env cartpole            # the paper's cartpole setup (3 seeds)
    python experiments/run.py --env cartpole --steps 8000 --eval-every 2000 --seeds 2

Writes results.json, curves.csv and curves.png to --out (default: a new folder under runs/).
Run with --help for every flag.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import datetime as _dt
import io
import json
import math
import os
import platform
import sys
import time

# XLA:CPU logs a false "machine feature not supported" error for every program it loads from the
# persistent cache (its own tuning flags, e.g. +prefer-no-gather, are not host features); silence
# XLA's C++ log unless the user sets TF_CPP_MIN_LOG_LEVEL. Python errors still raise. This must
# happen before anything imports jax.
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")

METHODS = ("mpq", "mppi-true", "mppi-biased", "ppo")
LABELS = {"mpq": "MPQ(λ)", "mppi-true": "MPPI (true model)", "mppi-biased": "MPPI (biased model)",
          "ppo": "PPO (true world)"}


class UsageError(Exception):
    """Bad command-line input: reported as one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one clear line instead of usage + message
        raise UsageError(message)


class _Help(argparse.ArgumentDefaultsHelpFormatter):
    """Shows a default only where the flag has a fixed one (task defaults say [task: ...])."""

    def _get_help_string(self, action):
        if action.default in (None, False) or action.default is argparse.SUPPRESS:
            return action.help
        return super()._get_help_string(action)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="run.py",
        description="MPQ(λ) against MPPI with the true and the biased model and Brax PPO, on "
                    "the paper's validation protocol (fixed start states shared by every "
                    "method). Defaults marked [task: ...] come from the task (the paper's "
                    "tables). Ctrl-C checkpoints after the current block; --resume continues.",
        formatter_class=_Help)
    p.add_argument("--env", default="cartpole", help="task: cartpole (CartpoleSwingup), peg (SawyerPegInsertion, noisy target sensor), "
                        "peg-mass (peg with a wrong peg mass), pen (Adroit InHandManipulation)")
    p.add_argument("--methods", default=",".join(METHODS),
                   help="comma list of: " + ", ".join(METHODS))
    p.add_argument("--steps", type=int, default=None,
                   help="MPQ(λ) training steps (real env steps) per seed [task: cartpole 100000; peg, pen 75000]")
    p.add_argument("--seeds", type=int, default=3, help="number of training seeds, run as one batch")
    p.add_argument("--seed", type=int, default=0, help="first training seed (seeds are seed..seed+n-1)")
    p.add_argument("--eval-every", type=int, default=None,
                   help="training steps between validations; must divide --steps [task: cartpole 4000; peg, pen 3000]")
    p.add_argument("--eval-episodes", type=int, default=None,
                   help="fixed validation start states (episodes per validation) [task: 30]")
    p.add_argument("--episode-length", type=int, default=None,
                   help="steps per training and validation episode [task: cartpole 100; peg, pen 75]")
    p.add_argument("--lambda", dest="lambda_0", metavar="LAMBDA", type=float, default=None,
                   help="initial λ in [0, 1] [task: 1.0]")
    p.add_argument("--lambda-final", type=float, default=None,
                   help="λ at the end of training, in (0, --lambda]; equal to --lambda for a "
                        "constant λ [task: cartpole 0.75; peg, pen 0.85]")
    p.add_argument("--horizon", type=int, default=None, help="MPPI horizon H [task: cartpole 32, peg 20, pen 32]")
    p.add_argument("--particles", type=int, default=None, help="MPPI particles K [task: cartpole 60, peg 100, pen 100]")
    p.add_argument("--iterations", type=int, default=1, help="MPPI iterations per real step")
    p.add_argument("--variance", type=float, default=None, help="MPPI noise variance [task: cartpole 0.45, peg 0.25, pen 0.3]")
    p.add_argument("--temperature", type=float, default=None, help="MPPI temperature β [task: cartpole 0.1, peg 0.1, pen 0.15]")
    p.add_argument("--discount", type=float, default=None, help="discount γ [task: 0.99]")
    p.add_argument("--bias", type=float, default=None,
                   help="model bias factor b. cartpole: cart and pole masses x (1 + b), b > -1 "
                        "[-0.5]; peg: the planner puts the hole at hole + (-b)(reading - hole), "
                        "b in [-1, 0], -1 = noiseless-sensor model [-1]; peg-mass: peg mass x "
                        "(1 + b) [1]; pen: pen mass, inertia, friction x (1 + b) [1]")
    p.add_argument("--lr", type=float, default=1e-3, help="Adam learning rate of the Q-network")
    p.add_argument("--batch-size", type=int, default=None, help="Q minibatch size [task: 64]")
    p.add_argument("--buffer-size", type=int, default=None, help="FIFO replay buffer size [task: cartpole 1500; peg, pen 3000]")
    p.add_argument("--updates-per-step", type=int, default=1, help="Adam steps per real step")
    p.add_argument("--exact-targets", action="store_true",
                   help="Alg. 1 as written: recompute every minibatch target by planning from s' "
                        "(slow) instead of storing the planner's value (the paper's practical variant)")
    p.add_argument("--ppo-steps", type=int, default=None,
                   help="PPO env steps per seed (its own budget; a multiple of --ppo-eval-every) "
                        "[task default]")
    p.add_argument("--ppo-eval-every", type=int, default=None,
                   help="PPO env steps between validations (a multiple of 4000, PPO's samples per "
                        "iteration) [task default]")
    p.add_argument("--out", default=None,
                   help="output folder; must not exist or be empty [default: runs/<env>-<time>]")
    p.add_argument("--resume", metavar="DIR", default=None,
                   help="continue the interrupted run in DIR from its last checkpoint (taken at "
                        "every validation), with that run's own settings; no other flags but "
                        "--no-progress and --devices (default: the run's own)")
    p.add_argument("--devices", type=int, default=None,
                   help="devices to split each planning step's particles over (results agree "
                        "to float rounding for any count). On a CPU each core becomes a JAX device. "
                        "[default: all cores or GPUs, at most one per 8 particles]; PPO always "
                        "runs on one device (Brax would re-split its batch)")
    p.add_argument("--tensorboard", action="store_true",
                   help="also write TensorBoard event files to OUT/tensorboard")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (for logs)")
    return p


def parse_args(argv):
    """Parses and checks everything that does not need JAX; raises UsageError."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.devices is not None and args.devices < 1:
        raise UsageError(f"--devices must be >= 1, got {args.devices}")
    if args.resume is not None:
        others = [a for a in argv if a.startswith("--") and a.split("=")[0] not in
                  ("--resume", "--no-progress", "--devices")]
        if others:
            raise UsageError(f"--resume uses the run's own settings; drop {' '.join(others)}")
        if not os.path.isdir(args.resume):
            raise UsageError(f"--resume {args.resume}: no such folder")
        return args
    import mpqjax.envs as envs  # light: does not build any model

    if args.env not in envs.names():
        raise UsageError(f"unknown env {args.env!r}; valid names: {', '.join(envs.names())}")
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    bad = [m for m in methods if m not in METHODS]
    if bad or not methods:
        raise UsageError(f"--methods: unknown {', '.join(bad) or '(empty)'}; valid: {', '.join(METHODS)}")
    args.methods = list(dict.fromkeys(methods))
    return args


def resolve(args, env):
    """Fills task defaults and range-checks the final settings; raises UsageError."""
    d = env.defaults
    pick = lambda v, default: default if v is None else v
    args.steps = pick(args.steps, d.total_steps)
    args.eval_every = pick(args.eval_every, d.eval_every)
    args.eval_episodes = pick(args.eval_episodes, d.eval_episodes)
    args.episode_length = pick(args.episode_length, env.episode_length)
    args.lambda_0 = pick(args.lambda_0, d.lambda_0)
    args.lambda_final = pick(args.lambda_final, d.lambda_final)
    args.horizon = pick(args.horizon, d.horizon)
    args.particles = pick(args.particles, d.particles)
    args.variance = pick(args.variance, d.variance)
    args.temperature = pick(args.temperature, d.temperature)
    args.discount = pick(args.discount, d.discount)
    args.bias = pick(args.bias, d.bias)
    args.batch_size = pick(args.batch_size, d.batch_size)
    args.buffer_size = pick(args.buffer_size, d.buffer_size)
    args.ppo_steps = pick(args.ppo_steps, d.ppo_steps)
    args.ppo_eval_every = pick(args.ppo_eval_every, d.ppo_eval_every)
    for name in ("steps", "seeds", "eval_every", "eval_episodes", "episode_length", "horizon",
                 "particles", "iterations", "batch_size", "buffer_size", "updates_per_step",
                 "ppo_steps", "ppo_eval_every"):
        if getattr(args, name) < 1:
            raise UsageError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.steps % args.eval_every:
        raise UsageError(f"--eval-every ({args.eval_every}) must divide --steps ({args.steps})")
    if "ppo" in args.methods:
        from mpqjax.ppo import PPOConfig
        per_iter = PPOConfig().samples_per_iteration
        if args.ppo_eval_every % per_iter:
            raise UsageError(f"--ppo-eval-every ({args.ppo_eval_every}) must be a multiple of "
                             f"{per_iter} (PPO's samples per iteration)")
        if args.ppo_steps % args.ppo_eval_every:
            raise UsageError(f"--ppo-eval-every ({args.ppo_eval_every}) must divide --ppo-steps "
                             f"({args.ppo_steps})")
    if not 0.0 <= args.lambda_0 <= 1.0:
        raise UsageError(f"--lambda must be in [0, 1], got {args.lambda_0}")
    if not 0.0 <= args.lambda_final <= 1.0:
        raise UsageError(f"--lambda-final must be in [0, 1], got {args.lambda_final}")
    if args.lambda_final > args.lambda_0:
        raise UsageError(f"--lambda-final ({args.lambda_final}) must be <= --lambda ({args.lambda_0})")
    if args.lambda_final == 0.0 and args.lambda_0 > 0.0:
        raise UsageError("--lambda-final must be > 0 (λ0 / (1 + κ√t) never reaches 0); "
                         "use --lambda 0 --lambda-final 0 for a constant λ = 0")
    if not 0.0 <= args.discount <= 1.0:
        raise UsageError(f"--discount must be in [0, 1], got {args.discount}")
    for name in ("variance", "temperature", "lr"):
        if not getattr(args, name) > 0:
            raise UsageError(f"--{name} must be > 0, got {getattr(args, name)}")
    low, high = env.bias_range
    if low is not None and not (args.bias >= low if env.bias_low_inclusive else args.bias > low):
        raise UsageError(f"--bias must be {'>=' if env.bias_low_inclusive else '>'} {low:g} on "
                         f"{env.name} ({env.bias_meaning}), got {args.bias}")
    if high is not None and args.bias > high:
        raise UsageError(f"--bias must be <= {high:g} on {env.name} ({env.bias_meaning}), "
                         f"got {args.bias}")
    if args.buffer_size < args.batch_size:
        raise UsageError(f"--buffer-size ({args.buffer_size}) must be >= --batch-size ({args.batch_size})")


def planner_devices(args, available):
    """--devices, or all ``available`` devices but at most one per 8 particles (below that a
    device's share is too small to pay for the split)."""
    if args.devices is not None:
        return args.devices
    return max(1, min(available, args.particles // 8))


def planner_mesh(jax, args):
    """The mesh the particles are split over, or None for one device; raises UsageError."""
    from mpqjax import sharding
    devices = jax.local_devices()
    n = planner_devices(args, len(devices))
    if n > len(devices):
        raise UsageError(f"--devices {n}: this machine has {len(devices)} "
                         f"{jax.default_backend()} device(s)")
    return sharding.particle_mesh(devices[:n]) if n > 1 else None


def prepare_out(path, env_name):
    if path is None:
        stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
        path = os.path.join("runs", f"{env_name}-{stamp}")
    if os.path.exists(path) and (not os.path.isdir(path) or os.listdir(path)):
        raise UsageError(f"--out {path} exists and is not empty; refusing to overwrite earlier results")
    try:
        os.makedirs(path, exist_ok=True)
        probe = os.path.join(path, ".write-test")
        open(probe, "w").close()
        os.remove(probe)
    except OSError as e:
        raise UsageError(f"--out {path}: cannot write there ({e.strerror})")
    return path


def write_atomic(path, text):
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        f.write(text)
    os.replace(tmp, path)


def mean_se(values):
    n = len(values)
    mean = sum(values) / n
    if n < 2:
        return mean, None
    var = sum((v - mean) ** 2 for v in values) / (n - 1)
    return mean, math.sqrt(var / n)


def fmt(mean, se):
    return f"{mean:9.2f} ± {se:6.2f}" if se is not None else f"{mean:9.2f}"


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = parse_args(argv)
    except UsageError as e:
        print(f"run.py: error: {e}", file=sys.stderr)
        return 2

    # Heavy imports only after the cheap checks, so bad input answers at once.
    import jax
    cache = os.environ.get("MPQJAX_CACHE_DIR", os.path.expanduser("~/.cache/mpqjax/xla"))
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    # Before anything starts JAX's backends (orbax does, in load_resume): on a CPU each core
    # becomes a device.
    from mpqjax import sharding
    sharding.use_cpu_cores(max(args.devices or 1, sharding.available_cores()))
    import jax.numpy as jnp

    import mpqjax.envs as envs
    from mpqjax import checkpoint, evaluate, mppi, train

    try:
        if args.resume:
            args, prog, out = load_resume(args)
            env = envs.make(args.env)
        else:
            env = envs.make(args.env)
            resolve(args, env)
        mesh = planner_mesh(jax, args)  # before prepare_out: a bad --devices writes nothing
        if not args.resume:
            out = prepare_out(args.out, args.env)
            prog = {"format": 1, "args": dict(vars(args), out=out), "methods": {}, "rows": [],
                    "timing": {}, "mpq_history": [], "ppo_done": {}, "ckpt": 0,
                    "has_success": env.success_steps is not None}
    except UsageError as e:
        print(f"run.py: error: {e}", file=sys.stderr)
        return 2

    d = env.defaults
    plan_cfg = mppi.MPPIConfig(horizon=args.horizon, num_particles=args.particles,
                               action_dim=env.action_dim, iterations=args.iterations,
                               particle_axis=sharding.AXIS if mesh is not None else None)
    cfg = train.TrainConfig(
        mppi=plan_cfg, buffer_size=args.buffer_size, batch_size=args.batch_size,
        updates_per_step=args.updates_per_step, total_steps=args.steps, eval_every=args.eval_every,
        eval_episodes=args.eval_episodes, episode_length=args.episode_length,
        exact_targets=args.exact_targets)
    hp = train.make_hparams(
        lambda_0=args.lambda_0, lambda_final=args.lambda_final, discount=args.discount,
        temperature=args.temperature, variance=args.variance, step_size=d.step_size,
        filter_coeffs=d.filter_coeffs, learning_rate=args.lr, bias=args.bias, env=env)
    seeds = list(range(args.seed, args.seed + args.seeds))
    # Everything runs replicated on the mesh's devices, which split only the particles.
    split = (lambda fn: sharding.replicated(fn, mesh)) if mesh is not None else (lambda fn: fn)
    ctx = dict(env=env, args=args, cfg=cfg, hp=hp, seeds=seeds, out=out, prog=prog, split=split,
               starts=evaluate.validation_starts(env, args.eval_episodes), writer=None,
               keys=jax.vmap(jax.random.PRNGKey)(jnp.asarray(seeds)), stop=None,
               ckpt_dir=os.path.join(out, "checkpoints"), checkpoint=checkpoint)
    install_signal_handlers(ctx)
    # Wall time adds up over resumed sessions: this session's time plus what earlier ones saved.
    ctx["clock"] = (time.perf_counter(), prog["timing"].get("wall_s", 0.0))
    if args.tensorboard:
        from tensorboardX import SummaryWriter
        ctx["writer"] = SummaryWriter(os.path.join(out, "tensorboard"))
    try:
        baselines = [m for m in args.methods if m.startswith("mppi") and m not in prog["methods"]]
        if baselines:
            prog["methods"].update(run_mppi(ctx, baselines))
            save_progress(ctx)
        if "mpq" in args.methods and "mpq" not in prog["methods"]:
            prog["methods"]["mpq"] = run_mpq(ctx)
            save_progress(ctx)
        if "ppo" in args.methods:
            prog["methods"]["ppo"] = run_ppo(ctx)
    except Stop as e:
        print(f"run.py: {e}", file=sys.stderr)
        return e.code
    finally:
        if ctx["writer"] is not None:
            ctx["writer"].close()

    prog["timing"]["wall_s"] = wall_time(ctx)
    methods = {m: prog["methods"][m] for m in args.methods}
    rows = prog["rows"] + mpq_rows(prog) + ppo_rows(prog)
    config = dict(prog["args"])
    config.update(validation_seed=evaluate.VALIDATION_SEED, step_size=d.step_size,
                  filter_coeffs=list(d.filter_coeffs), q_hidden=list(cfg.q_hidden),
                  value_mode=plan_cfg.value_mode,
                  terminal_q="Qhat(s_H, a_{H-1}): the last planned action repeated")
    results = {"env": args.env, "config": config, "versions": versions(),
               "machine": dict(machine(jax), planner_devices=1 if mesh is None else mesh.size),
               "methods": methods, "timing": prog["timing"]}
    if "mppi-true" in methods:
        results["sample_efficiency"] = sample_efficiency(methods)
    results, flagged = finite_only(results)
    if flagged:
        results["nonfinite"] = flagged  # fields that were NaN or inf, written as null
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CSV_FIELDS, restval="")
    w.writeheader()
    for row in rows:
        clean, bad = finite_only(row)
        if bad:
            clean["flags"] = "nonfinite:" + "|".join(bad)
        w.writerow({k: ("" if v is None else v) for k, v in clean.items()})
    write_atomic(os.path.join(out, "curves.csv"), buf.getvalue())
    write_atomic(os.path.join(out, "results.json"), json.dumps(results, indent=2) + "\n")
    plot(results, rows, os.path.join(out, "curves.png"), args)
    print_table(results, out)
    return 0


class Stop(Exception):
    """Ends the run early with a message and an exit code (interrupt, divergence)."""

    def __init__(self, message, code):
        super().__init__(message)
        self.code = code


def install_signal_handlers(ctx):
    """First SIGINT/SIGTERM: finish the current block, checkpoint, exit. Second: exit at once
    (the checkpoint of the last validation is kept)."""
    import signal

    def handler(signum, frame):
        if ctx["stop"] is not None:
            raise KeyboardInterrupt
        ctx["stop"] = signum
        print(f"\nrun.py: {signal.Signals(signum).name}: stopping after the current block "
              "(send it again to stop at once; the last checkpoint is kept)", file=sys.stderr,
              flush=True)

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def wall_time(ctx):
    start, before = ctx["clock"]
    return before + time.perf_counter() - start


def save_progress(ctx, mpq_state=None):
    """Checkpoint everything done so far; then stop if a signal asked for it."""
    import jax.numpy as jnp
    prog = ctx["prog"]
    prog["ckpt"] += 1
    prog["timing"]["wall_s"] = wall_time(ctx)
    state = {"mpq": mpq_state} if mpq_state is not None else {"none": jnp.zeros(())}
    ctx["checkpoint"].save(ctx["ckpt_dir"], prog["ckpt"], state,
                           {"prog": prog, "has_mpq_state": mpq_state is not None})
    if ctx["stop"] is not None:
        import signal
        raise Stop(f"interrupted ({signal.Signals(ctx['stop']).name}); checkpoint saved. Resume "
                   f"with: python experiments/run.py --resume {ctx['out']}",
                   128 + int(ctx["stop"]))


def load_resume(cli_args):
    """(args, progress, out) of the run in --resume DIR; raises UsageError."""
    from mpqjax import checkpoint
    out = cli_args.resume
    ckpt_dir = os.path.join(out, "checkpoints")
    if os.path.exists(os.path.join(out, "results.json")):
        raise UsageError(f"--resume {out}: that run has finished (results.json exists)")
    try:
        step = checkpoint.latest_step(ckpt_dir)
    except Exception:  # a folder that is not an orbax checkpoint directory
        step = None
    if step is None:
        raise UsageError(f"--resume {out}: no checkpoint found in {ckpt_dir}")
    prog = checkpoint.restore_metadata(ckpt_dir, step)["prog"]
    args = argparse.Namespace(**prog["args"])
    args.resume = out
    args.no_progress = cli_args.no_progress
    # By default the run's own device count, so a resumed run repeats its rounding bit for bit.
    if cli_args.devices is not None:
        args.devices = cli_args.devices
    return args, prog, out


def finite_only(obj, path=""):
    """(copy of obj with every NaN/inf float replaced by None, list of the paths replaced)."""
    bad = []

    def walk(x, p):
        if isinstance(x, float) and not math.isfinite(x):
            bad.append(p or "value")
            return None
        if isinstance(x, dict):
            return {k: walk(v, f"{p}.{k}" if p else str(k)) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [walk(v, f"{p}[{i}]") for i, v in enumerate(x)]
        return x

    return walk(obj, path), bad


CSV_FIELDS = ["method", "seed", "env_step", "reward", "success_rate", "lambda", "q_loss", "ess",
              "train_cost", "flags"]


def summarize(label, per_val, steps, success=None, **extra):
    """Per-seed curves [S, V] of mean validation reward (and, for tasks with a success criterion,
    of success rate) -> the results.json entry of one method."""
    import numpy as np
    per_val = np.asarray(per_val, np.float64)
    final, best = per_val[:, -1].tolist(), per_val.max(axis=1).tolist()
    fm, fs = mean_se(final)
    bm, bs = mean_se(best)
    out = {"label": label, "per_seed_final": final, "per_seed_best": best, "final_mean": fm,
           "final_se": fs, "best_mean": bm, "best_se": bs, "curve_steps": list(steps),
           "curve_mean": per_val.mean(axis=0).tolist()}
    if success is not None:
        success = np.asarray(success, np.float64)
        sf, sb = success[:, -1].tolist(), success.max(axis=1).tolist()
        (sfm, sfs), (sbm, sbs) = mean_se(sf), mean_se(sb)
        out.update(success_per_seed_final=sf, success_final_mean=sfm, success_final_se=sfs,
                   success_best_mean=sbm, success_best_se=sbs,
                   success_curve_mean=success.mean(axis=0).tolist())
    out.update(extra)
    return out


def run_mppi(ctx, baselines):
    """Both MPPI baselines as one program: the planner without Q, vmapped over the planner's
    bias factor (0 = the true model) and the seeds. They do not learn: one validation each."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    from mpqjax import train

    args, hp, starts, prog = ctx["args"], ctx["hp"], ctx["starts"], ctx["prog"]
    base = train.make_train(ctx["env"], dataclasses.replace(ctx["cfg"], use_q=False))
    biases = jnp.asarray([0.0 if m == "mppi-true" else args.bias for m in baselines])
    hp_b = jax.vmap(lambda b: hp._replace(bias=b))(biases)
    ones = jnp.ones((), jnp.float32)
    fn = jax.vmap(jax.vmap(lambda k, h: base.evaluate(k, None, ones, h, starts), (0, None)),
                  (None, 0))
    eval_keys = jax.vmap(lambda k: jax.random.fold_in(k, 7))(ctx["keys"])
    t0 = time.perf_counter()
    compiled = jax.jit(ctx["split"](fn)).lower(eval_keys, hp_b).compile()
    prog["timing"]["mppi_compile_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    result = jax.device_get(jax.block_until_ready(compiled(eval_keys, hp_b)))  # [M, S, E]
    prog["timing"]["mppi_run_s"] = time.perf_counter() - t0
    rewards, successes = np.asarray(result.reward), np.asarray(result.success, np.float64)
    has_success = ctx["env"].success_steps is not None
    out = {}
    for mi, m in enumerate(baselines):
        per_seed = [float(r) for r in rewards[mi].mean(axis=-1)]
        per_seed_s = [float(r) for r in successes[mi].mean(axis=-1)]
        out[m] = summarize(LABELS[m], [[r] for r in per_seed], [0],
                           [[r] for r in per_seed_s] if has_success else None,
                           planner_bias=float(biases[mi]),
                           note="no learning: validated once per seed, drawn as a dashed line")
        if not args.no_progress:
            extra = (f", success rate {fmt(out[m]['success_final_mean'], out[m]['success_final_se']).strip()}"
                     if has_success else "")
            print(f"{LABELS[m]}: validation reward "
                  f"{fmt(out[m]['final_mean'], out[m]['final_se']).strip()}{extra}", flush=True)
        for si, s in enumerate(ctx["seeds"]):
            row = {"method": m, "seed": s, "env_step": 0, "reward": per_seed[si], "lambda": 1.0}
            if has_success:
                row["success_rate"] = per_seed_s[si]
            prog["rows"].append(row)
    return out


def _block_record(metrics):
    """One block's metrics (leading axis: seeds) as JSON-able lists; the only form results are
    computed from, so a resumed run and an uninterrupted one give identical numbers."""
    import numpy as np
    seed_mean = lambda x: [float(v) for v in np.asarray(x, np.float32).reshape(len(x), -1).mean(-1)]
    return {"step": int(np.max(metrics.step)), "reward": seed_mean(metrics.eval_reward),
            "success": seed_mean(metrics.eval_success),
            "lambda": seed_mean(metrics.eval_lambda), "q_loss": seed_mean(metrics.train.loss),
            "ess": seed_mean(metrics.train.ess), "train_cost": seed_mean(metrics.train.cost),
            "invalid_particles": seed_mean(metrics.train.invalid),
            "all_invalid_steps": seed_mean(metrics.train.all_invalid)}


def run_mpq(ctx):
    """MPQ(λ): every seed in one batch; one compiled block program, a Python loop that reports
    progress, checks for divergence and checkpoints after every validation."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    from mpqjax import train

    args, cfg, hp, starts, prog = ctx["args"], ctx["cfg"], ctx["hp"], ctx["starts"], ctx["prog"]
    trainer = train.make_train(ctx["env"], cfg)
    init_fn = jax.jit(ctx["split"](jax.vmap(trainer.init, (0, None))))
    # One program for every block; do_train=False gives the validation at env step 0.
    block_fn = jax.jit(ctx["split"](jax.vmap(trainer.train_block, (0, None, None, None))),
                       donate_argnums=0)
    t0 = time.perf_counter()
    state = init_fn(ctx["keys"], hp)
    block_c = block_fn.lower(state, hp, starts, jnp.bool_(True)).compile()
    prog["timing"]["mpq_compile_s"] = time.perf_counter() - t0
    history = prog["mpq_history"]
    if history:  # resuming: the state after the last saved validation
        state, _ = ctx["checkpoint"].restore(ctx["ckpt_dir"], {"mpq": state})
        state = state["mpq"]
    t0 = time.perf_counter()
    bar = progress(args.steps, args.no_progress, "MPQ(λ)")
    bar.update(history[-1]["step"] if history else 0)
    try:
        _mpq_blocks(ctx, block_c, state, bar, t0)
    finally:
        bar.close()  # before any stop message, so it starts on its own line
    per_val = np.array([h["reward"] for h in history]).T  # [S, V]
    success = (np.array([h["success"] for h in history]).T
               if ctx["env"].success_steps is not None else None)
    invalid = float(np.sum([h["all_invalid_steps"] for h in history]) * cfg.eval_every)
    return summarize(LABELS["mpq"], per_val, [h["step"] for h in history], success,
                     all_invalid_planning_steps=invalid)


def _mpq_blocks(ctx, block_c, state, bar, t0):
    """The block loop of run_mpq: train, check, record, checkpoint, until --steps."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    from mpqjax import train

    args, hp, starts, writer, prog = ctx["args"], ctx["hp"], ctx["starts"], ctx["writer"], ctx["prog"]
    history = prog["mpq_history"]
    while not history or history[-1]["step"] < args.steps:
        state, metrics = block_c(state, hp, starts, jnp.bool_(bool(history)))
        metrics = jax.device_get(metrics)
        reason = train.diverged(metrics, args.discount) if history else None
        if reason:
            last = history[-1]["step"]
            raise Stop(f"MPQ(λ) stopped at env step {int(np.max(metrics.step))}: Q diverged: "
                       f"{reason}. The last good checkpoint (env step {last}) is kept in "
                       f"{ctx['ckpt_dir']}; no results were written.", 3)
        rec = _block_record(metrics)
        history.append(rec)
        latest = float(np.mean(rec["reward"]))
        bar.set_postfix_str(f"val reward {latest:.1f}, λ {np.mean(rec['lambda']):.3f}",
                            refresh=False)
        bar.update(rec["step"] - bar.n)
        if writer is not None:
            writer.add_scalar("mpq/val_reward_mean", latest, rec["step"])
            writer.add_scalar("mpq/lambda", float(np.mean(rec["lambda"])), rec["step"])
            writer.add_scalar("mpq/q_loss", float(np.mean(rec["q_loss"])), rec["step"])
        prog["timing"]["mpq_run_s"] = (prog["timing"].get("mpq_run_s", 0.0)
                                       + time.perf_counter() - t0)
        t0 = time.perf_counter()
        save_progress(ctx, state)


def mpq_rows(prog):
    rows = []
    for h in prog["mpq_history"]:
        for si, s in enumerate(range(prog["args"]["seed"], prog["args"]["seed"] + prog["args"]["seeds"])):
            rows.append({"method": "mpq", "seed": s, "env_step": h["step"], "reward": h["reward"][si],
                         "lambda": h["lambda"][si], "q_loss": h["q_loss"][si], "ess": h["ess"][si],
                         "train_cost": h["train_cost"][si]})
            if prog.get("has_success"):
                rows[-1]["success_rate"] = h["success"][si]
    return rows if "mpq" in prog["methods"] else []


def run_ppo(ctx):
    """Brax PPO on the true world, one seed after another (each checkpointed when done),
    validated on the same starts."""
    import numpy as np
    from mpqjax import ppo

    args, prog = ctx["args"], ctx["prog"]
    config = ppo.PPOConfig()
    done = prog["ppo_done"]
    bar = progress(args.ppo_steps * len(ctx["seeds"]), args.no_progress, "PPO")
    bar.update(args.ppo_steps * len(done))
    try:
        _ppo_seeds(ctx, config, bar)
    finally:
        bar.close()  # before any stop message, so it starts on its own line
    runs = [done[str(s)] for s in ctx["seeds"]]
    per_val = np.array([r["reward"] for r in runs])
    asym = [ppo.asymptotic(c) for c in per_val]
    am, ase = mean_se(asym)
    success = None
    extra = {}
    if ctx["env"].success_steps is not None:
        success = np.array([r["success"] for r in runs])
        s_asym = [ppo.asymptotic(c) for c in success]
        sam, sase = mean_se(s_asym)
        extra = dict(success_asymptotic_mean=sam, success_asymptotic_se=sase)
    prog["timing"]["ppo_compile_s"] = float(np.mean([r["compile_s"] for r in runs]))
    return summarize(LABELS["ppo"], per_val, runs[0]["steps"], success, **extra,
                     per_seed_asymptotic=asym,
                     asymptotic_mean=am, asymptotic_se=ase, env_steps=args.ppo_steps,
                     steps_per_s=float(np.mean([r["steps_per_s"] for r in runs])),
                     settings=config.as_dict(),
                     note="asymptotic = mean of the last 10 validations (the paper's dashed line)")


def _ppo_seeds(ctx, config, bar):
    """The seed loop of run_ppo: train and validate each seed not done yet, checkpoint after each."""
    import numpy as np
    from mpqjax import ppo

    args, env, writer, done = ctx["args"], ctx["env"], ctx["writer"], ctx["prog"]["ppo_done"]
    for s in ctx["seeds"]:
        if str(s) in done:
            continue
        seen = {"step": 0}

        def on_validation(step, reward, s=s, seen=seen):
            bar.set_postfix_str(f"seed {s}, val reward {reward:.1f}", refresh=False)
            bar.update(step - seen["step"])
            seen["step"] = step
            if writer is not None:
                writer.add_scalar(f"ppo/val_reward_seed{s}", reward, step)

        res = ppo.train(env, config, s, args.ppo_steps, args.ppo_eval_every, ctx["starts"],
                        args.episode_length, on_validation)
        done[str(s)] = {"steps": res.steps.tolist(),
                        "reward": [float(r) for r in np.asarray(res.reward, np.float32).mean(-1)],
                        "success": [float(r) for r in np.asarray(res.success, np.float32).mean(-1)],
                        "steps_per_s": res.steps_per_s, "compile_s": res.compile_s}
        save_progress(ctx)


def ppo_rows(prog):
    if "ppo" not in prog["methods"]:
        return []
    rows = [{"method": "ppo", "seed": int(s), "env_step": st, "reward": r}
            for s, run in prog["ppo_done"].items() for st, r in zip(run["steps"], run["reward"])]
    if prog.get("has_success"):
        rates = [r for run in prog["ppo_done"].values() for r in run["success"]]
        for row, rate in zip(rows, rates):
            row["success_rate"] = rate
    return rows


def sample_efficiency(methods):
    """Env steps each learning method needs until its seed-mean validation reward first comes
    within 10% of true-model MPPI's (reward >= R_true - 0.1 |R_true|), or "not reached"."""
    ref = methods["mppi-true"]["final_mean"]
    threshold = ref - 0.1 * abs(ref)
    out = {"reference": "mppi-true", "reference_reward": ref, "threshold": threshold,
           "rule": "first validation whose mean over seeds >= R_true - 0.1 |R_true|"}
    for m in ("mpq", "ppo"):
        if m not in methods:
            continue
        hit = [st for st, r in zip(methods[m]["curve_steps"], methods[m]["curve_mean"])
               if r >= threshold]
        out[m] = hit[0] if hit else "not reached"
    return out


def progress(total, disabled, desc):
    from tqdm import tqdm
    return tqdm(total=total, unit="step", desc=desc, disable=disabled, dynamic_ncols=True,
                smoothing=0.3)


def versions():
    from importlib import metadata
    names = ["mpqjax", "jax", "jaxlib", "mujoco", "mujoco-mjx", "flax", "optax", "brax",
             "orbax-checkpoint", "numpy"]
    out = {}
    for n in names:
        try:
            out[n] = metadata.version(n)
        except metadata.PackageNotFoundError:
            out[n] = None
    out["python"] = platform.python_version()
    return out


def machine(jax):
    return {"platform": platform.platform(), "processor": platform.processor(),
            "cpu_count": os.cpu_count(), "jax_backend": jax.default_backend(),
            "devices": [str(d) for d in jax.devices()]}


def _seed_curves(rows, method, key="reward"):
    import numpy as np
    per_seed = {}
    for r in rows:
        if r["method"] == method:
            per_seed.setdefault(r["seed"], []).append(r[key])
    return np.array(list(per_seed.values()), np.float64)  # [S, V]


def _band(ax, x, y, color, label, **kw):
    import numpy as np
    mean = y.mean(axis=0)
    ax.plot(x, mean, color=color, lw=2, label=label, **kw)
    if y.shape[0] > 1:
        se = y.std(axis=0, ddof=1) / np.sqrt(y.shape[0])
        ax.fill_between(x, mean - se, mean + se, color=color, alpha=0.25, lw=0)


DASHED = {"mppi-true": ("tab:green", "final"), "mppi-biased": ("tab:red", "final"),
          "ppo": ("tab:purple", "asymptotic")}


def _paper_panel(ax, results, rows, args, key, prefix, ylabel):
    """The paper's Fig. 2/3 layout: MPQ(λ) over its training steps, MPPI and PPO's asymptote
    dashed. key/prefix select reward ("reward", "") or success rate ("success_rate", "success_")."""
    import numpy as np
    methods = results["methods"]
    if "mpq" in methods:
        _band(ax, np.array(methods["mpq"]["curve_steps"]), _seed_curves(rows, "mpq", key),
              "tab:blue", f"MPQ(λ), λ {args.lambda_0:g}→{args.lambda_final:g}")
    for m, (color, which) in DASHED.items():
        if m in methods:
            r = methods[m]
            mean, se = r[f"{prefix}{which}_mean"], r[f"{prefix}{which}_se"]
            label = r["label"] + (" asymptote" if which == "asymptotic" else "")
            ax.axhline(mean, color=color, ls="--", lw=1.6, label=label)
            if se:
                ax.axhspan(mean - se, mean + se, color=color, alpha=0.12, lw=0)
    ax.set_xlim(0, args.steps)
    ax.set_xlabel("training steps (real env steps)")
    ax.set_ylabel(f"{ylabel} ({args.eval_episodes} validation episodes)")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=9)


def plot(results, rows, path, args):
    """Reward in the paper's layout; beside it the success rate (tasks that define one) and,
    when PPO ran, every reward learning curve on one log env-step axis."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    methods = results["methods"]
    has_ppo = "ppo" in methods
    has_success = any("success_final_mean" in r for r in methods.values())
    n_panels = 1 + has_success + has_ppo
    fig, axes = plt.subplots(1, n_panels, figsize=(6.5 * n_panels, 4.5), dpi=120, squeeze=False)
    ax = axes[0, 0]
    _paper_panel(ax, results, rows, args, "reward", "", "average reward")
    n = args.seeds
    ax.set_title(f"{results['env']}: b = {args.bias:g}, H = {args.horizon}, K = {args.particles}, "
                 f"{n} seed{'s' if n > 1 else ''} (mean ± s.e.)", fontsize=10)
    if has_success:
        ax_s = axes[0, 1]
        _paper_panel(ax_s, results, rows, args, "success_rate", "success_", "success rate")
        ax_s.set_ylim(-0.03, 1.03)
        ax_s.set_title("success rate", fontsize=10)
    if has_ppo:
        ax2 = axes[0, n_panels - 1]
        y_ppo = _seed_curves(rows, "ppo")
        _band(ax2, np.maximum(np.array(methods["ppo"]["curve_steps"]), 1), y_ppo, "tab:purple",
              methods["ppo"]["label"])
        if "mpq" in methods:
            _band(ax2, np.maximum(np.array(methods["mpq"]["curve_steps"]), 1),
                  _seed_curves(rows, "mpq"), "tab:blue", "MPQ(λ)")
        for m in ("mppi-true", "mppi-biased"):
            if m in methods:
                ax2.axhline(methods[m]["final_mean"], color=DASHED[m][0], ls="--", lw=1.4,
                            label=methods[m]["label"])
        ax2.set_xscale("log")
        lo = np.percentile(np.concatenate([c[m]["curve_mean"] for c in [methods] for m in c]), 5)
        ax2.set_ylim(bottom=min(lo, ax.get_ylim()[0]), top=ax.get_ylim()[1])
        ax2.set_xlabel("env steps (log scale)")
        ax2.set_title("sample efficiency: learning curves on one env-step axis", fontsize=10)
        ax2.grid(alpha=0.3, which="both")
        ax2.legend(loc="lower right", fontsize=9)
    fig.tight_layout()
    tmp = path + ".tmp.png"
    fig.savefig(tmp)
    plt.close(fig)
    os.replace(tmp, path)


def print_table(results, out):
    print()
    has_success = any("success_final_mean" in r for r in results["methods"].values())
    print(f"{'method':<22}{'final reward':>20}{'best reward':>20}{'asymptotic':>20}"
          + (f"{'final success':>20}" if has_success else ""))
    for m, r in results["methods"].items():
        asym = fmt(r["asymptotic_mean"], r["asymptotic_se"]) if "asymptotic_mean" in r else ""
        succ = fmt(r["success_final_mean"], r["success_final_se"]) if has_success else ""
        print(f"{r['label']:<22}{fmt(r['final_mean'], r['final_se']):>20}"
              f"{fmt(r['best_mean'], r['best_se']):>20}{asym:>20}{succ:>20}")
    if "sample_efficiency" in results:
        se = results["sample_efficiency"]
        parts = [f"{m}: {se[m]}" for m in ("mpq", "ppo") if m in se]
        if parts:
            print(f"env steps to within 10% of MPPI-true ({se['threshold']:.1f}): " + ", ".join(parts))
    t = results["timing"]
    parts = [f"wall {t['wall_s']:.1f} s"]
    for k in ("mpq_compile_s", "mpq_run_s", "mppi_compile_s", "mppi_run_s", "ppo_compile_s"):
        if k in t:
            parts.append(f"{k[:-2].replace('_', ' ')} {t[k]:.1f} s")
    if "ppo" in results["methods"]:
        parts.append(f"ppo {results['methods']['ppo']['steps_per_s']:.0f} env steps/s")
    print("; ".join(parts))
    print(f"results in {out}/ (results.json, curves.csv, curves.png)")


if __name__ == "__main__":
    sys.exit(main())
