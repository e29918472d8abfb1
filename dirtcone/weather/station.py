"""The weather job: read the site's station log, check it, correct it to the site, write it.

``dirtcone weather SITE.toml --out aws.nc`` calls :func:`write_weather`.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import xarray as xr

from dirtcone.config import to_mapping
from dirtcone.errors import ConfigError, InputDataError
from dirtcone.io import NETCDF_LOCK, atomic_path
from dirtcone.provenance import provenance
from dirtcone.weather.correction import site_correct, sonic_distance_corrected_m
from dirtcone.weather.qc import quality_control
from dirtcone.weather.readers import read_station
from dirtcone.weather.site import Site, load_site
from dirtcone.weather.vocabulary import DISTANCE_TO_SURFACE


def load_weather(site: Site | str | os.PathLike) -> xr.Dataset:
    """The site's series: read (:mod:`.readers`), checked (:mod:`.qc`), corrected."""
    if not isinstance(site, Site):
        site = load_site(site)
    w = site.weather
    columns = dict(w.columns) if w.columns else None
    if site.sensor is not None:
        if columns is None and w.format == "toa5":
            from dirtcone.weather.readers import toa5_default_columns

            columns = toa5_default_columns(site.weather_file)
        if columns is None and w.format == "promice":
            columns = {}
        if columns is not None:
            columns[DISTANCE_TO_SURFACE] = site.sensor.ablation_column
    raw = read_station(site.weather_file, format=w.format,
                       columns=columns,
                       units=dict(w.units), timezone=w.timezone, time_label=w.time_label,
                       time_format=w.time_format, station_config=site.station_config)
    if "source_site_correction" in raw.attrs:
        raise InputDataError("this file is the output of `dirtcone weather` (already checked "
                             "and corrected to a site): correcting it again would apply the "
                             "lapse rate twice; point [weather] file at the station's own log",
                             path=site.weather_file)
    checked = quality_control(raw, w.qc)
    if site.sensor is not None and site.sensor.ablation_sensor == "sonic" \
            and DISTANCE_TO_SURFACE in checked:
        # the station's own temperature (before the lapse-rate correction to the site)
        d = checked[DISTANCE_TO_SURFACE]
        corrected = sonic_distance_corrected_m(d.values, checked["air_temperature"].values)
        checked[DISTANCE_TO_SURFACE] = ("time", corrected, dict(
            d.attrs, sound_speed_correction="D = D_raw sqrt(T_K / 273.15), T: the station's "
                                            "air temperature"))
    out = site_correct(checked, site.site, w)
    if site.site.name:
        out.attrs["site_name"] = site.site.name
    return out


def to_netcdf(ds: xr.Dataset, path: str | os.PathLike, *, record: dict) -> Path:
    """Write ``ds`` as CF-netCDF (explicit time encoding, provenance), atomically."""
    path = Path(path)
    ds = ds.copy()
    ds.attrs["provenance"] = json.dumps(record, default=str)
    ds.attrs.setdefault("Conventions", "CF-1.10")
    encoding = {"time": {"units": "seconds since 1970-01-01 00:00:00", "calendar": "standard",
                         "dtype": "int64"}}
    for name in ds.data_vars:
        if ds[name].dtype == np.float64:
            encoding[name] = {"zlib": True, "complevel": 4, "_FillValue": np.nan}
    with NETCDF_LOCK, atomic_path(path) as tmp:
        ds.to_netcdf(tmp, encoding=encoding, engine="netcdf4")
    return path


def refuse_overwriting_inputs(out: str | os.PathLike, *inputs: str | os.PathLike) -> None:
    """Raise ConfigError when ``out`` is one of the inputs (inputs are never overwritten)."""
    target = Path(os.path.realpath(out))            # (a link loop is not an error here)
    for p in inputs:
        if Path(os.path.realpath(p)) == target:
            raise ConfigError(f"--out {out} is an input of this run ({p}); inputs are never "
                              f"overwritten: choose another output path")


def write_weather(site_path: str | os.PathLike, out: str | os.PathLike, *,
                  command: str | None = None) -> Path:
    """Run the weather job for a site file and write ``out`` (netCDF); return its path.
    ``command``: the command line its provenance records (the CLI's parsed arguments)."""
    site = load_site(site_path)
    refuse_overwriting_inputs(out, site.path, site.weather_file)
    ds = load_weather(site)
    record = provenance(config={"site": to_mapping(site.site), "weather": to_mapping(site.weather)},
                        inputs=[site.path, site.weather_file],
                        command=command or f"dirtcone weather {site_path} --out {out}")
    return to_netcdf(ds, out, record=record)
