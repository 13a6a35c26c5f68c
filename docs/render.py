#!/usr/bin/env python
"""Renders the measured tables of the README, REPRODUCTION.md and docs/ from the committed
results files, so that a number in the docs cannot drift from the run that made it.

A rendered table sits between two markers that name its source:

    <!-- render: table results/decay-h32-s1.0 -->            figures.py --table DIR
    <!-- render: table results/decay-h32-s1.0 --every 8000 -->  ... its curves every 8k steps
    <!-- render: hk results/horizon-particles-s0.04 -->       Fig. 2g's grid
    <!-- render: suite results/dmc/suite -->                 a suite's tasks beside published ones
    <!-- render: run results/pen-k32-h16-24k -->              a run.py folder's methods
    <!-- render: weights results/peg-screen-s0.16-weights -->   experiments/weights.py's files
    <!-- render: ranking results/peg-screen-s0.16-weights -->   ... judged in the true world
    <!-- render: bench planner-step -->                      a benchmark JSON (``BENCH``)
    ...the table...
    <!-- /render -->

    python docs/render.py            # rewrites every marked table from its results
    python docs/render.py --check    # exit 1 and name each table that differs (the suite runs it)

Each source is read through ``figure_report.load_run``, which checks its SHA256SUMS first.
"""

from __future__ import annotations

import argparse
import glob
import os
import re
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "experiments"))

from harness import figure_report, report  # noqa: E402  (light: no JAX)

BLOCK = re.compile(r"(<!-- render: (\w+) (\S+)((?: --\w+ \S+)*) -->\n)(.*?)(<!-- /render -->)",
                   re.S)


def pages() -> list[str]:
    """The Markdown files that may hold rendered tables (docs/ symlinks are their targets')."""
    found = [os.path.join(ROOT, "README.md"), os.path.join(ROOT, "REPRODUCTION.md")]
    found += [p for p in sorted(glob.glob(os.path.join(ROOT, "docs", "*.md")))
              if not os.path.islink(p)]
    return found


# Benchmark tables: the JSON files a benchmark script wrote (results/benchmarks/; their rows in
# order) and each column's header and cell, ``{expression:format}`` over one of its rows (the
# row's fields as names)
BENCH = {
    "small-linalg": (("results/benchmarks/task_step-small-linalg-shared.json",
                      "results/benchmarks/task_step-pen-small-linalg-shared.json"), [
        ("planning batch", "{env}, K = {particles}, H = {horizon}, {substeps} substep{'s' if substeps > 1 else ''}"),
        ("rewritten", "{mjx_ms:.1f} ms"),
        ("MJX's own", "{mjx_stock_ms:.1f} ms"),
        ("ratio", "{mjx_over_mjx_stock:.2f}x"),
        ("compile (rewritten / own)", "{mjx_compile_s:.1f} / {mjx_stock_compile_s:.1f} s"),
    ]),
    "planner-step": (("results/benchmarks/planner_step-small-linalg.json",), [
        ("seeds", "{seeds}"),
        ("bare MJX rollout (one / split)", "{mjx_rollout_ms:.2f} / {mjx_rollout_split_ms:.2f} ms"),
        ("MPPI step, no Q (one)", "{mppi_ms:.2f} ms"),
        ("MPQ(λ) step (one / split)", "{mpq_ms:.2f} / {mpq_split_ms:.2f} ms"),
        ("MPQ / rollout (one / split)", "{mpq_over_rollout:.2f}x / {mpq_split_over_rollout_split:.2f}x"),
        ("MJX's own: rollout / MPQ step", "{mjx_rollout_stock_ms:.2f} / {mpq_stock_ms:.2f} ms"),
        ("C `mujoco.rollout` 1 thread / 2 threads", "{c_rollout_1t_ms:.2f} / {c_rollout_2t_ms:.2f} ms"),
    ]),
}

BENCH["protocol-seeds"] = (("results/benchmarks/protocol-cartpole-seeds.json",), [
    ("seeds", "{seeds}"),
    ("per real step (one / split / C)",
     "{one_step_ms:.2f} / {split_step_ms:.2f} / {c_step_ms:.2f} ms"),
    ("vs C floor (one / split / C)",
     "{one_step_over_floor:.2f}x / {split_step_over_floor:.2f}x / {c_step_over_floor:.2f}x"),
    ("compile (one / split / C)", "{one_compile_s:.1f} / {split_compile_s:.1f} / {c_compile_s:.1f} s"),
    ("one validation (one / split / C)",
     "{one_validation_s:.1f} / {split_validation_s:.1f} / {c_validation_s:.1f} s"),
    ("default protocol, predicted (one / split / C)",
     "{one_protocol_predicted_s / 60:.1f} / {split_protocol_predicted_s / 60:.1f} / "
     "{c_protocol_predicted_s / 60:.1f} min ({one_protocol_over_floor:.2f}x / "
     "{split_protocol_over_floor:.2f}x / {c_protocol_over_floor:.2f}x floor)"),
])
BENCH["protocol-scaling"] = (("results/benchmarks/protocol-cartpole-particles.json",
                              "results/benchmarks/protocol-cartpole-horizon.json"), [
    ("K x H", "{particles} x {horizon}"),
    ("per real step of 3 seeds", "{one_step_ms:.2f} ms"),
    ("model steps / s", "{one_model_steps_per_s / 1e6:.2f} M"),
    ("vs C floor (2 threads)", "{one_step_over_floor:.2f}x"),
    ("compile", "{one_compile_s:.1f} s"),
])
BENCH["task-step"] = (("results/benchmarks/task_step-tasks.json",), [
    ("task", "{env}"),
    ("K x H x substeps", "{particles} x {horizon} x {substeps}"),
    ("MJX (rewritten / MJX's own)", "{mjx_ms:.1f} / {mjx_stock_ms:.1f} ms"),
    ("C backend, per horizon / per step", "{c_ms:.1f} / {c_per_step_ms:.1f} ms"),
    ("replayed physics", "{c_replay_ms:.1f} ms"),
    ("C 1 thread / 2 threads", "{c_1t_ms:.1f} / {c_2t_ms:.1f} ms"),
    ("MJX / C backend", "{mjx_over_c:.2f}x"),
    ("C backend / replayed", "{c_over_c_replay:.2f}x"),
    ("per physics step, MJX / C 2 threads",
     "{mjx_us_per_physics_step:.1f} / {c_2t_us_per_physics_step:.1f} us"),
    ("compile MJX / C", "{mjx_compile_s:.1f} / {c_compile_s:.1f} s"),
])

BENCH["playground-task-step"] = (("results/benchmarks/task_step-playground.json",), [
    ("task", "{env}"),
    ("K x H x substeps", "{particles} x {horizon} x {substeps}"),
    ("MJX", "{mjx_ms:.1f} ms"),
    ("C backend", "{c_ms:.1f} ms"),
    ("replayed physics", "{c_replay_ms:.1f} ms"),
    ("MJX / C backend", "{mjx_over_c:.2f}x"),
    ("C backend / replayed", "{c_over_c_replay:.2f}x"),
    ("compile MJX / C", "{mjx_compile_s:.1f} / {c_compile_s:.1f} s"),
])

BENCH["playground-small-linalg-step"] = (
    ("results/benchmarks/task_step-playground-small-linalg.json",), [
        ("planning batch (MJX)", "{env}, K = {particles}, H = {horizon}, {substeps} substep{'s' if substeps > 1 else ''}"),
        ("small_linalg / MJX's own", "{mjx_ms:.2f} / {mjx_stock_ms:.2f} ms"),
        ("ratio", "{mjx_over_mjx_stock:.2f}x"),
        ("compile (small_linalg / own)", "{mjx_compile_s:.1f} / {mjx_stock_compile_s:.1f} s"),
    ])

BENCH["playground-protocol"] = (("results/benchmarks/protocol-playground-cheetah.json",), [
    ("training program", "CheetahRun, {seeds} seeds, K = {particles}, H = {horizon}"),
    ("per real step, MJX / C", "{one_step_ms:.1f} / {c_step_ms:.1f} ms"),
    ("MJX / C", "{one_step_ms / c_step_ms:.2f}x"),
    ("C / replayed physics (target 1.3x)", "{c_step_over_replay_floor:.2f}x"),
    ("compile MJX / C (target 150 s)", "{one_compile_s:.1f} / {c_compile_s:.1f} s"),
    ("100k steps and 21 validations of 2 episodes, predicted, MJX / C",
     "{one_protocol_predicted_s / 60:.0f} / {c_protocol_predicted_s / 60:.0f} min"),
])


def _adaptive_cost(variant: str, replay: bool = False) -> list:
    """benchmarks/protocol.py --lambda-rules schedule adaptive: the two λ rules' training step
    (replay: also each program's step over its own replayed C physics)."""
    v = variant
    over_replay = [("step / its replayed physics (schedule / adaptive)",
                    "{%s_step_over_replay_floor:.2f}x / {%s_adaptive_step_over_replay_floor:.2f}x"
                    % (v, v))] if replay else []
    return [("seeds", "{seeds}"), ("K x H", "{particles} x {horizon}"),
            ("step, schedule (E = 1)", "{%s_step_ms:.2f} ms" % v),
            ("step, adaptive (E = 5)", "{%s_adaptive_step_ms:.2f} ms" % v),
            ("ratio", "{%s_adaptive_over_schedule:.2f}x" % v), *over_replay,
            ("validation (schedule / adaptive)",
             "{%s_validation_s:.1f} / {%s_adaptive_validation_s:.1f} s" % (v, v)),
            ("compile (schedule / adaptive)",
             "{%s_compile_s:.1f} / {%s_adaptive_compile_s:.1f} s" % (v, v))]


BENCH["adaptive-cartpole"] = (("results/benchmarks/protocol-cartpole-adaptive.json",),
                              _adaptive_cost("one"))
BENCH["adaptive-peg"] = (("results/benchmarks/protocol-peg-adaptive.json",),
                         _adaptive_cost("c", replay=True))
def _floors(files: tuple, extra_header: str, extra_cell: str) -> tuple:
    """benchmarks/protocol.py's floors of the cheetah on C MuJoCo and the three MJX tasks, a
    row each: files (the cheetah's file tag, the MJX tasks' with {} for the task), and one
    column besides the step, the four floors and the step over physics and over all four
    (``extra_cell``: an expression of {v}, the variant, and {phys}, its physics floor)."""
    header = ["task (3 seeds, K = 60, H = 8)", "per real step", "its physics alone",
              "its Q alone", "its learning alone", "its true-world step alone",
              "step over physics (target 1.3x)", extra_header, "step over all four"]
    rows = [(files[0], "C MuJoCo", "c", "c_replay_floor_step_ms")] + [
        (files[1].format(n), "MJX", "one", "mjx_floor_step_ms")
        for n in ("CartpoleSwingup", "PendulumSwingup", "AcrobotSwingup")]
    return header, [(f"results/benchmarks/protocol-playground-{t}.json", 0, [
        "{env} (" + tag + ")", "{%s_step_ms:.2f} ms" % v, "{%s:.2f} ms" % phys,
        "{%s_q_floor_step_ms:.2f} ms" % v, "{%s_learn_floor_step_ms:.2f} ms" % v,
        "{%s_world_floor_step_ms:.2f} ms" % v, "{%s_step_ms / %s:.2f}x" % (v, phys),
        "{%s:.2f}x" % extra_cell.format(v=v, phys=phys), "{%s_step_over_floors:.2f}x" % v])
        for t, tag, v, phys in rows]


# Benchmark tables whose rows come from different files (a row each): the header, then per row
# (JSON file, index into its "rows" or None for the file's own fields, the row's cells); a
# row's names are the file's top-level fields and then the row's
_C_CMD = "`python benchmarks/task_step.py --envs peg --variants c --repeats {repeats}`"
_PROTOCOL = "results/benchmarks/protocol-peg-c-replay.json"
BENCH_ROWS = {
    "playground-c-protocol": (
        ["task (C MuJoCo, 3 seeds, K = 60, H = 8)", "per real step", "replayed physics",
         "ratio (target 1.3x)", "compile"],
        [(f"results/benchmarks/protocol-playground-{t}.json", 0, [
            "{env}", "{c_step_ms:.1f} ms", "{c_replay_floor_step_ms:.1f} ms",
            "{c_step_over_replay_floor:.2f}x", "{c_compile_s:.1f} s"])
         for t in ("cheetah", "c-HopperStand", "c-FingerSpin", "c-BallInCup", "c-WalkerWalk")]),
    "playground-mjx-protocol": (
        ["task (MJX, 3 seeds, K = 60, H = 8)", "per real step", "its planning rollouts alone",
         "ratio (target 1.3x)", "vs C floor of the same model steps", "compile"],
        [(f"results/benchmarks/protocol-playground-mjx-{t}.json", 0, [
            "{env}", "{one_step_ms:.2f} ms", "{mjx_floor_step_ms:.2f} ms",
            "{one_step_over_mjx_floor:.2f}x", "{one_step_over_floor:.2f}x",
            "{one_compile_s:.1f} s"])
         for t in ("CartpoleSwingup", "PendulumSwingup", "AcrobotSwingup")]),
    "playground-floors": _floors(("c-CheetahRun", "mjx-{}"), "step over physics + Q",
                                 "{v}_step_over_physics_plus_q"),
    "playground-floors-f26": _floors(("c-CheetahRun-f26-packed", "mjx-{}-f26"),
                                     "the four floors over physics",
                                     "{v}_step_ms / {v}_step_over_floors / {phys}"),
    "playground-small-linalg": (
        ["task (MJX, 3 seeds, K = 60, H = 8)", "training step, small_linalg / MJX's own",
         "ratio", "its planning rollouts alone, small_linalg / MJX's own", "ratio",
         "step over its rollouts, small_linalg / MJX's own",
         "compile, small_linalg / MJX's own"],
        [(f"results/benchmarks/protocol-playground-mjx-{t}-f26-linalg.json", 0, [
            "{env}", "{one_step_ms:.2f} / {one_stock_step_ms:.2f} ms", "{one_over_one_stock:.2f}x",
            "{mjx_floor_step_ms:.2f} / {mjx_stock_floor_step_ms:.2f} ms",
            "{mjx_floor_step_ms / mjx_stock_floor_step_ms:.2f}x",
            "{one_step_over_mjx_floor:.2f}x / {one_stock_step_over_mjx_stock_floor:.2f}x",
            "{one_compile_s:.1f} / {one_stock_compile_s:.1f} s"])
         for t in ("CartpoleSwingup", "PendulumSwingup", "AcrobotSwingup")]),
    "c-physics-ab": (
        ["task (C MuJoCo, 3 seeds, K = 60, H = 8)", "training step, packed / six arrays",
         "ratio", "true-world step, packed / six arrays", "ratio",
         "step over its replayed physics, packed / six arrays", "the same states to the bit"],
        [(f"results/benchmarks/c_physics_ab-playground-{t}.json", 0, [
            "{env}", "{ms_per_real_step['this_step']:.2f} / {ms_per_real_step['ref_step']:.2f} ms",
            "{step_this_over_ref:.2f}x",
            "{ms_per_real_step['this_world']:.2f} / {ms_per_real_step['ref_world']:.2f} ms",
            "{world_this_over_ref:.2f}x",
            "{step_over_replay['this']:.2f}x / {step_over_replay['ref']:.2f}x",
            "{'yes' if same_to_the_bit else 'no'}"])
         for t in ("CheetahRun", "HopperStand")]),
    "physics-on-cpu": (
        ["what is timed", "ours", "replayed physics", "ratio (target)", "over the generic floor",
         "command"],
        [("results/benchmarks/task_step-peg-c-replay.json", 0, [
            "{env} planning batch, K = {particles}, H = {horizon}", "{c_ms:.1f} ms",
            "{c_replay_ms:.1f} ms", "{c_over_c_replay:.2f}x (1.3x)", "{c_over_c_2t:.2f}x",
            _C_CMD]),
         ("results/benchmarks/task_step-peg-c-replay2.json", 0, [
             "the same, again later", "{c_ms:.1f} ms", "{c_replay_ms:.1f} ms",
             "{c_over_c_replay:.2f}x (1.3x)", "{c_over_c_2t:.2f}x", "`... --repeats {repeats}`"]),
         ("results/benchmarks/task_step-peg-pen-replay.json", 0, [
             "the same, round-robin with MJX", "{c_ms:.1f} ms", "{c_replay_ms:.1f} ms",
             "{c_over_c_replay:.2f}x (1.3x)", "{c_over_c_2t:.2f}x",
             "`python benchmarks/task_step.py --envs peg pen --variants c mjx --repeats {repeats}`"]),
         ("results/benchmarks/task_step-peg-pen-replay.json", 1, [
             "{env} planning batch, K = {particles}, H = {horizon}", "{c_ms:.1f} ms",
             "{c_replay_ms:.1f} ms", "{c_over_c_replay:.2f}x (1.3x)", "{c_over_c_2t:.2f}x",
             "(same run)"]),
         ("results/benchmarks/c_backend_parts-peg-replay.json", None, [
             "{env} planning batch as the training program calls it (10 batches in one compiled "
             "`lax.scan`, the model an argument), per batch", "{ms['rollout_in_scan']:.1f} ms",
             "{ms['pool']:.1f} ms", "{over_pool['rollout_in_scan']:.2f}x (1.3x)",
             "{over_floor_2t['rollout_in_scan']:.2f}x",
             "`python benchmarks/c_backend_parts.py --env {env} --repeats {repeats}`"]),
         (_PROTOCOL, 0, [
             "{env} training program, one real step of {seeds} seeds (plan, act, store, update)",
             "{c_step_ms:.1f} ms", "{c_replay_floor_step_ms:.1f} ms",
             "{c_step_over_replay_floor:.2f}x (1.5x)", "{c_step_over_floor:.2f}x",
             "`python benchmarks/protocol.py --env peg --seeds 3 --physics c --scan-steps 50 "
             "--repeats 3 --eval-episodes 10`"]),
         (_PROTOCOL, 0, [
             "one 10-episode validation of the {seeds} seeds", "{c_validation_s:.1f} s",
             "{c_replay_floor_validation_s:.1f} s", "{c_validation_over_replay_floor:.2f}x", "",
             "(same run)"]),
         (_PROTOCOL, 0, [
             "the paper's {env} protocol (75k steps, 26 validations), predicted",
             "{c_protocol_predicted_s / 60:.1f} min",
             "{c_protocol_predicted_s / c_protocol_over_replay_floor / 60:.1f} min",
             "{c_protocol_over_replay_floor:.2f}x (1.5x)", "{c_protocol_over_floor:.2f}x",
             "(same run)"])]),
}
CELL = re.compile(r"\{([^{}:]+)(?::([^{}]*))?\}")


def bench_markdown(name: str) -> str:
    """The benchmark table ``BENCH[name]`` (or ``BENCH_ROWS[name]``) from its JSON files."""
    import json
    cell = lambda template, row: CELL.sub(  # noqa: E731
        lambda m: format(eval(m.group(1), {}, dict(row)), m.group(2) or ""), template)
    if name in BENCH_ROWS:
        header, specs = BENCH_ROWS[name]
        lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
        for path, index, cells in specs:
            data = json.load(open(os.path.join(ROOT, path)))
            names = {k: v for k, v in data.items() if k != "rows"}
            if index is not None:
                names.update(data["rows"][index])
            lines.append("| " + " | ".join(cell(t, names) for t in cells) + " |")
        return "\n".join(lines) + "\n"
    paths, columns = BENCH[name]
    rows = [r for path in paths for r in json.load(open(os.path.join(ROOT, path)))["rows"]]
    lines = ["| " + " | ".join(h for h, _ in columns) + " |",
             "|" + " --- |" * len(columns)]
    lines += ["| " + " | ".join(cell(t, row) for _, t in columns) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def render(kind: str, source: str, options: str) -> str:
    """The Markdown of one marked table."""
    if kind == "weights":
        return weights_markdown(os.path.join(ROOT, source))
    if kind == "ranking":
        return ranking_markdown(os.path.join(ROOT, source))
    if kind == "diagnosis":
        return diagnosis_markdown(os.path.join(ROOT, source))
    if kind == "bench":
        return bench_markdown(source)
    results, rows = figure_report.load_run(os.path.join(ROOT, source))
    opts = dict(re.findall(r"--(\w+) (\S+)", options))
    if kind == "table":
        text = figure_report.markdown(results)
        if "every" in opts:
            text = figure_report.validation_markdown(results, rows, int(opts["every"]))
        return text
    if kind == "hk":
        return figure_report.hk_markdown(results)
    if kind == "suite":
        return figure_report.suite_markdown(results)
    if kind == "run":
        return run_markdown(results)
    raise ValueError(f"unknown render kind {kind!r} (table, hk, suite, run, weights, ranking, "
                     "bench, diagnosis)")


def weights_markdown(folder: str) -> str:
    """experiments/weights.py's JSON files in ``folder`` (one per run) as one table."""
    import json
    lines = ["| run | β | model part: spread over particles | Q part: spread | ESS of the "
             "score | ESS, model part alone | ESS, Q part alone |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for path in sorted(glob.glob(os.path.join(folder, "*.json"))):
        w = json.load(open(path))
        lines.append(f"| {os.path.splitext(os.path.basename(path))[0]} | {w['temperature']:g} | "
                     f"{w['model_std']:.2f} | {w['q_std']:.2f} | {w['ess']:.2f} | "
                     f"{w['ess_model']:.2f} | {w['ess_q']:.2f} |")
    return "\n".join(lines) + "\n"


def diagnosis_markdown(folder: str) -> str:
    """A folder of short run.py runs, one per line of its ``run.sh`` list (``NAME FLAGS``): per
    run, its validation reward and, per training block, the planner's mean value and the largest
    |Q target| (curves.csv's ``train_value``, ``target_abs_max``), beside the lowest discounted
    return of rewards in [0, 1] (costs in [-1, 0]); a run stopped by the divergence check has
    ``NAME.md`` instead of a folder."""
    import csv
    import json
    script = open(os.path.join(folder, "run.sh")).read()
    listed = script.split("<<'LIST'\n", 1)[1].split("\nLIST", 1)[0].splitlines()
    runs = [(line.split(" ", 1) + [""])[:2] for line in listed if line.strip()]
    tables, discount = {}, {}
    for name, _ in runs:
        path = os.path.join(folder, name, "curves.csv")
        if os.path.exists(path):
            tables[name] = [r for r in csv.DictReader(open(path)) if r["method"] == "mpq"]
            config = json.load(open(os.path.join(folder, name, "results.json")))["config"]
            discount[name] = config["discount"]
    steps = sorted({int(float(r["env_step"])) for t in tables.values() for r in t} - {0})
    k = lambda n: f"{n / 1000:g}k"
    lines = ["| run | flags beyond the suite's | reward at 0 | reward at " + k(steps[-1]) + " | "
             + " | ".join(f"V at {k(n)}" for n in steps) + " | largest \\|Q target\\| | "
             "lowest possible return, -1 / (1 - γ) |", "|" + " --- |" * (6 + len(steps))]
    for name, flags in runs:
        flags = f"`{flags.strip()}`" if flags.strip() else "(none)"
        if name not in tables:
            stopped = open(os.path.join(folder, name + ".md")).read()
            step = re.search(r"stopped at env step (\d+)", stopped).group(1)
            lines.append(f"| {name} | {flags} | stopped by the divergence check at {step} steps"
                         + " |" * (4 + len(steps)))
            continue
        at = {int(float(r["env_step"])): r for r in tables[name]}
        lines.append(f"| {name} | {flags} | {float(at[0]['reward']):.1f} | "
                     f"{float(at[steps[-1]]['reward']):.1f} | "
                     + " | ".join(f"{float(at[n]['train_value']):.1f}" for n in steps)
                     + f" | {max(float(r['target_abs_max']) for r in tables[name]):.1f} | "
                     f"{-1.0 / (1.0 - discount[name]):.0f} |")
    return "\n".join(lines) + "\n"


def ranking_markdown(folder: str) -> str:
    """experiments/weights.py's files in ``folder``: how each part of the score ranks the
    particles against their true-world cost, and the true cost each set of weights picks."""
    import json
    lines = ["| run | states | ρ(model part, true cost) | ρ(Q part, true cost) | ρ(score, true "
             "cost) | true cost picked by the score | by the model part | by the Q part | "
             "uniform | best particle |", "|" + " --- |" * 10]
    for path in sorted(glob.glob(os.path.join(folder, "*.json"))):
        w = json.load(open(path))
        at = w.get("at_step", 0)
        states = "the starts" if not at else f"step {at} ({w['driver']})"
        lines.append(
            f"| {os.path.splitext(os.path.basename(path))[0]} | {states} | "
            f"{w['rank_model_true']:.2f} | {w['rank_q_true']:.2f} | {w['rank_score_true']:.2f} | "
            f"{w['true_cost_score_weights']:.2f} | {w['true_cost_model_weights']:.2f} | "
            f"{w['true_cost_q_weights']:.2f} | {w['true_cost_mean']:.2f} | "
            f"{w['true_cost_best']:.2f} |")
    return "\n".join(lines) + "\n"


def run_markdown(results) -> str:
    """run.py's summary (the table it prints at the end) as Markdown: mean ± s.e. over seeds."""
    methods = results["methods"].values()
    cols = [("final reward", "final"), ("best reward", "best")]
    if any("asymptotic_mean" in r for r in methods):
        cols.append(("asymptotic reward", "asymptotic"))
    if any("success_final_mean" in r for r in methods):
        cols.append(("final success", "success_final"))
    reached = results.get("sample_efficiency", {})
    if reached:
        cols.append(("env steps to within 10% of MPPI-true", "reached"))
    lines = ["| method | " + " | ".join(c for c, _ in cols) + " |",
             "| --- |" + " --- |" * len(cols)]
    for method, r in results["methods"].items():
        cells = []
        for _, key in cols:
            if key == "reached":
                cells.append(str(reached.get(method, "")))
                continue
            learned = key != "best" or r.get("label", "").startswith(("MPQ", "PPO"))
            cells.append(" ".join(report.fmt(r[key + "_mean"], r[key + "_se"]).split())
                         if learned and key + "_mean" in r else "")
        lines.append(f"| {r['label']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def rendered(text: str) -> str:
    def one(m):
        body = render(m.group(2), m.group(3), m.group(4))
        return m.group(1) + body.rstrip("\n") + "\n" + m.group(6)
    return BLOCK.sub(one, text)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="render.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--check", action="store_true",
                   help="change nothing; exit 1 naming every page whose tables differ")
    args = p.parse_args(argv)
    stale = []
    for page in pages():
        text = open(page, encoding="utf-8").read()
        new = rendered(text)
        if new != text:
            stale.append(os.path.relpath(page, ROOT))
            if not args.check:
                with open(page, "w", encoding="utf-8") as f:
                    f.write(new)
    if stale:
        print(("differ from their results: " if args.check else "rewrote: ") + ", ".join(stale))
    return 1 if (stale and args.check) else 0


if __name__ == "__main__":
    sys.exit(main())
