#!/usr/bin/env python
"""Where MPPI's weights come from: the model's costs or the learned Q.

For a finished run folder (a run.py folder, or a program folder of a figure) that keeps its learned
Q (``q_final.msgpack``), this samples the K particles of a first planning step (the run's own
MPPI settings, zero warm start) at each of the run's validation starts, rolls them out on the
planner's (biased) model, and splits every particle's blended score (eq. 10, at the run's final
λ) into its model part and its Q part:

    S_k = sum_i lam (gamma lam)^i c_i   +   [q_0 + lam sum_i (gamma lam)^i (gamma q_{i+1} - q_i)]
          model part M_k                    Q part Q_k

and reports, averaged over the starts, the spread of each part over the particles (std over k)
against the temperature β, and the weights' effective sample size 1 / sum w^2 from S, from M
alone and from Q alone. A Q part whose spread is many times β and the model part's decides the
weights by itself (ESS near 1).

Whether the choice is a good one is judged in the true world: each particle's action sequence
is also rolled out on the true model, T_k = sum_i gamma^i c_i^true (its H steps, no tail), and
the report gives the rank correlation (Spearman) of M, Q and S with T over the particles, and
the true cost of the particle distribution each set of weights would pick, sum_k w_k T_k, beside
the uniform mean of T and its best particle. A Q part that decides the weights but ranks the
particles no better than chance makes MPPI pick worse sequences than the model alone would.

    python experiments/weights.py results/peg-screen-s0.16-authors-normobs/authors-normobs
    python experiments/weights.py RUN --at-step 40 --driver mppi-true   # near the hole, on peg

``--at-step N`` analyses the states reached after N steps of each validation episode (in the
true world, driven by ``--driver``: the run's own MPQ(λ) planner at its final λ, or MPPI with
the true or the biased model) instead of the starts.

Writes weights.json into the folder given with --out (default: prints only).
"""

from __future__ import annotations

import json
import os
import sys

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from harness import cli, errors  # noqa: E402  (light)


def main(argv=None) -> int:
    """Bad input (flags, a run that cannot be read): one line, exit 2."""
    return errors.guard("weights.py", _main, argv)


def _main(argv) -> int:
    p = cli.Parser(prog="weights.py", description=__doc__.split("\n\n")[0])
    p.add_argument("run", help="a finished run folder with results.json and q_final.msgpack")
    p.add_argument("--row", type=int, default=0, help="which trajectory of q_final.msgpack "
                   "(grid point x seed, in its order) [default: 0]")
    p.add_argument("--at-step", type=int, default=0, metavar="N",
                   help="analyse the states after N steps of each validation episode instead "
                        "of its start [default: 0, the starts]")
    p.add_argument("--driver", choices=("mpq", "mppi-true", "mppi-biased"), default="mpq",
                   help="the controller that drives the episodes to step N: the run's MPQ(λ) "
                        "(its Q, its final λ, the biased model), or MPPI on the true or the "
                        "biased model [default: mpq]")
    p.add_argument("--out", default=None, help="write the numbers to this JSON file")
    args = p.parse_args(argv)
    if args.at_step < 0:  # answered before the run (and JAX) loads
        raise cli.UsageError(f"--at-step {args.at_step}: must be 0 or more")
    from harness import saved
    run = saved.load(args.run, args.row)
    if run.config.get("lambda_rule") == "adaptive":
        raise cli.UsageError(f"{args.run}: an adaptive-λ run blends with a λ per horizon step; "
                             "this splits the scores of one fixed λ (the paper's schedule)")
    import jax
    import jax.numpy as jnp
    import numpy as np
    from mpqjax import mppi

    cfg, env = run.config, run.env
    _, mp = run.mppi(run.lambda_final)
    lam, gamma, beta = run.lambda_final, cfg["discount"], cfg["temperature"]
    K, H, A = cfg["particles"], cfg["horizon"], env.action_dim

    def one_start(key, s):
        eps = jax.random.normal(key, (K, H, A)) * jnp.sqrt(mp.variance)
        actions = jnp.clip(mppi.filter_noise(eps, mp.filter_coeffs), mp.action_low,
                           mp.action_high)
        dyn = mppi.planner_dynamics(env)
        costs, q = jax.vmap(lambda a: mppi.rollout(run.biased_model, s, a, dyn, run.q_fn))(actions)
        true_costs, _ = jax.vmap(lambda a: mppi.rollout(run.true_model, s, a, dyn, None))(actions)
        w_i = lam * (gamma * lam) ** jnp.arange(H)
        model_part = costs @ w_i                                      # [K]
        q_part = q[:, 0] + (gamma * q[:, 1:] - q[:, :-1]) @ w_i       # [K]
        score = model_part + q_part
        true = true_costs @ gamma ** jnp.arange(H)                    # [K] T_k
        ess = lambda s_: 1.0 / jnp.sum(mppi.weights(s_, beta) ** 2)  # noqa: E731
        picked = lambda s_: mppi.weights(s_, beta) @ true  # noqa: E731
        return dict(model_std=jnp.std(model_part), q_std=jnp.std(q_part),
                    ess=ess(score), ess_model=ess(model_part), ess_q=ess(q_part),
                    q_mean=jnp.mean(q[:, 0]), model_mean=jnp.mean(model_part),
                    rank_model_true=spearman(model_part, true), rank_q_true=spearman(q_part, true),
                    rank_score_true=spearman(score, true),
                    true_cost_score_weights=picked(score), true_cost_model_weights=picked(model_part),
                    true_cost_q_weights=picked(q_part), true_cost_mean=jnp.mean(true),
                    true_cost_best=jnp.min(true))

    def spearman(x, y):
        rank = lambda v: jnp.argsort(jnp.argsort(v)).astype(jnp.float32)  # noqa: E731
        return jnp.corrcoef(rank(x), rank(y))[0, 1]

    if not 0 <= args.at_step < cfg["episode_length"]:
        raise cli.UsageError(f"--at-step {args.at_step}: must be in [0, {cfg['episode_length']}) "
                             "(the run's episode length)")
    states = run.starts
    if args.at_step:
        from mpqjax import evaluate
        mconf, mparams = run.mppi(lam)
        model, q_fn = {"mpq": (run.biased_model, run.q_fn), "mppi-true": (run.true_model, None),
                       "mppi-biased": (run.biased_model, None)}[args.driver]
        if q_fn is None:
            mparams = mparams._replace(lambda_=jnp.float32(1.0))  # plain MPPI
        lead = jax.jit(lambda k: evaluate.run_episodes(
            k, env, mconf, mparams, run.true_model, model, run.starts, args.at_step, q_fn,
            keep_states=True))(jax.random.PRNGKey(1))
        states = jax.tree.map(lambda x: x[:, -1], lead.states)  # after at_step actions
    keys = jax.random.split(jax.random.PRNGKey(0), cfg["eval_episodes"])
    out = jax.jit(jax.vmap(one_start))(keys, states)
    summary = {k: float(np.mean(v)) for k, v in out.items()}
    summary.update(run=args.run, row=args.row, lambda_=lam, temperature=beta,
                   starts=cfg["eval_episodes"], particles=K, horizon=H, at_step=args.at_step,
                   driver=args.driver if args.at_step else None)
    print(json.dumps(summary, indent=1))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(summary, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
