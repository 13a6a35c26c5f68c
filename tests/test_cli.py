"""experiments/run.py as a user meets it: --help, bad input (one line, exit 2), a tiny real run."""

import csv
import io
import json
import os
import subprocess
import sys

import jax
import numpy as np
import pytest

import commands
from commands import ROOT, RUN

TINY = ["--steps", "8", "--eval-every", "4", "--seeds", "2", "--eval-episodes", "2",
        "--horizon", "4", "--particles", "8", "--episode-length", "10", "--batch-size", "4",
        "--ppo-steps", "8000", "--ppo-eval-every", "4000", "--physics", "mjx", "--devices", "2",
        "--no-progress"]


def _load_run_module():
    import importlib.util
    spec = importlib.util.spec_from_file_location("run_py", RUN)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)  # puts experiments/ on sys.path, as the command does
    return module


RUN_MODULE = _load_run_module()


def run(*args, timeout=600):
    return subprocess.run([sys.executable, RUN, *args], capture_output=True, text=True,
                          timeout=timeout, env=commands.env())


@pytest.mark.slow  # a subprocess run or a learning check
def test_help_explains_every_flag():
    r = run("--help")
    assert r.returncode == 0
    for flag in ("--env", "--methods", "--steps", "--seeds", "--eval-every", "--eval-episodes",
                 "--lambda", "--lambda-final", "--horizon", "--particles", "--bias", "--out",
                 "--tensorboard", "--exact-targets", "--devices"):
        assert flag in r.stdout


@pytest.mark.parametrize("args, words", [
    (["--env", "nope"], "valid names: cartpole"),
    (["--methods", "mpq,ppq"], "ppq"),
    (["--lambda", "1.5"], "--lambda must be in [0, 1]"),
    (["--lambda", "0.5", "--lambda-final", "0.8"], "must be <= --lambda"),
    (["--particles", "0"], "--particles must be >= 1"),
    (["--horizon", "-3"], "--horizon must be >= 1"),
    (["--steps", "1000", "--eval-every", "300"], "must divide --steps"),
    (["--bias", "-1"], "--bias must be > -1"),
    (["--env", "peg", "--bias", "0.5"], "--bias must be <= 0 on peg"),
    (["--env", "pen", "--bias", "-1"], "--bias must be > -1 on pen"),
    (["--ppo-eval-every", "5000"], "multiple of 4000"),
    (["--ppo-steps", "10000", "--ppo-eval-every", "4000"], "must divide --ppo-steps"),
    (["--ppo-preset", "playground", "--ppo-eval-every", "40000"], "multiple of 983040"),
    (["--ppo-preset", "tuned"], "invalid choice: 'tuned'"),
    (["--no-such-flag"], "unrecognized arguments"),
    (["--steps", "ten"], "invalid int value"),
    (["--devices", "0"], "--devices must be >= 1"),
    (["--physics", "gpu"], "invalid choice: 'gpu'"),
    (["--physics", "c", "--devices", "2"], "C MuJoCo's thread pool already uses every core"),
    (["--steps", "1000000000000", "--eval-every", "1000"], "overflows the program's int32"),
    (["--variance", "inf"], "--variance must be a finite number"),
    (["--temperature", "inf"], "--temperature must be a finite number"),
    (["--lr", "nan"], "--lr must be a finite number"),
    (["--bias", "nan"], "--bias must be a finite number"),
    (["--particles", "3000000"], "GiB for validation"),
    (["--eval-episodes", "1000000", "--particles", "3000"], "overflows the program's int32"),
    (["--buffer-size", "3000000000"], "overflows the program's int32"),
    (["--lambda-rule", "adaptive", "--exact-targets"], "does not combine with --exact-targets"),
    (["--ensemble", "0"], "--ensemble must be >= 1"),
    (["--pessimistic-q"], "--pessimistic-q needs --ensemble 2 or more"),
    (["--pessimistic-q", "--ensemble", "5", "--lambda-rule", "adaptive"], "--lambda-rule schedule"),
    (["--lambda-rule", "steve"], "invalid choice: 'steve'"),
])
def test_bad_input_is_one_line_exit_2(args, words, tmp_path, monkeypatch, capsys):
    """run.py's main in this process (a new Python per case costs 6-10 s of imports): every
    check it makes before it writes anything, in its order; only start_jax (which sets up a new
    process's JAX: this one's already has 2 CPU devices) is skipped. Three cases run as the
    real command below."""
    from harness import runner
    monkeypatch.setattr(runner, "start_jax", lambda *a, **k: None)
    code = RUN_MODULE.main([*args, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and "Traceback" not in err
    assert not (tmp_path / "o").exists()  # a start that fails leaves no --out behind


@pytest.mark.slow  # a subprocess run or a learning check
@pytest.mark.parametrize("args, words", [
    (["--env", "nope"], "valid names: cartpole"),        # the parser's checks
    (["--no-such-flag"], "unrecognized arguments"),      # argparse's own error, as one line
    (["--particles", "3000000"], "GiB for validation"),  # the task's settings resolved
])
def test_bad_input_as_a_command(args, words, tmp_path):
    r = run(*args, "--out", str(tmp_path / "o"))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and "Traceback" not in r.stderr
    assert not (tmp_path / "o").exists()


def test_a_ppo_preset_brings_its_own_budget_unless_given():
    import mpqjax.envs as envs
    from mpqjax import ppo
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                    "experiments"))
    from harness import cli
    task = envs.make("cartpole")
    for preset, given, want in [(None, {}, (20_000_000, 40_000)),
                                ("playground", {}, ppo.PRESET_BUDGETS["playground"]),
                                ("playground", {"ppo_steps": 2 * 983_040}, (2 * 983_040, 2 * 983_040))]:
        a = cli.settings_namespace(env="cartpole", methods=["ppo"], ppo_preset=preset, **given)
        cli.resolve(a, task)
        assert (a.ppo_steps, a.ppo_eval_every) == want
        assert a.ppo_steps % ppo.preset(a.ppo_preset).samples_per_iteration == 0


@pytest.mark.slow  # a subprocess run or a learning check
def test_tiny_run_writes_results_and_refuses_to_overwrite(tmp_path):
    out = tmp_path / "run"
    r = run(*TINY, "--out", str(out), "--tensorboard")
    assert r.returncode == 0, r.stderr[-3000:]
    res = json.loads((out / "results.json").read_text())
    assert set(res["methods"]) == {"mpq", "mppi-true", "mppi-biased", "ppo"}
    p = res["methods"]["ppo"]
    assert p["curve_steps"] == [0, 4000, 8000] and p["env_steps"] == 8000
    assert p["steps_per_s"] > 0 and p["settings"]["policy_hidden"] == [64, 64]
    assert len(p["per_seed_asymptotic"]) == 2
    assert res["sample_efficiency"]["reference"] == "mppi-true"
    assert set(res["sample_efficiency"]) >= {"mpq", "ppo", "threshold"}
    mpq = res["methods"]["mpq"]
    assert len(mpq["per_seed_final"]) == 2 and mpq["curve_steps"] == [0, 4, 8]
    assert res["config"]["horizon"] == 4 and res["versions"]["jax"]
    assert res["machine"]["planner_devices"] == 2  # the particles were split over 2 devices
    assert res["machine"]["mjx_small_linalg"] is True  # MJX steps rewritten on a CPU
    assert res["timing"]["mpq_compile_s"] > 0 and res["timing"]["wall_s"] > 0
    rows = (out / "curves.csv").read_text().splitlines()
    assert rows[0].startswith("method,seed,env_step,reward,success_rate,lambda")
    assert "success_final_mean" not in mpq  # cartpole defines no success
    # mpq and ppo: 2 seeds x 3 validations each; the two MPPI baselines: 2 seeds x 1
    assert len(rows) == 1 + 2 * 3 + 2 * 3 + 2 * 2
    # the training diagnostics: MPQ(λ)'s rows only; zero at step 0 (no block trained), finite after
    table = list(csv.DictReader(io.StringIO((out / "curves.csv").read_text())))
    for row in table:
        if row["method"] != "mpq":
            assert row["train_value"] == row["target_abs_max"] == ""
        elif row["env_step"] == "0":
            assert float(row["train_value"]) == float(row["target_abs_max"]) == 0.0
        else:
            assert np.isfinite(float(row["train_value"])) and float(row["train_value"]) != 0.0
            # (no Q update before the buffer holds a batch, then a target of |y| > 0)
            assert 0.0 <= float(row["target_abs_max"]) < 1e6
    last = [float(r["target_abs_max"]) for r in table if r["method"] == "mpq" and r["env_step"] == "8"]
    assert len(last) == 2 and min(last) > 0.0
    assert (out / "curves.png").stat().st_size > 10_000
    from mpqjax import checkpoint, q_network
    q = checkpoint.load_q(str(out / "q_final.msgpack"))  # MPQ(λ)'s learned Q, one row per seed
    assert q["rows"] == [{"grid_point": "mpq", "seed": s} for s in (0, 1)]
    assert q["obs_mean"] is None and "q_final.msgpack" in (out / "SHA256SUMS").read_text()
    values = [q_network.QNetwork(q["hidden"]).apply(jax.tree.map(lambda x: x[i], q["params"]),
                                                    np.zeros(4, np.float32), np.ones(1, np.float32))
              for i in (0, 1)]
    assert np.all(np.isfinite(values)) and values[0] != values[1]
    assert any(f.startswith("events") for f in os.listdir(out / "tensorboard"))
    assert not (out / ".lock").exists()  # sealed: the folder's lock is let go and removed
    assert "MPQ(λ)" in r.stdout and "final reward" in r.stdout
    # experiments/weights.py reads the kept Q back and splits the particles' scores
    w = subprocess.run([sys.executable, os.path.join(ROOT, "experiments", "weights.py"), str(out),
                        "--row", "1", "--at-step", "2", "--driver", "mppi-true",
                        "--out", str(tmp_path / "w.json")], capture_output=True,
                       text=True, timeout=600, env=commands.env())
    assert w.returncode == 0, w.stderr[-2000:]
    wj = json.loads((tmp_path / "w.json").read_text())
    assert wj["particles"] == 8 and wj["row"] == 1
    for k in ("ess", "ess_model", "ess_q"):
        assert 1.0 <= wj[k] <= 8.0 + 1e-4
    assert wj["model_std"] > 0 and wj["q_std"] > 0
    # ... at the states 2 steps into the episodes, judged by the same sequences' true costs
    assert (wj["at_step"], wj["driver"]) == (2, "mppi-true")
    for k in ("rank_model_true", "rank_q_true", "rank_score_true"):
        assert -1.0 <= wj[k] <= 1.0
    for k in ("true_cost_score_weights", "true_cost_model_weights", "true_cost_q_weights",
              "true_cost_mean"):  # a weighted mean of the particles' true costs: not below the best
        assert wj[k] >= wj["true_cost_best"] - 1e-4
    # experiments/render.py draws a validation episode of MPQ(λ) beside biased MPPI from it
    gif = tmp_path / "episode.gif"
    g = subprocess.run([sys.executable, os.path.join(ROOT, "experiments", "render.py"), str(out),
                        "--out", str(gif), "--width", "64", "--height", "48", "--start", "1"],
                       capture_output=True, text=True, timeout=600, env=commands.env())
    if g.returncode == 2:  # a machine without a headless OpenGL library: one line, what to get
        assert len(g.stderr.strip().splitlines()) == 1 and "apt-get install" in g.stderr
    else:
        assert g.returncode == 0, g.stderr[-2000:]
        from PIL import Image
        im = Image.open(gif)
        assert im.n_frames == 10 and im.size[0] == 128  # 10 steps, two panels side by side
        assert "MPQ(λ)" in g.stdout and "MPPI, biased model" in g.stdout
    before = (out / "results.json").read_text()
    again = run(*TINY, "--out", str(out))
    assert again.returncode == 2 and "refusing to overwrite" in again.stderr
    assert (out / "results.json").read_text() == before


@pytest.mark.slow  # a subprocess run or a learning check
def test_tiny_peg_run_reports_success_rate(tmp_path):
    """A task with a success criterion: success rates in results.json, curves.csv and the table."""
    out = tmp_path / "peg"
    r = run("--env", "peg", "--methods", "mppi-true,mppi-biased", "--seeds", "1",
            "--eval-episodes", "2", "--particles", "4", "--horizon", "2", "--episode-length", "10",
            "--physics", "c", "--no-progress", "--out", str(out))
    assert r.returncode == 0, r.stderr[-3000:]
    res = json.loads((out / "results.json").read_text())
    for m in ("mppi-true", "mppi-biased"):
        rate = res["methods"][m]["success_final_mean"]
        assert 0.0 <= rate <= 1.0
    assert res["methods"]["mppi-biased"]["planner_bias"] == -1.0  # the noiseless-sensor model
    assert res["physics"] == "c" and res["config"]["physics"] == "c"
    assert res["task_options"] == {"scoring": "true-hole", "walls": "true-hole",
                                   "model": "authors", "success": "count"}
    rows = list(csv.DictReader(io.StringIO((out / "curves.csv").read_text())))
    assert all(row["success_rate"] != "" for row in rows)
    # every method's validation logs its planner's effective sample size, in [1, K]
    assert all(1.0 <= float(row["val_ess"]) <= 4.0 for row in rows)
    assert "final success" in r.stdout
    assert (out / "curves.png").stat().st_size > 10_000
