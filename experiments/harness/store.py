"""Output folders, checkpoints and resume: nothing a run reports comes from a file that lies.

- ``prepare_out`` refuses a non-empty folder (earlier results are never overwritten).
- Checkpoints are ``mpqjax.checkpoint``'s: orbax plus a digest written last. ``--resume``
  verifies them before anything compiles, moves each one that fails to ``damaged-checkpoints/``
  with one line saying why, and resumes from the newest that passes.
- Results files are written atomically (temp file, fsync, rename) and sealed by ``SHA256SUMS``
  (the ``sha256sum -c`` format), written last: a finished run is one whose sums match.
- ``claim`` gives one process at a time a folder (an ``flock`` on ``.lock``, held until it
  exits, so the kernel frees it even after SIGKILL): a second run, or a ``--resume`` started
  while the first is still finishing its block, is refused before it reads a checkpoint. Without
  it that second process would take the first's half-written checkpoint for a damaged one and
  move it away, and both would write the same files.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import os
import shutil
import sys
from typing import Optional

from harness import cluster, config
from harness.errors import UsageError

SUMS = "SHA256SUMS"
LOCK = ".lock"
_held: dict = {}  # realpath -> the open lock file, held for the life of the process


def default_out(name: str) -> str:
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    return os.path.join("runs", f"{name}-{stamp}")


def check_out(path: str) -> None:
    """Raises UsageError unless ``path`` is absent or an empty folder we may write in."""
    if os.path.exists(path) and (not os.path.isdir(path) or os.listdir(path)):
        raise UsageError(f"--out {path} exists and is not empty; refusing to overwrite earlier results")
    parent = os.path.dirname(os.path.abspath(path))
    while not os.path.exists(parent):
        parent = os.path.dirname(parent)
    if not os.access(parent if not os.path.exists(path) else path, os.W_OK):
        raise UsageError(f"--out {path}: cannot write there (permission denied)")


def prepare_out(path: str) -> str:
    """Creates the (checked) output folder and claims it for this process (``claim``); raises
    UsageError if it cannot be written."""
    check_out(path)
    try:
        os.makedirs(path, exist_ok=True)
        probe = os.path.join(path, ".write-test")
        open(probe, "w").close()
        os.remove(probe)
    except OSError as e:
        raise UsageError(f"--out {path}: cannot write there ({e.strerror})")
    why = _claim_here(path, "--out")  # prepare_out runs on the main process only
    if why:
        raise UsageError(why)
    return path


def claim(path: str, flag: str = "--resume") -> None:
    """Holds ``path`` for this process until it exits; raises UsageError (naming the holder) if
    another process holds it. Only the main process of a multi-process run holds the lock; every
    process agrees on the refusal. A folder that does not exist is left to the caller's checks."""
    why = _claim_here(path, flag) if cluster.is_main() and os.path.isdir(path) else None
    if cluster.any_true(why is not None):
        raise UsageError(why or f"{flag} {path}: the folder is in use (see the main process)")


def _claim_here(path: str, flag: str) -> Optional[str]:
    import fcntl
    import socket
    real = os.path.realpath(path)
    lock_path = os.path.join(real, LOCK)
    held = _held.pop(real, None)
    if held is not None:
        try:  # still the folder's lock file (not one of a folder removed and made again)?
            if os.fstat(held.fileno()).st_ino == os.stat(lock_path).st_ino:
                _held[real] = held
                return None
        except OSError:
            pass
        held.close()
    try:
        f = open(lock_path, "a+")
    except OSError as e:
        return f"{flag} {path}: cannot write there ({e.strerror})"
    try:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        f.seek(0)
        holder = f.read().strip() or "another process"
        f.close()
        return (f"{flag} {path}: the folder is in use by {holder}; wait until that run has "
                "stopped (Ctrl-C checkpoints after its current block) or use another folder")
    f.seek(0)
    f.truncate()
    stamp = _dt.datetime.now().strftime("%Y-%m-%d %H:%M:%S")
    f.write(f"pid {os.getpid()} on {socket.gethostname()} since {stamp}\n")
    f.flush()
    _held[real] = f
    return None


def release(path: str) -> None:
    """Lets go of ``path``'s lock (``claim``, ``prepare_out``) and removes the lock file, once its
    results are sealed: a finished folder is nobody's, and a copy of it carries no stale lock.
    A folder this process does not hold is left as it is."""
    real = os.path.realpath(path)
    held = _held.pop(real, None)
    if held is None:
        return
    try:
        if os.fstat(held.fileno()).st_ino == os.stat(os.path.join(real, LOCK)).st_ino:
            os.remove(os.path.join(real, LOCK))
    except OSError:
        pass
    held.close()


def remove_if_unused(path: str) -> None:
    """After a start that failed: removes ``path`` if nothing worth keeping was written."""
    if not os.path.isdir(path):
        return
    keep = [n for n in os.listdir(path) if n not in ("tensorboard", LOCK)]
    if not keep:
        shutil.rmtree(path, ignore_errors=True)


def write_atomic(path: str, text: str) -> None:
    """Writes ``text`` so that ``path`` is either the old file or the whole new one."""
    tmp = path + ".tmp"
    try:
        with open(tmp, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def file_sha256(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def seal(out: str, names) -> None:
    """Writes ``SHA256SUMS`` for ``names`` in ``out`` (last: it marks the results complete)."""
    lines = [f"{file_sha256(os.path.join(out, n))}  {n}\n" for n in names]
    write_atomic(os.path.join(out, SUMS), "".join(lines))


def sealed(out: str) -> tuple[bool, str]:
    """(True, "") if ``SHA256SUMS`` exists and every file matches, else (False, why)."""
    path = os.path.join(out, SUMS)
    if not os.path.exists(path):
        return False, f"{SUMS} is missing (the results were not completely written)"
    try:
        lines = [l.split(None, 1) for l in open(path).read().splitlines() if l.strip()]
        for digest, name in lines:
            name = name.strip()
            if file_sha256(os.path.join(out, name)) != digest:
                return False, f"{name} does not match its digest in {SUMS}"
    except (OSError, ValueError, UnicodeDecodeError) as e:
        return False, f"{SUMS} cannot be checked ({e})"
    return True, ""


def say(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def newest_good_checkpoint(out: str, script: str = "run.py", damaged: Optional[str] = None,
                           none_ok: bool = False) -> Optional[int]:
    """The newest checkpoint of ``out`` that passes its digest; the ones after it that fail are
    moved to ``damaged`` (default ``out/damaged-checkpoints``), one line each.

    If none passes: raises UsageError, or with ``none_ok`` (a caller that can begin the run again,
    like a figure's program) moves every failed one aside and returns None."""
    from mpqjax import checkpoint
    ckpt_dir = os.path.join(out, "checkpoints")
    step, failed = checkpoint.newest_valid(ckpt_dir)
    if step is None and not none_ok:
        if failed:
            detail = "; ".join(f"{s}: {r}" for s, r in failed)
            raise UsageError(f"--resume {out}: no checkpoint passes its digest ({detail}); "
                             "nothing to resume from")
        raise UsageError(f"--resume {out}: no checkpoint found in {ckpt_dir}")
    damaged = damaged or os.path.join(out, "damaged-checkpoints")
    then = (f"resuming from checkpoint {step}" if step is not None
            else "none passes its digest, so it begins again")
    if failed:
        cluster.barrier("checkpoints-verified")  # no process still reads what is moved
    for s, reason in failed if cluster.is_main() else ():
        os.makedirs(damaged, exist_ok=True)
        dest = os.path.join(damaged, str(s))
        if os.path.exists(dest):
            shutil.rmtree(dest)
        shutil.move(checkpoint.step_dir(ckpt_dir, s), dest)
        say(f"{script}: checkpoint {s} in {ckpt_dir}: {reason}; moved to {dest}; {then}")
    cluster.barrier("damaged-moved")
    return step


def load_resume(out: str, script: str = "run.py", step: Optional[int] = None):
    """(RunConfig, progress record, checkpoint step) of the interrupted run in ``out``; the
    record is migrated to today's schema (``config.migrate``), so older runs read as they ran.

    A finished run (results sealed) is refused; one whose results fail their digest is rebuilt
    from its last good checkpoint (``step`` if the caller has already found it with
    ``newest_good_checkpoint``). Raises UsageError.
    """
    from mpqjax import checkpoint
    if os.path.exists(os.path.join(out, "results.json")):
        ok, why = sealed(out)
        if ok:
            raise UsageError(f"--resume {out}: that run has finished (results.json exists)")
        say(f"{script}: {out}: {why}; rebuilding the results from the last good checkpoint")
    if step is None:
        step = newest_good_checkpoint(out, script)
    try:
        prog = checkpoint.restore_metadata(os.path.join(out, "checkpoints"), step)["prog"]
    except Exception as e:  # digest passed but orbax cannot read it: not ours to trust
        raise UsageError(f"--resume {out}: checkpoint {step} cannot be read ({type(e).__name__})")
    try:
        prog = config.migrate(prog)
    except UsageError as e:
        raise UsageError(f"--resume {out}: {e}") from None
    return config.RunConfig(**prog["config"]), prog, step
