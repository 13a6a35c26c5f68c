"""Arguments and every check of the input, before anything compiles.

``build_parser`` is run.py's parser; figures build the same namespace from a panel's settings
(``settings_namespace``), so both pass through ``resolve``: task defaults filled in, ranges,
counters that would overflow, and an estimate of the program's memory against the machine's.
Every failure is a ``UsageError``: one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import math
import os

from harness import cluster
from harness.errors import UsageError
from mpqjax.envs import defaults as task_defaults

METHODS = ("mpq", "mppi-true", "mppi-biased", "ppo")
INT32_MAX = 2**31 - 1


class Parser(argparse.ArgumentParser):
    def error(self, message):  # one clear line instead of usage + message
        raise UsageError(message)


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows a default only where the flag has a fixed one (task defaults say [task: ...])."""

    def _get_help_string(self, action):
        if action.default in (None, False) or action.default is argparse.SUPPRESS:
            return action.help
        return super()._get_help_string(action)


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    """The settings of one run (shared by run.py and, as defaults, by every figure)."""
    p.add_argument("--env", default="cartpole", help="task: cartpole (CartpoleSwingup), peg (SawyerPegInsertion as the "
                        "authors ran it, noisy target sensor; options peg:scoring=reading, "
                        "walls=reading, model=v0, success=consecutive: the earlier task's "
                        "choices), peg-v0 (the earlier peg task whole), "
                        "peg-mass (peg with a wrong peg mass), pen (Adroit InHandManipulation), "
                        "or playground:NAME for any MuJoCo Playground env, e.g. "
                        "playground:CartpoleSwingup (needs pip install \".[playground]\"; MJX "
                        "physics; the planner's body masses and inertias x (1 + b))")
    p.add_argument("--physics", choices=("mjx", "c"), default=None,
                   help="physics of the true world and of every planner: mjx (MJX-JAX, the one "
                        "for GPUs) or c (C MuJoCo on the CPU's cores, one host call per planned "
                        "horizon; mpqjax.c_physics) [default on a CPU: the faster one for the "
                        "task (benchmarks/protocol.py, docs/performance.md): mjx for cartpole, c for peg, "
                        "peg-mass and pen; for a playground: env c where its geoms can touch "
                        "(not the acrobot), else mjx; on a GPU: mjx]")
    p.add_argument("--methods", default=",".join(METHODS),
                   help="comma list of: " + ", ".join(METHODS))
    p.add_argument("--steps", type=int, default=None,
                   help="MPQ(λ) training steps (real env steps) per seed " + task_defaults.help_text('total_steps'))
    p.add_argument("--seeds", type=int, default=3, help="number of training seeds, run as one batch")
    p.add_argument("--seed", type=int, default=0, help="first training seed (seeds are seed..seed+n-1)")
    p.add_argument("--eval-every", type=int, default=None,
                   help="training steps between validations; must divide --steps " + task_defaults.help_text('eval_every'))
    p.add_argument("--eval-episodes", type=int, default=None,
                   help="fixed validation start states (episodes per validation) " + task_defaults.help_text('eval_episodes'))
    p.add_argument("--episode-length", type=int, default=None,
                   help="steps per training and validation episode " + task_defaults.help_text('episode_length'))
    p.add_argument("--lambda", dest="lambda_0", metavar="LAMBDA", type=float, default=None,
                   help="initial λ in [0, 1] " + task_defaults.help_text('lambda_0'))
    p.add_argument("--lambda-final", type=float, default=None,
                   help="λ at the end of training, in (0, --lambda]; equal to --lambda for a "
                        "constant λ " + task_defaults.help_text('lambda_final'))
    p.add_argument("--horizon", type=int, default=None, help="MPPI horizon H " + task_defaults.help_text('horizon'))
    p.add_argument("--particles", type=int, default=None, help="MPPI particles K " + task_defaults.help_text('particles'))
    p.add_argument("--iterations", type=int, default=1, help="MPPI iterations per real step")
    p.add_argument("--variance", type=float, default=None, help="MPPI noise variance " + task_defaults.help_text('variance'))
    p.add_argument("--temperature", type=float, default=None, help="MPPI temperature β " + task_defaults.help_text('temperature'))
    p.add_argument("--discount", type=float, default=None, help="discount γ " + task_defaults.help_text('discount'))
    p.add_argument("--bias", type=float, default=None,
                   help="model bias factor b. " + task_defaults.bias_help())
    p.add_argument("--lr", type=float, default=1e-3, help="Adam learning rate of the Q-network")
    p.add_argument("--batch-size", type=int, default=None, help="Q minibatch size " + task_defaults.help_text('batch_size'))
    p.add_argument("--buffer-size", type=int, default=None, help="FIFO replay buffer size " + task_defaults.help_text('buffer_size'))
    p.add_argument("--updates-per-step", type=int, default=1, help="Adam steps per real step")
    p.add_argument("--normalize-obs", action="store_true",
                   help="standardise the Q-network's input by the running mean and std of the "
                        "true world's observations (Brax running_statistics; not in the paper)")
    p.add_argument("--lambda-rule", choices=("schedule", "adaptive"), default="schedule",
                   help="schedule: the paper's λ_t from --lambda to --lambda-final; adaptive (not "
                        "in the paper): λ per particle and horizon step from the learned errors "
                        "of Q and of the biased model, by inverse variance (mpqjax.adaptive_lambda;"
                        " --lambda and --lambda-final are then not used) [schedule]")
    p.add_argument("--ensemble", type=int, default=None,
                   help="Q-heads of a bootstrap ensemble, the planner's Q their mean [1; 5 with "
                        "--lambda-rule adaptive, which reads their spread]")
    p.add_argument("--pessimistic-q", action="store_true",
                   help="plan with the largest of the --ensemble heads' costs-to-go instead of "
                        "their mean (TD3's clipped double Q over all heads; not in the paper): "
                        "counters the soft-min's pick of the particle Q favours most, which every "
                        "stored target feeds back. Needs --ensemble >= 2 and the schedule's λ")
    p.add_argument("--clip-q", action="store_true",
                   help="plan with Q clipped to the range of the Q targets in the buffer (not in "
                        "the paper): the targets then stay within the returns' own bounds, "
                        "whatever Q makes of states outside its data (mpqjax.train.target_range)."
                        " Not with --exact-targets or --lambda-rule adaptive")
    p.add_argument("--exact-targets", action="store_true",
                   help="Alg. 1 as written: recompute every minibatch target by planning from s' "
                        "(slow) instead of storing the planner's value (the paper's practical variant)")
    p.add_argument("--ppo-steps", type=int, default=None,
                   help="PPO env steps per seed (its own budget; a multiple of --ppo-eval-every) "
                        "[task default]")
    p.add_argument("--ppo-eval-every", type=int, default=None,
                   help="PPO env steps between validations (a multiple of the preset's samples "
                        "per iteration: mpqjax 4000, playground 983040) [task default]")
    p.add_argument("--ppo-preset", default=None, choices=("mpqjax", "playground"),
                   help="Brax PPO settings: mpqjax (200 envs, 2x64 policy, our sweep) or "
                        "playground (MuJoCo Playground's tuned CartpoleSwingup settings: 2048 "
                        "envs, batch 1024, unroll 30, discount 0.995; mpqjax/ppo.py lists all) "
                        "[task: playground tasks playground, ours mpqjax]")


def add_session_arguments(p: argparse.ArgumentParser, what: str = "run", resume: bool = True,
                          out: bool = True) -> None:
    """Flags of a session rather than of the experiment (output, resume, devices, display);
    ``resume``/``out``: whether to offer --resume DIR and --out (a mode of its own may not)."""
    if out:
        p.add_argument("--out", default=None,
                       help=f"output folder; must not exist or be empty [default: runs/<{what}>-<time>]")
    if resume:
        p.add_argument("--resume", metavar="DIR", default=None,
                       help=f"continue the interrupted {what} in DIR from its last good checkpoint "
                            "(taken after each MPPI baseline and at every validation; each is "
                            "verified against its digest), with its own settings; no other flags "
                            "but --no-progress and --devices")
    p.add_argument("--devices", type=int, default=None,
                   help="devices to split each planning step's particles over (results agree "
                        "to float rounding for any count). On a CPU each core becomes a JAX device. "
                        "[default: all cores or GPUs, at most one per 8 particles]; PPO always "
                        "runs on one device (Brax would re-split its batch)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (for logs)")
    cluster.add_arguments(p)


def build_parser() -> argparse.ArgumentParser:
    p = Parser(
        prog="run.py",
        description="MPQ(λ) against MPPI with the true and the biased model and Brax PPO, on "
                    "the paper's validation protocol (fixed start states shared by every "
                    "method). Defaults marked [task: ...] come from the task (the paper's "
                    "tables). Ctrl-C checkpoints after the current block; --resume continues.",
        formatter_class=HelpFormatter)
    add_run_arguments(p)
    add_session_arguments(p)
    p.add_argument("--tensorboard", action="store_true",
                   help="also write TensorBoard event files to OUT/tensorboard")
    p.add_argument("--keep-q-history", action="store_true",
                   help="also keep MPQ(λ)'s learned Q after every validation (with the adaptive "
                        "λ its error network too), in OUT/q_history/STEP.msgpack, each the "
                        "format and about the size of q_final.msgpack: for lambda_map.py "
                        "--steps, the λ map at several points of training")
    return p


RESUME_FLAGS = ("--resume", "--no-progress", "--devices", "--coordinator", "--num-processes",
                "--process-id")


def check_session(args, argv) -> None:
    """Checks of the session flags (no JAX); raises UsageError."""
    if args.devices is not None and args.devices < 1:
        raise UsageError(f"--devices must be >= 1, got {args.devices}")
    if args.resume is not None:
        others = [a for a in argv if a.startswith("--") and a.split("=")[0] not in RESUME_FLAGS]
        if others:
            raise UsageError(f"--resume uses the run's own settings; drop {' '.join(others)}")
        if not os.path.isdir(args.resume):
            raise UsageError(f"--resume {args.resume}: no such folder")


def parse_args(argv):
    """Parses and checks everything that does not need JAX; raises UsageError."""
    args = build_parser().parse_args(argv)
    check_session(args, argv)
    if args.resume is not None:
        return args
    check_given(args)
    check_env_and_methods(args)
    return args


def check_given(args) -> None:
    """The range checks of the values given on the command line that need no task default, so
    that they answer before anything imports JAX; ``resolve`` calls it again with every default
    filled in, so these checks are written once."""
    for name in SIZES:
        value = getattr(args, name, None)
        if value is not None and value < 1:
            raise UsageError(f"{flag(name)} must be >= 1, got {value}")
        if value is not None and value > INT32_MAX:  # the program's counters are int32
            raise UsageError(f"{flag(name)} = {value} overflows the program's int32 counters "
                             f"(at most {INT32_MAX})")
    for name in FLOATS:
        value = getattr(args, name, None)
        if value is not None and not math.isfinite(value):
            raise UsageError(f"{flag(name)} must be a finite number, got {value}")
    for name in ("lambda_0", "lambda_final", "discount"):
        value = getattr(args, name, None)
        if value is not None and not 0.0 <= value <= 1.0:
            raise UsageError(f"{flag(name)} must be in [0, 1], got {value}")
    for name in ("variance", "temperature", "lr"):
        value = getattr(args, name, None)
        if value is not None and not value > 0:
            raise UsageError(f"--{name} must be > 0, got {value}")
    if args.clip_q and (args.exact_targets or args.lambda_rule == "adaptive"):
        raise UsageError("--clip-q clips to the stored targets with the schedule's λ: not with "
                         "--exact-targets or --lambda-rule adaptive")
    if args.lambda_rule == "adaptive" and args.exact_targets:
        raise UsageError("--lambda-rule adaptive stores the planner's targets; it does not "
                         "combine with --exact-targets")
    known = task_defaults.of(args.env)  # a built-in task's defaults, as plain data
    if known is not None:
        d, _ = known
        steps = d.total_steps if args.steps is None else args.steps
        every = d.eval_every if args.eval_every is None else args.eval_every
        if steps % every:
            raise UsageError(f"--eval-every ({every}) must divide --steps ({steps})")
        if args.bias is not None:
            _check_bias(args.bias, d, args.env, "")


def check_env_and_methods(args) -> None:
    import mpqjax.envs as envs  # light: does not build any model

    if not envs.known(args.env):
        raise UsageError(envs.unknown_message(args.env))
    methods = args.methods if isinstance(args.methods, list) else args.methods.split(",")
    methods = [m.strip() for m in methods if m.strip()]
    bad = [m for m in methods if m not in METHODS]
    if bad or not methods:
        raise UsageError(f"--methods: unknown {', '.join(bad) or '(empty)'}; valid: {', '.join(METHODS)}")
    args.methods = list(dict.fromkeys(methods))


def make_env(name: str, physics: str = "mjx"):
    """``mpqjax.envs.make``, with a task that cannot be built (an optional package's env whose
    model fails to load, say) answered as one line instead of a traceback."""
    import mpqjax.envs as envs
    from mpqjax.mjx_patch import import_mjx
    import_mjx(warp=False)  # if MJX is not imported yet: without the Warp backend it never runs
    try:
        return envs.make(name, physics=physics)
    except (KeyError, ImportError) as e:
        raise UsageError(str(e).strip("'\"")) from None
    except Exception as e:  # a model that does not build with this stack
        cause = " ".join(str(e).split()) or type(e).__name__
        raise UsageError(f"env {name!r} could not be built: {type(e).__name__}: {cause}") from None


def settings_namespace(**settings) -> argparse.Namespace:
    """run.py's namespace with its defaults and the given settings (keys as dest names)."""
    p = build_parser()
    args = p.parse_args([])
    for k, v in settings.items():
        if not hasattr(args, k):
            raise KeyError(f"unknown run setting {k!r}")
        setattr(args, k, v)
    return args


SIZES = ("steps", "seeds", "eval_every", "eval_episodes", "episode_length", "horizon",
         "particles", "iterations", "batch_size", "buffer_size", "updates_per_step",
         "ppo_steps", "ppo_eval_every", "ensemble")
FLOATS = ("lambda_0", "lambda_final", "discount", "variance", "temperature", "lr", "bias")


def flag(name: str) -> str:
    return "--" + {"lambda_0": "lambda"}.get(name, name).replace("_", "-")


def resolve(args, env, grid=None) -> None:
    """Fills task defaults and checks the final settings; raises UsageError.

    ``grid``: the traced values (``progress.GridPoint``) a figure runs with these settings, each
    range-checked like the flags; None = the flags' own values.
    """
    fill_defaults(args, env)
    check_resolved(args, env, grid)


def fill_defaults(args, env) -> None:
    """Fills every setting left None with the task's default; checks only the physics and
    --pessimistic-q, which decide what the rest means. Idempotent."""
    d = env.defaults
    pick = lambda v, default: default if v is None else v
    args.physics = pick(getattr(args, "physics", None), default_physics(env))
    if args.physics not in env.physics_backends:
        raise UsageError(f"--physics {args.physics}: {env.name} runs on "
                         f"{' or '.join(env.physics_backends)} only")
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
    args.ensemble = pick(args.ensemble, 5 if args.lambda_rule == "adaptive" else 1)
    if args.pessimistic_q and (args.ensemble < 2 or args.lambda_rule == "adaptive"):
        raise UsageError("--pessimistic-q needs --ensemble 2 or more (the largest of one head "
                         "is the head) and --lambda-rule schedule (the adaptive rule reads the "
                         "heads' mean and spread)")
    args.ppo_preset = pick(getattr(args, "ppo_preset", None), d.ppo_preset)
    ppo_steps, ppo_every = d.ppo_steps, d.ppo_eval_every
    if args.ppo_preset != d.ppo_preset:  # another preset than the task's: its own budget
        from mpqjax import ppo
        ppo_steps, ppo_every = ppo.PRESET_BUDGETS.get(args.ppo_preset, (ppo_steps, ppo_every))
    args.ppo_steps = pick(args.ppo_steps, ppo_steps)
    args.ppo_eval_every = pick(args.ppo_eval_every, ppo_every)


def check_resolved(args, env, grid=None) -> None:
    """Checks settings that ``fill_defaults`` has completed (see ``resolve``)."""
    check_given(args)  # every value is given now: the ranges, the int32 counters, the division
    if args.steps % args.eval_every:  # a task without built-in defaults (check_given skips it)
        raise UsageError(f"--eval-every ({args.eval_every}) must divide --steps ({args.steps})")
    if "ppo" in args.methods:
        from mpqjax import ppo
        per_iter = ppo.preset(args.ppo_preset).samples_per_iteration
        if args.ppo_eval_every % per_iter:
            raise UsageError(f"--ppo-eval-every ({args.ppo_eval_every}) must be a multiple of "
                             f"{per_iter} (PPO's samples per iteration with --ppo-preset "
                             f"{args.ppo_preset})")
        if args.ppo_steps % args.ppo_eval_every:
            raise UsageError(f"--ppo-eval-every ({args.ppo_eval_every}) must divide --ppo-steps "
                             f"({args.ppo_steps})")
    points = grid if grid else [None]
    for point in points:
        lam0 = args.lambda_0 if point is None else point.lambda_0
        lamf = args.lambda_final if point is None else point.lambda_final
        bias = args.bias if point is None else point.bias
        where = "" if point is None else f" (grid point {point.label})"
        _check_lambda(lam0, lamf, where)
        _check_bias(bias, env.defaults, env.name, where)
    if args.buffer_size < args.batch_size:
        raise UsageError(f"--buffer-size ({args.buffer_size}) must be >= --batch-size ({args.batch_size})")
    n_traj = args.seeds * len(points)
    products = {
        "--particles x --horizon x --seeds": args.particles * args.horizon * n_traj,
        "--eval-episodes x --particles x --seeds": args.eval_episodes * args.particles * n_traj,
        "--eval-episodes x --episode-length": args.eval_episodes * args.episode_length,
        "--buffer-size x --seeds": args.buffer_size * n_traj,
        "--steps x --updates-per-step": args.steps * args.updates_per_step,
    }
    for what, value in products.items():
        if value > INT32_MAX:
            raise UsageError(f"{what} = {value} overflows the program's int32 indices "
                             f"(at most {INT32_MAX})")
    check_memory(args, env, n_traj)


def _check_lambda(lam0, lamf, where):
    for name, v in (("--lambda", lam0), ("--lambda-final", lamf)):
        if not 0.0 <= v <= 1.0:
            raise UsageError(f"{name} must be in [0, 1], got {v}{where}")
    if lamf > lam0:
        raise UsageError(f"--lambda-final ({lamf}) must be <= --lambda ({lam0}){where}")
    if lamf == 0.0 and lam0 > 0.0:
        raise UsageError("--lambda-final must be > 0 (λ0 / (1 + κ√t) never reaches 0); "
                         f"use --lambda 0 --lambda-final 0 for a constant λ = 0{where}")


def _check_bias(bias, d, name, where):
    """b against the task's range (``d``: its TaskDefaults, plain data)."""
    low, high = d.bias_range
    if low is not None and not (bias >= low if d.bias_low_inclusive else bias > low):
        raise UsageError(f"--bias must be {'>=' if d.bias_low_inclusive else '>'} {low:g} on "
                         f"{name} ({d.bias_meaning}), got {bias}{where}")
    if high is not None and bias > high:
        raise UsageError(f"--bias must be <= {high:g} on {name} ({d.bias_meaning}), "
                         f"got {bias}{where}")


# Peak bytes of a planning step per live rollout state, relative to the state's own size plus
# its per-step outputs: XLA keeps many temporaries of the state live inside the scanned step.
# Measured with Compiled.memory_analysis() of the cartpole block program (3 seeds, 30 episodes,
# H = 32): temp 0.54 GiB at K = 240 and 2.15 GiB at K = 960, 26x the bare (state + outputs) size.
MEMORY_FACTOR = 26.0


def memory_estimate(args, env, n_traj: int) -> tuple[int, str]:
    """(bytes, which part) of the largest arrays the program holds at once.

    A planning step holds trajectories x (K + 1) rollout states and, per state, the horizon's
    observations, actions and costs; validation does that for every episode at once; the buffer
    holds buffer_size rows per trajectory (whole states with --exact-targets).
    """
    state_bytes = reset_state_bytes(env)
    step_bytes = 4 * (env.obs_dim + env.action_dim + 3)
    slot = MEMORY_FACTOR * (state_bytes + args.horizon * step_bytes)
    slots = (args.particles + 1) * args.iterations
    parts = {
        "planning (trajectories x particles x horizon)": n_traj * slots * slot,
        "validation (trajectories x episodes x particles x horizon)":
            n_traj * args.eval_episodes * slots * slot,
        "replay buffer": n_traj * args.buffer_size * (
            4 * (env.obs_dim + env.action_dim + 2)
            + (state_bytes + 4 * args.horizon * env.action_dim if args.exact_targets else 0)),
    }
    if args.exact_targets:  # every minibatch row plans from its s'
        parts["exact targets (trajectories x batch x particles x horizon)"] = (
            n_traj * args.batch_size * slots * slot)
    which = max(parts, key=parts.get)
    return int(parts[which]), which


def reset_state_bytes(env) -> int:
    """Bytes of one of the task's states (``env.state_struct``: traced once per task object,
    so a figure's programs share it)."""
    import jax
    import numpy as np
    return sum(int(np.prod(x.shape)) * x.dtype.itemsize for x in jax.tree.leaves(env.state_struct))


def machine_memory() -> int:
    """Bytes the program may use: available host memory (or a GPU's limit when on one)."""
    import jax
    dev = jax.local_devices()[0]
    if dev.platform != "cpu":
        stats = dev.memory_stats() or {}
        if "bytes_limit" in stats:
            return int(stats["bytes_limit"])
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def check_memory(args, env, n_traj: int) -> None:
    need, which = memory_estimate(args, env, n_traj)
    have = machine_memory()
    if need > have:
        raise UsageError(f"these sizes need about {need / 2**30:.1f} GiB for {which}, more than "
                         f"the {have / 2**30:.1f} GiB this machine has free; lower --particles, "
                         "--horizon, --seeds or --eval-episodes")


def default_physics(env) -> str:
    """On a CPU the task's faster backend (``env.cpu_physics``, measured with
    benchmarks/protocol.py), on an accelerator mjx."""
    import jax
    return getattr(env, "cpu_physics", "mjx") if jax.default_backend() == "cpu" else "mjx"


def planner_devices(args, available):
    """--devices, or all ``available`` devices but at most one per 8 particles (below that a
    device's share is too small to pay for the split)."""
    if args.devices is not None:
        return args.devices
    return max(1, min(available, args.particles // 8))


