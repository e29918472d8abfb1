"""``dirtcone track SITE.toml --out DIR``: stabilise, then track each cone's points."""

from __future__ import annotations

import logging
from pathlib import Path

from dirtcone.commands._say import command_line, say, show_progress
from dirtcone.errors import ConfigError

log = logging.getLogger(__name__)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "track", help="stabilise frames and track each cone's top and base points",
        description="Writes DIR/stabilization.csv, DIR/tracks.csv (points in reference-"
                    "frame pixels, H_m, z_ice_m, quality, flag), DIR/point_quality.csv, "
                    "DIR/picks_export.csv and DIR/qa/.")
    p.add_argument("site", metavar="SITE.toml",
                   help="site file with [camera], [camera.scale] and [[cones]]")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--picks", default=None,
                   help="CSV of manual picks (frame,cone,point,x_px,y_px in the frame's "
                        "own pixels)")
    p.add_argument("--picks-mode", choices=("override", "validate"), default=None,
                   help="picks replace the tracked values (default) or are compared with "
                        "them; picks on the reference frame always seed the tracker "
                        "(default: the site file's [camera] picks_mode)")
    p.set_defaults(func=run)


def _camera_clock_check(site_path, site):
    """The frames' brightness peak against solar noon, with the site file's [site]
    longitude_deg (a :class:`~dirtcone.pipeline.timezone_check.ClockCheck`)."""
    from dirtcone.config import load_toml
    from dirtcone.pipeline.timezone_check import ClockCheck, camera_clock_check
    from dirtcone.timelapse.process import _discover

    lon = load_toml(site_path).get("site", {}).get("longitude_deg")
    if lon is None:
        return ClockCheck()
    return camera_clock_check(_discover(site).frames, longitude_deg=lon,
                              declared_zone=site.camera.timezone)


def run(args) -> int:
    from dirtcone.timelapse.process import run_track
    from dirtcone.timelapse.site import load_timelapse_site
    site = load_timelapse_site(args.site)
    picks = args.picks if args.picks is not None else site.picks_path
    if picks is not None and Path(picks).resolve() == (Path(args.out) /
                                                        "picks_export.csv").resolve():
        raise ConfigError(f"the picks file {picks} is the picks_export.csv this run writes: "
                          f"copy it next to the site file, correct the copy and name that")
    mode = args.picks_mode or site.camera.picks_mode
    from dirtcone.io import locked_output

    with locked_output(args.out):          # one command at a time per DIR
        paths = run_track(site, args.out, picks=picks, picks_mode=mode,
                          command=command_line(args),
                          progress=show_progress(args))
    import pandas as pd

    from dirtcone.pipeline.tracking_summary import (
        frame_warnings,
        stabilization_line,
        summarize_tracks,
        tracking_line,
        tracking_warnings,
    )

    clock = _camera_clock_check(args.site, site)
    if clock.warning:
        log.warning("%s", clock.warning)
    if clock.note:
        say(args, clock.note)
    stab = pd.read_csv(paths["stabilization"], comment="#")
    tracks = pd.read_csv(paths["tracks"], comment="#")
    for w in frame_warnings(stab) + tracking_warnings(summarize_tracks(tracks)):
        log.warning("%s", w)
    say(args, f"{stabilization_line(stab)}; {tracking_line(tracks)}")
    say(args, "wrote " + ", ".join(str(p) for p in paths.values()) + f" and "
              f"{Path(args.out) / 'qa'}")
    return 0
