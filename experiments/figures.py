#!/usr/bin/env python
"""The paper's experiments, one command per panel (Fig. 2a-g on cartpole, Fig. 3 on pen and peg).

    python experiments/figures.py list
    python experiments/figures.py run decay-h32                 # the paper's protocol (100k steps)
    python experiments/figures.py run fixed-lambda --scale 0.2  # 20k steps: marked as reduced
    python experiments/figures.py resume runs/fig-decay-h32-<time>
    python experiments/figures.py redraw runs/fig-decay-h32-<time>   # new plot code, no run
    python experiments/figures.py run fixed-lambda --no-ppo --curves "λ=0.9,λ=0.8" --out runs/a
    python experiments/figures.py merge runs/a runs/b --out runs/fig-fixed-lambda  # parts
    python experiments/figures.py run peg --no-ppo --seeds 1 --seed 2 --out runs/peg-seed2
    python experiments/figures.py table results/decay-h32-s1.0 --every 8000

(The earlier one-parser form still works: ``figures.py NAME ...``, ``--list``, ``--table DIR``,
``--redraw DIR``, ``--merge DIR ...``, ``--resume DIR``.)

Each panel (experiments/harness/panels.py) is a list of programs, one per static setting (task,
H, K); a program's grid of traced values (λ0, λF, b) runs vmapped with the seeds, as one compile.
Writes figure.png (the panel, mean ± s.e. over seeds), results.json, curves.csv and SHA256SUMS to
--out, and below it one run folder per program (run.py's files and checkpoints), so a figure
killed at any point resumes (``resume``). A panel too long for one session runs in parts
(--curves, each with the panel's baselines; or --seed/--seeds, a few seeds of every curve and
baseline) that ``merge`` puts together (harness/parts.py).
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import shutil
import sys
import time

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from harness import cli, cluster, config, errors, figure_report, panels, parts, progress, store  # noqa: E402

SPEC = "figure.json"


SETTABLE = ("steps", "eval_every", "eval_episodes", "episode_length", "particles", "batch_size",
            "buffer_size", "ppo_steps", "ppo_eval_every")


def parse_sets(items):
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip().replace("-", "_")
        if not sep or key not in SETTABLE:
            raise cli.UsageError(f"--set {item}: expected KEY=VALUE with KEY one of "
                                 f"{', '.join(SETTABLE)}")
        try:
            out[key] = int(value)
        except ValueError:
            raise cli.UsageError(f"--set {item}: {value!r} is not an integer")
        if not 1 <= out[key] <= cli.INT32_MAX:  # answered here, before JAX loads
            raise cli.UsageError(f"--set {item}: must be in [1, {cli.INT32_MAX}] (the "
                                 "program's counters are int32)")
    return out


MODES = {
    "run": "run one panel: every curve as MPQ(λ) over the seeds, with its MPPI baselines",
    "resume": "continue an interrupted figure from its programs' last good checkpoints",
    "list": "list the panels, their paper figure, claim and curves",
    "table": "print a finished figure's summary as a Markdown table",
    "redraw": "rewrite a finished figure's files with this checkout's report code",
    "merge": "put the finished parts of one figure (--curves or --seed runs) together",
    "status": "say how far a figure or run has got (finished or not, running or not)",
}
# The earlier one-parser form, kept as aliases: ``figures.py --table DIR`` is ``figures.py
# table DIR``, ``figures.py NAME ...`` is ``figures.py run NAME ...``.
ALIASES = {"--list": "list", "--table": "table", "--redraw": "redraw", "--merge": "merge",
           "--resume": "resume"}


class ModeParser(cli.Parser):
    """One mode's parser: a flag of another mode is refused in one line naming it."""

    def error(self, message):
        if message.startswith("unrecognized arguments: "):
            raise cli.UsageError(f"{self.prog} takes only its own flags (see {self.prog} "
                                 f"--help); drop {message.split(': ', 1)[1]}")
        raise cli.UsageError(message)


def build_parsers() -> dict:
    """{mode: its parser}: each mode has only its own flags."""
    def new(mode, description):
        return ModeParser(prog=f"figures.py {mode}", description=description,
                          formatter_class=cli.HelpFormatter)

    run = new("run", "Runs one panel of the paper's experiments: every curve of the panel as "
                     "MPQ(λ) over 3 seeds on the same 30 fixed validation starts, with its MPPI "
                     "baselines (and PPO where the paper draws it). Ctrl-C checkpoints after "
                     "the current block; figures.py resume continues. `figures.py NAME ...` "
                     "is the same command.")
    run.add_argument("name", nargs="?", help="the panel to run (figures.py list shows them)")
    run.add_argument("--curves", default=None, metavar="LABEL,...",
                     help="run only these curves of the panel (labels as figures.py list "
                          "prints them; 'lambda' may stand for 'λ' and '->' for '→'), with the "
                          "panel's MPPI baselines: a part of the figure, said so in every "
                          "output and the plot's title, for figures.py merge to put together "
                          "with the others (needs --no-ppo where the panel draws PPO) "
                          "[default: every curve]")
    run.add_argument("--scale", type=float, default=1.0,
                     help="fraction of the paper's training steps (and so of its "
                          "validations), in (0, 1]; every other setting stays the paper's. "
                          "Below 1 every output and the plot's title say it is not the "
                          "paper's protocol")
    run.add_argument("--seeds", type=int, default=3, help="training seeds per curve")
    run.add_argument("--seed", type=int, default=0,
                     help="first training seed (the seeds are SEED..SEED+SEEDS-1; each seed's "
                          "keys depend on its number only): with SEED > 0 or fewer seeds than "
                          "the figure's, a part of the figure by seeds, for figures.py merge "
                          "to put together with the parts that ran the other seeds (needs "
                          "--no-ppo where the panel draws PPO)")
    run.add_argument("--no-ppo", action="store_true",
                     help="skip PPO even where the paper draws its asymptote (PPO is 20M env "
                          "steps per seed at scale 1: about 4-5 min per seed on a 2-core CPU)")
    run.add_argument("--physics", choices=("mjx", "c"), default=None,
                     help="physics of every program: mjx (MJX-JAX) or c (C MuJoCo's thread "
                          "pool) [default: the task's: on a CPU mjx for cartpole, c for peg "
                          "and pen; mjx on a GPU]; written into figure.json and results.json")
    run.add_argument("--env", default=None,
                     help="run the panel on another task with the panel's settings, e.g. "
                          "playground:CartpoleSwingup (a MuJoCo Playground env; pip install "
                          "\".[playground]\"); written into every output and the plot's "
                          "title, as not the paper's protocol [default: the panel's task]")
    run.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                     help="override a size of every program, for smoke tests and what-ifs: "
                          + ", ".join(SETTABLE) + " (run.py's flag names with _); written into "
                          "every output and the plot's title, as not the paper's protocol")
    cli.add_session_arguments(run, "fig-NAME", resume=False)

    resume = new("resume", "Continues the interrupted figure in DIR from its programs' last "
                           "good checkpoints (taken at every validation; each is verified "
                           "against its digest), with its own settings. `figures.py --resume "
                           "DIR` is the same command.")
    resume.add_argument("dir", metavar="DIR", help="the figure's folder")
    cli.add_session_arguments(resume, "fig-NAME", resume=False, out=False)

    new_list = new("list", "Lists the panels: their paper figure, the claim they test, their "
                           "task and curves. `figures.py --list` is the same command.")

    table = new("table", "Prints the summary of the finished figure in DIR as a Markdown table, "
                         "after checking its SHA256SUMS. `figures.py --table DIR` is the same "
                         "command.")
    table.add_argument("dir", metavar="DIR", help="a finished figure's folder (or its "
                                                  "results/ copy)")
    table.add_argument("--every", type=int, default=None, metavar="STEPS",
                       help="also print every MPQ(λ) curve's mean validation reward over seeds "
                            "at every STEPS env steps and at the last validation "
                            "(REPRODUCTION.md's per-validation tables are --every 8000)")

    redraw = new("redraw", "Rewrites figure.png, results.json and curves.csv of the finished "
                           "figure in DIR (a run folder, with its programs' folders) with this "
                           "checkout's report code, running nothing. `figures.py --redraw DIR` "
                           "is the same command.")
    redraw.add_argument("dir", metavar="DIR", help="a finished figure's run folder")

    merge = new("merge", "Puts the finished parts of one figure (runs of the same panel and "
                         "settings with --curves, or with --seed/--seeds; their folders, or "
                         "results/ copies that keep their program folders) together into "
                         "--out, running nothing. Parts by curves: each curve from the part "
                         "that ran it, the baselines from the first part, every part's "
                         "baselines recorded in results.json. Parts by seeds (consecutive, "
                         "disjoint seeds, the same curves): every seed's rows, each method's "
                         "mean ± s.e. recomputed over all of them, the learned Q of every "
                         "seed. `figures.py --merge DIR ...` is the same command.")
    merge.add_argument("dirs", nargs="+", metavar="DIR", help="the parts' folders")
    merge.add_argument("--curves", default=None, metavar="LABEL,...",
                       help="merge only these curves of the parts, with their programs' "
                            "baselines (labels as figures.py list prints them): each part "
                            "keeps the named curves it ran, and parts by seeds must each have "
                            "all of them (e.g. a screening seed that swept more curves, with "
                            "later seeds of the ones it picked) [default: every curve the parts "
                            "ran]")
    merge.add_argument("--out", default=None,
                       help="output folder; must not exist or be empty "
                            "[default: runs/fig-NAME-<time>]")
    status = new("status", "Says how far the figure (or run.py run) in DIR has got, from each "
                           "program's newest checkpoint that passes its digest, changing "
                           "nothing in DIR (so it may be asked while the figure runs): the MPPI "
                           "baselines' validation, every MPQ(λ) validation so far (mean ± s.e. "
                           "over seeds of reward, success, λ and the MPPI weights' effective "
                           "sample size), PPO's seeds done, the wall time so far and the time "
                           "left at the pace of the blocks run so far.")
    status.add_argument("dir", metavar="DIR", help="a figure's folder, or a run.py run's")
    for p in (new_list, table, redraw, merge, status):
        p.add_argument("--no-progress", action="store_true",
                       help="accepted for symmetry with run (these modes show no bar)")
    return {"run": run, "resume": resume, "list": new_list, "table": table, "redraw": redraw,
            "merge": merge, "status": status}


def overview() -> str:
    lines = ["usage: figures.py MODE [flags]   (figures.py MODE --help for its flags)", "",
             "The paper's experiments, one command per panel. Modes:"]
    lines += [f"  {m:<8} {what}" for m, what in MODES.items()]
    lines += ["", "figures.py NAME [flags] runs panel NAME (= figures.py run NAME); the "
              "earlier flags --list, --table, --redraw, --merge and --resume name their mode."]
    return "\n".join(lines)


def canonical(argv) -> list:
    """``argv`` in the mode form: a leading mode as is; one of the earlier mode flags moved to
    the front as its mode (``--table=DIR`` too); anything else is ``run``."""
    argv = list(argv)
    if argv and argv[0] in MODES:
        return argv
    hits = [i for i, a in enumerate(argv) if a.split("=")[0] in ALIASES]
    if len(hits) > 1:
        raise cli.UsageError(f"{argv[hits[0]].split('=')[0]} and {argv[hits[1]].split('=')[0]}: "
                             "one mode at a time")
    if not hits:
        return ["run", *argv]
    i = hits[0]
    flag, eq, value = argv[i].partition("=")
    if i > 0 and not argv[0].startswith("-"):  # figures.py NAME --resume DIR
        raise cli.UsageError(f"{flag} reads the figure's own settings; drop the panel name "
                             f"{argv[0]!r}")
    return [ALIASES[flag], *argv[:i], *([value] if eq else []), *argv[i + 1:]]


def parse_args(argv):
    """(mode, its checked namespace); raises UsageError."""
    argv = canonical(argv)
    mode, rest = argv[0], argv[1:]
    args = build_parsers()[mode].parse_args(rest)
    if getattr(args, "devices", None) is not None and args.devices < 1:
        raise cli.UsageError(f"--devices must be >= 1, got {args.devices}")
    if mode == "table" and args.every is not None and args.every <= 0:
        raise cli.UsageError("--every takes a positive number of env steps")
    if mode == "resume" and not os.path.isdir(args.dir):
        raise cli.UsageError(f"--resume {args.dir}: no such folder")
    if mode != "run":
        return mode, args
    if not args.name:
        raise cli.UsageError("name a panel (figures.py list shows them)")
    if args.name not in panels.PANELS:
        raise cli.UsageError(f"unknown panel {args.name!r}; valid: {', '.join(panels.PANELS)}")
    if args.env is not None:
        import mpqjax.envs as envs
        if not envs.known(args.env):
            raise cli.UsageError(envs.unknown_message(args.env))
    if args.curves is not None:
        panel = panels.PANELS[args.name]
        args.curves = parts.parse_curves(args.curves, panel.programs)
        if panel.ppo and not args.no_ppo:
            raise cli.UsageError("--curves runs a part of the figure, and parts run without "
                                 "PPO; add --no-ppo")
    if not 0.0 < args.scale <= 1.0:
        raise cli.UsageError(f"--scale must be in (0, 1], got {args.scale}")
    if args.seeds < 1:
        raise cli.UsageError(f"--seeds must be >= 1, got {args.seeds}")
    if args.seed < 0:
        raise cli.UsageError(f"--seed must be >= 0, got {args.seed}")
    if args.seed > 0 and panels.PANELS[args.name].ppo and not args.no_ppo:
        raise cli.UsageError("--seed runs a part of the figure, and parts run without PPO; "
                             "add --no-ppo")
    args.set = parse_sets(args.set)
    return mode, args


def print_list():
    for p in panels.PANELS.values():
        n = sum(len(pr.grid) for pr in p.programs if "mpq" in pr.methods)
        print(f"{p.name:<18} {p.paper:<12} {p.observation:<7} {p.env:<9} "
              f"{len(p.programs)} program(s), {n} curve(s)")
        print(f"{'':<18} {p.claim}")
        print(f"{'':<18} curves: {', '.join(parts.labels(p.programs))}")


# ------------------------------------------------------------------------- the figure's settings
def spec_text(spec: dict) -> str:
    body = {k: v for k, v in spec.items() if k != "sha256"}
    canon = json.dumps(body, sort_keys=True)
    return json.dumps(dict(body, sha256=hashlib.sha256(canon.encode()).hexdigest()), indent=2)


def read_spec(out: str, flag: str = "--resume") -> dict:
    try:
        spec = json.load(open(os.path.join(out, SPEC)))
        body = {k: v for k, v in spec.items() if k != "sha256"}
        ok = spec.get("sha256") == hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()
    except FileNotFoundError:
        raise cli.UsageError(f"{flag} {out}: no {SPEC} (not a figure folder)")
    except (OSError, ValueError, AttributeError):
        ok = False
    if not ok:
        raise cli.UsageError(f"{flag} {out}: {SPEC} is damaged (it fails its digest); "
                             "start the figure again in a new folder")
    return spec


@functools.lru_cache(maxsize=None)
def _task(name):
    """The task a program's settings are checked against, built once per figure command (a
    suite's programs share their tasks, and a Playground env takes seconds to build); only
    read here: each run builds its own."""
    return cli.make_env(name)


def program_args(panel, program, spec, devices, no_progress):
    """The ``RunConfig`` of one program of the panel, scaled and fully checked."""
    # figures from before --physics ran on MJX
    settings = dict(program.settings, **({"env": spec["env"]} if spec.get("env") else {}))
    args = cli.settings_namespace(**settings, methods=list(program.methods),
                                  seeds=spec["seeds"], seed=spec.get("seed", 0),
                                  devices=devices, no_progress=no_progress,
                                  physics=spec.get("physics", "mjx"))  # None: the task's
    env = _task(args.env)
    sets = spec.get("set", {})
    for k, v in sets.items():
        setattr(args, k, v)
    cli.fill_defaults(args, env)  # scaled before the checks: the scaled steps must divide
    if "steps" not in sets:
        args.steps = panels.scaled_steps(args.steps, args.eval_every, spec["scale"])
    if "ppo_steps" not in sets:
        args.ppo_steps = panels.scaled_steps(args.ppo_steps, args.ppo_eval_every, spec["scale"])
    cli.check_resolved(args, env, list(program.grid))
    return config.freeze(args)


def programs_of(panel, spec):
    progs = parts.select(panel.programs, spec.get("curves"))  # None: the whole panel
    if panel.ppo and spec["ppo"]:
        default = progress.GridPoint(None, 1.0, 1.0, 0.0)
        progs.append(panels.Program("ppo", dict(env=panel.env), (default,), ("ppo",)))
    return progs


def check_processes(panel, spec):
    cluster.one_process_ppo(cluster.count() > 1, panel.ppo and spec["ppo"], "add --no-ppo")


# ------------------------------------------------------------------------- running
def run_figure(panel, spec, out, devices, no_progress):
    progs = programs_of(panel, spec)
    plan = [(p, program_args(panel, p, spec, devices, no_progress)) for p in progs]
    total = sum(progress.model_steps_total(a, list(p.grid)) for p, a in plan)
    from harness import runner
    from tqdm import tqdm
    bar = tqdm(total=total / 1e6, unit="M model steps", desc=panel.name,
               disable=no_progress or not cluster.is_main(),
               dynamic_ncols=True, smoothing=0.1, bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} "
               "{unit} [{elapsed}<{remaining}{postfix}]")
    finished = {}
    try:
        for p, args in plan:
            sub = os.path.join(out, p.name)
            bar.set_postfix_str(p.name, refresh=True)
            if os.path.isdir(sub) and store.sealed(sub)[0]:
                finished[p.name] = figure_report.load_run(sub)
                bar.update(progress.model_steps_total(args, list(p.grid)) / 1e6)
                continue
            session = _open(p, args, sub, out, bar, no_progress)
            runner.install_signal_handlers(session)
            runner.run_methods(session)
            runner.finish(session)
            finished[p.name] = figure_report.load_run(sub)
    finally:
        bar.close()
    return plan, finished


def redraw(out):
    """Rewrites a finished figure's files from its programs' sealed run folders with the report
    code of this checkout (a fixed or changed plot, without running the figure again)."""
    if not os.path.isdir(out):
        raise cli.UsageError(f"--redraw {out}: no such folder")
    spec = read_spec(out, "--redraw")  # then every program must have finished (sealed)
    panel = panels.PANELS[spec["name"]]
    plan = [(p, program_args(panel, p, spec, spec.get("devices"), True))
            for p in programs_of(panel, spec)]
    finished = {}
    for p, _ in plan:
        sub = os.path.join(out, p.name)
        ok, why = store.sealed(sub) if os.path.isdir(sub) else (False, "its folder is missing")
        if not ok:
            raise cli.UsageError(f"--redraw {out}: program {p.name}: {why} (a results/ copy "
                                 "keeps only the figure's own files: redraw the run folder)")
        finished[p.name] = figure_report.load_run(sub)
    return figure_report.write(panel, spec, plan, finished, out)


def merge(folders, out=None, curves=None):
    """Builds the figure that the finished parts in ``folders`` make together in ``out``
    (default runs/fig-NAME-<time>) from their sealed program files only (harness/parts.py);
    (its results, out). ``curves``: --curves' text, the curves to keep (None: all)."""
    specs = []
    for f in folders:
        if not os.path.isdir(f):
            raise cli.UsageError(f"--merge {f}: no such folder")
        spec = read_spec(f, "--merge")
        ok, why = store.sealed(f)
        if not ok:
            raise cli.UsageError(f"--merge {f}: not a finished figure ({why})")
        if spec.get("name") not in panels.PANELS:
            raise cli.UsageError(f"--merge {f}: unknown panel {spec.get('name')!r}")
        specs.append(spec)
    if len(set(map(os.path.realpath, folders))) < len(folders):
        raise cli.UsageError("--merge: a folder is named twice")
    panel = panels.PANELS[specs[0]["name"]]
    out = out or store.default_out(f"fig-{panel.name}")
    store.check_out(out)
    all_labels = parts.labels(panel.programs)
    ran = None
    if curves is not None:
        ran = [s.get("curves") or all_labels for s in specs]
        specs = parts.narrow(specs, folders, parts.parse_curves(curves, panel.programs),
                             all_labels)
    spec = parts.merged_spec(specs, folders, all_labels, panel.ppo)
    if ran is not None:  # what each part ran, beside the curves taken from it
        for entry, labels in zip(spec["parts"], ran):
            entry["ran"] = labels
    plan = [(p, program_args(panel, p, spec, spec.get("devices"), True))
            for p in programs_of(panel, spec)]
    finished = {}
    for p, _ in plan:
        loaded = [(f, lp) for f in folders
                  if (lp := parts.load_part_program(f, p.name)) is not None]
        if not loaded:
            raise cli.UsageError(f"--merge: no part has program {p.name}'s folder (a results/ "
                                 "copy must keep its program folders)")
        finished[p.name] = (parts.merge_seed_program(p, loaded, narrowed=curves is not None)
                            if parts.by_seeds(specs) else parts.merge_program(p, loaded))
    store.prepare_out(out)  # checked: earlier results are never overwritten
    store.write_atomic(os.path.join(out, SPEC), spec_text(spec))
    for name, (res, rows) in finished.items():
        parts.write_program(os.path.join(out, name), res, rows, narrowed=curves is not None)
    return figure_report.write(panel, spec, plan, finished, out), out


def _open(program, args, sub, out, bar, no_progress):
    from harness import runner
    on_units = lambda n: bar.update(n / 1e6)
    common = dict(script="figures.py", show_bars=False, on_units=on_units, resume_root=out)
    cluster.barrier("program-start")  # every process looks at the folder as it is now
    store.claim(sub, "program folder")  # also against a run.py --resume of this program alone
    # a program's settings are the figure's: with no checkpoint that passes its digest (e.g.
    # killed between orbax's finalise and the digest) it begins again, the bad ones kept aside
    step = store.newest_good_checkpoint(
        sub, f"figures.py: program {program.name}", none_ok=True,
        damaged=os.path.join(out, "damaged-checkpoints", program.name))
    if step is not None:
        session = runner.resume_run(sub, devices=args.devices, no_progress=no_progress,
                                    step=step, **common)
        bar.update(progress.model_steps_done(session.args, session.grid, session.prog) / 1e6)
        return session
    if os.path.isdir(sub):  # started but nothing saved: begin it again
        if cluster.is_main():
            shutil.rmtree(sub)
    return runner.open_run(args, list(program.grid), sub, **common)


def main(argv=None) -> int:
    """Bad input anywhere, before the run or from a program's checkpoints: one line, exit 2."""
    return errors.guard("figures.py", _main, argv)


def _main(argv) -> int:
    if list(argv) in (["-h"], ["--help"]):
        print(overview())
        return 0
    mode, args = parse_args(argv)
    return {"list": do_list, "table": do_table, "merge": do_merge, "redraw": do_redraw,
            "run": do_run, "resume": do_run, "status": do_status}[mode](args, canonical(argv))


def do_list(args, argv) -> int:
    try:
        print_list()
    except BrokenPipeError:  # e.g. piped into head: the reader has what it wanted
        sys.stderr.close()
    return 0


def do_table(args, argv) -> int:
    if not os.path.exists(os.path.join(args.dir, SPEC)):  # e.g. a run.py run's folder
        raise cli.UsageError(f"--table {args.dir}: no {SPEC} (not a figure folder; run.py "
                             "prints its own table at the end, and its results.json keeps it)")
    try:  # load_run checks the SHA256SUMS (once) before reading
        results, rows = figure_report.load_run(args.dir)
    except RuntimeError as e:
        raise cli.UsageError(f"--table {e}") from None
    print(figure_report.markdown(results), end="")
    kind = getattr(panels.PANELS.get(results["figure"]), "kind", None)
    if kind == "hk-grid":
        print("\n" + figure_report.hk_markdown(results), end="")
    if kind == "suite":
        print("\n" + figure_report.suite_markdown(results), end="")
    if args.every:
        print("\n" + figure_report.validation_markdown(results, rows, args.every), end="")
    return 0


def do_status(args, argv) -> int:
    from harness import status  # reads checkpoints: orbax and JAX, once the input is checked
    folder = args.dir.rstrip("/") or args.dir
    if os.path.exists(os.path.join(folder, SPEC)):
        spec = read_spec(folder, "status")
        panel = panels.PANELS[spec["name"]]
        progs = programs_of(panel, spec)
        done = store.sealed(folder)[0]
        part = f", a part ({spec['curves']})" if spec.get("curves") else ""
        seeds = parts.seed_range(spec)
        seeds = f"seed {seeds[0]}" if len(seeds) == 1 else f"seeds {seeds[0]}-{seeds[-1]}"
        lines = [f"# {folder}: figure {panel.name} ({panel.paper}), scale {spec['scale']:g}, "
                 f"{seeds}, {len(progs)} program(s){part}; "
                 + ("finished" if done else "not finished"), ""]
        for p in progs:
            lines += status.describe(os.path.join(folder, p.name), f"program {p.name}")
    elif os.path.isdir(os.path.join(folder, "checkpoints")) or os.path.exists(
            os.path.join(folder, "results.json")):
        lines = [f"# {folder}: a run.py run", ""] + status.describe(folder, "run")
    else:
        raise cli.UsageError(f"status {args.dir}: neither a figure's folder ({SPEC}) nor a run's "
                             "(checkpoints/ or results.json)")
    print("\n".join(lines).rstrip())
    return 0


def do_merge(args, argv) -> int:
    results, out = merge(args.dirs, args.out, args.curves)
    left = results.get("curves")
    print(f"merged {len(args.dirs)} parts into {out}/ ({len(results['summary'])} curves"
          + (f"; still a part: {', '.join(left)}" if left else "; the whole panel") + ")")
    return 0


def do_redraw(args, argv) -> int:
    results = redraw(args.dir)
    print(f"rewrote figure.png, results.json and curves.csv in {args.dir}/ "
          f"({len(results['summary'])} curves)")
    return 0


def do_run(args, argv) -> int:
    """A new figure (run) or an interrupted one (resume): its programs one after another."""
    resuming = argv[0] == "resume"
    cluster_cfg = cluster.check(args, resuming)
    cluster.one_process_ppo(cluster_cfg is not None, not resuming and not args.no_ppo
                            and panels.PANELS[args.name].ppo, "add --no-ppo")
    if cluster_cfg is not None and not cluster.is_child():
        return cluster.supervise("figures.py", os.path.abspath(__file__), argv,
                                 args.dir if resuming else args.out)
    from harness import runner  # JAX, MuJoCo and the tasks: only once the input is checked
    runner.start_jax(args.devices, cluster_cfg)
    if resuming:
        out = args.dir
        store.claim(out)  # before any checkpoint is read, or moved aside
        spec = read_spec(out)
        if store.sealed(out)[0]:
            raise cli.UsageError(f"--resume {out}: that figure has finished (results.json exists)")
        panel = panels.PANELS[spec["name"]]
        check_processes(panel, spec)
    else:
        panel = panels.PANELS[args.name]
        spec = {"name": panel.name, "scale": args.scale, "seeds": args.seeds,
                "seed": args.seed,  # the first seed (figures from before it: 0)
                "ppo": not args.no_ppo, "set": args.set, "devices": args.devices,
                "physics": args.physics,  # None: each task's default
                "env": args.env}  # None: the panel's own task
        if args.curves is not None:  # a part of the figure (--merge)
            spec["curves"] = args.curves
        check_processes(panel, spec)
        for p in programs_of(panel, spec):  # every check before anything compiles
            program_args(panel, p, spec, args.devices, args.no_progress)
        out = args.out or store.default_out(f"fig-{panel.name}")
        store.check_out(out)
        cluster.barrier("figure-out-checked")
        if cluster.is_main():
            store.prepare_out(out)
            store.write_atomic(os.path.join(out, SPEC), spec_text(spec))
        cluster.barrier("figure-out-made")

    t0 = time.perf_counter()
    try:
        # a resumed figure keeps its own device count unless --devices says otherwise
        devices = args.devices if args.devices is not None else spec.get("devices")
        plan, finished = run_figure(panel, spec, out, devices, args.no_progress)
        results = figure_report.write(panel, spec, plan, finished, out) \
            if cluster.is_main() else None
    except runner.Stop as e:
        print(f"figures.py: {e}", file=sys.stderr)
        return e.code
    except cli.UsageError:  # a program's checkpoints that cannot be resumed: main's one line
        raise
    except Exception as e:
        print(f"figures.py: {runner.failure_line(None, e)}; the finished programs and the "
              f"checkpoints are in {out}; resume with: python experiments/figures.py resume {out}",
              file=sys.stderr)
        runner.exit_now(1)
    if cluster.is_main():
        figure_report.print_summary(results, out, time.perf_counter() - t0)
    return 0


if __name__ == "__main__":
    sys.exit(cluster.leave(main()))
