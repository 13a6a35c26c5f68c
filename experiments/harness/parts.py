"""A figure in parts: some of a panel's curves per run (``--curves``) or some of its seeds
(``--seed``, ``--seeds``), put together (``--merge``).

A panel's grid runs as one program, so its cost is the sum of its curves' and its seeds'; on a
small machine a whole panel can outlast a session. A part runs the curves it names with the
panel's MPPI baselines, or every curve and baseline for the seeds it names, and writes a figure
folder of its own; ``merge`` builds the whole panel's folder from the parts' sealed files only
(each program's results.json and curves.csv, no checkpoints), so parts made on different days
or machines combine, and a results/ copy that keeps its program folders is enough.

Parts by seeds: a seed's PRNG keys depend on its number only (``PRNGKey(seed)``) and every seed
sees the same validation starts, so seed s run alone is the computation it is inside a batch of
seeds (a smaller batch may round differently on some CPUs). Their merge concatenates the
per-seed rows and recomputes every method's summary (mean ± s.e. over all the seeds) from them.

Every MPQ(λ) curve comes unchanged from the one part that ran it. The baselines are the same
computation in every part (the same seeds and validation starts; each baseline one call over
the seeds, so the same batch in parts by curves, whichever other baselines they have), so the
merged figure takes them from the first part that has them and records every part's final
baseline means beside them: on another CPU they can differ by float rounding.
"""

from __future__ import annotations

import dataclasses
import os
import shutil

from harness import figure_report, progress, report, store
from harness.cli import UsageError

# settings that must agree between the parts of one figure (devices change rounding only);
# parts by seeds differ in their seeds only
SAME = ("name", "scale", "seeds", "ppo", "set", "physics", "env")
SAME_SEED_PARTS = ("name", "scale", "ppo", "set", "physics", "env", "curves")


def seed_range(spec) -> range:
    """The training seeds a figure's settings run (``seed`` absent in figures from before it)."""
    return range(spec.get("seed", 0), spec.get("seed", 0) + spec["seeds"])


def by_seeds(specs) -> bool:
    """Whether the parts split the figure by seeds (not all the same seeds) rather than by
    curves."""
    return len({(s.get("seed", 0), s["seeds"]) for s in specs}) > 1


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


def narrow(specs, folders, chosen, all_labels):
    """The parts' settings as if each had run only the ``chosen`` curves it did run (merge
    --curves); raises UsageError where a part ran none of them, or where parts by seeds do not
    each have all of them (every seed of a merged curve must come from somewhere)."""
    out, seeds = [], by_seeds(specs)
    for spec, folder in zip(specs, folders):
        have = spec.get("curves") or all_labels
        keep = [label for label in have if label in chosen]
        lacking = [label for label in chosen if label not in have]
        if not keep:
            raise UsageError(f"--merge --curves: {folder} ran none of {', '.join(chosen)} "
                             f"(it ran {', '.join(have)})")
        if seeds and lacking:
            raise UsageError(f"--merge --curves: {folder} did not run {lacking[0]} (parts "
                             "by seeds must each have every merged curve)")
        out.append(dict(spec, curves=None if keep == all_labels else keep))
    return out


def merged_spec(specs, folders, all_labels, ppo_drawn=False):
    """The settings of the figure the parts make together (raises UsageError if they are not
    parts of one figure): theirs, with the union of their curves (no ``curves`` key once it is
    the whole panel) and ``parts`` naming each part and its curves. ``ppo_drawn``: the panel
    draws PPO's asymptote (a part runs without it)."""
    first = specs[0]
    if by_seeds(specs):
        return _seed_parts_spec(specs, folders, all_labels, ppo_drawn)
    for spec, folder in zip(specs[1:], folders[1:]):
        for k in SAME:  # (their seeds agree: by_seeds said so)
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
    spec["seed"] = first.get("seed", 0)
    spec["devices"] = first.get("devices")
    if union != all_labels:
        spec["curves"] = union
    spec["parts"] = [{"folder": os.path.normpath(f), "curves": s.get("curves") or all_labels,
                      "devices": s.get("devices"), "sha256": s.get("sha256")}
                     for s, f in zip(specs, folders)]
    return spec


def _seed_parts_spec(specs, folders, all_labels, ppo_drawn):
    """merged_spec of parts by seeds: the same curves and settings, disjoint seeds that together
    are one run of consecutive seeds."""
    first = specs[0]
    for spec, folder in zip(specs[1:], folders[1:]):
        for k in SAME_SEED_PARTS:
            if spec.get(k) != first.get(k):
                raise UsageError(f"--merge: {folder} and {folders[0]} are not parts of one figure "
                                 f"({k}: {spec.get(k)!r} vs {first.get(k)!r})")
    if ppo_drawn and first.get("ppo"):
        raise UsageError(f"--merge: {folders[0]} runs PPO; parts by seeds run without it "
                         "(--no-ppo)")
    owner = {}
    for spec, folder in zip(specs, folders):
        for seed in seed_range(spec):
            if seed in owner:
                raise UsageError(f"--merge: seed {seed} is in both {owner[seed]} and {folder}")
            owner[seed] = folder
    seeds = sorted(owner)
    if seeds != list(range(seeds[0], seeds[0] + len(seeds))):
        missing = next(s for s in range(seeds[0], seeds[-1]) if s not in owner)
        raise UsageError(f"--merge: no part has seed {missing} (the parts' seeds must be "
                         "consecutive)")
    spec = {k: first.get(k) for k in SAME_SEED_PARTS if k != "curves"}
    spec.update(seeds=len(seeds), seed=seeds[0], devices=first.get("devices"))
    if first.get("curves"):
        spec["curves"] = first["curves"]
    spec["parts"] = [{"folder": os.path.normpath(f), "curves": s.get("curves") or all_labels,
                      "seeds": list(seed_range(s)), "devices": s.get("devices"),
                      "sha256": s.get("sha256")} for s, f in zip(specs, folders)]
    return spec


def summed_timing(loaded):
    """Every numeric timing of the parts' results (compile and run seconds), added up."""
    timing = {}
    for _, (res, _) in loaded:
        for k, v in res.get("timing", {}).items():
            if isinstance(v, (int, float)):
                timing[k] = timing.get(k, 0.0) + v
    return timing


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
    timing = summed_timing(loaded)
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


# the fields of a method's entry that report.summarize computes from its per-seed curves
SUMMARY_FIELDS = ("per_seed_final", "per_seed_best", "final_mean", "final_se", "best_mean",
                  "best_se", "curve_steps", "curve_mean", "success_per_seed_final",
                  "success_final_mean", "success_final_se", "success_best_mean",
                  "success_best_se", "success_curve_mean")


def merge_seed_program(program, loaded, narrowed=False):
    """(results, rows) of one program of a figure merged from parts by seeds.

    loaded: [(part folder, (results, rows))] in --merge order; ``narrowed`` (merge --curves):
    only the MPQ(λ) curves of ``program``'s grid are merged. The rows are every part's (each
    (method, seed, env step) once); every method's summary is ``report.summarize`` of them over
    all the seeds, its other fields (label, planner bias, grid point) the first part's; the
    timings add up; ``parts`` records each part's seeds, machine and baseline means."""
    first = loaded[0][1][0]
    # narrowed (merge --curves): the program's own curves, which may leave out some a part
    # ran, and its baselines
    wanted = {progress.mpq_key(p) for p in program.grid}
    own = lambda res: [k for k in res["methods"]
                       if not (narrowed and k.startswith("mpq")) or k in wanted]
    keys = own(first)
    for folder, (res, _) in loaded[1:]:
        if own(res) != keys:
            raise UsageError(f"--merge: program {program.name}: {folder} has the methods "
                             f"{', '.join(own(res))}, {loaded[0][0]} {', '.join(keys)}")
    order = {k: i for i, k in enumerate(keys)}
    rows = sorted((r for _, (_, rs) in loaded for r in rs if r["method"] in order),
                  key=lambda r: (order[r["method"]], r["env_step"], r["seed"]))
    methods = {}
    for k in keys:
        entry = first["methods"][k]
        table = {(r["seed"], r["env_step"]): r for r in rows if r["method"] == k}
        seeds, steps = sorted({s for s, _ in table}), entry["curve_steps"]
        missing = [(s, st) for s in seeds for st in steps if (s, st) not in table]
        if missing:
            raise UsageError(f"--merge: program {program.name}: {k} has no validation at env "
                             f"step {missing[0][1]} for seed {missing[0][0]} (the parts ran "
                             "different step counts)")
        per_val = [[table[(s, st)]["reward"] for st in steps] for s in seeds]
        success = ([[table[(s, st)]["success_rate"] for st in steps] for s in seeds]
                   if "success_final_mean" in entry else None)
        extra = {f: v for f, v in entry.items() if f not in SUMMARY_FIELDS + ("label",)}
        if "all_invalid_planning_steps" in entry:
            extra["all_invalid_planning_steps"] = float(sum(
                res["methods"][k].get("all_invalid_planning_steps", 0.0)
                for _, (res, _) in loaded))
        diverged = [dict(res["methods"][k]["diverged"], part=folder)
                    for folder, (res, _) in loaded if "diverged" in res["methods"][k]]
        if diverged:
            extra["diverged"] = diverged[0]
        methods[k] = report.summarize(entry["label"], per_val, steps, success, **extra)
    timing = summed_timing(loaded)
    seeds = sorted({r["seed"] for r in rows})
    config = dict(first.get("config", {}), seeds=len(seeds), seed=seeds[0])
    res = dict(first, config=config, timing=timing, methods=methods,
               parts=[{"folder": folder, "seeds": res.get("config", {}).get("seeds"),
                       "seed": res.get("config", {}).get("seed", 0),
                       "final_mean": {k: res["methods"][k]["final_mean"] for k in keys},
                       "machine": res.get("machine"), "versions": res.get("versions"),
                       "timing": res.get("timing")} for folder, (res, _) in loaded])
    if any(k.startswith("mpq") for k in keys):
        res["mpq_from"] = [folder for folder, _ in loaded]
    res.pop("baselines_from", None)
    if "mppi-true" in methods:
        res["sample_efficiency"] = report.sample_efficiency(methods)
    res, _ = report.finite_only(res)
    return res, rows


def concat_q(paths, out, keep=None):
    """One Q file (``checkpoint.save_q``'s) of the trajectories of parts by seeds, in the order
    a single run writes them (grid point, then seed); ``keep``: the grid points (MPQ(λ) method
    keys) to keep [default: all]."""
    import numpy as np
    import jax
    from mpqjax import checkpoint
    files = [checkpoint.load_q(p) for p in paths]
    entries = [(r, fi, i) for fi, f in enumerate(files) for i, r in enumerate(f["rows"])
               if keep is None or r["grid_point"] in keep]
    points = list(dict.fromkeys(r["grid_point"] for r, _, _ in entries))
    entries.sort(key=lambda e: (points.index(e[0]["grid_point"]), int(e[0]["seed"])))
    take = lambda leaves: np.stack([leaves[fi][i] for _, fi, i in entries])
    gather = lambda name: (None if files[0][name] is None else jax.tree.map(
        lambda *xs: take(xs), *[f[name] for f in files]))
    stats = None
    if files[0]["obs_mean"] is not None:
        import types
        stats = types.SimpleNamespace(mean=gather("obs_mean"), std=gather("obs_std"))
    checkpoint.save_q(out, gather("params"), files[0]["hidden"],
                      [{"grid_point": r["grid_point"], "seed": int(r["seed"])}
                       for r, _, _ in entries], stats, ensemble=files[0]["ensemble"],
                      error_params=gather("error_params"), ready=gather("ready"),
                      q_range=gather("q_range"))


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


def write_program(sub, results, rows, narrowed=False):
    """A merged program's folder: results.json and curves.csv, sealed (what --redraw, --table
    and a later --merge read), and the learned Q of the one part its MPQ(λ) curves come from,
    where that part kept it (of parts by seeds: every part's, in one file). ``narrowed``
    (merge --curves): a part's Q file may hold curves left out, so only the merged ones are
    kept."""
    os.makedirs(sub, exist_ok=True)
    parts = results.get("mpq_from", [])
    qs = [os.path.join(p, os.path.basename(sub), report.Q_FILE) for p in parts]
    keep = [k for k in results["methods"] if k.startswith("mpq")] if narrowed else None
    if len(parts) == 1 and os.path.exists(qs[0]):
        if keep is None:
            shutil.copyfile(qs[0], os.path.join(sub, report.Q_FILE))
        else:
            concat_q(qs, os.path.join(sub, report.Q_FILE), keep)
    elif len(parts) > 1 and "seeds" in results["parts"][0] and all(map(os.path.exists, qs)):
        concat_q(qs, os.path.join(sub, report.Q_FILE), keep)  # parts by seeds: every seed's Q
    report.write_results(sub, results, rows)
