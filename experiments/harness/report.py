"""Results files and plots: results.json, curves.csv, curves.png and the printed table.

Every file is written atomically and the set is sealed by ``SHA256SUMS`` last (``store.seal``),
so a results folder is either complete and verifiable or visibly not.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import platform

from harness import store
from harness.progress import TRAIN_DIAGNOSTICS, VAL_LAMBDA

# ess: the planner's effective sample size 1 / sum w^2 over a block's training steps (mean);
# val_ess: the same over a validation's planning steps (every method, baselines included)
# val_lambda*: λ at a validation's states (progress.VAL_LAMBDA); train_value, target_abs_max:
# the block's mean planner value and largest |Q target| (progress.TRAIN_DIAGNOSTICS)
CSV_FIELDS = ["method", "seed", "env_step", "reward", "success_rate", "lambda", "q_loss", "ess",
              "val_ess", "train_cost", "flags", *VAL_LAMBDA, *TRAIN_DIAGNOSTICS]


def mean_se(values):
    n = len(values)
    mean = sum(values) / n
    if n < 2:
        return mean, None
    var = sum((v - mean) ** 2 for v in values) / (n - 1)
    return mean, math.sqrt(var / n)


def fmt(mean, se):
    if mean is None:
        return "     n/a"
    return f"{mean:9.2f} ± {se:6.2f}" if se is not None else f"{mean:9.2f}"


def finite_only(obj, path=""):
    """(copy of obj with every NaN/inf float replaced by None, list of the paths replaced)."""
    bad = []

    def walk(x, p):
        if isinstance(x, float) and not math.isfinite(x):
            bad.append(p or "value")
            return None
        if isinstance(x, dict):
            return {k: walk(v, f"{p}.{k}" if p else str(k)) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [walk(v, f"{p}[{i}]") for i, v in enumerate(x)]
        return x

    return walk(obj, path), bad


def summarize(label, per_val, steps, success=None, **extra):
    """Per-seed curves [S, V] of mean validation reward (and, for tasks with a success criterion,
    of success rate) -> the results.json entry of one method."""
    import numpy as np
    per_val = np.asarray(per_val, np.float64)
    final = per_val[:, -1].tolist()
    best = [float(np.nanmax(r)) if np.isfinite(r).any() else float("nan") for r in per_val]
    fm, fs = mean_se(final)
    bm, bs = mean_se(best)
    out = {"label": label, "per_seed_final": final, "per_seed_best": best, "final_mean": fm,
           "final_se": fs, "best_mean": bm, "best_se": bs, "curve_steps": list(steps),
           "curve_mean": per_val.mean(axis=0).tolist()}
    if success is not None:
        success = np.asarray(success, np.float64)
        sf, sb = success[:, -1].tolist(), success.max(axis=1).tolist()
        (sfm, sfs), (sbm, sbs) = mean_se(sf), mean_se(sb)
        out.update(success_per_seed_final=sf, success_final_mean=sfm, success_final_se=sfs,
                   success_best_mean=sbm, success_best_se=sbs,
                   success_curve_mean=success.mean(axis=0).tolist())
    out.update(extra)
    return out


def sample_efficiency(methods):
    """Env steps each learning method needs until its seed-mean validation reward first comes
    within 10% of true-model MPPI's (reward >= R_true - 0.1 |R_true|), or "not reached".

    Where the untrained start already scores at least R_true (true-model MPPI is no better than
    the method before it learns, e.g. a DMC task MPPI scores 0 on), "steps to reach" measures
    nothing: that entry says so instead of a 0 that reads as instant learning."""
    ref = methods["mppi-true"]["final_mean"]
    threshold = ref - 0.1 * abs(ref)
    out = {"reference": "mppi-true", "reference_reward": ref, "threshold": threshold,
           "rule": "first validation whose mean over seeds >= R_true - 0.1 |R_true|"}
    for m in methods:
        if not (m == "ppo" or m.startswith("mpq")):
            continue
        curve = [(st, r) for st, r in zip(methods[m]["curve_steps"], methods[m]["curve_mean"])
                 if r is not None]
        if curve and curve[0][0] == 0 and curve[0][1] >= ref:
            out[m] = "undefined: MPPI-true no better than the untrained start"
            continue
        hit = [st for st, r in curve if r >= threshold]
        out[m] = hit[0] if hit else "not reached"
    return out


def versions():
    from importlib import metadata
    names = ["mpqjax", "jax", "jaxlib", "mujoco", "mujoco-mjx", "flax", "optax", "brax",
             "orbax-checkpoint", "numpy"]
    out = {}
    for n in names:
        try:
            out[n] = metadata.version(n)
        except metadata.PackageNotFoundError:
            out[n] = None
    out["python"] = platform.python_version()
    return out


# The vector extensions XLA's CPU kernels are chosen by: two CPUs of one model name can differ
# in them, and then in float rounding (and so in learning curves) on the same seeds.
SIMD_FLAGS = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512bw", "avx512vl", "avx512_vnni",
              "avx512_bf16", "amx_tile")


def cpu_id() -> dict:
    """The host CPU's family, model and stepping numbers and which of ``SIMD_FLAGS`` it has, as
    Linux's /proc/cpuinfo says (empty elsewhere)."""
    out = {}
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                key, _, value = (part.strip() for part in line.partition(":"))
                if key in ("cpu family", "model", "stepping") and key not in out:
                    out[key] = value
                elif key == "flags":
                    have = set(value.split())
                    out["simd"] = [flag for flag in SIMD_FLAGS if flag in have]
                    break
    except OSError:
        pass
    return out


def machine(jax):
    from mpqjax import sharding, small_linalg
    return {"platform": platform.platform(), "processor": platform.processor(),
            "cpu": sharding.cpu_model(), "cpu_id": cpu_id(),
            "cpu_count": os.cpu_count(), "jax_backend": jax.default_backend(),
            "devices": [str(d) for d in jax.devices()],
            # MJX steps with small linear algebra as elementwise arithmetic (float rounding)
            "mjx_small_linalg": small_linalg.enabled()}


def csv_text(rows, fields=CSV_FIELDS):
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields, restval="")
    w.writeheader()
    for row in rows:
        clean, bad = finite_only(row)
        if bad:
            clean["flags"] = "nonfinite:" + "|".join(bad)
        w.writerow({k: ("" if v is None else v) for k, v in clean.items()})
    return buf.getvalue()


Q_FILE = "q_final.msgpack"
Q_HISTORY = "q_history"  # --keep-q-history: the learned Q after each validation


def write_results(out, results, rows, plot_fn=None, fields=CSV_FIELDS, plot_name="curves.png"):
    """The one writer of a sealed results folder (a run's and a figure's): curves.csv (``rows``
    as ``fields``), results.json and (optionally) the plot ``plot_fn(path)`` draws, then
    SHA256SUMS over them and over the learned Qhat (``Q_FILE``) where the run wrote one."""
    store.write_atomic(os.path.join(out, "curves.csv"), csv_text(rows, fields))
    store.write_atomic(os.path.join(out, "results.json"), json.dumps(results, indent=2) + "\n")
    names = ["results.json", "curves.csv"]
    if plot_fn is not None:
        plot_fn(os.path.join(out, plot_name))
        names.append(plot_name)
    if os.path.exists(os.path.join(out, Q_FILE)):
        names.append(Q_FILE)
    names += q_history(out)
    store.seal(out, names)
    store.release(out)


def q_history_steps(out: str) -> list[int]:
    """The env steps at which a ``--keep-q-history`` run kept its Q (ascending; [] if none)."""
    folder = os.path.join(out, Q_HISTORY)
    if not os.path.isdir(folder):
        return []
    return sorted(int(n[:-len(".msgpack")]) for n in os.listdir(folder)
                  if n.endswith(".msgpack") and n[:-len(".msgpack")].isdigit())


def q_history(out: str) -> list[str]:
    """Those snapshots as paths relative to ``out`` (``Q_HISTORY/STEP.msgpack``), by env step."""
    return [f"{Q_HISTORY}/{s}.msgpack" for s in q_history_steps(out)]


def seed_curves(rows, method, key="reward"):
    """(env steps [V], values [S, V]) of one method's validations in curves.csv rows; NaN where a
    value is empty."""
    import numpy as np
    per_seed, steps = {}, {}
    for r in rows:
        if r["method"] == method:
            v = r.get(key)
            per_seed.setdefault(r["seed"], []).append(float("nan") if v is None else v)
            steps[r["env_step"]] = True
    return np.array(sorted(steps)), np.array(list(per_seed.values()), np.float64)


def band(ax, x, y, color, label, **kw):
    import numpy as np
    mean = np.nanmean(y, axis=0) if y.size else y
    if len(x) <= 8:  # a reduced-scale run's few validations: show where the points are
        kw = {"marker": "o", "ms": 4, "clip_on": False, **kw}
    ax.plot(x, mean, color=color, lw=2, label=label, **kw)
    if y.shape[0] > 1:
        se = np.nanstd(y, axis=0, ddof=1) / np.sqrt(y.shape[0])
        ax.fill_between(x, mean - se, mean + se, color=color, alpha=0.25, lw=0)


DASHED = {"mppi-true": ("tab:green", "final"), "mppi-biased": ("tab:red", "final"),
          "ppo": ("tab:purple", "asymptotic")}


def dashed(ax, r, color, which, prefix=""):
    mean, se = r.get(f"{prefix}{which}_mean"), r.get(f"{prefix}{which}_se")
    if mean is None:
        return
    label = r["label"] + (" asymptote" if which == "asymptotic" else "")
    ax.axhline(mean, color=color, ls="--", lw=1.6, label=label)
    if se:
        ax.axhspan(mean - se, mean + se, color=color, alpha=0.12, lw=0)


def draw_curves(ax, curves, baselines, *, steps, ylabel, success=False):
    """One panel of the paper's Fig. 2/3 layout, the run plot's and the figure plot's alike.

    curves: (x [P], y [seeds, P], colour, label) of each MPQ(λ) curve, drawn as the mean over
    seeds with a ± s.e. band; baselines: (summary, colour, which) of each method drawn as a dashed
    line at its ``which`` ("final" or "asymptotic") mean with its s.e. (``dashed``). ``success``:
    the success-rate panel (y in [0, 1]); otherwise the reward axis is cut above isolated
    outliers (``off_scale_bottom``), each cut-off mean marked on the bottom edge."""
    import numpy as np
    prefix = "success_" if success else ""
    drawn = []
    for x, y, color, label in curves:
        band(ax, x, y, color, label)
        if not success and y.size:
            drawn.append((x, np.nanmean(y, axis=0), color))
    for r, color, which in baselines:
        dashed(ax, r, color, which, prefix)
    ax.set_xlim(0, steps)
    ax.set_xlabel("training steps (real env steps)")
    ax.set_ylabel(ylabel)
    if success:
        ax.set_ylim(-0.03, 1.03)
    elif max((len(x) for x, _, _ in drawn), default=0) > 8:
        # only on long curves: with a few validations (a reduced-scale run, whose points are
        # marked and drawn unclipped) the step-0 value is often far below the rest, a real
        # point rather than one seed's collapse
        _mark_off_scale(ax, drawn, [ln.get_ydata()[0] for ln in ax.get_lines()
                                    if ln.get_linestyle() == "--"])
    ax.grid(alpha=0.3)
    entries = len(curves) + len(baselines)
    if entries > 10:  # a legend that would cover the curves goes below the axes
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.2), fontsize=7.5, ncol=3)
    else:
        many = len(curves) > 5
        ax.legend(loc="lower right", fontsize=7.5 if many else 9, ncol=2 if many else 1)


def lambda_curve(rows, method, x, color, label):
    """A ``draw_lambda`` curve of one MPQ(λ) method from curves.csv rows, or None where its rows
    predate the validation's λ (progress.VAL_LAMBDA)."""
    import numpy as np
    stats = {k: seed_curves(rows, method, k)[1] for k in VAL_LAMBDA}
    if not stats["val_lambda"].size or np.all(np.isnan(stats["val_lambda"])):
        return None
    return x, stats, seed_curves(rows, method, "lambda")[1], color, label


def draw_lambda(ax, curves, *, steps):
    """λ over training, the run plot's and the figure plot's alike: for each MPQ(λ) curve (x [P],
    {progress.VAL_LAMBDA key: [seeds, P]}, training λ [seeds, P], colour, label), the mean over
    seeds of λ at each validation's states (solid), the band from its 10th to its 90th
    percentile over those states (the seeds' means of each), and the λ of the training steps
    before it (dotted; the adaptive rule's mean one-step λ at the states it visited). A
    schedule's λ is one number per validation, so its band is a line."""
    import numpy as np
    for x, stats, trained, color, label in curves:
        mean = np.nanmean(stats["val_lambda"], axis=0)
        ax.plot(x, mean, color=color, lw=2, label=label,
                **({"marker": "o", "ms": 4, "clip_on": False} if len(x) <= 8 else {}))
        ax.fill_between(x, np.nanmean(stats["val_lambda_p10"], axis=0),
                        np.nanmean(stats["val_lambda_p90"], axis=0), color=color, alpha=0.2,
                        lw=0)
        ax.plot(x[1:], np.nanmean(trained, axis=0)[1:], color=color, lw=1, ls=":")
    ax.set_xlim(0, steps)
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("training steps (real env steps)")
    ax.set_ylabel("λ at the validation's states\n(mean; band: 10th-90th percentile)")
    ax.plot([], [], color="0.4", lw=1, ls=":", label="λ of the training steps before it")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower left", fontsize=8)


def off_scale_bottom(values):
    """The y-axis bottom that leaves out isolated outliers, or None when there are none.

    The lowest value is an outlier when the gap from it to the next one is larger than the
    range of all the values above it: one seed collapsing at one validation (Fig. 2a, λ = 0.6,
    28k steps: a curve mean of -2722, one seed at -7964, among points from -677 to -96) would
    otherwise squeeze every curve into a flat line. Repeated from the bottom up, so two such
    points both go; a curve that diverges and stays low has many low points close together and
    stays in range."""
    import numpy as np
    v = np.sort(np.asarray([x for x in values if np.isfinite(x)], np.float64))
    k = 0
    while len(v) - k >= 3 and v[k + 1] - v[k] > v[-1] - v[k + 1]:
        k += 1
    if k == 0:
        return None
    span = max(v[-1] - v[k], 1.0)
    return v[k] - 0.12 * span


def _mark_off_scale(ax, drawn, baselines):
    """Cut the reward axis above isolated outliers (off_scale_bottom) and mark each cut-off
    seed mean on the bottom edge: a down-triangle in its curve's colour with its value."""
    values = [m for _, mean, _ in drawn for m in mean] + list(baselines)
    bottom = off_scale_bottom(values)
    if bottom is None:
        return
    # the top as autoscale would set it without the outliers' s.e. bands (they reach far up)
    top = max(values)
    ax.set_ylim(bottom=bottom, top=min(ax.get_ylim()[1], top + 0.1 * (top - bottom)))
    for x, mean, color in drawn:
        for xs, m in zip(x, mean):
            if m < bottom:
                ax.plot([xs], [bottom], color=color, marker="v", ms=8, clip_on=False)
                ax.annotate(f"{m:,.0f} (off scale)", (xs, bottom), textcoords="offset points",
                            xytext=(6, 4), fontsize=7, color=color)


def _run_panel(ax, results, rows, args, success):
    """A run's reward (or success-rate) panel: its MPQ(λ) curves and dashed baselines."""
    import numpy as np
    methods = results["methods"]
    key = "success_rate" if success else "reward"
    curves = []
    for i, m in enumerate(k for k in methods if k.startswith("mpq")):
        g = methods[m].get("grid", {})
        label = (f"MPQ(λ), λ {g.get('lambda_0', args.lambda_0):g}→{g.get('lambda_final', args.lambda_final):g}"
                 if m == "mpq" else methods[m]["label"])
        if m == "mpq" and args.lambda_rule == "adaptive":
            label = "MPQ(λ), adaptive λ"
        curves.append((np.array(methods[m]["curve_steps"]), seed_curves(rows, m, key)[1],
                       "tab:blue" if m == "mpq" else f"C{i}", label))
    baselines = [(r, *DASHED[m.split(":")[0]]) for m, r in methods.items()
                 if m.split(":")[0] in DASHED]
    ylabel = "success rate" if success else "average reward"
    draw_curves(ax, curves, baselines, steps=args.steps, success=success,
                ylabel=f"{ylabel} ({args.eval_episodes} validation episodes)")


def save_figure(fig, path):
    import matplotlib.pyplot as plt
    tmp = path + ".tmp.png"
    fig.savefig(tmp)
    plt.close(fig)
    os.replace(tmp, path)


def plot(results, rows, path, args):
    """Reward in the paper's layout; beside it the success rate (tasks that define one) and,
    when PPO ran, every reward learning curve on one log env-step axis."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    methods = results["methods"]
    has_ppo = "ppo" in methods
    has_success = any("success_final_mean" in r for r in methods.values())
    lam_curves = []
    if args.lambda_rule == "adaptive":
        for i, m in enumerate(k for k in methods if k.startswith("mpq")):
            curve = lambda_curve(rows, m, np.array(methods[m]["curve_steps"]),
                                 "tab:blue" if m == "mpq" else f"C{i}",
                                 "MPQ(λ), adaptive λ" if m == "mpq" else methods[m]["label"])
            lam_curves += [curve] if curve is not None else []
    n_panels = 1 + has_success + has_ppo + bool(lam_curves)
    fig, axes = plt.subplots(1, n_panels, figsize=(6.5 * n_panels, 4.5), dpi=120, squeeze=False)
    ax = axes[0, 0]
    _run_panel(ax, results, rows, args, success=False)
    n = args.seeds
    physics = args.physics
    ax.set_title(f"{results['env']}: b = {args.bias:g}, H = {args.horizon}, K = {args.particles}, "
                 f"{n} seed{'s' if n > 1 else ''} (mean ± s.e.), {physics} physics", fontsize=10)
    if has_success:
        ax_s = axes[0, 1]
        _run_panel(ax_s, results, rows, args, success=True)
        ax_s.set_title("success rate", fontsize=10)
    if lam_curves:
        ax_l = axes[0, 1 + has_success]
        draw_lambda(ax_l, lam_curves, steps=args.steps)
        ax_l.set_title("the adaptive rule's λ", fontsize=10)
    if has_ppo:
        ax2 = axes[0, n_panels - 1]
        band(ax2, np.maximum(np.array(methods["ppo"]["curve_steps"]), 1),
             seed_curves(rows, "ppo")[1], "tab:purple", methods["ppo"]["label"])
        for m in (k for k in methods if k.startswith("mpq")):
            band(ax2, np.maximum(np.array(methods[m]["curve_steps"]), 1),
                 seed_curves(rows, m)[1], "tab:blue", methods[m]["label"])
        for m in ("mppi-true", "mppi-biased"):
            if m in methods:
                ax2.axhline(methods[m]["final_mean"], color=DASHED[m][0], ls="--", lw=1.4,
                            label=methods[m]["label"])
        ax2.set_xscale("log")
        vals = [v for r in methods.values() for v in r["curve_mean"] if v is not None]
        lo = np.percentile(vals, 5)
        ax2.set_ylim(bottom=min(lo, ax.get_ylim()[0]), top=ax.get_ylim()[1])
        ax2.set_xlabel("env steps (log scale)")
        ax2.set_title("sample efficiency: learning curves on one env-step axis", fontsize=10)
        ax2.grid(alpha=0.3, which="both")
        ax2.legend(loc="lower right", fontsize=9)
    fig.tight_layout()
    save_figure(fig, path)


def print_table(results, out):
    print()
    has_success = any("success_final_mean" in r for r in results["methods"].values())
    print(f"{'method':<30}{'final reward':>20}{'best reward':>20}{'asymptotic':>20}"
          + (f"{'final success':>20}" if has_success else ""))
    for m, r in results["methods"].items():
        asym = fmt(r["asymptotic_mean"], r["asymptotic_se"]) if "asymptotic_mean" in r else ""
        succ = fmt(r["success_final_mean"], r["success_final_se"]) if has_success else ""
        print(f"{r['label']:<30}{fmt(r['final_mean'], r['final_se']):>20}"
              f"{fmt(r['best_mean'], r['best_se']):>20}{asym:>20}{succ:>20}")
    if "sample_efficiency" in results:
        se = results["sample_efficiency"]
        parts = [f"{m}: {se[m]}" for m in se if m == "ppo" or m.startswith("mpq")]
        if parts:
            print(f"env steps to within 10% of MPPI-true ({se['threshold']:.1f}): " + ", ".join(parts))
    t = results["timing"]
    parts = [f"wall {t['wall_s']:.1f} s"]
    for k in ("mpq_compile_s", "mpq_run_s", "mppi_compile_s", "mppi_run_s", "ppo_compile_s"):
        if k in t:
            parts.append(f"{k[:-2].replace('_', ' ')} {t[k]:.1f} s")
    if "ppo" in results["methods"]:
        parts.append(f"ppo {results['methods']['ppo']['steps_per_s']:.0f} env steps/s")
    print("; ".join(parts))
    files = "results.json, curves.csv, curves.png" + (
        f", {Q_FILE}" if os.path.exists(os.path.join(out, Q_FILE)) else "")
    print(f"results in {out}/ ({files})")
