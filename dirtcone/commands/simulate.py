"""``dirtcone simulate``: run the 2D DEM-thermal simulator."""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from pathlib import Path

from dirtcone.commands._say import command_line, say, show_progress

log = logging.getLogger(__name__)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "simulate", help="grow a dirt cone from grains (2D DEM + heat solve)",
        description="Run the bundled 2D DEM-thermal simulator and write DIR/sim.nc, "
                    "DIR/summary.json and DIR/profiles.png. The first run on a machine "
                    "compiles the simulator's kernels (numba) once; later runs reuse them. "
                    "A progress bar is drawn on a terminal; dirtcone -v simulate logs each "
                    "output instead.")
    p.add_argument("config", nargs="?", help="simulation CONFIG.toml")
    p.add_argument("--preset", choices=("paper", "demo", "lammps-pile"),
                   help="a built-in configuration instead of a file")
    p.add_argument("--mu", type=float, metavar="X", help="inter-grain friction coefficient")
    p.add_argument("--seed", type=int, help="random seed of the pile")
    p.add_argument("--force-dt", action="store_true", default=None,
                   help="run even if dt exceeds the stability guard")
    p.add_argument("--max-wall-s", type=float, metavar="S",
                   help="stop the melt phase once the total wall time passes this many "
                        "seconds (setup included; the setup is not interrupted)")
    p.add_argument("--max-grains", type=int, default=None, metavar="N",
                   help="refuse a pile of more than N grains (default 200000; the refusal "
                        "gives the memory and time it would take)")
    p.add_argument("--max-heat-nodes", type=int, default=None, metavar="N",
                   help="refuse a heat mesh of more than N nodes (default 5000000)")
    p.add_argument("--resume", action="store_true",
                   help="continue the run from DIR/checkpoint.npz (written after the setup, "
                        "every --checkpoint-every-s, and on SIGTERM or Ctrl-C) to the same "
                        "final state as an uninterrupted run")
    p.add_argument("--checkpoint-every-s", type=float, default=600.0, metavar="S",
                   help="write DIR/checkpoint.npz every S seconds of wall time (default 600)")
    p.add_argument("--out", required=True, help="output folder DIR")
    p.set_defaults(func=run)


def numba_cache_present() -> bool:
    """Whether numba has compiled the simulator's kernels on this machine before (its cache
    index files next to the kernels' source, or under NUMBA_CACHE_DIR)."""
    from dirtcone.model.dem import kernels

    src = Path(kernels.__file__)
    roots = [src.parent / "__pycache__", Path.home() / ".cache" / "numba"]
    if os.environ.get("NUMBA_CACHE_DIR"):
        roots.append(Path(os.environ["NUMBA_CACHE_DIR"]))
    return any(any(root.rglob(f"{src.stem}.*.nbi")) for root in roots if root.is_dir())


def compile_notice(args) -> None:
    """One line on stderr before the simulator's first run on this machine."""
    if not numba_cache_present() and not getattr(args, "quiet", False):
        print(f"{args.command}: compiling the simulator's kernels for this machine (numba, "
              f"once; it can take a minute or more before the run starts)", file=sys.stderr,
              flush=True)


class _Bar:
    """tqdm over the run's fraction done, with its last message as the postfix."""

    def __init__(self):
        from tqdm import tqdm

        self.bar = tqdm(total=1000, desc="simulate", unit="‰", leave=False,
                        bar_format="{desc} {percentage:3.0f}%|{bar}| {elapsed}<{remaining} "
                                   "{postfix}")

    def __call__(self, fraction: float, message: str) -> None:
        self.bar.n = round(1000 * min(max(fraction, 0.0), 1.0))
        self.bar.set_postfix_str(message[:60], refresh=False)
        self.bar.refresh()

    def close(self) -> None:
        self.bar.close()


def run(args: argparse.Namespace) -> int:
    from dirtcone.pipeline.simulate_job import SUMMARY_KEYS, resolve_config, run_simulation_job

    limits = {k: v for k, v in (("max_grains", args.max_grains),
                                ("max_heat_nodes", args.max_heat_nodes)) if v is not None}
    cfg = resolve_config(args.config, preset_name=args.preset, mu=args.mu, seed=args.seed,
                         force_dt=args.force_dt)
    compile_notice(args)
    from dirtcone.io import locked_output

    bar = _Bar() if show_progress(args) else None
    try:
        with locked_output(args.out):      # one command at a time per DIR
            summary = run_simulation_job(cfg, args.out, command=command_line(args),
                                         inputs=[args.config] if args.config else (),
                                         max_wall_s=args.max_wall_s, progress=bar,
                                         resume=args.resume,
                                         checkpoint_every_s=args.checkpoint_every_s,
                                         **limits)
    finally:
        if bar is not None:
            bar.close()
    say(args, json.dumps({k: summary.get(k) for k in SUMMARY_KEYS}, indent=2))
    out = Path(args.out)
    say(args, f"wrote {out / 'sim.nc'}, {out / 'summary.json'}, {out / 'profiles.png'}")
    return 0
