"""The experiments' commands as the tests start them: their paths, the environment that points
them at the tests' persistent compilation cache (tests/.jax_cache, or $MPQJAX_TEST_CACHE), so a
subprocess reuses what the suite compiled before, and the tiny run the reliability tests
interrupt, resume and compare (FLAGS; conftest's ``uninterrupted`` is its reference).

Snippets run as ``python -P -c``: without -P the working directory (the checkout) would come
first on sys.path, and its ``mpqjax/`` (without ``envs``, which installs from the top-level
folder) would shadow the installed package the tests are meant to import."""

import json
import os
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXPERIMENTS = os.path.join(ROOT, "experiments")
RUN = os.path.join(EXPERIMENTS, "run.py")


# XLA:CPU flags the suite compiles with (conftest adds them to XLA_FLAGS before JAX starts, and
# every subprocess inherits them): LLVM at optimisation level 0 and XLA's elemental fusion
# emitters instead of its MLIR ones, the cheapest compiles for the tests' tiny programs.
ELEMENTAL_EMITTERS = "--xla_cpu_use_fusion_emitters=false"
COMPILE_FAST = ("--xla_backend_optimization_level=0", ELEMENTAL_EMITTERS)


def env(run_emitters=False):
    """os.environ with MPQJAX_CACHE_DIR set to the tests' cache. ``run_emitters``: without
    ``ELEMENTAL_EMITTERS``, so XLA fuses as in a run, for the checks of bit identities that hold
    under XLA's own emitters (which runs use) and not under the elemental ones."""
    e = dict(os.environ, MPQJAX_CACHE_DIR=os.environ.get(
        "MPQJAX_TEST_CACHE", os.path.join(ROOT, "tests", ".jax_cache")))
    if run_emitters:
        e["XLA_FLAGS"] = " ".join(f for f in e.get("XLA_FLAGS", "").split()
                                  if f != ELEMENTAL_EMITTERS)
    return e


# a tiny run with many checkpoints (one per MPPI baseline, then every 4 of 40 steps), two
# seeds, C physics
FLAGS = ["--steps", "40", "--eval-every", "4", "--seeds", "2", "--eval-episodes", "2",
         "--horizon", "4", "--particles", "8", "--episode-length", "10", "--batch-size", "4",
         "--methods", "mpq,mppi-true,mppi-biased", "--physics", "c", "--no-progress"]


def run(*args, timeout=600):
    """run.py with ``args`` to the end: the CompletedProcess (text output captured)."""
    return subprocess.run([sys.executable, RUN, *args], capture_output=True, text=True,
                          timeout=timeout, env=env())


def latest_checkpoint(out):
    d = os.path.join(out, "checkpoints")
    steps = [int(n) for n in os.listdir(d) if n.isdigit()] if os.path.isdir(d) else []
    return max(steps, default=0)


def start_and_wait(out, n_checkpoints):
    """run.py FLAGS started into ``out``; returns the process once it saved ``n_checkpoints``."""
    proc = subprocess.Popen([sys.executable, RUN, *FLAGS, "--out", out], env=env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 300
    while latest_checkpoint(out) < n_checkpoints:
        assert proc.poll() is None, proc.communicate()
        assert time.time() < deadline
        time.sleep(0.05)
    return proc


def results(out):
    """What a finished run reports: its methods' summaries, curves.csv's rows, the learned Q."""
    res = json.load(open(os.path.join(out, "results.json")))
    csv = [line.split(",")[:8] for line in open(os.path.join(out, "curves.csv"))]
    with open(os.path.join(out, "q_final.msgpack"), "rb") as f:  # the learned Q, bit for bit
        q = f.read()
    return res["methods"], csv, q


HOLD = """
import sys, time
sys.path.insert(0, {experiments!r})
from harness import store
store.claim({path!r})
print("held", flush=True)
time.sleep(600)
"""


def hold_folder(path):
    """A process that holds ``path`` (``store.claim``) until killed; returns once it does."""
    code = HOLD.format(experiments=EXPERIMENTS, path=path)
    proc = subprocess.Popen([sys.executable, "-P", "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held"
    return proc
