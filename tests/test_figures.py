"""experiments/figures.py run end to end: a tiny figure writes its files, a figure killed mid-way
resumes to the same numbers, --redraw rewrites a finished one, and a figure run in two parts
(--curves) merges (--merge) into the whole one. (Panels, input checks and the
grid program compiled once: test_panels.py.)"""

import json
import os
import signal
import subprocess
import sys
import time

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TINY_FIG = os.path.join(ROOT, "tests", "tiny_figure.py")  # the horizon panel at H = 8 and 64 only
sys.path.insert(0, os.path.join(ROOT, "experiments"))

import commands  # noqa: E402
from commands import hold_folder  # noqa: E402

pytestmark = pytest.mark.slow  # every test here runs the commands in subprocesses

# on C physics: what these tests check is the figure's lifecycle, and a tiny cartpole figure
# builds in about a third of MJX's time on it (C MuJoCo's programs are not traced through
# MJX); the CLI's MJX runs are test_cli's
TINY = ["--set", "steps=8", "--set", "eval_every=4", "--set", "eval_episodes=2",
        "--set", "episode_length=10", "--set", "particles=8", "--set", "batch_size=4",
        "--seeds", "2", "--devices", "1", "--physics", "c", "--no-progress"]


def _run(*args):
    return subprocess.run([sys.executable, TINY_FIG, *args], capture_output=True, text=True,
                          timeout=900, env=commands.env())


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("fig") / "horizon")
    r = _run("horizon", *TINY, "--out", out)
    assert r.returncode == 0, r.stderr[-3000:]
    return out


def _locks(out):
    """The lock files left anywhere under ``out``."""
    return [os.path.join(root, n) for root, _, files in os.walk(out) for n in files
            if n == ".lock"]


def _numbers(out):
    res = json.load(open(os.path.join(out, "results.json")))
    csv = [l.split(",")[:9] for l in open(os.path.join(out, "curves.csv"))]
    return res["summary"], csv


def test_tiny_figure_writes_its_files(uninterrupted):
    out = uninterrupted
    for f in ("figure.png", "results.json", "curves.csv", "SHA256SUMS", "figure.json"):
        assert os.path.exists(os.path.join(out, f)), f
    res = json.load(open(os.path.join(out, "results.json")))
    assert set(res["programs"]) == {"h8", "h64"}
    mpq = [r for r in res["summary"] if r["method"].startswith("mpq")]
    assert len(mpq) == 3  # λ = 1 at each H, and the decayed λ at H = 64
    assert {r["horizon"] for r in mpq} == {8, 64}
    assert "not the paper's protocol" in res["protocol"]
    assert os.path.getsize(os.path.join(out, "figure.png")) > 20_000
    assert not _locks(out)  # a finished figure (and each program of it) is nobody's
    header = open(os.path.join(out, "curves.csv")).readline()
    assert header.startswith("program,method,seed,env_step,reward")


def test_killed_figure_resumes_to_the_same_numbers(uninterrupted, tmp_path):
    import shutil
    from mpqjax import checkpoint
    out = str(tmp_path / "killed")
    proc = subprocess.Popen([sys.executable, TINY_FIG, "horizon", *TINY, "--out", out],
                            env=commands.env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 600
    first = os.path.join(out, "h8", "checkpoints")
    # kill inside the first program, once its first checkpoint is complete (digest written)
    while not any(os.path.exists(os.path.join(first, str(s), checkpoint.DIGEST))
                  for s in checkpoint.steps(first)):
        assert proc.poll() is None, proc.communicate()
        assert time.time() < deadline
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not os.path.exists(os.path.join(out, "results.json"))
    assert not os.path.exists(os.path.join(out, "h8", "results.json"))
    # and the second program as if killed between orbax's finalise and the digest: a checkpoint
    # folder without its digest, the only one (CI once killed a figure in that window)
    step = checkpoint.steps(first)[-1]
    second = os.path.join(out, "h64", "checkpoints", str(step))
    shutil.copytree(os.path.join(first, str(step)), second)
    os.remove(os.path.join(second, checkpoint.DIGEST))
    # status reads both programs and moves nothing (it may be asked while a figure runs)
    r = _run("status", out)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "not finished" in r.stdout.splitlines()[0]
    assert "**program h8**: checkpoint" in r.stdout and "| MPPI (true model) |" in r.stdout
    assert "**program h64**: not started" in r.stdout and "has no digest" in r.stdout
    assert os.path.isdir(second)
    # a folder in use (the run itself, still finishing its block) is refused before its
    # checkpoints are judged: the digest-less one above is still where it was after this
    holder = hold_folder(out)
    try:
        r = _run("--resume", out, "--no-progress")
        assert r.returncode == 2 and f"in use by pid {holder.pid}" in r.stderr, r.stderr[-3000:]
        assert os.path.isdir(second) and not os.path.exists(os.path.join(out, "damaged-checkpoints"))
    finally:
        holder.kill()
        holder.wait()
    holder = hold_folder(os.path.join(out, "h8"))  # a run.py --resume of one program, say
    try:
        r = _run("--resume", out, "--no-progress")
        assert r.returncode == 2 and "program folder" in r.stderr and "in use" in r.stderr
    finally:
        holder.kill()
        holder.wait()
    r = _run("--resume", out, "--no-progress")
    assert r.returncode == 0, r.stderr[-3000:]
    assert "program h64: checkpoint" in r.stderr and "begins again" in r.stderr, r.stderr[-3000:]
    assert os.path.isdir(os.path.join(out, "damaged-checkpoints", "h64", str(step)))
    assert _numbers(out) == _numbers(uninterrupted)
    r = _run("status", out)
    assert r.returncode == 0 and r.stdout.splitlines()[0].endswith("; finished"), r.stdout
    again = _run("--resume", out)
    assert again.returncode == 2 and "finished" in again.stderr


def test_redraw_rewrites_a_finished_figure_from_its_programs(uninterrupted, tmp_path):
    import shutil
    out = str(tmp_path / "copy")
    shutil.copytree(uninterrupted, out)
    before = _numbers(out)
    os.remove(os.path.join(out, "figure.png"))  # e.g. a plot made by older report code
    r = _run("--redraw", out)
    assert r.returncode == 0 and "rewrote" in r.stdout, r.stderr[-3000:]
    assert os.path.getsize(os.path.join(out, "figure.png")) > 20_000
    assert _numbers(out) == before  # the same numbers, sealed again
    r = _run("--table", out, "--every", "4")
    assert r.returncode == 0, r.stderr[-3000:]
    last = r.stdout.strip().splitlines()[-1]  # the decayed λ at H = 64, seeds averaged
    seeds = [float(l.split(",")[4]) for l in open(os.path.join(out, "curves.csv"))
             if l.startswith("h64,mpq:") and "→" in l.split(",")[1] and l.split(",")[3] == "8.0"]
    assert len(seeds) == 2 and last.startswith("| h64: ") and "| 0 | 4 | 8 |" in r.stdout
    assert last.endswith(f" | {sum(seeds) / 2:.1f} |"), (last, seeds)
    assert _run("--every", "4").returncode == 2
    shutil.rmtree(os.path.join(out, "h8"))  # a results/ copy has no program folders
    for args, words in [([out], "program h8"), ([str(tmp_path)], "not a figure folder")]:
        r = _run("--redraw", *args)
        assert r.returncode == 2 and words in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = _run("horizon", "--redraw", out)
    assert r.returncode == 2 and "drop the panel name" in r.stderr


def _summary(out):
    return {(r["program"], r["method"]): r for r in
            json.load(open(os.path.join(out, "results.json")))["summary"]}


def test_figure_in_parts_merges_to_the_whole_figure(uninterrupted, tmp_path):
    """Two parts (--curves) of the tiny figure, put together (--merge): every curve and every
    baseline where the whole figure has it, each curve's numbers its part's, the program the
    parts share (H = 8, λ = 1 only: the same computation) the whole run's to the bit, the
    other (H = 64, its two curves from two parts) the whole run's to rounding."""
    import shutil
    a, b, whole = (str(tmp_path / n) for n in ("a", "b", "whole"))
    r = _run("horizon", *TINY, "--curves", "λ 1->0.75", "--out", a)  # H = 64 only
    assert r.returncode == 0, r.stderr[-3000:]
    r = _run("horizon", *TINY, "--curves", "lambda=1", "--out", b)  # both programs
    assert r.returncode == 0, r.stderr[-3000:]
    part = json.load(open(os.path.join(a, "results.json")))
    assert part["curves"] == ["λ 1→0.75"] and set(part["programs"]) == {"h64"}
    # a part copied as results/ keeps its program folders without their checkpoints
    shutil.rmtree(os.path.join(b, "h8", "checkpoints"))
    r = _run("--merge", b, a, "--out", whole)
    assert r.returncode == 0 and "the whole panel" in r.stdout, r.stderr[-3000:]
    for f in ("figure.png", "results.json", "curves.csv", "SHA256SUMS", "figure.json",
              "h8/results.json", "h64/curves.csv", "h64/SHA256SUMS"):
        assert os.path.exists(os.path.join(whole, f)), f
    assert not _locks(whole)
    # a program keeps its learned Q where its MPQ(λ) curves come from one part (H = 8, from b)
    q = lambda *p: open(os.path.join(*p, "q_final.msgpack"), "rb").read()
    assert q(whole, "h8") == q(b, "h8") and "q_final.msgpack" in open(
        os.path.join(whole, "h8", "SHA256SUMS")).read()
    assert not os.path.exists(os.path.join(whole, "h64", "q_final.msgpack"))
    merged, full = _summary(whole), _summary(uninterrupted)
    assert list(merged) == list(full)  # the same curves and baselines, in the panel's order
    for key, row in merged.items():
        src = _summary(a if key == ("h64", "mpq:λ 1→0.75") else b)[key]
        assert (row["final_mean"], row["best_mean"]) == (src["final_mean"], src["best_mean"])
        if key[0] == "h8":  # the same program in part b and in the whole run
            assert row["per_seed_best"] == full[key]["per_seed_best"], key
        else:  # H = 64's two curves ran in two parts (a batch of one curve, not two): equal
            # to the bit here, but another CPU may round the smaller batch otherwise
            assert row["per_seed_best"] == pytest.approx(full[key]["per_seed_best"], rel=1e-3)
    res = json.load(open(os.path.join(whole, "results.json")))
    assert "curves" not in res and [p["folder"] for p in res["parts"]] == [b, a]
    bases = res["programs"]["h64"]["part_baselines"]
    assert [p["folder"] for p in bases] == [b, a] and "mppi-true" in bases[1]["final_mean"]
    r = _run("--table", whole)
    assert r.returncode == 0 and "λ 1→0.75" in r.stdout and "| h8 |" in r.stdout
    os.remove(os.path.join(whole, "figure.png"))
    assert _run("--redraw", whole).returncode == 0  # from the merged program folders
    assert os.path.getsize(os.path.join(whole, "figure.png")) > 20_000
    # refused, one line each, nothing written: overlapping parts, a folder twice, a used --out,
    # a part of another figure
    for args, words in [([a, uninterrupted], "is in both"), ([a, a], "named twice"),
                        ([a, "--out", whole], "not empty"),
                        ([a, str(tmp_path)], "not a figure folder")]:
        r = _run("--merge", *args)
        assert r.returncode == 2 and words in r.stderr and len(r.stderr.strip().splitlines()) == 1, \
            (args, r.stderr)
    r = _run("--merge", a, "--out", str(tmp_path / "one"))  # a part alone stays a part
    assert r.returncode == 0 and "still a part: λ 1→0.75" in r.stdout


def test_figure_in_seed_parts_merges_to_the_whole_figure(uninterrupted, tmp_path):
    """The tiny figure's H = 64 program as two parts by seeds (--seeds 1, then --seed 1), put
    together (--merge): every row the whole run's (seed s alone is the computation it is in
    the batch of two; a batch of one may round differently), each method's mean ± s.e.
    recomputed over both seeds, both seeds' learned Q in one file in the run's order; gaps and
    overlaps refused."""
    import numpy as np
    from mpqjax import checkpoint
    curve = ["--curves", "λ 1->0.75"]  # one program (H = 64) keeps the test short
    a, b, whole = (str(tmp_path / n) for n in ("s0", "s1", "whole"))
    tiny = [t if t != "2" else "1" for t in TINY]  # --seeds 1
    for out, extra in [(a, []), (b, ["--seed", "1"])]:
        r = _run("horizon", *tiny, *curve, *extra, "--out", out)
        assert r.returncode == 0, r.stderr[-3000:]
    assert json.load(open(os.path.join(b, "figure.json")))["seed"] == 1
    r = _run("--merge", a, b, "--out", whole)
    assert r.returncode == 0 and "still a part: λ 1→0.75" in r.stdout, r.stderr[-3000:]
    res = json.load(open(os.path.join(whole, "results.json")))
    assert res["seeds"] == 2 and [p["seeds"] for p in res["parts"]] == [[0], [1]]
    rows = lambda out: [l.strip().split(",")[:9] for l in open(os.path.join(out, "curves.csv"))
                        if l.startswith("h64,")]
    merged, full = rows(whole), [r for r in rows(uninterrupted) if "λ=1" not in r[1]]
    assert [r[:4] for r in merged] == [r[:4] for r in full]  # program, method, seed, step
    np.testing.assert_allclose([float(r[4]) for r in merged], [float(r[4]) for r in full],
                               rtol=1e-3)
    full_sum = _summary(uninterrupted)
    for key, row in _summary(whole).items():
        seeds = row["per_seed_best"]
        assert row["best_mean"] == pytest.approx(np.mean(seeds), rel=1e-12)
        assert row["best_se"] == pytest.approx(np.std(seeds, ddof=1) / np.sqrt(2), rel=1e-9)
        assert seeds == pytest.approx(full_sum[key]["per_seed_best"], rel=1e-3), key
        assert row["final_mean"] == pytest.approx(full_sum[key]["final_mean"], rel=1e-3), key
    q = checkpoint.load_q(os.path.join(whole, "h64", "q_final.msgpack"))
    one = checkpoint.load_q(os.path.join(b, "h64", "q_final.msgpack"))
    assert [int(r["seed"]) for r in q["rows"]] == [0, 1]
    leaf = lambda f: np.asarray(jax_leaves(f["params"])[0])
    assert leaf(q).shape[0] == 2 and np.array_equal(leaf(q)[1], leaf(one)[0])
    for args, words in [([a, a + "-none"], "no such folder"),
                        ([a, whole], "seed 0 is in both")]:
        r = _run("--merge", *args, "--out", str(tmp_path / "refused"))
        assert r.returncode == 2 and words in r.stderr and len(r.stderr.strip().splitlines()) == 1, \
            (args, r.stderr)
    r = _run("horizon", *tiny, "--seed", "-1", "--out", str(tmp_path / "bad"))
    assert r.returncode == 2 and "--seed must be >= 0" in r.stderr


def test_merge_curves_joins_a_sweeping_part_to_later_seeds_of_one_curve(uninterrupted, tmp_path):
    """The whole tiny figure (seeds 0-1, every curve) and seed 2 of one of its curves (--seed 2
    --curves), merged with --curves naming that curve: it over three seeds, every row from the
    part that ran it, the other curves and the program without it left out, the learned Q of
    its three trajectories only; without --curves (the parts' curves differ) or with a curve
    the later part did not run, refused in one line."""
    import numpy as np
    from mpqjax import checkpoint
    later, whole = str(tmp_path / "s2"), str(tmp_path / "whole")
    tiny = [t if t != "2" else "1" for t in TINY]  # --seeds 1
    r = _run("horizon", *tiny, "--curves", "λ 1->0.75", "--seed", "2", "--out", later)
    assert r.returncode == 0, r.stderr[-3000:]
    r = _run("--merge", uninterrupted, later, "--curves", "lambda 1->0.75", "--out", whole)
    assert r.returncode == 0 and "still a part: λ 1→0.75" in r.stdout, r.stderr[-3000:]
    res = json.load(open(os.path.join(whole, "results.json")))
    assert res["seeds"] == 3 and set(res["programs"]) == {"h64"}
    spec = json.load(open(os.path.join(whole, "figure.json")))
    assert [p["ran"] for p in spec["parts"]] == [["λ=1", "λ 1→0.75"], ["λ 1→0.75"]]
    row = lambda f: (f[1], int(f[2]), float(f[3]), float(f[4]))  # method, seed, step, reward
    rows = lambda out: {row(l.split(",")) for l in open(os.path.join(out, "curves.csv"))
                        if l.startswith("h64,") and "λ=1" not in l}
    merged = rows(whole)
    assert merged == rows(uninterrupted) | rows(later)  # every row from the part that ran it
    assert {r[1] for r in merged} == {0, 1, 2} and {r[0] for r in merged} == {
        "mppi-true", "mppi-biased", "mpq:λ 1→0.75"}
    q = checkpoint.load_q(os.path.join(whole, "h64", "q_final.msgpack"))
    assert [(r["grid_point"], int(r["seed"])) for r in q["rows"]] == [
        ("mpq:λ 1→0.75", s) for s in (0, 1, 2)]
    one = checkpoint.load_q(os.path.join(later, "h64", "q_final.msgpack"))
    leaf = lambda f: np.asarray(jax_leaves(f["params"])[0])
    assert leaf(q).shape[0] == 3 and np.array_equal(leaf(q)[2], leaf(one)[0])
    for extra, words in [([], "curves"), (["--curves", "λ=1"], "λ=1")]:
        r = _run("--merge", uninterrupted, later, *extra, "--out", str(tmp_path / "refused"))
        assert r.returncode == 2 and words in r.stderr and len(r.stderr.strip().splitlines()) == 1, \
            (extra, r.stderr)


def jax_leaves(tree):
    import jax
    return jax.tree.leaves(tree)
