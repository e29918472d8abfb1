"""``dirtcone ablation tracks.csv --out ablation.csv``: the tracked ice level as a series."""

from __future__ import annotations

from dirtcone.commands._say import command_line, say


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "ablation", help="turn a tracks.csv into an ablation file for fit-melt",
        description="Average the cones' z_ice of each frame of a tracks.csv (good rows only) "
                    "into an ablation file time,z_ice_m,n_cones,z_ice_sigma_m (UTC; z_ice the "
                    "bare-ice lowering since the reference frame, metres, positive downward; "
                    "z_ice_sigma_m the 1-sigma of the mean, which fit-melt weighs by). "
                    "fit-melt --ablation on it gives the fit of the tracks.csv itself.")
    p.add_argument("tracks", metavar="tracks.csv", help="the tracks.csv of dirtcone track")
    p.add_argument("--out", required=True, metavar="ablation.csv", help="output CSV")
    p.set_defaults(func=run)


def run(args) -> int:
    from pathlib import Path

    from dirtcone.errors import ConfigError
    from dirtcone.weather.ablation import write_ablation_csv

    if Path(args.out).resolve() == Path(args.tracks).resolve():
        raise ConfigError(f"--out {args.out} is the input tracks file: name another file")
    path, ab = write_ablation_csv(args.tracks, args.out,
                                  command=command_line(args))
    lowered_m = float(ab.z_ice_m[-1] - ab.z_ice_m[0])     # z_ice: positive downward
    say(args, f"wrote {path}: {ab.times.size} times, {str(ab.times[0])[:16]} to "
              f"{str(ab.times[-1])[:16]} UTC, z_ice (lowering, positive downward) "
              f"{lowered_m * 100:+.1f} cm"
              + ("" if ab.z_ice_sigma_m is None else ", with each time's z_ice_sigma_m"))
    return 0
