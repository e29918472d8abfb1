"""``dirtcone simulate``: run the 2D DEM-thermal simulator."""

from __future__ import annotations

import argparse
import json
import sys


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "simulate", help="grow a dirt cone from grains (2D DEM + heat solve)",
        description="Run the bundled 2D DEM-thermal simulator and write DIR/sim.nc, "
                    "DIR/summary.json and DIR/profiles.png.")
    p.add_argument("config", nargs="?", help="simulation CONFIG.toml")
    p.add_argument("--preset", choices=("paper", "demo", "lammps-pile"),
                   help="a built-in configuration instead of a file")
    p.add_argument("--mu", type=float, help="inter-grain friction coefficient")
    p.add_argument("--seed", type=int, help="random seed of the pile")
    p.add_argument("--force-dt", action="store_true", default=None,
                   help="run even if dt exceeds the stability guard")
    p.add_argument("--max-wall-s", type=float,
                   help="stop the melt phase once the total wall time passes this many "
                        "seconds (setup included; the setup is not interrupted)")
    p.add_argument("--max-grains", type=int, default=None, metavar="N",
                   help="refuse a pile of more than N grains (default 200000; the refusal "
                        "gives the memory and time it would take)")
    p.add_argument("--max-heat-nodes", type=int, default=None, metavar="N",
                   help="refuse a heat mesh of more than N nodes (default 5000000)")
    p.add_argument("--out", required=True, help="output folder DIR")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from dirtcone.pipeline.simulate_job import SUMMARY_KEYS, resolve_config, run_simulation_job

    limits = {k: v for k, v in (("max_grains", args.max_grains),
                                ("max_heat_nodes", args.max_heat_nodes)) if v is not None}
    cfg = resolve_config(args.config, preset_name=args.preset, mu=args.mu, seed=args.seed,
                         force_dt=args.force_dt)
    summary = run_simulation_job(cfg, args.out, command=" ".join(sys.argv),
                                 inputs=[args.config] if args.config else (),
                                 max_wall_s=args.max_wall_s, **limits)
    print(json.dumps({k: summary.get(k) for k in SUMMARY_KEYS}, indent=2))
    return 0
