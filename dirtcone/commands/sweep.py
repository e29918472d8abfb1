"""``dirtcone sweep``: simulations over a grid of mu, e_t0 and R0."""

from __future__ import annotations

import argparse
import sys


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "sweep", help="run the simulator over a grid of mu, e_t0, R0",
        description="Run one simulation per combination of the [sweep] table's values "
                    "(serially, in processes with --workers, or on a Dask cluster with "
                    "--scheduler) and write DIR/<run>/..., DIR/sweep.json, DIR/sweep.csv.")
    p.add_argument("sweep", help="SWEEP.toml")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, help="processes on this machine")
    g.add_argument("--scheduler", help="Dask scheduler address (tcp://host:8786)")
    p.add_argument("--out", required=True, help="output folder DIR")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from dirtcone.commands.simulate import compile_notice
    from dirtcone.pipeline.simulate_job import run_sweep

    compile_notice(args)
    results = run_sweep(args.sweep, args.out, workers=args.workers, scheduler=args.scheduler,
                        command=" ".join(sys.argv))
    failed = [r for r in results if not r["ok"]]
    print(f"{len(results) - len(failed)} of {len(results)} runs succeeded")
    for r in failed:
        print(f"  {r['name']}: {r['error']}")
    return 0 if not failed else 1
