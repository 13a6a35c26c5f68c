#!/usr/bin/env python
"""One run as 1 process and as N cooperating local processes (experiments/harness/cluster.py):
wall time, compile and run time per training block, from each run's results.json; and whether
the curves agree.

    python benchmarks/processes.py                       # 1 vs 2 processes, a small cartpole run
    python benchmarks/processes.py --processes 2 4 --physics mjx --seeds 8

On one machine the N processes share its cores, so this measures the overhead of the split
(the all-gather per block, a checkpoint written in shards, padding), not a speed-up; on N hosts
the same command spreads the trajectories over all of them.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import socket
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RUN = os.path.join(ROOT, "experiments", "run.py")


def run(flags, out, n):
    with socket.socket() as s:
        s.bind(("localhost", 0))
        port = s.getsockname()[1]
    extra = [[]] if n == 1 else [["--coordinator", f"localhost:{port}", "--num-processes",
                                  str(n), "--process-id", str(i)] for i in range(n)]
    t0 = time.perf_counter()
    procs = [subprocess.Popen([sys.executable, RUN, *flags, "--out", out, *e],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
             for e in extra]
    errs = [p.communicate()[1] for p in procs]
    wall = time.perf_counter() - t0
    if any(p.returncode for p in procs):
        sys.exit(f"processes.py: {n} process(es) failed: {errs[0][-500:]}")
    res = json.load(open(os.path.join(out, "results.json")))
    rows = list(csv.DictReader(open(os.path.join(out, "curves.csv"))))
    return wall, res, rows


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--processes", type=int, nargs="+", default=[2],
                   help="process counts to time against one process")
    p.add_argument("--physics", choices=("mjx", "c"), default="c")
    p.add_argument("--seeds", type=int, default=4)
    p.add_argument("--steps", type=int, default=400)
    p.add_argument("--eval-every", type=int, default=100)
    p.add_argument("--out", default=os.path.join(ROOT, "results", "benchmarks", "processes.json"))
    args = p.parse_args()
    flags = ["--env", "cartpole", "--methods", "mpq", "--physics", args.physics,
             "--seeds", str(args.seeds), "--steps", str(args.steps),
             "--eval-every", str(args.eval_every), "--eval-episodes", "10", "--no-progress"]
    blocks = args.steps // args.eval_every
    rows, ref = [], None
    with tempfile.TemporaryDirectory() as tmp:
        for n in [1, *args.processes]:
            wall, res, curve = run(flags, os.path.join(tmp, f"p{n}"), n)
            t = res["timing"]
            row = {"processes": n, "wall_s": wall, "mpq_compile_s": t.get("mpq_compile_s"),
                   "mpq_run_s": t.get("mpq_run_s"),
                   "run_s_per_block": t.get("mpq_run_s", 0.0) / (blocks + 1)}
            if ref is None:
                ref = curve
            else:
                row["max_abs_reward_diff_vs_1"] = max(
                    abs(float(a["reward"]) - float(b["reward"])) for a, b in zip(ref, curve))
                row["run_over_1"] = row["mpq_run_s"] / rows[0]["mpq_run_s"]
            rows.append(row)
            print(json.dumps(row), flush=True)
    from mpqjax import sharding
    out = {"rows": rows, "flags": flags, "cpu_count": os.cpu_count(),
           "machine": {"cpu": sharding.cpu_model(), "cpu_count": os.cpu_count()},
           "note": "all processes on this one machine's cores: overhead, not speed-up"}
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(out, f, indent=2)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
