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
    r = subprocess.run([sys.executable, "-P", "-c", code], env=commands.env(), capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]


@pytest.mark.slow  # a subprocess run or a learning check
def test_plain_input_errors_are_answered_before_jax_loads():
    """A range error, an unknown task or method, a bad task option: exit 2 from run.py's main
    with JAX, MuJoCo and NumPy never imported (so in well under 2 s, not after the 5-20 s of
    loading them)."""
    cases = [["--steps", "-5"], ["--lambda", "2"], ["--temperature", "0"], ["--discount", "nan"],
             ["--env", "nosuch"], ["--env", "peg:walls=x"], ["--methods", "foo"],
             ["--eval-every", "3000"], ["--env", "pen", "--steps", "1000"],
             ["--env", "peg", "--bias", "0.5"], ["--bias", "-1"]]
    code = ("import importlib.util, sys\n"
            "spec = importlib.util.spec_from_file_location('run', %r)\n"
            "run = importlib.util.module_from_spec(spec); spec.loader.exec_module(run)\n"
            "for argv in %r:\n"
            "    assert run.main(argv) == 2, argv\n"
            "heavy = [m for m in ('jax', 'mujoco', 'numpy') if m in sys.modules]\n"
            "assert not heavy, heavy\n") % (commands.RUN, cases)
    r = subprocess.run([sys.executable, "-P", "-c", code], env=commands.env(), capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    lines = r.stderr.strip().splitlines()
    assert len(lines) == len(cases) and all(l.startswith("run.py: error: ") for l in lines), lines


def _config_module():
    sys.path.insert(0, commands.EXPERIMENTS)
    from harness import config
    return config


def _old_record(version):
    """A progress record as a run of schema ``version`` saved it: run.py's namespace (a
    cartpole run as resolve left it) under "args", without the flags added since (physics was
    None then, before --ensemble and --lambda-rule there were neither)."""
    args = {"env": "cartpole", "physics": None, "methods": ["mpq", "mppi-true"], "steps": 40,
            "seeds": 2, "seed": 0, "eval_every": 4, "eval_episodes": 2, "episode_length": 10,
            "lambda_0": 1.0, "lambda_final": 0.75, "horizon": 4, "particles": 8,
            "iterations": 1, "variance": 0.45, "temperature": 0.1, "discount": 0.99,
            "bias": -0.5, "lr": 0.001, "batch_size": 4, "buffer_size": 1500,
            "updates_per_step": 1, "exact_targets": False, "ppo_steps": 20000000,
            "ppo_eval_every": 40000, "out": "runs/old", "devices": None, "no_progress": True,
            "coordinator": None, "num_processes": None, "process_id": None,
            "processes": 1, "trajectory_rows": 1, "a_flag_since_removed": 3}
    prog = {"args": args, "grid": [], "methods": {}, "rows": [], "mpq_history": [], "ckpt": 4}
    return dict(prog, format=version) if version > 1 else prog


def test_a_newer_progress_format_is_refused_in_one_line():
    config = _config_module()
    from harness.errors import UsageError
    for bad in (config.SCHEMA + 1, "2"):
        try:
            config.migrate({"format": bad, "config": {}})
        except UsageError as e:
            assert str(e).startswith("its checkpoints were written by a newer mpqjax")
        else:
            raise AssertionError(f"format {bad!r} accepted")


def test_an_older_runs_record_migrates_to_todays_schema():
    """Schemas 1 and 2 (settings under "args", flags missing that came later): read as the run
    ran (MJX, one Q network, the schedule, the mpqjax PPO preset), its own values kept, removed
    flags dropped, the rest of the record untouched; the result is a today's record that a
    second migration leaves as it is."""
    config = _config_module()
    for version in (1, 2):
        old = _old_record(version)
        new = config.migrate(old)
        assert new["format"] == config.SCHEMA and "args" not in new and "args" in old
        assert {k: v for k, v in new.items() if k not in ("format", "config")} == \
            {k: v for k, v in old.items() if k not in ("format", "args")}
        cfg = config.RunConfig(**new["config"])
        assert (cfg.physics, cfg.ensemble, cfg.lambda_rule, cfg.ppo_preset, cfg.normalize_obs) \
            == ("mjx", 1, "schedule", "mpqjax", False)
        assert (cfg.steps, cfg.horizon, cfg.methods, cfg.bias) == (40, 4, ("mpq", "mppi-true"), -0.5)
        assert config.migrate(new) == new and config.load(old) == cfg
    adaptive = _old_record(2)
    adaptive["args"].update(lambda_rule="adaptive", ensemble=None)
    assert config.load(adaptive).ensemble == 5
    broken = _old_record(2)
    del broken["args"]["steps"]
    from harness.errors import UsageError
    try:
        config.load(broken)
    except UsageError as e:
        assert "cannot be read" in str(e) and "steps" in str(e)
    else:
        raise AssertionError("a record without steps was read")


def test_a_run_config_is_frozen_typed_and_complete():
    """Every run.py flag is a field (freeze refuses one that is not); types are checked and
    ints given for floats become floats; the dict form round-trips."""
    config = _config_module()
    from harness import cli
    import dataclasses
    args = cli.settings_namespace(env="cartpole", steps=40, eval_every=4, horizon=4,
                                  particles=8, lambda_0=1, lambda_final=0.75, bias=-0.5,
                                  eval_episodes=2, episode_length=10, variance=0.45,
                                  temperature=0.1, discount=0.99, batch_size=4,
                                  buffer_size=1500, ensemble=1, ppo_steps=4000,
                                  ppo_eval_every=4000, ppo_preset="mpqjax", physics="mjx")
    cfg = config.freeze(args)
    assert cfg.lambda_0 == 1.0 and isinstance(cfg.lambda_0, float)
    assert isinstance(cfg.methods, tuple) and config.RunConfig(**cfg.to_dict()) == cfg
    try:
        cfg.steps = 5
    except dataclasses.FrozenInstanceError:
        pass
    else:
        raise AssertionError("RunConfig is not frozen")
    for bad in ({"steps": "40"}, {"horizon": None}, {"normalize_obs": 1}):
        try:
            cfg.replace(**bad)
        except TypeError:
            pass
        else:
            raise AssertionError(f"{bad} accepted")
    args.some_new_flag = 1
    try:
        config.freeze(args)
    except TypeError as e:
        assert "some_new_flag" in str(e)
    else:
        raise AssertionError("a flag without a field was frozen")
