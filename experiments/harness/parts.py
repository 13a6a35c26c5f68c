"""A figure in parts: some of a panel's curves per run (``--curves``), put together (``--merge``).

A panel's grid runs as one program, so its cost is the sum of its curves'; on a small machine
a whole panel can outlast a session. A part runs the curves it names with the panel's MPPI
baselines and writes a figure folder of its own; ``merge`` builds the whole panel's folder from
the parts' sealed files only (each program's results.json and curves.csv, no checkpoints), so
parts made on different days or machines combine, and a results/ copy that keeps its program
folders is enough.

Every MPQ(λ) curve comes unchanged from the one part that ran it. The baselines are the same
computation in every part (the same seeds and validation starts; one program over the baselines
and seeds, so the same batch where the parts have the same baselines), so the merged figure takes
them from the first part that has them and records every part's final baseline means beside
them: on another CPU, or beside other baselines, they can differ by float rounding.
"""

from __future__ import annotations

import dataclasses
import os
import shutil

from harness import figure_report, progress, report, store
from harness.cli import UsageError

# settings that must agree between the parts of one figure (devices change rounding only)
SAME = ("name", "scale", "seeds", "ppo", "set", "physics", "env")


def labels(programs) -> list[str]:
    """Every curve label of the programs, in panel order, each once."""
    return list(dict.fromkeys(p.label for pr in programs for p in pr.grid))


def parse_curves(text: str, programs) -> list[str]:
    """--curves' comma-separated labels -> those labels in panel order; raises UsageError.
    ``lambda`` may be written for ``λ`` and ``->`` for ``→`` (e.g. lambda=0.9, "λ 1->0.75")."""
    valid = labels(programs)
    asked = [t.strip().replace("lambda", "λ").replace("->", "→") for t in text.split(",")
             if t.strip()]
    unknown = [t for t in asked if t not in valid]
    if not asked or unknown:
        raise UsageError(f"--curves {text}: {'no curve named' if not unknown else 'unknown curve ' + repr(unknown[0])}; "
                         f"this panel's curves: {', '.join(valid)}")
    return [label for label in valid if label in asked]


def select(programs, chosen):
    """The programs with only the ``chosen`` curves of their grids (None: all); a program left
    with none is dropped, its baselines with it."""
    if chosen is None:
        return list(programs)
    out = []
    for pr in programs:
        grid = tuple(p for p in pr.grid if p.label in chosen)
        if grid:
            out.append(dataclasses.replace(pr, grid=grid))
    return out


def merged_spec(specs, folders, all_labels, ppo_drawn=False):
    """The settings of the figure the parts make together (raises UsageError if they are not
    parts of one figure): theirs, with the union of their curves (no ``curves`` key once it is
    the whole panel) and ``parts`` naming each part and its curves. ``ppo_drawn``: the panel
    draws PPO's asymptote (a part runs without it)."""
    first = specs[0]
    for spec, folder in zip(specs[1:], folders[1:]):
        for k in SAME:
            if spec.get(k) != first.get(k):
                raise UsageError(f"--merge: {folder} and {folders[0]} are not parts of one figure "
                                 f"({k}: {spec.get(k)!r} vs {first.get(k)!r})")
    if ppo_drawn and first.get("ppo"):  # a whole figure with PPO is no part
        raise UsageError(f"--merge: {folders[0]} runs PPO; parts run without it (--no-ppo)")
    owner = {}
    for spec, folder in zip(specs, folders):
        for label in spec.get("curves") or all_labels:
            if label in owner:
                raise UsageError(f"--merge: curve {label} is in both {owner[label]} and {folder}")
            owner[label] = folder
    union = [label for label in all_labels if label in owner]
    spec = {k: first.get(k) for k in SAME}
    spec["devices"] = first.get("devices")
    if union != all_labels:
        spec["curves"] = union
    spec["parts"] = [{"folder": os.path.normpath(f), "curves": s.get("curves") or all_labels,
                      "devices": s.get("devices"), "sha256": s.get("sha256")}
                     for s, f in zip(specs, folders)]
    return spec


def merge_program(program, loaded):
    """(results, rows) of one program of the merged figure.

    program: the panels.Program with the merged grid; loaded: [(part folder, (results, rows))]
    of the parts that ran this program, in --merge order. A part's biased-MPPI baseline is
    matched to the merged one by its planner bias: its key says the bias only where its own grid
    had several (``progress.baseline_specs``)."""
    merged_base = progress.baseline_specs(program.methods, program.grid)
    base_keys = [k for k, _ in merged_base]
    mpq_keys = [progress.mpq_key(p) for p in program.grid] if "mpq" in program.methods else []
    methods, rows, taken, baselines = {}, [], {}, []
    for folder, (res, rs) in loaded:
        rename = {k: next((mk for mk, b in merged_base if mk.split(":")[0] == k.split(":")[0]
                           and b == m.get("planner_bias")), k) for k, m in res["methods"].items()}
        ms = {rename[k]: m for k, m in res["methods"].items()}
        baselines.append({"folder": folder, "final_mean": {k: ms[k]["final_mean"]
                                                            for k in base_keys if k in ms},
                          "machine": res.get("machine"), "versions": res.get("versions"),
                          "timing": res.get("timing")})
        for k in base_keys + mpq_keys:
            if k in ms and k not in taken:
                taken[k] = folder
                methods[k] = ms[k]
                if k in base_keys:  # the label names b only where the merged figure has several
                    methods[k] = dict(ms[k], label=progress.baseline_label(k, ms[k]["planner_bias"]))
        rows += [dict(r, method=rename.get(r["method"], r["method"])) for r in rs
                 if taken.get(rename.get(r["method"], r["method"])) == folder]
    missing = [k for k in base_keys + mpq_keys if k not in methods]
    if missing:
        raise UsageError(f"--merge: program {program.name}: no part has {', '.join(missing)}")
    first = loaded[0][1][0]
    timing = {}
    for _, (res, _) in loaded:
        for k, v in res.get("timing", {}).items():
            if isinstance(v, (int, float)):
                timing[k] = timing.get(k, 0.0) + v
    config = dict(first.get("config", {}), grid=[p.as_dict() for p in program.grid])
    res = dict(first, config=config, timing=timing,
               methods={k: methods[k] for k in base_keys + mpq_keys}, parts=baselines,
               baselines_from=[taken[k] for k in base_keys])
    if mpq_keys:
        res["mpq_from"] = sorted({taken[k] for k in mpq_keys})
    if "mppi-true" in res["methods"]:
        res["sample_efficiency"] = report.sample_efficiency(res["methods"])
    res, _ = report.finite_only(res)
    order = {k: i for i, k in enumerate(base_keys + mpq_keys)}
    rows.sort(key=lambda r: order.get(r["method"], len(order)))  # stable: seeds, steps kept
    return res, rows


def load_part_program(folder, program_name):
    """(results, rows) of a part's program folder, or None if the part did not run it; raises
    UsageError if that folder is there but not sealed."""
    sub = os.path.join(folder, program_name)
    if not os.path.isdir(sub):
        return None
    ok, why = store.sealed(sub)
    if not ok:
        raise UsageError(f"--merge {folder}: program {program_name}: {why}")
    return figure_report.load_run(sub)


def write_program(sub, results, rows):
    """A merged program's folder: results.json and curves.csv, sealed (what --redraw, --table
    and a later --merge read), and the learned Q of the one part its MPQ(λ) curves come from,
    where that part kept it."""
    os.makedirs(sub, exist_ok=True)
    parts = results.get("mpq_from", [])
    if len(parts) == 1 and os.path.exists(q := os.path.join(parts[0], os.path.basename(sub),
                                                            report.Q_FILE)):
        shutil.copyfile(q, os.path.join(sub, report.Q_FILE))
    report.write_results(sub, results, rows)
