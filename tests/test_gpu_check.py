"""experiments/gpu_check.sh cannot run on a GPU here; its dry run (every step shrunk) can: it runs
every step to the end, writes each step's log and result file, and refuses a used folder."""

import json
import os
import subprocess

import pytest

from commands import ROOT, env

SCRIPT = os.path.join(ROOT, "experiments", "gpu_check.sh")
STEPS = ("devices", "tests", "protocol-cartpole", "protocol-peg", "mpq-cartpole", "ppo-cartpole")


@pytest.mark.slow
def test_dry_run_runs_every_step(tmp_path):
    out = tmp_path / "check"
    r = subprocess.run(["bash", SCRIPT, "--dry-run"], env=dict(env(), OUT=str(out)),
                       capture_output=True, text=True, timeout=1500)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    rows = (out / "summary.txt").read_text().splitlines()
    assert [row.split()[0] for row in rows] == list(STEPS)
    bad = [row for row in rows if " exit 0 " not in row]
    assert not bad, [(row, (out / (row.split()[0] + ".log")).read_text()[-2000:]) for row in bad]
    assert "cpu" in (out / "devices.log").read_text()
    for name in ("protocol-cartpole-mjx.json", "protocol-peg-c.json"):
        assert json.loads((out / name).read_text())["env"] in ("cartpole", "peg")
    mpq = json.loads((out / "cartpole" / "results.json").read_text())
    assert {"mpq", "mppi-true", "mppi-biased"} <= set(mpq["methods"])
    assert mpq["physics"] == "c"  # the dry run's choice; the GPU check runs MJX
    assert "ppo" in json.loads((out / "cartpole-ppo" / "results.json").read_text())["methods"]

    again = subprocess.run(["bash", SCRIPT, "--dry-run"], env=dict(env(), OUT=str(out)),
                           capture_output=True, text=True, timeout=60)
    assert again.returncode == 2 and "not empty" in again.stderr


def test_bad_argument_is_one_line_exit_2():
    r = subprocess.run(["bash", SCRIPT, "--fast"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and "--fast" in r.stderr
