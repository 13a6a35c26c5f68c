"""Running the methods of one run: MPPI baselines, MPQ(λ) over (grid x seeds), Brax PPO.

A run has one static setting (the program) and a grid of traced values (``GridPoint``: λ0, λF,
b). MPQ(λ) runs every (grid point, seed) trajectory as one vmapped program: the grid point's
HParams and the seed's key are the batch, so a panel's whole sweep at one horizon compiles once.
The seeds are the same for every grid point (common random numbers across the sweep). The MPPI
baselines (true model, and the biased model at every distinct b of the grid) are one more
program, vmapped over b and the seeds.

A run in progress is a ``Session``, made whole by ``open_run`` (or ``resume_run``) from three
immutable parts and the record that changes:

- ``Placement``: where arrays live (one device; particles split over a mesh; across processes,
  trajectories split over the rows of one) and how program inputs and outputs move there;
- ``Program``: the compiled-in sizes (``TrainConfig``) and the traced inputs of every
  (grid point, seed) trajectory: HParams, PRNG keys, the validation starts;
- ``Display``: progress bars, a figure's overall bar, TensorBoard;
- the progress record every checkpoint saves (``harness.progress``), the signal that asked the
  run to stop, and the run's clock.

This is the module that loads JAX, MuJoCo and the tasks: the scripts import it once their flags
are checked, so input errors that need no task are answered before any of that loads.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import sys
import threading
import time
import traceback
from typing import Any, Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from harness import cli, cluster, report, store
from harness.config import SCHEMA, RunConfig
from harness.errors import UsageError
from harness.progress import (LABELS, VAL_LAMBDA, baseline_label, baseline_specs, grid_of,
                              method_order, model_steps_mpq_block, model_steps_validation,
                              mpq_key, mpq_rows, new_progress, ppo_rows)
from mpqjax.mjx_patch import import_mjx

import_mjx(warp=False)  # the first MJX import of a script: without the Warp backend it never runs
from mpqjax import checkpoint, evaluate, mppi, ppo, sharding, train  # noqa: E402


class Stop(Exception):
    """Ends the run early with a message and an exit code (interrupt, divergence, failure)."""

    def __init__(self, message, code):
        super().__init__(message)
        self.code = code


@dataclasses.dataclass(frozen=True)
class Placement:
    """Where a run's arrays live. ``mesh``: the devices the particles are split over (None: one
    device); ``traj_mesh``: with several processes, the (trajectories, particles) mesh whose
    rows split the trajectories (None in one process)."""

    mesh: Any = None
    traj_mesh: Any = None

    @property
    def particle_axis(self) -> Optional[str]:
        """The mesh axis MPPI's particles are split over, or None."""
        return sharding.AXIS if self.mesh is not None or self.traj_mesh is not None else None

    def split(self, fn, batched=None):
        """One process: everything runs replicated on the mesh's devices, which split only the
        particles. Several: the arguments marked in ``batched`` (leading axis: trajectories)
        are split over the trajectory rows of every process, the rest replicated."""
        if self.traj_mesh is not None:
            return sharding.split_trajectories(fn, self.traj_mesh, batched)
        if self.mesh is None:
            return fn
        return sharding.replicated(fn, self.mesh)

    def put(self, tree, batched: bool):
        """Program inputs: in one process as they are (replicated on the particle mesh, if any);
        across processes global arrays, the batched ones padded to a multiple of the trajectory
        rows."""
        if self.traj_mesh is None:
            if self.mesh is None:
                return tree
            # replicated on the particle mesh: a task whose states come out of its (committed)
            # model, like Playground's reset, would otherwise pin them to device 0
            return jax.device_put(tree, jax.sharding.NamedSharding(
                self.mesh, jax.sharding.PartitionSpec()))
        if batched:
            tree = sharding.pad(tree, self.traj_mesh.shape[sharding.TRAJ])
        return sharding.to_global(tree, self.traj_mesh, batched)

    def get(self, tree, n: int):
        """Program outputs (leading axis: trajectories) as NumPy, their first ``n`` rows (the
        rest is padding), on every process."""
        if self.traj_mesh is None:
            return jax.device_get(tree)
        return jax.tree.map(lambda x: x[:n], sharding.gather(tree))


@dataclasses.dataclass(frozen=True)
class Program:
    """What the run's programs are compiled for and called with. Trajectory i is (grid point
    i // S, seed i % S), N = len(grid) * S.

    cfg: the static sizes; hp: HParams, each leaf [N, ...]; seeds: the S training seeds (the
    same for every grid point: common random numbers across a sweep); keys: [N, 2] PRNG keys;
    starts: the validation start states, [eval_episodes, ...]."""

    cfg: train.TrainConfig
    hp: Any
    seeds: tuple
    keys: Any
    starts: Any


def hparams(args, env, point):
    d = env.defaults
    return train.make_hparams(
        lambda_0=point.lambda_0, lambda_final=point.lambda_final, discount=args.discount,
        temperature=args.temperature, variance=args.variance, step_size=d.step_size,
        filter_coeffs=d.filter_coeffs, learning_rate=args.lr, bias=point.bias, env=env)


def build_program(args, env, grid, placement: Placement = Placement()) -> Program:
    """The static configs, the traced HParams of every (grid point, seed) trajectory, the
    seeds' keys and the validation starts of a run with settings ``args``."""
    plan_cfg = mppi.MPPIConfig(horizon=args.horizon, num_particles=args.particles,
                               action_dim=env.action_dim, iterations=args.iterations,
                               particle_axis=placement.particle_axis)
    cfg = train.TrainConfig(
        mppi=plan_cfg, buffer_size=args.buffer_size, batch_size=args.batch_size,
        updates_per_step=args.updates_per_step, total_steps=args.steps,
        eval_every=args.eval_every, eval_episodes=args.eval_episodes,
        episode_length=args.episode_length, exact_targets=args.exact_targets,
        normalize_obs=args.normalize_obs, lambda_rule=args.lambda_rule, ensemble=args.ensemble,
        pessimistic_q=args.pessimistic_q, clip_q=args.clip_q)
    seeds = tuple(range(args.seed, args.seed + args.seeds))
    per_point = [hparams(args, env, p) for p in grid]
    hp = jax.tree.map(lambda *x: jnp.stack(x), *[h for h in per_point for _ in seeds])
    seed_keys = jax.vmap(jax.random.PRNGKey)(jnp.asarray(seeds))
    return Program(cfg=cfg, hp=hp, seeds=seeds, keys=jnp.concatenate([seed_keys] * len(grid)),
                   starts=evaluate.validation_starts(env, args.eval_episodes))


@dataclasses.dataclass(frozen=True)
class Display:
    """What a person watching sees: per-method progress bars (``show_bars`` and not
    ``--no-progress``), a figure's overall bar fed with model steps (``on_units``), and a
    TensorBoard writer (``--tensorboard``; None without)."""

    show_bars: bool = True
    no_progress: bool = False
    on_units: Optional[Callable[[float], None]] = None
    writer: Any = None

    def bar(self, total, desc):
        return tqdm(total=total, unit="step", desc=desc,
                    disable=self.no_progress or not self.show_bars, dynamic_ncols=True,
                    smoothing=0.3)

    def units(self, n):
        if self.on_units is not None:
            self.on_units(n)

    def scalar(self, name: str, value: float, step: int) -> None:
        if self.writer is not None:
            self.writer.add_scalar(name, value, step)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


@dataclasses.dataclass
class Session:
    """One run in progress: its settings, task and grid, its folder, the three parts above, and
    what changes as it runs: ``prog``, the JSON progress record every checkpoint saves (and the
    number of the last one, ``resume_step``), ``stop``, the signal that asked it to stop, and
    ``clock``, (perf_counter at open, wall seconds before it)."""

    env: Any
    args: RunConfig
    grid: list
    out: str
    place: Placement
    program: Program
    display: Display
    prog: dict
    script: str = "run.py"
    resume_root: Optional[str] = None  # the folder --resume is given (a figure's, for its runs)
    resume_step: Optional[int] = None
    stop: Optional[int] = None
    clock: tuple = (0.0, 0.0)

    @property
    def ckpt_dir(self):
        return os.path.join(self.out, "checkpoints")

    def wall_time(self):
        start, before = self.clock
        return before + time.perf_counter() - start


# The session the signal thread answers for (figures.py runs one session per program) and the
# thread itself, started once per process.
_SIGNALS: dict = {"session": None, "thread": None}


def install_signal_handlers(session: Session):
    """First SIGINT/SIGTERM: finish the current block, checkpoint, exit. Second: exit at once
    (the checkpoint of the last validation is kept).

    The answer comes from a thread of its own, woken by ``signal.set_wakeup_fd``: CPython runs a
    Python-level handler only in the main thread, between bytecodes, and during a block the main
    thread waits inside XLA (with C physics, for the whole block: minutes on peg), so a handler
    there answered only when the block ended, and a second signal sent meanwhile arrived merged
    with the first. C's handler writes each signal's number to the wakeup pipe at once."""
    _SIGNALS["session"] = session
    if _SIGNALS["thread"] is not None:
        return
    read_fd, write_fd = os.pipe()
    os.set_blocking(write_fd, False)  # the C handler must never block
    signal.set_wakeup_fd(write_fd, warn_on_full_buffer=False)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, frame: None)  # answered by the thread below
    thread = threading.Thread(target=_answer_signals, args=(read_fd,), daemon=True,
                              name="mpqjax-signals")
    thread.start()
    _SIGNALS["thread"] = thread


def _answer_signals(read_fd: int) -> None:
    while True:
        for signum in os.read(read_fd, 64):
            if signum in (signal.SIGINT, signal.SIGTERM):
                _on_signal(_SIGNALS["session"], signum)


def _on_signal(session: Session, signum: int) -> None:
    if session.stop is not None:
        # os._exit: a raised KeyboardInterrupt printed a traceback, then the interpreter
        # waited for the running XLA program anyway. A checkpoint being written now fails
        # its digest and --resume sets it aside.
        print(f"{session.script}: {signal.Signals(signum).name} again: stopped now; "
              f"resume from the last checkpoint with: {resume_hint(session)}",
              file=sys.stderr, flush=True)
        exit_now(128 + signum)
    session.stop = signum
    print(f"\n{session.script}: {signal.Signals(signum).name}: stopping after the current "
          "block (send it again to stop at once; the last checkpoint is kept)",
          file=sys.stderr, flush=True)


def resume_hint(session: Session) -> str:
    hint = f"python experiments/{session.script} --resume {session.resume_root or session.out}"
    if cluster.count() > 1:
        hint += (f" (on each of the {cluster.count()} processes, with its --coordinator, "
                 "--num-processes and --process-id)")
    return hint


def save_progress(session: Session, mpq_state=None):
    """Checkpoint everything done so far; then stop if a signal asked for it."""
    prog = session.prog
    prog["ckpt"] += 1
    prog["timing"]["wall_s"] = session.wall_time()
    # NumPy, not a device array: across processes orbax saves only global jax.Arrays
    state = {"mpq": mpq_state} if mpq_state is not None else {"none": np.zeros((), np.float32)}
    try:
        checkpoint.save(session.ckpt_dir, prog["ckpt"], state,
                        {"prog": prog, "has_mpq_state": mpq_state is not None})
    except OSError as e:
        last = checkpoint.newest_valid(session.ckpt_dir)[0]
        where = (f"the last good checkpoint ({last}) is kept in {session.ckpt_dir}"
                 if last is not None else "no checkpoint was kept")
        raise Stop(f"writing checkpoint {prog['ckpt']} failed ({e.strerror or e}); {where}", 1)
    session.resume_step = prog["ckpt"]
    if cluster.any_true(session.stop is not None):  # every process stops at the same block
        if session.stop is None:
            session.stop = signal.SIGTERM  # another process of the run was asked to stop
        raise Stop(f"interrupted ({signal.Signals(session.stop).name}); checkpoint saved. Resume "
                   f"with: {resume_hint(session)}", 128 + int(session.stop))


def run_methods(session: Session) -> None:
    """Every method of the run not done yet, checkpointing after each."""
    args, prog = session.args, session.prog
    baselines = [(k, b) for k, b in baseline_specs(args.methods, session.grid)
                 if k not in prog["methods"]]
    if baselines:
        run_mppi(session, baselines)  # checkpoints after each
    mpq_done = all(mpq_key(p) in prog["methods"] for p in session.grid)
    if "mpq" in args.methods and not mpq_done:
        prog["methods"].update(run_mpq(session))
        save_progress(session)
    if "ppo" in args.methods and "ppo" not in prog["methods"]:
        prog["methods"]["ppo"] = run_ppo(session)
        save_progress(session)
    prog["timing"]["wall_s"] = session.wall_time()


def per_row(starts, rows):
    """The validation starts broadcast to every trajectory of a vmapped program (``rows``: any
    array whose leading axis is the trajectories). Shared starts would enter the episodes' scan
    as a carry that becomes per-trajectory, and vmap would batch the whole validation (the
    planner's rollouts included) twice while tracing; this is the broadcast it would insert."""
    n = jax.tree.leaves(rows)[0].shape[0]
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + jnp.shape(x)), starts)


# ------------------------------------------------------------------------- MPPI baselines
def run_mppi(session: Session, baselines) -> None:
    """The MPPI baselines, one after another through one compiled program (the planner without
    Q, vmapped over the seeds; the planner's bias factor traced, 0 = the true model), each
    recorded in ``session.prog`` and checkpointed as it ends: they do not learn, one validation
    each, and a long one (C physics at a long horizon: hours on this CPU) interrupted loses only
    the baseline it was in. Row i of a call is seed i: the batch is the seeds x validation
    episodes x particles, the same for every baseline, whichever others the run has."""

    s, args, prog = session, session.args, session.prog
    pl, pr = s.place, s.program
    base = train.make_train(s.env, dataclasses.replace(pr.cfg, use_q=False))
    hp = hparams(args, s.env, s.grid[0])
    S = len(pr.seeds)
    ones = jnp.ones((), jnp.float32)

    def fn(keys, hps, starts):
        return jax.vmap(lambda k, h, st: base.evaluate(k, None, ones, h, st))(
            keys, hps, per_row(starts, keys))

    def hps(b):  # the bias is an input: one compile serves every baseline
        return pl.put(jax.vmap(lambda x: hp._replace(bias=x))(jnp.full((S,), b, jnp.float32)),
                      True)

    keys = pl.put(jax.vmap(lambda k: jax.random.fold_in(k, 7))(pr.keys[:S]), True)
    starts = pl.put(pr.starts, False)
    compiled = None
    has_success = s.env.success_steps is not None
    for m, b in baselines:
        inputs = (keys, hps(b), starts)
        if compiled is None:
            t0 = time.perf_counter()
            compiled = jax.jit(pl.split(fn, (True, True, False))).lower(*inputs).compile()
            prog["timing"]["mppi_compile_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        result = pl.get(jax.block_until_ready(compiled(*inputs)), S)  # [S, E]
        prog["timing"]["mppi_run_s"] = (prog["timing"].get("mppi_run_s", 0.0)
                                        + time.perf_counter() - t0)
        s.display.units(model_steps_validation(args, S))
        rewards = np.asarray(result.reward)
        successes = np.asarray(result.success, np.float64)
        ess = np.asarray(result.ess, np.float64).mean(axis=-1)  # [S]
        per_seed = [float(r) for r in rewards.mean(axis=-1)]
        per_seed_s = [float(r) for r in successes.mean(axis=-1)]
        label = baseline_label(m, b)
        prog["methods"][m] = report.summarize(
            label, [[r] for r in per_seed], [0], [[r] for r in per_seed_s] if has_success else None,
            planner_bias=float(b),
            note="no learning: validated once per seed, drawn as a dashed line")
        if not s.display.no_progress and s.display.show_bars:
            done = prog["methods"][m]
            fmt = lambda k: report.fmt(done[f"{k}_mean"], done[f"{k}_se"]).strip()
            extra = f", success rate {fmt('success_final')}" if has_success else ""
            print(f"{label}: validation reward {fmt('final')}{extra}", flush=True)
        for si, seed in enumerate(pr.seeds):
            row = {"method": m, "seed": seed, "env_step": 0, "reward": per_seed[si], "lambda": 1.0,
                   "val_ess": float(ess[si])}
            if has_success:
                row["success_rate"] = per_seed_s[si]
            prog["rows"].append(row)
        save_progress(session)


# ------------------------------------------------------------------------- MPQ(lambda)
def _block_record(metrics):
    """One block's metrics (leading axis: trajectories) as JSON-able lists; the only form results
    are computed from, so a resumed run and an uninterrupted one give identical numbers."""
    traj_mean = lambda x: [float(v) for v in np.asarray(x, np.float32).reshape(len(x), -1).mean(-1)]
    return {"step": int(np.max(metrics.step)), "reward": traj_mean(metrics.eval_reward),
            "success": traj_mean(metrics.eval_success),
            "lambda": traj_mean(metrics.eval_lambda), "q_loss": traj_mean(metrics.train.loss),
            "ess": traj_mean(metrics.train.ess), "val_ess": traj_mean(metrics.eval_ess),
            "train_cost": traj_mean(metrics.train.cost),
            # the planner's V(s_t) (mean over the block) and the largest |y| it trained on: how
            # a diverging Q shows before the divergence check stops it
            "train_value": traj_mean(metrics.train.value),
            "target_abs_max": traj_mean(metrics.train_max.target_abs),
            **{k: traj_mean(np.asarray(metrics.eval_lambda_states)[..., i])
               for i, k in enumerate(VAL_LAMBDA)},
            "invalid_particles": traj_mean(metrics.train.invalid),
            "all_invalid_steps": traj_mean(metrics.train.all_invalid)}


def compile_mpq(session: Session):
    """(initial state [N], compiled block program, its device inputs) of the (grid x seeds)
    trajectories; the inputs: "hp", "starts", and True/False for do_train."""

    pl, pr = session.place, session.program
    trainer = train.make_train(session.env, pr.cfg)
    init_fn = jax.jit(pl.split(jax.vmap(trainer.init), (True, True)))
    # One program for every block; do_train=False gives the validation at env step 0.
    def block(state, hp, starts, do_train):
        return jax.vmap(trainer.train_block, (0, 0, 0, None))(
            state, hp, per_row(starts, state.step), do_train)

    block_fn = jax.jit(pl.split(block, (True, True, False, False)), donate_argnums=0)
    inputs = {"hp": pl.put(pr.hp, True), "starts": pl.put(pr.starts, False),
              True: pl.put(jnp.bool_(True), False), False: pl.put(jnp.bool_(False), False)}
    state = init_fn(pl.put(pr.keys, True), inputs["hp"])
    block_c = block_fn.lower(state, inputs["hp"], inputs["starts"], inputs[True]).compile()
    return state, block_c, inputs


def run_mpq(session: Session):
    """MPQ(λ): every (grid point, seed) in one batch; one compiled block program, a Python loop
    that reports progress, checks for divergence and checkpoints after every validation."""

    s, args, prog = session, session.args, session.prog
    t0 = time.perf_counter()
    state, block_c, inputs = compile_mpq(s)
    prog["timing"]["mpq_compile_s"] = time.perf_counter() - t0
    history = prog["mpq_history"]
    if history:  # resuming: the state after the last saved validation
        restored, _ = checkpoint.restore(s.ckpt_dir, {"mpq": state}, s.resume_step)
        state = restored["mpq"]
    t0 = time.perf_counter()
    desc = "MPQ(λ)" if len(s.grid) == 1 else f"MPQ(λ) x {len(s.grid)}"
    bar = s.display.bar(args.steps, desc)
    bar.update(history[-1]["step"] if history else 0)
    try:
        state = _mpq_blocks(s, block_c, inputs, state, bar, t0)
    finally:
        bar.close()  # before any stop message, so it starts on its own line
    S = len(s.program.seeds)
    save_q_file(s, state, S * len(s.grid))
    has_success = s.env.success_steps is not None
    invalid = np.array([h["all_invalid_steps"] for h in history]).T * args.eval_every  # [N, V]
    reward = np.array([h["reward"] for h in history]).T  # [N, V]
    success = np.array([h["success"] for h in history]).T
    out = {}
    for g, point in enumerate(s.grid):
        sl = slice(g * S, (g + 1) * S)
        key = mpq_key(point)
        label = LABELS["mpq"] if point.label is None else f"MPQ(λ), {point.label}"
        extra = {"grid": point.as_dict()}
        if key in prog["diverged"]:
            extra["diverged"] = prog["diverged"][key]
        out[key] = report.summarize(label, reward[sl], [h["step"] for h in history],
                                    success[sl] if has_success else None,
                                    all_invalid_planning_steps=float(invalid[sl].sum()), **extra)
    return out


def _mpq_blocks(session, block_c, inputs, state, bar, t0):
    """The block loop of run_mpq: train, check, record, checkpoint, until --steps; the final
    state."""

    s, args, prog, show = session, session.args, session.prog, session.display
    history = prog["mpq_history"]
    n_traj = len(s.program.seeds) * len(s.grid)
    while not history or history[-1]["step"] < args.steps:
        state, metrics = block_c(state, inputs["hp"], inputs["starts"], inputs[bool(history)])
        metrics = s.place.get(metrics, n_traj)
        show.units(model_steps_mpq_block(args, n_traj) if history
                   else model_steps_validation(args, n_traj))
        step = int(np.max(metrics.step))
        if history:
            _check_divergence(s, metrics, step, history[-1]["step"])
        rec = _block_record(metrics)
        history.append(rec)
        latest = float(np.nanmean(rec["reward"]))
        bar.set_postfix_str(f"val reward {latest:.1f}, λ {np.mean(rec['lambda']):.3f}",
                            refresh=False)
        bar.update(rec["step"] - bar.n)
        show.scalar("mpq/val_reward_mean", latest, rec["step"])
        show.scalar("mpq/lambda", float(np.mean(rec["lambda"])), rec["step"])
        show.scalar("mpq/q_loss", float(np.mean(rec["q_loss"])), rec["step"])
        rec["block_s"] = time.perf_counter() - t0  # its pace, for figures.py status
        prog["timing"]["mpq_run_s"] = prog["timing"].get("mpq_run_s", 0.0) + rec["block_s"]
        t0 = time.perf_counter()
        if args.keep_q_history:  # before the checkpoint: a resume rewrites it, to the same bytes
            save_q_file(s, state, n_traj, os.path.join(report.Q_HISTORY, f"{step}.msgpack"))
        save_progress(s, state)
    return state


def _check_divergence(session, metrics, step, last):
    """A single curve stops the run (exit 3); in a sweep the diverged grid point is recorded
    (its curve goes on, marked) and the other points continue."""

    s, S = session, len(session.program.seeds)
    for g, point in enumerate(s.grid):
        key = mpq_key(point)
        if key in s.prog["diverged"]:
            continue
        part = jax.tree.map(lambda x: x[g * S:(g + 1) * S], metrics)
        reason = train.diverged(part, s.args.discount, cost_floor=s.env.cost_scale)
        if not reason:
            continue
        if len(s.grid) == 1:
            raise Stop(f"MPQ(λ) stopped at env step {step}: Q diverged: {reason}. The last good "
                       f"checkpoint (env step {last}) is kept in {s.ckpt_dir}; no results were "
                       "written.", 3)
        s.prog["diverged"][key] = {"step": step, "reason": reason}
        store.say(f"{s.script}: MPQ(λ) {point.label}: Q diverged at env step {step}: {reason}; "
                  "its curve continues, marked as diverged")


# ------------------------------------------------------------------------- PPO
def run_ppo(session: Session):
    """Brax PPO on the true world, one seed after another (each checkpointed when done),
    validated on the same starts."""

    s, args, prog = session, session.args, session.prog
    config = ppo.preset(args.ppo_preset)
    done = prog["ppo_done"]
    seeds = s.program.seeds
    bar = s.display.bar(args.ppo_steps * len(seeds), "PPO")
    bar.update(args.ppo_steps * len(done))
    try:
        _ppo_seeds(s, config, bar)
    finally:
        bar.close()
    runs = [done[str(seed)] for seed in seeds]
    per_val = np.array([r["reward"] for r in runs])
    asym = [ppo.asymptotic(c) for c in per_val]
    am, ase = report.mean_se(asym)
    success = None
    extra = {}
    if s.env.success_steps is not None:
        success = np.array([r["success"] for r in runs])
        s_asym = [ppo.asymptotic(c) for c in success]
        sam, sase = report.mean_se(s_asym)
        extra = dict(success_asymptotic_mean=sam, success_asymptotic_se=sase)
    prog["timing"]["ppo_compile_s"] = float(np.mean([r["compile_s"] for r in runs]))
    return report.summarize(LABELS["ppo"], per_val, runs[0]["steps"], success, **extra,
                            per_seed_asymptotic=asym,
                            asymptotic_mean=am, asymptotic_se=ase, env_steps=args.ppo_steps,
                            steps_per_s=float(np.mean([r["steps_per_s"] for r in runs])),
                            settings=dict(config.as_dict(), preset=args.ppo_preset),
                            note="asymptotic = mean of the last 10 validations (the paper's dashed line)")


def _ppo_seeds(session, config, bar):
    """The seed loop of run_ppo: train and validate each seed not done yet, checkpoint after each."""

    s, args, done = session, session.args, session.prog["ppo_done"]
    validators = {}  # the seeds share one traced validation
    for seed in s.program.seeds:
        if str(seed) in done:
            continue
        seen = {"step": 0}

        def on_validation(step, reward, seed=seed, seen=seen):
            bar.set_postfix_str(f"seed {seed}, val reward {reward:.1f}", refresh=False)
            bar.update(step - seen["step"])
            seen["step"] = step
            s.display.scalar(f"ppo/val_reward_seed{seed}", reward, step)

        res = ppo.train(s.env, config, seed, args.ppo_steps, args.ppo_eval_every, s.program.starts,
                        args.episode_length, on_validation, validators)
        done[str(seed)] = {"steps": res.steps.tolist(),
                           "reward": [float(r) for r in np.asarray(res.reward, np.float32).mean(-1)],
                           "success": [float(r) for r in np.asarray(res.success, np.float32).mean(-1)],
                           "steps_per_s": res.steps_per_s, "compile_s": res.compile_s}
        save_progress(s)


# ------------------------------------------------------------------------- one run, start to end
def start_jax(devices: Optional[int], cluster_cfg: Optional[dict] = None):
    """JAX with the persistent compilation cache; on a CPU every core becomes a device; joined
    to the run's other processes if there are (before anything starts JAX's backends)."""
    cluster.initialize(cluster_cfg)
    cache = os.environ.get("MPQJAX_CACHE_DIR", os.path.expanduser("~/.cache/mpqjax/xla"))
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    sharding.use_cpu_cores(max(devices or 1, sharding.available_cores()))
    if cluster.is_main():  # a GPU user who installed the CPU build of jax sees it here at once
        print(devices_line(), flush=True)
    return jax


def devices_line() -> str:
    """One line naming the devices JAX found, e.g. ``JAX 0.9.2 devices: 2 x cpu``."""
    kinds = {}
    for d in jax.devices():
        name = d.platform if d.platform == "cpu" else f"{d.platform} ({d.device_kind})"
        kinds[name] = kinds.get(name, 0) + 1
    found = ", ".join(f"{n} x {k}" for k, n in kinds.items())
    hint = ("" if jax.default_backend() != "cpu" else
            "; no GPU in use (for an NVIDIA GPU: pip install \".[cuda12]\")")
    return f"JAX {jax.__version__} devices: {found}{hint}"


def open_run(args: RunConfig, grid, out, *, resume_step=None, prog=None, script="run.py",
             show_bars=True, on_units=None, resume_root=None) -> Session:
    """A Session for a checked run: new (``prog`` None: creates ``out``) or resumed."""
    env = cli.make_env(args.env, physics=args.physics)
    mesh = planner_mesh(args)  # before creating out: a bad --devices writes nothing
    traj_mesh = trajectory_mesh(args, mesh)
    rows = 1 if traj_mesh is None else int(traj_mesh.shape["trajectories"])
    if prog is None:
        args = args.replace(out=out, processes=cluster.count(), trajectory_rows=rows)
        cluster.barrier("out-checked")  # every process has checked --out before it exists
        if cluster.is_main():
            store.prepare_out(out)
        cluster.barrier("out-made")
        prog = new_progress(args, grid, env.success_steps is not None)
    else:
        was = (args.processes, args.trajectory_rows)
        if was != (cluster.count(), rows):
            raise UsageError(
                f"--resume {resume_root or out}: the run was started by {was[0]} process(es) "
                f"splitting its trajectories {was[1]} way(s); resume it the same way (now "
                f"{cluster.count()} process(es), {rows} way(s)): its checkpoints hold that split")
    place = Placement(mesh=mesh, traj_mesh=traj_mesh)
    writer = None
    if args.tensorboard and cluster.is_main():
        from tensorboardX import SummaryWriter  # optional: only --tensorboard needs it
        writer = SummaryWriter(os.path.join(out, "tensorboard"))
    display = Display(show_bars=show_bars and cluster.is_main(), no_progress=args.no_progress,
                      on_units=on_units, writer=writer)
    return Session(env=env, args=args, grid=grid, out=out, place=place,
                   program=build_program(args, env, grid, place), display=display, prog=prog,
                   script=script, resume_root=resume_root, resume_step=resume_step,
                   clock=(time.perf_counter(), prog["timing"].get("wall_s", 0.0)))


def resume_run(out, *, devices=None, no_progress=False, step=None, script="run.py",
               **session) -> Session:
    """The Session of the interrupted run in ``out`` (run.py's --resume, and each program of a
    figure's): its own settings from its newest good checkpoint (``step`` if the caller has
    found it), but for the display and, when given, the device count (by default the run's
    own, so a resumed run repeats its rounding). Raises UsageError."""
    saved, prog, step = store.load_resume(out, script, step)
    saved = saved.replace(no_progress=no_progress,
                          devices=saved.devices if devices is None else devices)
    return open_run(saved, grid_of(prog), out, resume_step=step, prog=prog,
                    script=script, **session)


def trajectory_mesh(args, particle_mesh):
    """Several processes: the mesh whose rows split the trajectories (each row a group of one
    process's devices, as many as split the particles: one for --physics c); else None."""
    if cluster.count() == 1:
        return None
    cluster.one_process_ppo(True, "ppo" in args.methods, "resume it as one process")
    per_group = 1 if particle_mesh is None else particle_mesh.size
    devices = jax.devices()
    if args.physics == "c":  # C MuJoCo's pool already uses a host's cores
        devices = [d for d in devices if d.id == min(e.id for e in devices
                                                     if e.process_index == d.process_index)]
    return sharding.trajectory_mesh(per_group, devices)


def planner_mesh(args):
    """The mesh the particles are split over, or None for one device; raises UsageError."""
    if args.physics == "c":
        if args.devices not in (None, 1):
            raise UsageError(f"--devices {args.devices} splits MJX's particles; with --physics c "
                             "C MuJoCo's thread pool already uses every core (drop --devices)")
        return None
    devices = jax.local_devices()
    n = cli.planner_devices(args, len(devices))
    if n > len(devices):
        raise UsageError(f"--devices {n}: this machine has {len(devices)} "
                         f"{jax.default_backend()} device(s)")
    return sharding.particle_mesh(devices[:n]) if n > 1 else None


def build_results(session: Session):
    """(results dict, csv rows) of a finished run, from its progress record only."""
    s, prog, args = session, session.prog, session.args
    d = s.env.defaults
    methods = {m: prog["methods"][m] for m in method_order(args.methods, s.grid)}
    rows = prog["rows"] + mpq_rows(prog) + ppo_rows(prog)
    config = dict(prog["config"])
    cfg = s.program.cfg
    config.update(validation_seed=evaluate.VALIDATION_SEED, step_size=d.step_size,
                  filter_coeffs=list(d.filter_coeffs), q_hidden=list(cfg.q_hidden),
                  value_mode=cfg.mppi.value_mode, grid=prog["grid"],
                  terminal_q="Qhat(s_H, a_{H-1}): the last planned action repeated")
    results = {"schema": SCHEMA, "env": args.env, "task_options": getattr(s.env, "options", None),
               "config": config, "versions": report.versions(),
               "physics": args.physics,
               "machine": dict(report.machine(jax),
                               planner_devices=1 if s.place.mesh is None else s.place.mesh.size),
               "methods": methods, "timing": prog["timing"]}
    if "mppi-true" in methods:
        results["sample_efficiency"] = report.sample_efficiency(methods)
    results, flagged = report.finite_only(results)
    if flagged:
        results["nonfinite"] = flagged  # fields that were NaN or inf, written as null
    return results, rows


def finish(session: Session, plot: bool = True):
    """results.json, curves.csv, curves.png and SHA256SUMS of a finished run; its results."""
    results, rows = build_results(session)
    plot_fn = (lambda path: report.plot(results, rows, path, session.args)) if plot else None
    if cluster.is_main():
        report.write_results(session.out, results, rows, plot_fn)
    cluster.barrier("results-written")  # the others may read them next (figures)
    return results, rows


def save_q_file(session: Session, state, n_traj: int, name: str = report.Q_FILE) -> None:
    """The MPQ(λ) trajectories' Qhat in ``state``, to ``name`` in the run folder
    (``checkpoint.save_q``: rows in the order grid point, then seed). The final one is written
    when MPQ(λ) ends, not with the results: the checkpoints after it (PPO's) no longer hold its
    state; ``--keep-q-history`` writes one after every validation too."""
    cfg = session.program.cfg
    # what the planner plans with, as the trainer defines it (with the adaptive λ: Q's
    # parameters, the error network's and whether the rule has started)
    planner = jax.vmap(train.make_train(session.env, cfg).planner_q)(state)
    err = planner[1:] if state.err is not None else None
    params = planner[0] if state.err is not None or cfg.clip_q else planner
    q_range = jnp.stack(planner[1], -1) if cfg.clip_q else None  # [N, 2]
    params, obs_stats, err, q_range = session.place.get(
        (params, state.obs_stats, err, q_range), n_traj)
    if cluster.is_main():
        rows = [{"grid_point": mpq_key(p), "seed": int(seed)} for p in session.grid
                for seed in session.program.seeds]
        path = os.path.join(session.out, name)
        os.makedirs(os.path.dirname(path), exist_ok=True)
        checkpoint.save_q(path, params, cfg.q_hidden, rows,
                          obs_stats, ensemble=cfg.ensemble,
                          error_params=None if err is None else err[0],
                          ready=None if err is None else err[1], q_range=q_range)


def failure_line(session: Optional[Session], error: BaseException) -> str:
    """One line for anything unexpected: what failed and where the last good checkpoint is
    (MPQJAX_TRACEBACK=1 also prints the traceback, for developers)."""
    if os.environ.get("MPQJAX_TRACEBACK") == "1":
        traceback.print_exception(error)
    text = str(error).strip().splitlines()
    first = text[0] if text else ""
    if len(first) > 300:
        first = first[:300] + "..."
    what = f"{type(error).__name__}: {first}" if first else type(error).__name__
    if isinstance(error, MemoryError) or "RESOURCE_EXHAUSTED" in first:
        what = f"out of memory ({what})"
    if cluster.peer_gone(error):
        what = f"another process of this run stopped or died ({what})"
    if session is None:
        return f"failed: {what}"
    last = checkpoint.newest_valid(session.ckpt_dir)[0] if os.path.isdir(session.ckpt_dir) else None
    where = (f"the last good checkpoint ({last}) is in {session.ckpt_dir}; resume with: "
             f"{resume_hint(session)}" if last is not None else "no checkpoint was written")
    return f"failed: {what}; {where}"


def exit_now(code: int) -> None:
    """Exit without running interpreter shutdown: after a failure, orbax's and XLA's threads
    would otherwise print pages of 'Exception ignored' while Python tears down."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
