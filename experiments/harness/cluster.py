"""A run or a figure as N cooperating processes, on JAX's own multi-controller runtime.

Every process runs the same program (``jax.distributed.initialize``: one per host or per GPU);
the (grid x seeds) trajectories are split over one global mesh of all processes' devices
(``mpqjax.sharding.trajectory_mesh``), every process computes its share, and the small per-block
metrics are all-gathered, so every process takes the same decisions (divergence, stopping,
checkpoints). Checkpoints are orbax's multi-process ones (each process writes its own shards);
process 0 alone writes figure.json, results, curves, plots and the checkpoints' digests.

Launch (one command per process, same flags; --out is required so all agree on the folder):

    python experiments/figures.py decay-h32 --out runs/x --coordinator host0:12355 \\
        --num-processes 2 --process-id 0          # and --process-id 1 on the other host
    srun -n 4 python experiments/figures.py decay-h32 --out runs/x    # SLURM: found by JAX

Flags fall back to JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES and JAX_PROCESS_ID; under
``srun`` (SLURM_NTASKS > 1) or ``mpirun`` (OMPI_COMM_WORLD_SIZE > 1) JAX detects all three.

Failure: a process that dies must not leave the others hanging. With
``jax_enable_recoverability`` a peer's death surfaces in the survivors' next all-gather as an
error (one line, then exit); where XLA's coordination client kills the process itself (the
coordinator gone), its C++ abort would print a page of stack trace, so every worker runs under
``supervise``: a parent that passes the child's output through, drops XLA's C++ log lines, and
turns such an abort into one line.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
from typing import Optional

from harness.errors import UsageError

CHILD = "MPQJAX_CLUSTER_CHILD"
_joined = False  # this process has joined a multi-process run
FATAL = b"Terminating process because the JAX distributed service detected fatal errors"
# XLA's C++ log lines (glog format), its stack traces after a fatal one, gloo's chatter
NOISE = re.compile(rb"^([IWEF]\d{4} \d\d:\d\d:\d\d\.\d+ +\d+ \S+:\d+\]|\s+@ +0x|\*\*\* Check "
                   rb"failure|\[Gloo\]|Additional GRPC error|:UNKNOWN:Error received)")
PEER_GONE = ("Gloo", "Connection closed by peer", "Connection reset by peer",
             "coordination service", "heartbeat")


def add_arguments(p) -> None:
    p.add_argument("--coordinator", metavar="HOST:PORT", default=None,
                   help="run as one of several cooperating processes: the address of process "
                        "0's coordination service (env JAX_COORDINATOR_ADDRESS) [default: one "
                        "process, or what JAX detects under srun / mpirun]")
    p.add_argument("--num-processes", type=int, default=None,
                   help="processes of the run, with --coordinator (env JAX_NUM_PROCESSES); "
                        "the trajectories (grid points x seeds) are split over all their devices")
    p.add_argument("--process-id", type=int, default=None,
                   help="this process's index in [0, --num-processes) (env JAX_PROCESS_ID); "
                        "process 0 writes every result")


def _env_int(name: str) -> Optional[int]:
    v = os.environ.get(name)
    if v is None or v == "":
        return None
    try:
        return int(v)
    except ValueError:
        raise UsageError(f"{name}={v!r} is not an integer")


def settings(args) -> Optional[dict]:
    """The distributed settings of this process, or None for a one-process run; UsageError."""
    coord = args.coordinator or os.environ.get("JAX_COORDINATOR_ADDRESS")
    n = args.num_processes if args.num_processes is not None else _env_int("JAX_NUM_PROCESSES")
    pid = args.process_id if args.process_id is not None else _env_int("JAX_PROCESS_ID")
    # launched by srun (a job step of several tasks) or mpirun: JAX finds all three itself
    managed = (((_env_int("SLURM_NTASKS") or 0) > 1 and "SLURM_STEP_ID" in os.environ)
               or (_env_int("OMPI_COMM_WORLD_SIZE") or 0) > 1)
    given = [x is not None for x in (coord, n, pid)]
    if not any(given):
        if managed:
            return {"coordinator": None, "num_processes": None, "process_id": None}
        return None
    if not all(given) and not managed:
        raise UsageError("several processes need all of --coordinator, --num-processes and "
                         "--process-id (or JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES, "
                         "JAX_PROCESS_ID)")
    if n is not None and n < 1:
        raise UsageError(f"--num-processes must be >= 1, got {n}")
    if n is not None and pid is not None and not 0 <= pid < n:
        raise UsageError(f"--process-id must be in [0, {n}), got {pid}")
    if coord is not None and not re.fullmatch(r"[^\s:]+:\d+", coord):
        raise UsageError(f"--coordinator {coord!r}: expected HOST:PORT")
    if n == 1:
        return None
    return {"coordinator": coord, "num_processes": n, "process_id": pid}


def one_process_ppo(several: bool, with_ppo: bool, fix: str) -> None:
    """The rule, for every script: PPO runs in one process only (Brax PPO would join every
    process into one agent). Raises UsageError ending in ``fix`` when ``several`` processes
    would run it (``with_ppo``)."""
    if several and with_ppo:
        raise UsageError("PPO runs in one process only (Brax PPO would join every process into "
                         f"one agent): run the PPO baseline as a one-process run; {fix}")


def check(args, is_resume: bool) -> Optional[dict]:
    """Checks the cluster flags against the rest (no JAX); returns ``settings``."""
    cfg = settings(args)
    if cfg is not None and not is_resume and not args.out:
        raise UsageError("several processes need --out (every process must name the same folder)")
    one_process_ppo(cfg is not None and not is_resume, "ppo" in (getattr(args, "methods", None) or ()),
                    "pass --methods without ppo")
    return cfg


def initialize(cfg: Optional[dict], heartbeat_s: int = 60) -> None:
    """Joins the run's processes (before anything starts JAX's backends); no-op for one."""
    if cfg is None:
        return
    import jax
    # a dead peer then shows up as an error in the survivors' next collective (one line from
    # us) instead of XLA's coordination client aborting every process with a stack trace
    jax.config.update("jax_enable_recoverability", True)
    jax.distributed.initialize(cfg["coordinator"], cfg["num_processes"], cfg["process_id"],
                               heartbeat_timeout_seconds=heartbeat_s)
    global _joined
    _joined = True


def count() -> int:
    import jax
    return jax.process_count()


def index() -> int:
    import jax
    return jax.process_index()


def is_main() -> bool:
    return index() == 0


def barrier(name: str) -> None:
    """Every process reaches this point before any goes on (no-op for one process)."""
    if count() > 1:
        from jax.experimental import multihost_utils
        multihost_utils.sync_global_devices(name)


def any_true(flag: bool) -> bool:
    """True on every process if ``flag`` is true on any (one all-gather)."""
    if count() == 1:
        return bool(flag)
    import numpy as np
    from jax.experimental import multihost_utils
    return bool(np.any(multihost_utils.process_allgather(np.asarray(bool(flag)))))


def leave(code: int) -> int:
    """Leaves the run together (every process), before the interpreter exits: a process that
    left while another still talked to the coordinator would abort that one. Returns ``code``."""
    global _joined
    if _joined:
        _joined = False
        import jax
        try:
            barrier("done")
        except Exception:  # another process is gone already: nothing left to leave
            return code
        if jax.process_index() != 0:
            # Leave without the disconnect call: when process 0's service stops while another
            # process's disconnect is in flight (it is, if that one waited at the barrier),
            # XLA aborts that process. Process 0 shuts the service down for everyone.
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code)
        jax.distributed.shutdown()
    return code


def peer_gone(error: BaseException) -> bool:
    """Whether ``error`` says another process of the run went away."""
    text = str(error)
    return count() > 1 and any(p in text for p in PEER_GONE)


# ------------------------------------------------------------------------- the supervising parent
def is_child() -> bool:
    return os.environ.get(CHILD) == "1"


def _die_with_parent():
    """In the child: SIGKILL when the supervisor dies (Linux), so no worker outlives its parent."""
    try:
        import ctypes
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    os.setpgrp()  # the terminal's Ctrl-C reaches the parent, which passes it on once


def _pump(src, dst, seen_fatal: list) -> None:
    """Copies a stream of the child's to ours, dropping XLA's C++ log lines and stack traces
    (and everything after a fatal one: the process is aborting)."""
    buf = b""
    raw = os.environ.get("MPQJAX_TRACEBACK") == "1"  # developers: everything, as it came
    while True:
        chunk = os.read(src.fileno(), 65536)
        if not chunk:
            break
        buf += chunk
        while True:
            cut = max(buf.rfind(b"\n"), buf.rfind(b"\r"))
            if cut < 0:
                break
            head, buf = buf[:cut + 1], buf[cut + 1:]
            for piece in re.split(rb"(?<=[\r\n])", head):
                if not piece:
                    continue
                if FATAL in piece:
                    seen_fatal.append(True)
                if not raw and (seen_fatal or NOISE.match(piece.lstrip(b"\r"))):
                    continue
                dst.write(piece)
            dst.flush()
        if buf and not seen_fatal and not NOISE.match(buf.lstrip(b"\r")) and len(buf) > 4096:
            dst.write(buf)
            buf = b""
            dst.flush()
    if buf and not seen_fatal and not NOISE.match(buf):
        dst.write(buf)
        dst.flush()


def supervise(script: str, path: str, argv: list, out: Optional[str]) -> int:
    """Runs ``path argv`` as the worker child and returns its exit code; one line where XLA
    aborted it because another process of the run died."""
    env = dict(os.environ, **{CHILD: "1"})
    child = subprocess.Popen([sys.executable, path, *argv], env=env, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, preexec_fn=_die_with_parent)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda s, f: child.send_signal(s))
    seen_fatal: list = []
    pumps = [threading.Thread(target=_pump, args=(src, dst.buffer, seen_fatal), daemon=True)
             for src, dst in ((child.stdout, sys.stdout), (child.stderr, sys.stderr))]
    for p in pumps:
        p.start()
    code = child.wait()
    for p in pumps:
        p.join(timeout=5)
    if seen_fatal:
        where = (f"the last good checkpoint is in {out}; resume with every process: "
                 f"python experiments/{script} --resume {out}" if out else "")
        print(f"{script}: stopped: another process of this run died or the coordinator is "
              f"gone (JAX's coordination service); {where}", file=sys.stderr, flush=True)
        return 1
    return code if code >= 0 else 128 - code
