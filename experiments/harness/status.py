"""How far a run or a figure has got, read from its folder and changing nothing in it.

``figures.py status DIR`` (a figure's folder, or one ``run.py`` folder) reads each run's newest
checkpoint that passes its digest (``mpqjax.checkpoint.newest_valid``; a damaged one is named,
not moved) and prints what it holds: the MPPI baselines' validation, MPQ(λ)'s validations so far
(mean ± s.e. over seeds of reward, success, λ and the MPPI weights' effective sample size), the
PPO seeds done, the wall time so far and, at the pace of the blocks run so far, the time left.
A paper-protocol peg run takes about half a day here; this is how one is read while it runs.
"""

from __future__ import annotations

import os

from harness import config, report, store
from harness.progress import LABELS, grid_of, mpq_key


def run_state(folder: str) -> dict:
    """``{"state": ...}`` of one run folder: "finished" (sealed results), "unfinished" (with
    ``checkpoint``, its step, and ``prog``, the migrated progress record), or "not started"
    (with ``failed``, [(step, why)] of checkpoints that fail their digest, if any)."""
    from mpqjax import checkpoint  # orbax and JAX: only once a folder is to be read
    if store.sealed(folder)[0]:
        return {"state": "finished"}
    ckpt_dir = os.path.join(folder, "checkpoints")
    step, failed = checkpoint.newest_valid(ckpt_dir)
    if step is None:
        return {"state": "not started", "failed": failed}
    prog = config.migrate(checkpoint.restore_metadata(ckpt_dir, step)["prog"])
    return {"state": "unfinished", "checkpoint": step, "prog": prog, "failed": failed}


def _hours(seconds: float) -> str:
    return f"{seconds / 3600:.1f} h" if seconds >= 5400 else f"{seconds / 60:.0f} min"


def _cell(values, digits=2):
    mean, se = report.mean_se(values)
    return f"{mean:.{digits}f}" + ("" if se is None else f" ± {se:.{digits}f}")


def describe(folder: str, name: str) -> list[str]:
    """Markdown lines saying where the run in ``folder`` (called ``name``) stands."""
    st = run_state(folder)
    if st["state"] == "finished":
        return [f"**{name}**: finished (its numbers: `figures.py table` on the figure, or "
                f"{folder}/results.json)", ""]
    bad = "".join(f"; checkpoint {s} {why}" for s, why in st["failed"])
    if st["state"] == "not started":
        return [f"**{name}**: not started (no checkpoint passes its digest{bad})", ""]
    prog, cfg = st["prog"], st["prog"]["config"]
    timing, history = prog["timing"], prog["mpq_history"]
    lines = [f"**{name}**: checkpoint {st['checkpoint']}{bad}; {_hours(timing.get('wall_s', 0.0))} "
             f"of wall time so far", ""]
    baselines = {k: v for k, v in prog["methods"].items() if not k.startswith(("mpq", "ppo"))}
    has_success = bool(prog.get("has_success"))
    if baselines:
        lines += ["| baseline | reward | success |" if has_success else "| baseline | reward |",
                  "| --- | --- | --- |" if has_success else "| --- | --- |"]
        for r in baselines.values():
            row = f"| {r['label']} | {_cell(r['per_seed_final'])} |"
            if has_success:
                row += f" {_cell(r['success_per_seed_final'])} |"
            lines.append(row)
        lines.append("")
    if "mpq" in cfg["methods"]:
        lines += _mpq_lines(prog, cfg, history, has_success)
    if "ppo" in cfg["methods"]:
        lines += [f"PPO: {len(prog['ppo_done'])} of {cfg['seeds']} seeds done", ""]
    return lines


def _mpq_lines(prog, cfg, history, has_success) -> list[str]:
    if not history:
        return ["MPQ(λ): not started", ""]
    reached, total, every = history[-1]["step"], cfg["steps"], cfg["eval_every"]
    done = all(mpq_key(p) in prog["methods"] for p in grid_of(prog))
    head = f"MPQ(λ): env step {reached} of {total}"
    timed = [h["block_s"] for h in history[1:] if "block_s" in h][-5:]
    if reached >= total:
        head += "" if done else "; every block done (its summary is written next)"
    elif timed:  # the median of its last (up to 5) blocks
        pace = sorted(timed)[len(timed) // 2]
        head += (f"; about {_hours(pace * (total - reached) / every)} more at the pace of its "
                 f"last {len(timed)} block(s)")
    elif len(history) > 1:
        # records from before blocks were timed: the mean over all (the first record is the
        # step-0 validation alone, so this errs long)
        pace = prog["timing"].get("mpq_run_s", 0.0) / (len(history) - 1)
        head += (f"; about {_hours(pace * (total - reached) / every)} more at the mean pace of "
                 f"its {len(history) - 1} block(s) so far")
    lines = [head, ""]
    cols = ["env step", "curve", "reward", "success", "λ", "validation ESS"]
    if not has_success:
        cols.remove("success")
    lines += ["| " + " | ".join(cols) + " |", "|" + " --- |" * len(cols)]
    S = cfg["seeds"]
    grid = grid_of(prog)
    for h in history:
        for g, point in enumerate(grid):
            sl = slice(g * S, (g + 1) * S)
            cells = [str(h["step"]), LABELS["mpq"] if point.label is None else point.label,
                     _cell(h["reward"][sl])]
            if has_success:
                cells.append(_cell(h["success"][sl]))
            cells.append(_cell(h["lambda"][sl], 3))
            cells.append(_cell(h["val_ess"][sl]) if "val_ess" in h else "")
            lines.append("| " + " | ".join(cells) + " |")
    for key, d in prog.get("diverged", {}).items():
        lines.append(f"\n{key}: Q diverged at env step {d['step']} ({d['reason']})")
    return lines + [""]

