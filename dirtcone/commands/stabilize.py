"""``dirtcone stabilize SITE.toml --out DIR``: register every frame to the reference."""

from __future__ import annotations

import sys

from dirtcone.timelapse.process import run_stabilize
from dirtcone.timelapse.site import load_timelapse_site


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "stabilize", help="register a camera's frames to its reference frame",
        description="Writes DIR/stabilization.csv (one 3x3 frame-to-reference matrix, "
                    "model, residual and inlier count per frame) and DIR/qa/.")
    p.add_argument("site", help="site file with [camera] and [camera.scale] ([[cones]] optional)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--workers", type=int, default=None, help="process-pool workers")
    p.add_argument("--scheduler", default=None, help="Dask scheduler address")
    p.set_defaults(func=main)


def main(args) -> int:
    site = load_timelapse_site(args.site, require_cones=False)
    path = run_stabilize(site, args.out, workers=args.workers, scheduler=args.scheduler,
                         command=" ".join(["dirtcone", *sys.argv[1:]]))
    print(f"wrote {path}")
    return 0
