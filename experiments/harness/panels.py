"""Every experiment of the paper as a panel: its settings and value sets, defined here once.

The paper's figures are images we do not have, so each value set is chosen to bracket what its
text states (e.g. Fig. 2a: "λ of 1.0 or 0.95 ... poor performance", "performance also begins to
drop as λ decreases below 0.6", so fixed λ runs from 1.0 down to 0.5 with 0.95 and 0.6 in it).

A panel is a list of programs; a program is one static setting (task, H, K: one compile) with a
grid of traced values (λ0, λF, b) that runs vmapped with the seeds. Settings not named here are
the task's defaults (the paper's tables): cartpole b = -0.5, K = 60, 100k steps, validation every
4k steps on 30 fixed starts of 100 steps, 3 seeds.
"""

from __future__ import annotations

import dataclasses
from typing import Optional

from harness.progress import GridPoint

BASELINES = ("mpq", "mppi-true", "mppi-biased")


@dataclasses.dataclass(frozen=True)
class Program:
    """One compiled setting of a panel: run settings (run.py's dest names) and its grid."""

    name: str
    settings: dict
    grid: tuple
    methods: tuple = BASELINES


@dataclasses.dataclass(frozen=True)
class Panel:
    name: str
    paper: str           # which panel of the paper
    observation: str     # which of observations 1-5 it bears on
    claim: str           # the paper's claim, in one line
    env: str
    programs: tuple
    kind: str = "curves"  # "curves" (reward over training), "hk-grid" (Fig. 2g's plot),
    #                       "suite" (a panel per task, beside published curves)
    ppo: bool = False     # the paper draws PPO's asymptote
    reference: Optional[str] = None  # program whose MPPI baselines are drawn (default: all)

    @property
    def in_paper(self) -> bool:
        """False for a panel beyond the paper (its ``paper`` says so): it has no paper's
        protocol to claim."""
        return not self.paper.startswith("beyond the paper")


def fixed(lam, bias=-0.5):
    return GridPoint(f"λ={lam:g}", lam, lam, bias)


def decay(final, start=1.0, bias=-0.5, label=None):
    return GridPoint(label or f"λ {start:g}→{final:g}", start, final, bias)


def _cartpole(name, horizon, grid, **extra):
    return Program(name, dict(env="cartpole", horizon=horizon, **extra), tuple(grid))


DECAY_FINALS = (0.5, 0.65, 0.75, 0.85, 0.95)
BIASES = (-0.9, -0.7, -0.5, -0.3, 0.5, 1.0)  # Fig. 2c's

PANELS = {p.name: p for p in [
    Panel("fixed-lambda", "Fig. 2a", "O1",
          "with b = -0.5 and H = 64, a wide range of fixed λ beats biased MPPI; λ = 1.0 or 0.95 "
          "is poor, and performance drops again below λ = 0.6",
          "cartpole",
          (_cartpole("h64", 64, [fixed(l) for l in (1.0, 0.95, 0.9, 0.8, 0.7, 0.6, 0.5)]),),
          ppo=True),
    Panel("fixed-vs-decay", "Fig. 2b", "O2",
          "decaying λ from 1.0 to λF converges faster than holding λ fixed",
          "cartpole",
          (_cartpole("h64", 64, [fixed(0.75), fixed(0.85), decay(0.75), decay(0.85)]),),
          ppo=True),
    Panel("bias", "Fig. 2c", "O4",
          "with λ 1.0 → 0.75 at H = 64, MPQ(λ) beats true-model MPPI for a wide range of mass "
          "biases b, converging faster for smaller |b|; for very wrong models it fails or diverges",
          "cartpole",
          (_cartpole("h64", 64, [decay(0.75, bias=b, label=f"b={b:g}") for b in BIASES]),),
          ppo=True),
    Panel("decay-h64", "Fig. 2d", "O2",
          "at H = 64, MPQ(λ) is robust to a wide range of decay rates (λF), reaching true-model "
          "MPPI; decaying too fast or too slow hurts",
          "cartpole",
          (_cartpole("h64", 64, [decay(f) for f in DECAY_FINALS]),), ppo=True),
    Panel("decay-h32", "Fig. 2e", "O2",
          "at H = 32, MPQ(λ) is robust to a wide range of decay rates (λF), reaching true-model "
          "MPPI at H = 32",
          "cartpole",
          (_cartpole("h32", 32, [decay(f) for f in DECAY_FINALS]),), ppo=True),
    Panel("horizon", "Fig. 2f", "O5",
          "decaying λ at H = 64 converges faster and higher than tuning the horizon with λ = 1 "
          "(MPC with a terminal Q), and the horizon sweep is less robust",
          "cartpole",
          tuple(_cartpole(f"h{h}", h, [fixed(1.0)] + ([decay(0.75)] if h == 64 else []))
                for h in (8, 16, 32, 64)),
          reference="h64"),
    Panel("horizon-particles", "Fig. 2g", "O5",
          "λ = 0.8 overcomes model bias at every H except 1 and 2, and the variance of few "
          "particles at long H, where λ = 1.0 does not",
          "cartpole",
          tuple(_cartpole(f"h{h}-k{k}", h, [fixed(1.0), fixed(0.8)], particles=k)
                for h in (1, 2, 4, 16, 64) for k in (10, 30, 60, 120)),
          kind="hk-grid"),
    Panel("pen-bias", "Fig. 3a, 3b", "O3, O4",
          "on the pen, MPQ(λ) (λ 1.0 → 0.85) beats MPPI with the same bias on the pen's mass, "
          "inertia and friction by >30% success, near true-model MPPI, except at b = 1.0",
          "pen",
          (Program("k100-h32", dict(env="pen"),
                   tuple(decay(0.85, bias=b, label=f"b={b:g}") for b in (0.25, 0.5, 1.0))),),
          ppo=True),
    Panel("peg", "Fig. 3c, 3d", "O3",
          "on peg insertion with a noisy target sensor, MPQ(λ) (λ 1.0 → 0.85) adapts to the noise "
          "and reaches true-model MPPI's reward and success; biased MPPI does not",
          "peg",
          (Program("k100-h20", dict(env="peg"), (decay(0.85, bias=-1.0),)),), ppo=True),
]}


# Beyond the paper (its closing question): the state-adaptive λ (--lambda-rule adaptive, no
# constant to tune) against the paper's decay, each horizon's best hand-picked decay (the best
# final reward of Fig. 2d / 2e at the paper's protocol: λF 0.75 at H = 64, 0.65 at H = 32) and
# Fig. 2a's best fixed λ (0.5), on the same 30 starts. The adaptive programs run MPQ(λ) alone:
# their MPPI baselines are their horizon's.
ADAPTIVE = GridPoint("adaptive λ", 1.0, 1.0, -0.5)  # λ0, λF unused by the rule
PANELS["adaptive-lambda"] = Panel(
    "adaptive-lambda", "beyond the paper (sec. 6)", "O2",
    "one untuned state-adaptive λ is at or above the best hand-tuned decay at H = 64 and "
    "H = 32, and faster early than a fixed λ",
    "cartpole",
    (_cartpole("h64", 64, [decay(0.75), fixed(0.5)]),
     Program("h64-adaptive", dict(env="cartpole", horizon=64, lambda_rule="adaptive"),
             (ADAPTIVE,), methods=("mpq",)),
     _cartpole("h32", 32, [decay(0.75), decay(0.65), fixed(0.5)]),
     Program("h32-adaptive", dict(env="cartpole", horizon=32, lambda_rule="adaptive"),
             (ADAPTIVE,), methods=("mpq",))))


# ... and across Fig. 2c's biases at H = 64, against the paper's decay there (λF 0.75, also the
# best λF of Fig. 2d at H = 64): the adaptive grid points differ only in b.
PANELS["adaptive-lambda-bias"] = Panel(
    "adaptive-lambda-bias", "beyond the paper (sec. 6)", "O4",
    "the same untuned state-adaptive λ is at or above the paper's decay (λ 1.0 → 0.75, the best "
    "λF at H = 64) at every bias b of Fig. 2c",
    "cartpole",
    (PANELS["bias"].programs[0],  # Fig. 2c's own program
     Program("h64-adaptive", dict(env="cartpole", horizon=64, lambda_rule="adaptive"),
             tuple(GridPoint(f"adaptive b={b:g}", 1.0, 1.0, b) for b in BIASES),
             methods=("mpq",))))

# The same rule on MuJoCo Playground's CartpoleSwingup at the dmc suite's setting (H = 8, K = 60,
# b = -0.5: masses and inertia x 0.5, 100k steps, each env's 1000-step episodes, validated every
# 20k on 10 fixed starts): the paper's decay (λF 0.75, the suite's run), the hand-picked decays
# the issue names (λF 0.5 and 0.95) and Fig. 2a's best fixed λ (0.5), against the untuned rule.
PG_ADAPTIVE = dict(env="playground:CartpoleSwingup", horizon=8, eval_every=20_000)
PANELS["adaptive-lambda-playground"] = Panel(
    "adaptive-lambda-playground", "beyond the paper (sec. 6)", "O2",
    "the same untuned state-adaptive λ is at or above the best hand-picked decay on Playground's "
    "CartpoleSwingup at H = 8, and faster early than a fixed λ",
    "playground",
    (Program("h8", PG_ADAPTIVE, (decay(0.75), decay(0.5), decay(0.95), fixed(0.5))),
     Program("h8-adaptive", dict(PG_ADAPTIVE, lambda_rule="adaptive"), (ADAPTIVE,),
             methods=("mpq",))))

# Fig. 3c-d's screening (peg-fidelity): the earlier task, the authors', and each of the earlier
# choices alone, at 24k steps (figures.py peg-screen --scale 0.32) with λ on the paper's 75k
# schedule cut there: 1 / (1 + (1 / 0.85 - 1) sqrt(24 / 75)) = 0.9092. Every program counts
# success the authors' way, so that success rates compare across them.
PEG_SCREEN = (
    ("v0", "peg:model=v0,scoring=reading,walls=reading", "the earlier task"),
    ("v0-physics", "peg:model=v0", "the earlier physics, the authors' semantics"),
    ("authors", "peg", "the authors' task"),
    ("scoring-only", "peg:scoring=reading", "the authors' physics, scored against the reading"),
    ("walls-only", "peg:walls=reading", "the authors' physics, the planner's walls at the reading"),
    ("v0-semantics", "peg:scoring=reading,walls=reading",
     "the authors' physics, the earlier semantics (the 2 x 2's missing cell)"),
)
# and, on the authors' task, what a softer MPPI temperature and a standardised Q input do for the
# weights' effective sample size (the paper's settings are β 0.1 and raw observations)
PEG_WEIGHTS = (
    ("authors-beta1", dict(env="peg", temperature=1.0), "the authors' task, β = 1.0"),
    ("authors-normobs", dict(env="peg", normalize_obs=True),
     "the authors' task, Q's input normalised by running mean and std"),
)
# The same rule on the authors' peg task (K = 100, H = 20, b = -1: the planner's target at its
# noisy reading): the task's decay (λF 0.85), the hand-picked decays the issue names (λF 0.5,
# 0.75, 0.95) and Fig. 2a's best fixed λ (0.5). Meant for the screening size (--scale 0.16
# --set eval_every=6000: 12k steps validated every 6k), where every decay reaches its λF at
# the end, to pick the best hand-picked decay for the seeds after.
PEG_ADAPTIVE = GridPoint("adaptive λ", 1.0, 1.0, -1.0)
PANELS["adaptive-lambda-peg"] = Panel(
    "adaptive-lambda-peg", "beyond the paper (sec. 6)", "O2",
    "the same untuned state-adaptive λ is at or above the best hand-picked decay on the authors' "
    "peg task, and faster early than a fixed λ",
    "peg",
    (Program("k100-h20", dict(env="peg"),
             tuple(decay(f, bias=-1.0) for f in (0.85, 0.5, 0.75, 0.95)) + (fixed(0.5, -1.0),)),
     Program("k100-h20-adaptive", dict(env="peg", lambda_rule="adaptive"), (PEG_ADAPTIVE,),
             methods=("mpq",))))

PANELS["peg-screen"] = Panel(
    "peg-screen", "Fig. 3c, 3d (screening)", "O3",
    "which of the earlier peg task's choices (scoring against the reading, the planner's walls at "
    "the reading, the earlier physics) decided its verdict that MPQ(λ) never passes biased MPPI",
    "peg",
    tuple(Program(name, dict(env=env), (decay(0.9092, bias=-1.0, label=name),))
          for name, env, _ in PEG_SCREEN)
    + tuple(Program(name, settings, (decay(0.9092, bias=-1.0, label=name),))
            for name, settings, _ in PEG_WEIGHTS))


# The DeepMind Control suite through MuJoCo Playground (beyond the paper): every contact-free
# task TD-MPC2 publishes that Playground has, and the contact tasks whose published curves we
# read (cheetah run, cup catch, finger spin, hopper stand, walker walk; on a CPU they run on C
# MuJoCo, the tasks' default there), one setting for all (b = -0.5: masses and inertia x 0.5;
# K = 60; λ 1.0 -> 0.75; each env's own 1000-step episodes and rewards, validated every 20k
# steps on 10 fixed starts), MPQ(λ) and both MPPI at H = 8 and MPPI alone at H = 32. The grid
# point of a task's two programs is named after it, so --curves runs one task.
DMC_TASKS = (
    ("CartpoleSwingup", "cartpole-swingup"), ("CartpoleSwingupSparse", "cartpole-swingup-sparse"),
    ("CartpoleBalance", "cartpole-balance"), ("CartpoleBalanceSparse", "cartpole-balance-sparse"),
    ("PendulumSwingup", "pendulum-swingup"), ("AcrobotSwingup", "acrobot-swingup"),
    ("ReacherEasy", "reacher-easy"), ("ReacherHard", "reacher-hard"),
    ("CheetahRun", "cheetah-run"), ("BallInCup", "cup-catch"), ("FingerSpin", "finger-spin"),
    ("HopperStand", "hopper-stand"), ("WalkerWalk", "walker-walk"))
DMC_H, DMC_LONG_H = 8, 32


def _dmc(env_name, slug, **mpq_settings):
    point = GridPoint(slug, 1.0, 0.75, -0.5)
    env = f"playground:{env_name}"
    return (Program(f"{slug}-h{DMC_H}", dict(env=env, horizon=DMC_H, eval_every=20_000,
                                             **mpq_settings), (point,)),
            Program(f"{slug}-h{DMC_LONG_H}", dict(env=env, horizon=DMC_LONG_H,
                                                  eval_every=20_000),
                    (point,), methods=("mppi-true", "mppi-biased")))


PANELS["dmc"] = Panel(
    "dmc", "beyond the paper (DMC suite)", "O3",
    "a planner on a model with half the masses at a short horizon, plus a Q learned online, "
    "reaches what methods that learn their whole model (TD-MPC2, DreamerV3) and SAC publish at "
    "the same number of environment steps",
    "playground", tuple(p for name, slug in DMC_TASKS for p in _dmc(name, slug)), kind="suite")

# The same suite with the planner's Q clipped to the buffer's target range (--clip-q, not in the
# paper): on the tasks whose Q diverges at the suite's setting (docs/playground.md), is a bounded
# target what they lacked? Every other setting is the suite's.
PANELS["dmc-clip-q"] = Panel(
    "dmc-clip-q", "beyond the paper (DMC suite, Q clipped to its targets)", "O3",
    "with Q clipped to the range of its own targets, MPQ(λ) learns the DeepMind Control tasks "
    "on which its Q diverges at the suite's setting",
    "playground", tuple(p for name, slug in DMC_TASKS for p in _dmc(name, slug, clip_q=True)),
    kind="suite")


def scaled_steps(total: int, eval_every: int, scale: float) -> int:
    """Training steps at ``scale`` of ``total``: whole validation intervals, at least one."""
    return max(1, round(scale * total / eval_every)) * eval_every
