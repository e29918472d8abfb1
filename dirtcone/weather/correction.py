"""Bring a station series to the site: lapse rate, radiation and wind factors; resampling.

The corrections applied are recorded in the output (``site_correction`` attributes on
the dataset and on each corrected variable), so a reader of the netCDF knows what was
done.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import xarray as xr

from dirtcone.weather.site import SiteConfig, WeatherConfig
from dirtcone.weather.vocabulary import SHORTWAVE


def sonic_distance_corrected_m(distance_m, air_temperature_C):
    """A sonic ranger's distance corrected for the speed of sound in the air. [m]

    The ranger (Campbell SR50) converts an echo time to a distance with the speed of sound
    at 0 °C; sound travels as sqrt(T): D = D_raw sqrt(T_K / 273.15) (SR50 manual), T_K the
    air temperature at the sensor in kelvin. 5 °C lengthens a reading by 0.9 %.

    Parameters
    ----------
    distance_m : The ranger's uncorrected reading. [m]
    air_temperature_C : Air temperature at the sensor (the station's, not the site's). [°C]
    """
    T_K = np.asarray(air_temperature_C, float) + 273.15
    return np.asarray(distance_m, float) * np.sqrt(T_K / 273.15)


def lapse_rate_correction_K(station_altitude_m, site_altitude_m, lapse_rate_K_per_km=6.5):
    """Temperature change from the station to the site, for a constant lapse rate. [K]

    T_site = T_station + Gamma (z_station - z_site) / 1000: a site below the station is
    warmer.

    Parameters
    ----------
    station_altitude_m : Altitude of the station's sensor. [m]
    site_altitude_m : Altitude of the site. [m]
    lapse_rate_K_per_km : Gamma, the temperature decrease per km of altitude. [K km-1]
    """
    return (np.asarray(lapse_rate_K_per_km, dtype=float)
            * (np.asarray(station_altitude_m, dtype=float)
               - np.asarray(site_altitude_m, dtype=float)) / 1000.0)


def pressure_altitude_m(air_pressure_hPa):
    """Altitude of a pressure in the ICAO standard atmosphere. [m]

    z = T0 / L (1 - (p / p0)^(R L / g)), T0 = 288.15 K, L = 6.5 K/km, p0 = 1013.25 hPa,
    R L / g = 0.190263. Weather moves it by a few hundred metres (+-25 hPa of sea-level
    pressure is +-250 m at 3000 m), so it checks a station's stated altitude only roughly.

    Parameters
    ----------
    air_pressure_hPa : Station pressure. [hPa]
    """
    p = np.asarray(air_pressure_hPa, dtype=float)
    return 288.15 / 0.0065 * (1.0 - (p / 1013.25) ** 0.190263)


#: A stated station altitude further than this from the barometer's is reported. [m]
PRESSURE_ALTITUDE_TOLERANCE_M = 500.0


def site_correct(ds: xr.Dataset, site: SiteConfig, weather: WeatherConfig) -> xr.Dataset:
    """Correct a (quality-controlled) station series to the site; see the module doc."""
    out = ds.copy()
    dT = float(lapse_rate_correction_K(weather.station_altitude_m, site.altitude_m,
                                       weather.lapse_rate_K_per_km))
    record = {
        "station_altitude_m": weather.station_altitude_m,
        "site_altitude_m": site.altitude_m,
        "lapse_rate_K_per_km": weather.lapse_rate_K_per_km,
        "air_temperature_offset_K": dT,
        "shortwave_factor": weather.shortwave_factor,
        "wind_factor": weather.wind_factor,
    }
    if "air_temperature" in out:
        out["air_temperature"] = out["air_temperature"] + dT
        out["air_temperature"].attrs = dict(ds["air_temperature"].attrs, site_correction=(
            f"lapse rate {weather.lapse_rate_K_per_km} K/km from the station "
            f"({weather.station_altitude_m} m) to the site ({site.altitude_m} m): "
            f"{dT:+.3f} K"))
    for name in SHORTWAVE:
        if name in out and weather.shortwave_factor != 1.0:
            out[name] = out[name] * weather.shortwave_factor
            out[name].attrs = dict(ds[name].attrs,
                                   site_correction=f"x {weather.shortwave_factor}")
    if "wind_speed" in out and weather.wind_factor != 1.0:
        out["wind_speed"] = out["wind_speed"] * weather.wind_factor
        out["wind_speed"].attrs = dict(ds["wind_speed"].attrs,
                                       site_correction=f"x {weather.wind_factor}")
    notes = []
    if "air_pressure" in ds and np.isfinite(ds["air_pressure"].values).any():
        z_p = float(pressure_altitude_m(np.nanmedian(ds["air_pressure"].values)))
        record["station_pressure_altitude_m"] = round(z_p, 1)
        if abs(z_p - weather.station_altitude_m) > PRESSURE_ALTITUDE_TOLERANCE_M:
            notes.append(
                f"the station's barometer (median {np.nanmedian(ds['air_pressure'].values):.1f} "
                f"hPa) puts it near {z_p:.0f} m in the standard atmosphere, "
                f"{z_p - weather.station_altitude_m:+.0f} m from station_altitude_m = "
                f"{weather.station_altitude_m:g}: check the altitude (the lapse-rate "
                f"correction is {weather.lapse_rate_K_per_km:g} K per km of error)")
    record["warnings"] = notes
    out.attrs["site_correction"] = json.dumps(record)
    out.attrs["site_altitude_m"] = site.altitude_m
    out.attrs["station_altitude_m"] = weather.station_altitude_m
    return out


def daily_means(ds: xr.Dataset, *, min_coverage: float = 0.8) -> xr.Dataset:
    """Daily (UTC) means of each physical variable, with the fraction of valid samples.

    A sample belongs to the UTC day that holds the middle of its averaging interval: with
    Campbell's end-labelled stamps (``time_label = "end"``, the default) the sample stamped
    00:00 averages 23:50-00:00 and counts for the day before. The output's ``time`` is
    each day's 00:00 UTC. ``wind_from_direction`` is averaged as a vector (the direction of
    the mean unit vector: 350 and 10 degrees give 0, not 180); NaN where the directions
    cancel. Days with less than ``min_coverage`` of the day's samples valid get NaN for
    that variable rather than a biased mean (a day missing its afternoon is not a day's
    mean).
    """
    names = [v for v in ds.data_vars if not v.endswith("_qc")]
    times = ds["time"].values.astype("datetime64[ns]")
    step_ns = _step_ns(ds)
    label = ds.attrs.get("time_label", "end")
    mid = times - step_ns // 2 if label == "end" else times + step_ns // 2
    day = mid.astype("datetime64[D]")
    frame = ds[names].to_dataframe()[names].reset_index(drop=True)
    if "wind_from_direction" in names:
        rad = np.deg2rad(frame.pop("wind_from_direction").to_numpy(dtype=float))
        frame["_dir_sin"], frame["_dir_cos"] = np.sin(rad), np.cos(rad)
    grouped = frame.groupby(day)
    means = grouped.mean()
    counts = grouped.count()
    per_day = max(round(86400e9 / step_ns), 1) if step_ns > 0 else 1
    out = xr.Dataset(coords={"time": means.index.values.astype("datetime64[ns]")})
    for name in names:
        if name == "wind_from_direction":
            s, c = means["_dir_sin"].to_numpy(), means["_dir_cos"].to_numpy()
            with np.errstate(invalid="ignore"):
                mean = np.where(np.hypot(s, c) > 1e-9,
                                np.mod(np.rad2deg(np.arctan2(s, c)), 360.0), np.nan)
            mean = np.where(mean >= 360.0, 0.0, mean)  # -1e-15 degree is north, not 360
            valid = counts["_dir_sin"].to_numpy()
            method = "time: mean (interval: 1 day) (vector mean of unit vectors)"
        else:
            mean = means[name].to_numpy().copy()
            valid = counts[name].to_numpy()
            method = "time: mean (interval: 1 day)"
        coverage = np.minimum(valid / per_day, 1.0)
        mean[coverage < min_coverage] = np.nan
        attrs = dict(ds[name].attrs)
        attrs.pop("ancillary_variables", None)
        attrs["cell_methods"] = method
        out[name] = ("time", mean, attrs)
        out[f"{name}_coverage"] = ("time", coverage,
                                   {"long_name": f"fraction of valid samples of {name}",
                                    "units": "1"})
    out["time"].attrs["long_name"] = ("start (00:00 UTC) of the day holding each sample's "
                                      "interval middle")
    return out


def _step_ns(ds: xr.Dataset) -> int:
    """The series' logging interval: the quality control's, else the median step. [ns]"""
    summary = json.loads(ds.attrs.get("qc_summary", "{}"))
    if summary.get("nominal_interval_s"):
        return round(summary["nominal_interval_s"] * 1e9)
    t = ds["time"].values.astype("datetime64[ns]").astype(np.int64)
    return int(np.median(np.diff(t))) if t.size > 1 else 0


def daily_phi_tilde(ds: xr.Dataset, h_eff_W_m2K: float, *, T_ice_C: float = 0.0,
                    min_coverage: float = 0.8) -> xr.DataArray:
    """Daily <Phi~> = <Phi> / (h_eff (<T_air> - T_ice)) (below Eq. 7 of the paper). [-]

    Days whose mean air temperature is not above T_ice have no temperature-driven melt
    and get NaN (the ratio is undefined there), as do days with too few valid samples.
    """
    from dirtcone.model.insulation import phi_tilde

    days = daily_means(ds[["air_temperature", "surface_downwelling_shortwave_flux_in_air"]],
                       min_coverage=min_coverage)
    T = days["air_temperature"].values
    phi = days["surface_downwelling_shortwave_flux_in_air"].values
    out = np.full(T.shape, np.nan)
    ok = np.isfinite(T) & np.isfinite(phi) & (T > T_ice_C)
    if ok.any():
        out[ok] = phi_tilde(phi[ok], h_eff_W_m2K, T[ok], T_ice_C)
    return xr.DataArray(out, coords={"time": days["time"].values}, dims="time",
                        name="phi_tilde", attrs={
                            "long_name": "daily <Phi~> = <Phi>/(h_eff (<T_air> - T_ice))",
                            "units": "1", "h_eff_W_m2K": h_eff_W_m2K})


def resample_to_times(ds: xr.Dataset, times, name: str) -> np.ndarray:
    """Mean of ``ds[name]`` over each interval (t_{k-1}, t_k] between ``times``.

    The first entry is NaN (no interval ends there). Intervals without any valid sample
    are NaN.
    """
    t = pd.DatetimeIndex(np.asarray(times, dtype="datetime64[ns]"))
    s = ds[name].to_series()
    bins = pd.cut(s.index, t, right=True, labels=False)
    means = s.groupby(bins).mean()
    out = np.full(t.size, np.nan)
    idx = means.index.to_numpy(dtype=float)
    ok = np.isfinite(idx)
    out[idx[ok].astype(int) + 1] = means.to_numpy()[ok]
    return out
