"""``dirtcone sweep``: simulations over a grid of mu, e_t0 and R0."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from dirtcone.commands._say import command_line, say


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
    p.add_argument("--resume", action="store_true",
                   help="skip the runs whose outputs are current (DIR/.dirtcone/cache)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from dirtcone.commands.simulate import compile_notice
    from dirtcone.pipeline.simulate_job import run_sweep

    compile_notice(args)
    results = run_sweep(args.sweep, args.out, workers=args.workers, scheduler=args.scheduler,
                        command=command_line(args), resume=args.resume)
    failed = [r for r in results if not r["ok"]]
    say(args, f"{len(results) - len(failed)} of {len(results)} runs succeeded; wrote "
              f"{Path(args.out) / 'sweep.json'}, {Path(args.out) / 'sweep.csv'}")
    for r in failed:
        print(f"failed: {r['name']}: {r['error']}", file=sys.stderr)
    return 0 if not failed else 1
