"""Checkpoints and results that can't lie: each kind of damage is caught by its digest before
anything compiles, the run falls back to the newest good checkpoint (and says so), and the
numbers it then reports equal an uninterrupted run's; with no good checkpoint it exits 2."""

import json
import os
import shutil
import signal
import subprocess
import sys

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                "experiments"))

from commands import results as _results, run as _run, start_and_wait as _start_and_wait

pytestmark = pytest.mark.slow  # every test here runs the commands in subprocesses


@pytest.fixture(scope="module")
def stopped(tmp_path_factory):
    """A run stopped by SIGTERM after a few validations (not finished), to copy and damage."""
    out = str(tmp_path_factory.mktemp("stopped") / "run")
    proc = _start_and_wait(out, 4)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 143, err[-2000:]
    assert not os.path.exists(os.path.join(out, "results.json"))
    return out


def _ckpts(out):
    d = os.path.join(out, "checkpoints")
    return sorted((int(n) for n in os.listdir(d) if n.isdigit()), reverse=True)


def _largest_array_file(step_dir):
    files = [os.path.join(r, f) for r, _, fs in os.walk(os.path.join(step_dir, "state")) for f in fs]
    return max(files, key=os.path.getsize)


def flip_bit(step_dir):
    path = _largest_array_file(step_dir)
    data = bytearray(open(path, "rb").read())
    data[len(data) // 2] ^= 0x10
    open(path, "wb").write(bytes(data))


def invert_64_bytes(step_dir):
    path = _largest_array_file(step_dir)
    data = bytearray(open(path, "rb").read())
    mid = len(data) // 3
    data[mid:mid + 64] = bytes(b ^ 0xFF for b in data[mid:mid + 64])
    open(path, "wb").write(bytes(data))


def truncate(step_dir):
    path = _largest_array_file(step_dir)
    size = os.path.getsize(path)
    with open(path, "r+b") as f:
        f.truncate(size // 2)


def garbage_metadata(step_dir):
    metas = [os.path.join(r, f) for r, _, fs in os.walk(os.path.join(step_dir, "meta")) for f in fs]
    assert metas
    for m in metas:
        open(m, "w").write("{not json")


def empty_metadata(step_dir):
    for r, _, fs in os.walk(os.path.join(step_dir, "meta")):
        for f in fs:
            open(os.path.join(r, f), "w").close()


def drop_digest(step_dir):
    os.remove(os.path.join(step_dir, "mpqjax_digest.json"))


def _damaged_copy(stopped, tmp_path, damage):
    out = str(tmp_path / "run")
    shutil.copytree(stopped, out)
    newest, previous = _ckpts(out)[:2]
    damage(os.path.join(out, "checkpoints", str(newest)))
    return out, newest, previous


def _says_it_falls_back(stderr, out, newest, previous):
    lines = [l for l in stderr.splitlines() if f"checkpoint {newest}" in l]
    assert len(lines) == 1 and f"resuming from checkpoint {previous}" in lines[0], stderr
    assert "Traceback" not in stderr
    assert os.path.isdir(os.path.join(out, "damaged-checkpoints", str(newest)))
    assert not os.path.exists(os.path.join(out, "checkpoints", str(newest)))


@pytest.mark.parametrize("damage", [flip_bit, invert_64_bytes, truncate, garbage_metadata,
                                    empty_metadata, drop_digest], ids=lambda f: f.__name__)
def test_every_damage_fails_its_digest_and_is_set_aside(damage, stopped, tmp_path, capsys):
    """The check --resume makes before anything compiles (store.load_resume, run.py's own call):
    each kind of damage fails the digest, the checkpoint is moved aside with one line, and the
    step resumed from is the one before it. What the run then reports: the test below."""
    from harness import store
    out, newest, previous = _damaged_copy(stopped, tmp_path, damage)
    _, prog, step = store.load_resume(out)
    assert step == previous and prog["ckpt"] == previous
    _says_it_falls_back(capsys.readouterr().err, out, newest, previous)


def test_damaged_latest_checkpoint_falls_back_and_matches(stopped, reference_run, tmp_path):
    out, newest, previous = _damaged_copy(stopped, tmp_path, flip_bit)
    r = _run("--resume", out, "--no-progress")
    assert r.returncode == 0, r.stderr[-2000:]
    _says_it_falls_back(r.stderr, out, newest, previous)
    assert _results(out) == reference_run  # never a number from the damaged checkpoint


def test_no_good_checkpoint_exits_2(stopped, tmp_path):
    out = str(tmp_path / "run")
    shutil.copytree(stopped, out)
    for step in _ckpts(out):
        flip_bit(os.path.join(out, "checkpoints", str(step)))
    r = _run("--resume", out, "--no-progress")
    assert r.returncode == 2, r.stderr[-2000:]
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "no checkpoint passes its digest" in lines[0]


def test_damaged_results_of_a_finished_run_are_rebuilt(reference_run, stopped, tmp_path):
    out = str(tmp_path / "run")
    shutil.copytree(stopped, out)
    assert _run("--resume", out, "--no-progress").returncode == 0
    path = os.path.join(out, "results.json")
    res = json.load(open(path))
    res["methods"]["mpq"]["final_mean"] = 0.0  # a "better" number, written by hand
    open(path, "w").write(json.dumps(res))
    r = _run("--resume", out, "--no-progress")
    assert r.returncode == 0, r.stderr[-2000:]
    assert "results.json does not match its digest" in r.stderr
    assert _results(out) == reference_run
    assert subprocess.run(["sha256sum", "-c", "SHA256SUMS"], cwd=out,
                          capture_output=True).returncode == 0
