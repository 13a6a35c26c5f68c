"""Anything unexpected after the start ends with one line naming what failed and where the last
good checkpoint is, exit code 1, no traceback flood, and no half-written results file.

The failures are injected from outside the code under test: a ``sitecustomize`` module on the
subprocess's path wraps one function of the harness to raise, as a full disk or XLA would.
"""

import os
import subprocess
import sys
import textwrap

import pytest

from mpqjax import checkpoint
import commands
from commands import RUN
from commands import FLAGS

pytestmark = pytest.mark.slow  # every test here runs the commands in subprocesses

HOOK = textwrap.dedent("""
    import sys, builtins
    _real_import = builtins.__import__
    def _hook(name, *a, **k):
        mod = _real_import(name, *a, **k)
        target = sys.modules.get({module!r})
        if (target is not None and hasattr(target, {func!r})
                and not getattr(target, "_patched", False)):
            target._patched = True
            real = getattr(target, {func!r})
            calls = {{"n": 0}}
            def broken(*args, **kwargs):
                calls["n"] += 1
                if calls["n"] > {after}:
                    raise {error}
                return real(*args, **kwargs)
            setattr(target, {func!r}, broken)
        return mod
    builtins.__import__ = _hook
""")


def _run_with(tmp_path, module, func, error, after=0):
    hook_dir = tmp_path / "hook"
    hook_dir.mkdir()
    (hook_dir / "sitecustomize.py").write_text(
        HOOK.format(module=module, func=func, error=error, after=after))
    env = commands.env()
    # no empty entry: one would stand for the working directory, the checkout (commands.py)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(hook_dir), env.get("PYTHONPATH")) if p)
    # as a user runs it: libraries imported by this test process may have set XLA's log level
    env.pop("TF_CPP_MIN_LOG_LEVEL", None)
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, RUN, *FLAGS, "--out", str(out)], capture_output=True,
                       text=True, timeout=600, env=env)
    return r, out


def _one_line(r):
    lines = r.stderr.strip().splitlines()
    assert "Traceback" not in r.stderr and "Exception ignored" not in r.stderr, r.stderr[-3000:]
    assert len(lines) == 1, r.stderr[-3000:]
    return lines[0]


def test_disk_full_while_checkpointing(tmp_path):
    r, out = _run_with(tmp_path, "mpqjax.checkpoint", "save",
                       'OSError(28, "No space left on device")', after=3)
    assert r.returncode == 1
    line = _one_line(r)
    assert "writing checkpoint 4 failed (No space left on device)" in line
    assert "last good checkpoint (3)" in line and str(out / "checkpoints") in line
    assert not (out / "results.json").exists()


def test_out_of_memory_in_xla(tmp_path):
    r, out = _run_with(tmp_path, "harness.runner", "compile_mpq",
                       'RuntimeError("RESOURCE_EXHAUSTED: Out of memory while trying to '
                       'allocate 22.00GiB.\\nmore XLA detail")')
    assert r.returncode == 1
    line = _one_line(r)
    assert "out of memory" in line and "RESOURCE_EXHAUSTED" in line
    assert "last good checkpoint (2)" in line and "--resume" in line  # one per baseline


def test_a_finished_baseline_is_kept(reference_run, tmp_path):
    """Each MPPI baseline is checkpointed as it ends: a run whose second checkpoint cannot be
    written keeps the first, MPPI with the true model alone, and resumed from it ends exactly
    as the uninterrupted run (the biased baseline then runs in a process of its own)."""
    r, out = _run_with(tmp_path, "mpqjax.checkpoint", "save",
                       'OSError(28, "No space left on device")', after=1)
    assert r.returncode == 1
    assert "last good checkpoint (1)" in _one_line(r)
    meta = checkpoint.restore_metadata(str(out / "checkpoints"), 1)
    assert list(meta["prog"]["methods"]) == ["mppi-true"]
    r = commands.run("--resume", str(out), "--no-progress")
    assert r.returncode == 0, r.stderr[-2000:]
    assert commands.results(str(out)) == reference_run


def test_disk_full_while_writing_results(tmp_path):
    r, out = _run_with(tmp_path, "harness.store", "write_atomic",
                       'OSError(28, "No space left on device")', after=1)
    assert r.returncode == 1
    line = _one_line(r)
    assert "No space left on device" in line and "last good checkpoint" in line
    assert not (out / "results.json").exists() and not (out / "SHA256SUMS").exists()
    assert not [p for p in os.listdir(out) if p.endswith(".tmp")]
