"""``dirtcone weather SITE.toml --out aws.nc``: the read, checked, site-corrected series."""

from __future__ import annotations

import argparse
import json
import logging

log = logging.getLogger(__name__)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "weather", help="read, check and correct a station log to the site (CF-netCDF)",
        description="Read the station log named in the site file's [weather] table, "
                    "quality-control it (flags as CF ancillary variables), correct it to the "
                    "site (lapse rate, factors) and write CF-netCDF with provenance.")
    p.add_argument("site", metavar="SITE.toml", help="site file with [site] and [weather]")
    p.add_argument("--out", required=True, metavar="aws.nc", help="output netCDF file")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    import xarray as xr

    from dirtcone.weather.qc import qc_summary
    from dirtcone.weather.station import write_weather

    path = write_weather(args.site, args.out)
    with xr.open_dataset(path) as ds:
        summary = qc_summary(ds)
        n = ds.sizes["time"]
        notes = json.loads(ds.attrs.get("site_correction", "{}")).get("warnings", [])
    flagged = {k: v["fraction_flagged_bad"] for k, v in summary["variables"].items()}
    log.info("wrote %s: %d time steps; fraction flagged bad: %s", path, n, json.dumps(flagged))
    for note in notes:
        log.warning("%s", note)
    return 0
