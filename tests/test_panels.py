"""experiments/figures.py without running a figure: every panel builds and passes the input
checks, bad input is one line, the grid program compiles once for all its traced values, and the
Fig. 2g table. (A figure run end to end, killed and resumed, redrawn: test_figures.py.)"""

import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FIG = os.path.join(ROOT, "experiments", "figures.py")
sys.path.insert(0, os.path.join(ROOT, "experiments"))

from harness import cli, panels, progress, runner  # noqa: E402
import commands  # noqa: E402


def _run(*args):
    return subprocess.run([sys.executable, FIG, *args], capture_output=True, text=True,
                          timeout=900, env=commands.env())


@pytest.mark.slow  # builds every panel's programs, or compiles a grid program
@pytest.mark.parametrize("name", sorted(panels.PANELS))
@pytest.mark.parametrize("scale", [1.0, 0.05])
def test_every_panel_builds_and_passes_the_input_checks(name, scale):
    import figures
    panel = panels.PANELS[name]
    spec = {"name": name, "scale": scale, "seeds": 3, "ppo": True, "set": {}}
    progs = figures.programs_of(panel, spec)
    assert len({p.name for p in progs}) == len(progs)
    for p in progs:
        args = figures.program_args(panel, p, spec, None, True)
        assert args.steps % args.eval_every == 0 and args.steps >= args.eval_every
        if scale == 1.0:
            assert args.steps == (100_000 if panel.env in ("cartpole", "playground") else 75_000)
        for point in p.grid:
            assert 0.0 <= point.lambda_final <= point.lambda_0 <= 1.0


def test_a_set_validation_interval_is_checked_against_the_scaled_steps():
    """--scale 0.16 of peg's 75k steps with --set eval_every=6000 is 12k steps validated every
    6k: the interval must divide the scaled steps, not the paper's (75000 % 6000 != 0)."""
    import figures
    from harness.errors import UsageError
    panel = panels.PANELS["adaptive-lambda-peg"]
    for program in panel.programs:
        spec = {"name": panel.name, "scale": 0.16, "seeds": 1, "ppo": False,
                "set": {"eval_every": 6000}}
        args = figures.program_args(panel, program, spec, None, True)
        assert (args.steps, args.eval_every) == (12_000, 6000)
    spec["set"] = {"steps": 12_000, "eval_every": 5000}  # a given step count is checked as given
    with pytest.raises(UsageError, match=r"--eval-every \(5000\) must divide --steps \(12000\)"):
        figures.program_args(panel, panel.programs[0], spec, None, True)


@pytest.mark.slow  # a subprocess run or a learning check
def test_list_and_bad_input():
    r = _run("--list")
    assert r.returncode == 0 and "fixed-lambda" in r.stdout and "Fig. 2g" in r.stdout
    for args, words in [(["nope"], "unknown panel"), (["decay-h32", "--scale", "0"], "--scale"),
                        (["decay-h32", "--set", "horizon=3"], "KEY one of"),
                        (["decay-h32", "--set", "steps=-5"], "must be in [1, "),
                        ([], "name a panel"),
                        (["fixed-lambda", "--no-ppo", "--curves", "λ=0.3"], "unknown curve 'λ=0.3'"),
                        (["fixed-lambda", "--curves", "λ=0.9"], "add --no-ppo"),
                        (["--merge", "a", "--table", "b"], "one mode at a time"),
                        (["--merge", "a", "--seeds", "2"], "drop --seeds 2"),
                        (["--merge", "a", "--scale", "0.5"], "drop --scale"),
                        (["--table", "a", "--out", "b"], "drop --out"),
                        (["table", "a", "--out", "b"], "drop --out"),
                        (["table", os.path.join(ROOT, "results", "adaptive-h32-20k-3seeds")],
                         "not a figure folder; run.py prints"),
                        (["decay-h32", "--resume", "a"], "drop the panel name"),
                        (["run", "decay-h32", "--every", "8"], "drop --every"),
                        (["resume", "nosuch"], "no such folder"),
                        (["status", "nosuch"], "neither a figure's folder")]:
        r = _run(*args)
        assert r.returncode == 2 and words in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_the_earlier_figure_flags_are_aliases_of_the_modes():
    """Every form the README and docs show keeps working: a mode flag names its mode, a panel
    name alone is ``run``; each mode then parses only its own flags."""
    import figures
    cases = {("--list",): ["list"],
             ("--table", "d", "--every", "8000"): ["table", "d", "--every", "8000"],
             ("--table=d",): ["table", "d"],
             ("--merge", "a", "b", "--out", "c"): ["merge", "a", "b", "--out", "c"],
             ("--resume", "d", "--no-progress"): ["resume", "d", "--no-progress"],
             ("--redraw", "d"): ["redraw", "d"],
             ("decay-h32", "--scale", "0.2"): ["run", "decay-h32", "--scale", "0.2"],
             ("table", "d"): ["table", "d"], (): ["run"]}
    for argv, mode_form in cases.items():
        assert figures.canonical(list(argv)) == mode_form, argv
    mode, args = figures.parse_args(["--merge", "a", "b", "--out", "c"])
    assert mode == "merge" and args.dirs == ["a", "b"] and args.out == "c"
    mode, args = figures.parse_args(["--table", "d", "--every", "8000"])
    assert (mode, args.dir, args.every) == ("table", "d", 8000)
    mode, args = figures.parse_args(["decay-h32", "--scale", "0.2", "--no-ppo",
                                     "--set", "steps=40"])
    assert (mode, args.name, args.scale, args.no_ppo, args.set) == \
        ("run", "decay-h32", 0.2, True, {"steps": 40})
    assert set(figures.build_parsers()) == set(figures.MODES)


def test_a_part_keeps_only_its_curves_and_the_programs_that_have_them():
    import figures
    from harness import parts
    panel = panels.PANELS["horizon"]
    chosen = parts.parse_curves("λ 1->0.75", panel.programs)
    assert chosen == ["λ 1→0.75"]
    progs = figures.programs_of(panel, {"name": "horizon", "ppo": False, "curves": chosen})
    assert [(p.name, [g.label for g in p.grid]) for p in progs] == [("h64", ["λ 1→0.75"])]
    both = parts.parse_curves("λ 1→0.75, lambda=1", panel.programs)  # panel order, not asked
    assert both == ["λ=1", "λ 1→0.75"]
    assert len(figures.programs_of(panel, {"ppo": False, "curves": both})) == 4
    assert figures.programs_of(panel, {"ppo": False}) == list(panel.programs)


def test_parts_by_seeds_must_be_one_run_of_consecutive_disjoint_seeds():
    from harness import parts
    from harness.cli import UsageError
    spec = lambda seed, seeds, **kw: dict({"name": "peg", "scale": 1.0, "ppo": False, "set": {},
                                           "physics": None, "env": None, "seed": seed,
                                           "seeds": seeds}, **kw)
    old = {k: v for k, v in spec(0, 1).items() if k != "seed"}  # a figure from before --seed
    merged = parts.merged_spec([old, spec(1, 2)], ["a", "b"], ["k100-h20"])
    assert (merged["seed"], merged["seeds"]) == (0, 3)
    assert [p["seeds"] for p in merged["parts"]] == [[0], [1, 2]]
    for specs, words in [([spec(0, 1), spec(2, 1)], "no part has seed 1"),
                         ([spec(0, 2), spec(1, 1)], "seed 1 is in both"),
                         ([spec(0, 1), spec(1, 1, scale=0.5)], "scale"),
                         ([spec(0, 1), spec(1, 1, curves=["a"])], "curves")]:
        with pytest.raises(UsageError, match=words):
            parts.merged_spec(specs, ["a", "b"], ["k100-h20"])
    with pytest.raises(UsageError, match="runs PPO"):  # where the panel draws it
        parts.merged_spec([spec(0, 1, ppo=True), spec(1, 1, ppo=True)], ["a", "b"], ["k"], True)
    assert not parts.by_seeds([old, spec(0, 1, curves=["a"])])  # by curves: the same seeds


def test_merge_by_seeds_recomputes_each_methods_summary_over_all_seeds():
    from harness import parts, report
    program = panels.PANELS["peg"].programs[0]

    def part(seeds, rewards, invalid):
        rows = [{"method": m, "seed": s, "env_step": float(st), "reward": rewards[m][i][j],
                 "success_rate": 0.5} for m in rewards for i, s in enumerate(seeds)
                for j, st in enumerate([0] if m != "mpq" else [0, 3000])]
        methods = {m: report.summarize(m, rewards[m], [0] if m != "mpq" else [0, 3000],
                                       [[0.5] * len(rewards[m][0])] * len(seeds),
                                       **({"all_invalid_planning_steps": invalid}
                                          if m == "mpq" else {"planner_bias": 0.0}))
                   for m in rewards}
        return {"methods": methods, "timing": {"mpq_run_s": 10.0},
                "config": {"seeds": len(seeds), "seed": seeds[0]}}, rows

    a = part([0], {"mppi-true": [[-70.0]], "mpq": [[-200.0, -190.0]]}, 2.0)
    b = part([1, 2], {"mppi-true": [[-72.0], [-74.0]], "mpq": [[-200.0, -180.0], [-200.0, -170.0]]},
             1.0)
    res, rows = parts.merge_seed_program(program, [("A", a), ("B", b)])
    m = res["methods"]
    assert m["mpq"]["per_seed_final"] == [-190.0, -180.0, -170.0]
    assert m["mpq"]["final_mean"] == pytest.approx(-180.0)
    assert m["mpq"]["final_se"] == pytest.approx(10.0 / 3 ** 0.5)
    assert m["mpq"]["curve_mean"] == pytest.approx([-200.0, -180.0])
    assert m["mpq"]["all_invalid_planning_steps"] == 3.0
    assert m["mppi-true"]["final_mean"] == pytest.approx(-72.0) and m["mppi-true"]["planner_bias"] == 0.0
    assert m["mpq"]["success_final_mean"] == 0.5
    assert (res["config"]["seeds"], res["config"]["seed"], res["timing"]["mpq_run_s"]) == (3, 0, 20.0)
    assert [(r["method"], r["env_step"], r["seed"]) for r in rows][:5] == [
        ("mppi-true", 0.0, 0), ("mppi-true", 0.0, 1), ("mppi-true", 0.0, 2), ("mpq", 0.0, 0),
        ("mpq", 0.0, 1)]
    assert res["mpq_from"] == ["A", "B"] and [p["seed"] for p in res["parts"]] == [0, 1]


def test_merge_curves_narrows_parts_by_seeds_to_the_named_curves():
    """merge --curves: a part that swept more curves gives only the named ones (its other
    methods' rows dropped); a later part by seeds that lacks a named curve is refused."""
    from harness import parts, report
    from harness.cli import UsageError
    program = panels.PANELS["peg"].programs[0]  # its grid: λ 1→0.85

    def part(seeds, methods):
        rows = [{"method": m, "seed": s, "env_step": 0.0, "reward": -100.0 - s,
                 "success_rate": 0.0} for m in methods for s in seeds]
        return {"methods": {m: report.summarize(m, [[-100.0 - s] for s in seeds], [0])
                            for m in methods},
                "timing": {}, "config": {"seeds": len(seeds), "seed": seeds[0]}}, rows

    a = part([0], ["mppi-true", "mpq:λ 1→0.85", "mpq:λ 1→0.5"])
    b = part([1, 2], ["mppi-true", "mpq:λ 1→0.85"])
    res, rows = parts.merge_seed_program(program, [("A", a), ("B", b)], narrowed=True)
    assert list(res["methods"]) == ["mppi-true", "mpq:λ 1→0.85"]
    assert res["methods"]["mpq:λ 1→0.85"]["per_seed_final"] == [-100.0, -101.0, -102.0]
    assert {r["method"] for r in rows} == {"mppi-true", "mpq:λ 1→0.85"} and len(rows) == 6
    with pytest.raises(UsageError, match="has the methods"):  # not narrowed: they differ
        parts.merge_seed_program(program, [("A", a), ("B", b)])
    spec = lambda seed, seeds, curves: {"name": "x", "seed": seed, "seeds": seeds,
                                        "curves": curves}
    labels = ["λ 1→0.85", "λ 1→0.5"]
    narrowed = parts.narrow([spec(0, 1, None), spec(1, 2, ["λ 1→0.85"])], ["A", "B"],
                            ["λ 1→0.85"], labels)
    assert [s["curves"] for s in narrowed] == [["λ 1→0.85"], ["λ 1→0.85"]]
    with pytest.raises(UsageError, match="B did not run λ 1→0.5"):
        parts.narrow([spec(0, 1, None), spec(1, 2, ["λ 1→0.85"])], ["A", "B"], labels, labels)
    with pytest.raises(UsageError, match="B ran none of λ 1→0.5"):
        parts.narrow([spec(0, 1, None), spec(1, 2, ["λ 1→0.85"])], ["A", "B"], ["λ 1→0.5"],
                     labels)


def test_merge_matches_each_parts_biased_baseline_by_its_bias():
    """Fig. 2c in two parts of one b each: each part's "mppi-biased" (its only b) becomes the
    merged figure's "mppi-biased:b=..." of that b; MPPI-true comes from the first part."""
    from harness import parts, report
    program = parts.select(panels.PANELS["bias"].programs, ["b=-0.9", "b=-0.7"])[0]

    def part(b, true_reward):
        methods = {"mppi-true": report.summarize("MPPI (true model)", [[true_reward]] * 3, [0],
                                                 planner_bias=0.0),
                   "mppi-biased": report.summarize("MPPI (biased model)", [[b * 100]] * 3, [0],
                                                   planner_bias=b),
                   f"mpq:b={b:g}": report.summarize(f"MPQ(λ), b={b:g}",
                                                    [[-300.0, b * 10]] * 3, [0, 4])}
        rows = [{"method": m, "seed": s, "env_step": 0.0, "reward": 1.0}
                for m in methods for s in range(3)]
        return {"methods": methods, "timing": {"mpq_run_s": 10.0}, "config": {}}, rows

    res, rows = parts.merge_program(program, [("A", part(-0.9, -170.0)), ("B", part(-0.7, -171.0))])
    assert list(res["methods"]) == ["mppi-true", "mppi-biased:b=-0.9", "mppi-biased:b=-0.7",
                                    "mpq:b=-0.9", "mpq:b=-0.7"]
    m = res["methods"]
    assert m["mppi-true"]["final_mean"] == -170.0  # the first part's
    assert m["mppi-biased:b=-0.7"]["final_mean"] == pytest.approx(-70.0)
    assert m["mppi-biased:b=-0.7"]["label"] == "MPPI (biased model), b = -0.7"
    assert m["mpq:b=-0.7"]["final_mean"] == pytest.approx(-7.0)
    assert [p["final_mean"]["mppi-true"] for p in res["parts"]] == [-170.0, -171.0]
    assert res["baselines_from"] == ["A", "A", "B"] and res["timing"]["mpq_run_s"] == 20.0
    assert res["sample_efficiency"]["mpq:b=-0.7"] == 4  # -7 is within 10% of -170
    assert [r["method"] for r in rows].count("mppi-true") == 3  # once, not from both parts
    assert sum(r["method"] == "mppi-biased:b=-0.7" for r in rows) == 3
    assert [g["label"] for g in res["config"]["grid"]] == ["b=-0.9", "b=-0.7"]


def test_steps_to_ten_percent_is_undefined_where_mppi_true_does_not_beat_the_start():
    """A DMC task true-model MPPI scores 0 on: every reward is within 10% of 0, so "steps to
    10%" must not read 0; where MPPI-true does beat the start, the first step within 10%."""
    from harness import report

    def method(final, steps, curve):
        return {"final_mean": final, "curve_steps": steps, "curve_mean": curve}

    steps = [0, 10, 20]
    eff = report.sample_efficiency({"mppi-true": method(0.0, [0], [0.0]),
                                    "mpq": method(530.0, steps, [0.0, 200.0, 530.0])})
    assert eff["mpq"].startswith("undefined")
    eff = report.sample_efficiency({"mppi-true": method(-100.0, [0], [-100.0]),
                                    "mpq": method(-95.0, steps, [-200.0, -109.0, -95.0]),
                                    "mpq-slow": method(-150.0, steps, [-200.0, -180.0, None])})
    assert eff["threshold"] == pytest.approx(-110.0)
    assert eff["mpq"] == 10 and eff["mpq-slow"] == "not reached"


def test_protocol_line_of_a_panel_beyond_the_paper_does_not_claim_the_papers():
    from harness import figure_report
    full = {"scale": 1.0, "set": {}, "env": None}
    assert figure_report.scale_note(full, 100_000, 100_000) == "the paper's protocol"
    own = figure_report.scale_note(full, 100_000, 100_000, in_paper=False)
    assert "paper's protocol" not in own.replace("no protocol of the paper's", "")
    reduced = figure_report.scale_note(dict(full, scale=0.1), 100_000, 10_000, in_paper=False)
    assert reduced.startswith("REDUCED SCALE x0.1: 10,000 of the panel's own 100,000")


@pytest.mark.slow  # builds every panel's programs, or compiles a grid program
def test_grid_program_compiles_once_for_all_traced_values():
    """One jitted block program serves any λ0, λF, b of a grid of the same size."""
    import mpqjax.envs as envs
    from mpqjax import train
    env = envs.make("cartpole")
    args = cli.settings_namespace(horizon=4, particles=8, steps=4, eval_every=2,
                                  eval_episodes=2, episode_length=5, batch_size=4, seeds=2,
                                  methods=["mpq"], devices=1)
    cli.resolve(args, env)
    grid_a = [progress.GridPoint("a", 1.0, 0.8, -0.5), progress.GridPoint("b", 0.9, 0.9, -0.3)]
    grid_b = [progress.GridPoint("c", 0.7, 0.5, 0.2), progress.GridPoint("d", 1.0, 1.0, -0.7)]
    s = runner.build_program(args, env, grid_a)
    trainer = train.make_train(env, s.cfg)
    block = jax.jit(jax.vmap(trainer.train_block, (0, 0, None, None)))
    state = jax.vmap(trainer.init)(s.keys, s.hp)
    _, m_a = block(state, s.hp, s.starts, jnp.bool_(True))
    s2 = runner.build_program(args, env, grid_b)
    _, m_b = block(state, s2.hp, s2.starts, jnp.bool_(True))
    assert block._cache_size() == 1  # the second grid compiled nothing
    lam_a, lam_b = jax.device_get(m_a.eval_lambda), jax.device_get(m_b.eval_lambda)
    # trajectories are (grid point, seed): λ after 2 of 4 steps, λ0 / (1 + κ√2), per point
    want_a = [1.0 / (1 + (1 / 0.8 - 1) / 2 * 2 ** 0.5)] * 2 + [0.9] * 2
    want_b = [0.7 / (1 + (0.7 / 0.5 - 1) / 2 * 2 ** 0.5)] * 2 + [1.0] * 2
    assert lam_a == pytest.approx(want_a, rel=1e-5) and lam_b == pytest.approx(want_b, rel=1e-5)


def test_hk_grid_table_puts_each_program_in_its_cell():
    from harness import figure_report
    summary = []
    for h, k in [(1, 10), (1, 30), (64, 10), (64, 30)]:
        for lam in (1.0, 0.8):
            summary.append(dict(method=f"mpq:λ={lam:g}", horizon=h, particles=k,
                                grid=dict(lambda_0=lam), best_mean=-h * k - lam, best_se=0.5))
        summary.append(dict(method="mppi-biased", horizon=h, particles=k, final_mean=-7.0 * h))
        summary.append(dict(method="mppi-true", horizon=h, particles=k, final_mean=None))
    lines = figure_report.hk_markdown({"summary": summary}).splitlines()
    assert lines[0].startswith("| H: best λ = 1 / best λ = 0.8 / MPPI biased / MPPI true |")
    assert lines[0].endswith("| K = 10 | K = 30 |") and len(lines) == 4
    assert lines[3] == ("| H = 64 | -641.0 ± 0.5 / -640.8 ± 0.5 / -448.0 / n/a "
                        "| -1921.0 ± 0.5 / -1920.8 ± 0.5 / -448.0 / n/a |")


def test_validation_table_means_each_curve_over_seeds():
    from harness import figure_report
    summary = [dict(program="h8", method="mpq:λ=1", label="MPQ(λ), λ=1"),
               dict(program="h64", method="mpq:λ=1", label="MPQ(λ), λ=1")]
    rows = [dict(program="h8", method="mppi-true", seed=0, env_step=0.0, reward=-1.0)]
    for seed in (0, 1, 2):
        for step in (0, 4000, 8000, 12000, 14000):
            rows.append(dict(program="h8", method="mpq:λ=1", seed=seed, env_step=float(step),
                             reward=-(step / 1000) - seed))
        for step in (0, 8000):  # a curve with fewer validations: blank cells
            rows.append(dict(program="h64", method="mpq:λ=1", seed=seed, env_step=float(step),
                             reward=float(seed * step)))
    lines = figure_report.validation_markdown({"summary": summary}, rows, 8000).splitlines()
    assert lines[0] == "| curve | 0 | 8k | 14k |"  # every 8k, and the last validation
    assert lines[2] == "| h8: MPQ(λ), λ=1 | -1.0 | -9.0 | -15.0 |"  # seeds 0, 1, 2 averaged
    assert lines[3] == "| h64: MPQ(λ), λ=1 | 0.0 | 8000.0 |  |"
    assert len(lines) == 4  # baselines are not learning curves


def test_off_scale_bottom_cuts_only_isolated_outliers():
    from harness import report
    curves = [-677.0, -457.0, -300.0, -171.5, -120.0, -96.0]
    # one seed collapsing at one validation (Fig. 2a, λ = 0.6, 28k): cut, just below the rest
    bottom = report.off_scale_bottom(curves + [-2722.0])
    assert bottom == pytest.approx(-677.0 - 0.12 * (677.0 - 96.0))
    # two isolated points both go, the lowest first
    assert report.off_scale_bottom(curves + [-2722.0, -9000.0]) == bottom
    # nothing isolated: the whole range stays (a start at -677 is data, not an outlier)
    assert report.off_scale_bottom(curves) is None
    # a diverged curve that stays low is many low points close together: it stays in range
    assert report.off_scale_bottom(curves + [-5e4, -5.1e4, -5.2e4]) is None
    assert report.off_scale_bottom([-1e4, -1.0]) is None  # too few points to judge


def test_the_dmc_suite_tabulates_and_draws_beside_the_published_curves(tmp_path):
    """Two tasks of the suite from made-up finished runs: one table row per task with our
    methods at H = 8 and 32 and the published numbers at 100k of their agent steps (TD-MPC2's
    cartpole-swingup: 839.4 ± 24.9, the number its repository's csv gives over its 3 seeds), and
    a figure with a panel per task and the normalised-score bars."""
    import types
    from harness import figure_report, parts, published, report
    panel = panels.PANELS["dmc"]
    progs = parts.select(panel.programs, ["cartpole-swingup", "reacher-hard"])
    assert [p.name for p in progs] == ["cartpole-swingup-h8", "cartpole-swingup-h32",
                                       "reacher-hard-h8", "reacher-hard-h32"]
    plan, finished = [], {}
    for i, p in enumerate(progs):
        args = types.SimpleNamespace(horizon=int(p.name.rsplit("-h", 1)[1]), particles=60,
                                     eval_episodes=10, env=p.settings["env"])
        plan.append((p, args))
        methods = {"mppi-true": report.summarize("MPPI (true model)", [[500.0 + i]] * 3, [0],
                                                 planner_bias=0.0),
                   "mppi-biased": report.summarize("MPPI (biased model)", [[100.0]] * 3, [0],
                                                   planner_bias=-0.5)}
        rows = []
        if "mpq" in p.methods:
            curve = [[10.0, 400.0, 700.0 + s] for s in range(3)]
            methods["mpq:" + p.grid[0].label] = report.summarize(
                "MPQ(λ), " + p.grid[0].label, curve, [0, 50000, 100000])
            rows = [{"method": "mpq:" + p.grid[0].label, "seed": s, "env_step": st,
                     "reward": curve[s][j]} for s in range(3)
                    for j, st in enumerate([0, 50000, 100000])]
        finished[p.name] = ({"methods": methods}, rows)
    results = {"summary": figure_report.summary_rows(plan, finished), "steps": 100000,
               "protocol": "made up", "seeds": 3, "physics": "mjx", "env": "playground"}
    text = figure_report.suite_markdown(results)
    lines = text.splitlines()
    assert lines[0].startswith("| task | MPQ(λ), H = 8 | MPPI true, H = 8 | MPPI biased, H = 8 "
                               "| MPPI true, H = 32 | MPPI biased, H = 32 | TD-MPC2")
    swing = next(l for l in lines if l.startswith("| cartpole-swingup |"))
    assert ("| 701.0 ± 0.6 | 500.0 ± 0.0 | 100.0 ± 0.0 | 501.0 ± 0.0 | 100.0 ± 0.0 | 839.4 ± 24.9 |"
            in swing)
    tdmpc2 = published.summary("cartpole-swingup")["TD-MPC2"]
    assert tdmpc2[0][0] == 100000 and published.control_steps(tdmpc2[0][0]) == 200000
    assert "200,000 control steps" in text
    # a seed whose file has no row at a step: the mean is over the others (DreamerV3's walker
    # seed 3 at 200k), never a None in the sum
    (_, m1, s1), (_, m2, s2) = published.summary("walker-walk")["DreamerV3"]
    assert abs(m1 - (669.2 + 651.8 + 569.4) / 3) < 1e-9 and s1 is not None
    assert abs(m2 - (855.3 + 749.4) / 2) < 1e-9 and abs(s2 - (855.3 - 749.4) / 2) < 1e-9
    path = str(tmp_path / "suite.png")
    figure_report.draw(panel, results, plan, finished, path)
    assert os.path.getsize(path) > 20000


def test_a_suite_of_mjx_and_c_tasks_names_each_tasks_physics():
    """A suite whose tasks run on their own default physics (C MuJoCo for the contact tasks on
    a CPU) says so per task, from results.json's program settings, not the first task's for all."""
    from harness import figure_report
    programs = {"cartpole-swingup-h8": "mjx", "cartpole-swingup-h32": "mjx",
                "cheetah-run-h8": "c", "cheetah-run-h32": "c"}
    results = {"programs": {name: {"settings": {"physics": ph}} for name, ph in programs.items()},
               "summary": [{"program": name, "method": m, "horizon": int(name[-2:].strip("h"))}
                           for name in programs for m in ("mppi-true", "mppi-biased")]}
    tasks = dict(figure_report.suite_tasks(results))
    assert figure_report._task_physics(results, tasks["cartpole-swingup"]) == "mjx"
    assert figure_report._task_physics(results, tasks["cheetah-run"]) == "c"
    del results["programs"]["cheetah-run-h32"]["settings"]["physics"]  # from before the field
    assert figure_report._task_physics(results, tasks["cheetah-run"]) == "c and mjx"


def test_results_name_the_cpu_generation_not_only_its_model_name():
    """Two CPUs called "AMD EPYC" can round differently (XLA picks kernels by vector
    extension): machine.cpu_id holds what tells them apart, read from /proc/cpuinfo."""
    from harness import report
    ident = report.cpu_id()
    if not os.path.exists("/proc/cpuinfo"):
        assert ident == {}
        return
    text = open("/proc/cpuinfo").read()
    if "cpu family" in text:  # x86
        assert ident["cpu family"].isdigit() and ident["model"].isdigit()
        assert set(ident["simd"]) <= set(report.SIMD_FLAGS)
        flags = next(line for line in text.splitlines() if line.startswith("flags")).split()
        assert ("avx2" in ident["simd"]) == ("avx2" in flags)


def test_the_clip_q_suite_is_the_dmc_suite_with_q_clipped():
    """dmc-clip-q changes one setting of the suite's MPQ(λ) programs, nothing else."""
    suite, clipped = panels.PANELS["dmc"], panels.PANELS["dmc-clip-q"]
    assert [p.name for p in suite.programs] == [p.name for p in clipped.programs]
    for a, b in zip(suite.programs, clipped.programs):
        assert (a.grid, a.methods) == (b.grid, b.methods)
        extra = {"clip_q": True} if "mpq" in a.methods else {}
        assert b.settings == {**a.settings, **extra}
