#!/usr/bin/env python
"""Reproduce the paper's comparison on one task: MPQ(lambda) vs MPPI with the true and the biased model.

    python experiments/run.py --env cartpole            # the paper's cartpole setup (3 seeds)
    python experiments/run.py --env cartpole --steps 8000 --eval-every 2000 --seeds 2

Writes results.json, curves.csv, curves.png, q_final.msgpack (MPQ(lambda)'s learned Q, read with
``mpqjax.checkpoint.load_q``) and SHA256SUMS to --out (default: a new folder under runs/). Run with --help for every flag. The machinery lives in experiments/harness/ (shared with
experiments/figures.py).
"""

from __future__ import annotations

import os
import sys

# XLA:CPU logs a false "machine feature not supported" error for every program it loads from the
# persistent cache (its own tuning flags, e.g. +prefer-no-gather, are not host features); silence
# XLA's C++ log unless the user sets TF_CPP_MIN_LOG_LEVEL. This must happen before jax loads.
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from harness import cli, cluster, config, errors, progress, report, store  # noqa: E402  (light: no JAX yet)


def main(argv=None) -> int:
    """Bad input, before the run starts: one line, exit 2 (nothing written)."""
    return errors.guard("run.py", _main, argv)


def _main(argv) -> int:
    args = cli.parse_args(argv)
    cluster_cfg = cluster.check(args, bool(args.resume))
    if cluster_cfg is not None and not cluster.is_child():
        return cluster.supervise("run.py", os.path.abspath(__file__), argv,
                                 args.out or args.resume)

    # JAX, MuJoCo and the tasks only after the cheap checks, so bad input answers at once.
    from harness import runner
    runner.start_jax(args.devices, cluster_cfg)
    created = None
    if args.resume:
        store.claim(args.resume)  # before any checkpoint is read, or moved aside
        session = runner.resume_run(args.resume, devices=args.devices,
                                    no_progress=args.no_progress)
    else:
        env = cli.make_env(args.env)
        cli.resolve(args, env)
        out = args.out or store.default_out(args.env)
        store.check_out(out)
        created = not os.path.exists(out)
        session = runner.open_run(config.freeze(args), progress.default_grid(args), out)

    runner.install_signal_handlers(session)
    try:
        runner.run_methods(session)
        results, _ = runner.finish(session)
    except runner.Stop as e:
        print(f"run.py: {e}", file=sys.stderr)
        return e.code
    except Exception as e:  # an XLA error, out of memory, a full disk: one line, not a flood
        print(f"run.py: {runner.failure_line(session, e)}", file=sys.stderr)
        if created and cluster.is_main():
            store.remove_if_unused(session.out)
        runner.exit_now(1)
    finally:
        session.display.close()
    if cluster.is_main():
        report.print_table(results, session.out)
    return 0


if __name__ == "__main__":
    sys.exit(cluster.leave(main()))
