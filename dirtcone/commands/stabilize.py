"""``dirtcone stabilize SITE.toml --out DIR``: register every frame to the reference."""

from __future__ import annotations

import logging
from pathlib import Path

from dirtcone.commands._say import command_line, say, show_progress

log = logging.getLogger(__name__)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "stabilize", help="register a camera's frames to its reference frame",
        description="Writes DIR/stabilization.csv (one 3x3 frame-to-reference matrix, "
                    "model, residual and inlier count per frame) and DIR/qa/.")
    p.add_argument("site", metavar="SITE.toml",
                   help="site file with [camera] ([camera.scale] and [[cones]] optional)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--workers", type=int, default=None, help="process-pool workers")
    p.add_argument("--scheduler", default=None, help="Dask scheduler address")
    p.set_defaults(func=run)


def run(args) -> int:
    import pandas as pd

    from dirtcone.pipeline.tracking_summary import frame_warnings, stabilization_line
    from dirtcone.timelapse.process import run_stabilize
    from dirtcone.timelapse.site import load_timelapse_site

    site = load_timelapse_site(args.site, require_cones=False)
    path = run_stabilize(site, args.out, workers=args.workers, scheduler=args.scheduler,
                         command=command_line(args),
                         progress=show_progress(args))
    stab = pd.read_csv(path, comment="#")
    for w in frame_warnings(stab):
        log.warning("%s", w)
    say(args, f"{stabilization_line(stab)}; wrote {path} and {Path(args.out) / 'qa'}")
    return 0
