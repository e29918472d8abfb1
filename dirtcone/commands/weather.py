"""``dirtcone weather SITE.toml --out aws.nc``: the read, checked, site-corrected series."""

from __future__ import annotations

import argparse
import json
import logging

from dirtcone.commands._say import command_line, say

log = logging.getLogger(__name__)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "weather", help="read, check and correct a station log to the site (CF-netCDF)",
        description="Read the station log named in the site file's [weather] table, "
                    "quality-control it (flags as CF ancillary variables), correct it to the "
                    "site (lapse rate, factors) and write CF-netCDF with provenance. Prints "
                    "the steps, the period and the fraction QC removed per variable.")
    p.add_argument("site", metavar="SITE.toml", help="site file with [site] and [weather]")
    p.add_argument("--out", required=True, metavar="aws.nc", help="output netCDF file")
    p.add_argument("--plot", metavar="FILE.png",
                   help="also draw the checked series with their QC flags")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import xarray as xr

    from dirtcone.io import NETCDF_LOCK, check_plot_path
    from dirtcone.pipeline.plots_station import plot_station, summary_line
    from dirtcone.pipeline.timezone_check import station_timezone_warning
    from dirtcone.weather.site import load_site
    from dirtcone.weather.station import write_weather

    if args.plot:
        check_plot_path(args.plot)
    from dirtcone.io import locked_output

    with locked_output(args.out, folder=False):     # one command at a time per file
        path = write_weather(args.site, args.out, command=command_line(args))
    with NETCDF_LOCK, xr.open_dataset(path) as ds:
        ds = ds.load()
    notes = json.loads(ds.attrs.get("site_correction", "{}")).get("warnings", [])
    for note in notes:
        log.warning("%s", note)
    tz_note = station_timezone_warning(ds, load_site(args.site))
    if tz_note:
        log.warning("%s", tz_note)
    say(args, summary_line(ds, path))
    if args.plot:
        plot_station(ds, args.plot, title=f"{ds.attrs.get('site_name', '')}: the checked "
                                          f"station series at the site")
        say(args, f"wrote {args.plot}")
    return 0
