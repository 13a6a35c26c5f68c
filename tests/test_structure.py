"""The harness's shape: its import graph has no circle, and the modules the scripts check their
input with load no JAX (so bad input is answered before JAX, MuJoCo and the tasks load)."""

import ast
import os
import subprocess
import sys

import pytest

import commands

HARNESS = os.path.join(commands.EXPERIMENTS, "harness")
LIGHT = ["cli", "cluster", "errors", "progress", "store", "report", "panels", "parts",
         "figure_report"]


def _imports(path):
    """The harness modules one file imports, anywhere in it (function bodies too)."""
    found = set()
    for node in ast.walk(ast.parse(open(path).read())):
        if isinstance(node, ast.ImportFrom) and node.module:
            if node.module == "harness":
                found.update(a.name for a in node.names)
            elif node.module.startswith("harness."):
                found.add(node.module.split(".")[1])
        elif isinstance(node, ast.Import):
            found.update(a.name.split(".")[1] for a in node.names
                         if a.name.startswith("harness."))
    return found


def test_the_harness_import_graph_has_no_circle():
    """Layers, as harness/__init__.py lists them: each module imports only those above it, so
    the graph has no circle and the list a newcomer reads is the true one."""
    import re
    doc = open(os.path.join(HARNESS, "__init__.py")).read()
    order = [n for line in doc.splitlines() if line.startswith("- ")
             for n in re.findall(r"``(\w+)``", line.split(":")[0])]
    mods = {f[:-3] for f in os.listdir(HARNESS) if f.endswith(".py") and f != "__init__.py"}
    assert sorted(order) == sorted(mods)  # every module listed once
    for i, m in enumerate(order):
        below = (_imports(os.path.join(HARNESS, m + ".py")) & mods) - set(order[:i])
        assert not below, f"{m} imports {sorted(below)}, listed below it (a circle, or a stale list)"
    assert _imports(os.path.join(HARNESS, "runner.py")) >= {"cli", "progress", "report", "store"}


@pytest.mark.slow  # a subprocess run or a learning check
def test_the_input_checking_modules_load_no_jax():
    code = ("import sys; sys.path.insert(0, %r)\n"
            "import %s\n"
            "heavy = [m for m in ('jax', 'mujoco', 'numpy', 'mpqjax.envs.base') if m in sys.modules]\n"
            "assert not heavy, heavy\n"
            # the scripts check a task's name and options this way before JAX loads
            "import mpqjax.envs as envs\n"
            "assert envs.known('peg:walls=reading') and not envs.known('nosuch')\n"
            "assert 'bad option' in envs.unknown_message('peg:walls=x')\n"
            "heavy = [m for m in ('jax', 'mujoco', 'numpy') if m in sys.modules]\n"
            "assert not heavy, heavy\n") % (commands.EXPERIMENTS,
                                            ", ".join("harness." + m for m in LIGHT))
    r = subprocess.run([sys.executable, "-c", code], env=commands.env(), capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]


@pytest.mark.slow  # a subprocess run or a learning check
def test_plain_input_errors_are_answered_before_jax_loads():
    """A range error, an unknown task or method, a bad task option: exit 2 from run.py's main
    with JAX, MuJoCo and NumPy never imported (so in well under 2 s, not after the 5-20 s of
    loading them)."""
    cases = [["--steps", "-5"], ["--lambda", "2"], ["--temperature", "0"], ["--discount", "nan"],
             ["--env", "nosuch"], ["--env", "peg:walls=x"], ["--methods", "foo"],
             ["--eval-every", "3000"], ["--env", "pen", "--steps", "1000"]]
    code = ("import importlib.util, sys\n"
            "spec = importlib.util.spec_from_file_location('run', %r)\n"
            "run = importlib.util.module_from_spec(spec); spec.loader.exec_module(run)\n"
            "for argv in %r:\n"
            "    assert run.main(argv) == 2, argv\n"
            "heavy = [m for m in ('jax', 'mujoco', 'numpy') if m in sys.modules]\n"
            "assert not heavy, heavy\n") % (commands.RUN, cases)
    r = subprocess.run([sys.executable, "-c", code], env=commands.env(), capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    lines = r.stderr.strip().splitlines()
    assert len(lines) == len(cases) and all(l.startswith("run.py: error: ") for l in lines), lines


def test_a_newer_progress_format_is_refused_in_one_line():
    sys.path.insert(0, commands.EXPERIMENTS)
    from harness import progress
    from harness.errors import UsageError
    progress.check_format({"format": progress.FORMAT}, "x")  # today's
    progress.check_format({}, "x")                          # runs from before the field
    for bad in (progress.FORMAT + 1, "2"):
        try:
            progress.check_format({"format": bad}, "--resume runs/a")
        except UsageError as e:
            assert str(e).startswith("--resume runs/a: its checkpoints were written by a newer")
        else:
            raise AssertionError(f"format {bad!r} accepted")


def test_an_older_runs_settings_read_as_it_ran():
    """A checkpoint from before --physics and --ensemble: MJX physics, one Q network, the
    schedule; its own settings kept."""
    sys.path.insert(0, commands.EXPERIMENTS)
    from harness import store
    args = store.resumed_args({"env": "cartpole", "steps": 40, "horizon": 4})
    assert (args.physics, args.ensemble, args.lambda_rule) == ("mjx", 1, "schedule")
    assert (args.steps, args.horizon) == (40, 4)
    args = store.resumed_args({"env": "cartpole", "lambda_rule": "adaptive", "ensemble": 3})
    assert args.ensemble == 3
