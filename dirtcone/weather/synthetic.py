"""Synthetic station logs with a known truth, written as real TOA5 files.

:func:`synthetic_station` makes a 10-min series like a glacier station's: a diurnal sun
(clear-sky shortwave from the solar elevation) with clouds, an air temperature with a
daily cycle and weather, a wind with a valley-wind cycle, sensor noise, small negative
night-time shortwave and short gaps. It also keeps the noise-free *truth* series.
:func:`write_toa5` writes the log in Campbell's TOA5 form, so the real reader is used.
:func:`synthetic_ablation` gives the lowering z_ice(t) (positive downward) that a melt model with known
parameters implies for the truth forcing corrected to the site, plus observation noise.
:func:`make_demo` writes a complete demo site (the one in sample_data/aws_demo/)::

    python -m dirtcone.weather.synthetic sample_data/aws_demo --seed 2019
"""

from __future__ import annotations

import argparse
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from dirtcone.io import atomic_write, write_json
from dirtcone.model.melt import MeltForcing, ice_height_m, parse_model
from dirtcone.weather.correction import lapse_rate_correction_K

#: Columns written to the synthetic TOA5 file: (name, unit, processing).
TOA5_COLUMNS = (("TIMESTAMP", "TS", ""), ("RECORD", "RN", ""),
                ("Tair_Avg", "Celsius", "Avg"), ("Hum_Avg", "%", "Avg"),
                ("SWin_Avg", "W/m2", "Avg"), ("SWout_Avg", "W/m2", "Avg"),
                ("Wspeed", "m/s", "WVc"), ("Press_Avg", "mbar", "Avg"))


@dataclass(frozen=True)
class Truth:
    """The melt model and parameters that made the synthetic ablation."""

    model: str = "constant-T"
    alpha_ice: float = 0.32
    h_eff_W_m2K: float = 14.8
    h0_W_m2K: float = 3.2
    beta_J_m3K: float = 2.5
    offset_W_m2: float = 0.0

    def params(self) -> list[float]:
        m = parse_model(self.model)
        return [getattr(self, name) for name in m.param_names]


@dataclass(frozen=True)
class SyntheticStation:
    """A synthetic log: ``frame`` (as written, Campbell names, with defects) and
    ``truth`` (noise-free station values on the same times, CF names)."""

    frame: pd.DataFrame
    truth: pd.DataFrame
    step_s: float
    seed: int


def _solar_elevation_sin(times_utc: pd.DatetimeIndex, latitude_deg: float,
                         longitude_deg: float) -> np.ndarray:
    doy = times_utc.day_of_year.to_numpy()
    hours = (times_utc.hour + times_utc.minute / 60 + times_utc.second / 3600).to_numpy()
    decl = np.deg2rad(23.44) * np.sin(2 * np.pi * (284 + doy) / 365.0)
    solar_time = hours + longitude_deg / 15.0
    hour_angle = np.deg2rad(15.0 * (solar_time - 12.0))
    lat = np.deg2rad(latitude_deg)
    return np.sin(lat) * np.sin(decl) + np.cos(lat) * np.cos(decl) * np.cos(hour_angle)


def _ar1(rng, n, phi, sigma):
    out = np.empty(n)
    x = 0.0
    scale = sigma * np.sqrt(1 - phi ** 2)
    noise = rng.normal(0.0, scale, n)
    for i in range(n):
        x = phi * x + noise[i]
        out[i] = x
    return out


def synthetic_station(start: str = "2019-06-07 00:10", days: float = 12.0, *,
                      step_s: float = 600.0, seed: int = 0, latitude_deg: float = 45.9,
                      longitude_deg: float = 6.9, mean_temperature_C: float = 4.5,
                      diurnal_amplitude_K: float = 3.0, mean_wind_m_s: float = 3.0,
                      wind_variability: float = 1.0, station_albedo: float = 0.25,
                      gaps: bool = True) -> SyntheticStation:
    """A synthetic 10-min station series; see the module doc.

    Timestamps are UTC and label the end of each averaging interval (Campbell's
    convention); values are those at the interval's middle.

    Parameters
    ----------
    start : First timestamp (UTC).
    days : Length. [d]
    step_s : Logging interval. [s]
    seed : Seed of the random generator (clouds, weather, noise, gaps).
    mean_temperature_C : Mean station air temperature. [°C]
    diurnal_amplitude_K : Half the daily temperature range. [K]
    mean_wind_m_s : Mean wind speed. [m s-1]
    wind_variability : Scale of the wind's day-to-day variation (1 = typical). [-]
    station_albedo : Albedo under the station's upward-facing pyranometer. [-]
    gaps : Whether to add missing values and dropped rows.
    """
    rng = np.random.default_rng(seed)
    n = round(days * 86400.0 / step_s)
    stamps = pd.date_range(pd.Timestamp(start), periods=n, freq=pd.Timedelta(seconds=step_s))
    mid = stamps - pd.Timedelta(seconds=step_s / 2)
    sin_el = np.clip(_solar_elevation_sin(mid, latitude_deg, longitude_deg), 0.0, None)
    clear = 1100.0 * sin_el ** 1.15
    per_day = round(86400.0 / step_s)
    # clouds: a slow weather factor and fast convective clouds in [0.25, 1]
    slow = _ar1(rng, n, np.exp(-1.0 / (1.5 * per_day)), 0.25)
    fast = _ar1(rng, n, np.exp(-1.0 / 6.0), 0.12)
    cloud = np.clip(0.8 + slow + fast, 0.25, 1.0)
    sw_in = clear * cloud
    weather = _ar1(rng, n, np.exp(-1.0 / (2.0 * per_day)), 2.0)
    hours_local = (mid.hour + mid.minute / 60).to_numpy() + longitude_deg / 15.0
    T = (mean_temperature_C + weather
         + diurnal_amplitude_K * np.cos(2 * np.pi * (hours_local - 15.0) / 24.0))
    wind_synoptic = wind_variability * _ar1(rng, n, np.exp(-1.0 / per_day), 1.5)
    wind = np.clip(mean_wind_m_s + wind_synoptic
                   + 0.8 * np.cos(2 * np.pi * (hours_local - 14.0) / 24.0)
                   + _ar1(rng, n, 0.7, 0.4), 0.1, None)
    rh = np.clip(70.0 - 3.0 * (T - mean_temperature_C) + 10.0 * (cloud < 0.5),
                 15, 100)
    pressure = 740.0 + 0.5 * weather
    truth = pd.DataFrame({
        "air_temperature": T,
        "surface_downwelling_shortwave_flux_in_air": sw_in,
        "surface_upwelling_shortwave_flux_in_air": station_albedo * sw_in,
        "wind_speed": wind,
        "relative_humidity": rh,
        "air_pressure": pressure,
    }, index=stamps)
    # what the sensors record: noise, night-time offsets, gaps
    T_obs = T + rng.normal(0, 0.1, n)
    sw_obs = sw_in * (1 + rng.normal(0, 0.02, n)) + rng.normal(0, 1.5, n)
    night = sin_el <= 0
    sw_obs[night] = -np.abs(rng.normal(2.5, 1.5, night.sum()))
    swout_obs = station_albedo * sw_in * (1 + rng.normal(0, 0.03, n))
    swout_obs[night] = -np.abs(rng.normal(0.5, 0.3, night.sum()))
    wind_obs = np.clip(wind + rng.normal(0, 0.1, n), 0.0, None)
    frame = pd.DataFrame({
        "TIMESTAMP": stamps.strftime("%Y-%m-%d %H:%M:%S"),
        "RECORD": np.arange(n),
        "Tair_Avg": T_obs, "Hum_Avg": rh + rng.normal(0, 1, n),
        "SWin_Avg": sw_obs, "SWout_Avg": swout_obs, "Wspeed": wind_obs,
        "Press_Avg": pressure + rng.normal(0, 0.05, n),
    })
    if gaps:
        for _ in range(max(1, int(days // 3))):  # short NaN runs in SWin, as real logs have
            i = int(rng.integers(0, n - 6))
            frame.loc[i:i + int(rng.integers(1, 5)), "SWin_Avg"] = np.nan
        drop = rng.choice(np.arange(10, n - 10), size=max(1, int(days // 4)), replace=False)
        frame = frame.drop(index=drop).reset_index(drop=True)  # dropped records
    return SyntheticStation(frame=frame, truth=truth, step_s=step_s, seed=seed)


def write_toa5(frame: pd.DataFrame, path: str | os.PathLike, *,
               station_name: str = "SYNTH_AWS", table_name: str = "Met10",
               extra_columns: tuple[tuple[str, str, str], ...] = ()) -> Path:
    """Write a frame with the :data:`TOA5_COLUMNS` (and ``extra_columns``: (name, unit,
    processing), e.g. a sonic ranger's) as a Campbell TOA5 file (atomically)."""
    path = Path(path)
    columns = (*TOA5_COLUMNS, *extra_columns)
    names = [c[0] for c in columns]
    header = [
        ["TOA5", station_name, "CR1000X", "0000", "synthetic", "CPU:dirtcone_synthetic.CR1X",
         "0", table_name],
        names, [c[1] for c in columns], [c[2] for c in columns],
    ]
    with atomic_write(path, "w", encoding="utf-8", newline="") as fh:
        for row in header:
            fh.write(",".join(f'"{v}"' for v in row) + "\r\n")
        body = frame[names].copy()
        body["TIMESTAMP"] = '"' + body["TIMESTAMP"].astype(str) + '"'
        text = body.to_csv(header=False, index=False, na_rep='"NAN"', float_format="%.6g",
                           lineterminator="\r\n", quoting=3)
        fh.write(text)
    return path


def truth_forcing(station: SyntheticStation, *, station_altitude_m: float,
                  site_altitude_m: float, lapse_rate_K_per_km: float = 6.5
                  ) -> tuple[MeltForcing, pd.Timestamp]:
    """The noise-free forcing corrected to the site; time axis in s from the first edge."""
    tr = station.truth
    dT = float(lapse_rate_correction_K(station_altitude_m, site_altitude_m,
                                       lapse_rate_K_per_km))
    stamps = tr.index
    origin = stamps[0] - pd.Timedelta(seconds=station.step_s)
    edges = np.concatenate(([0.0], (stamps - origin).total_seconds().to_numpy()))
    forcing = MeltForcing(edges_s=edges,
                          shortwave_W_m2=tr["surface_downwelling_shortwave_flux_in_air"].to_numpy(),
                          air_temperature_C=tr["air_temperature"].to_numpy() + dT,
                          wind_speed_m_s=tr["wind_speed"].to_numpy(),
                          upwelling_shortwave_W_m2=tr[
                              "surface_upwelling_shortwave_flux_in_air"].to_numpy())
    return forcing, origin


def synthetic_ablation(forcing: MeltForcing, origin: pd.Timestamp, truth: Truth, *,
                       obs_step_s: float = 3600.0, noise_m: float = 0.005, seed: int = 0,
                       daylight_hours_utc: tuple[int, int] | None = (4, 20),
                       ) -> pd.DataFrame:
    """z_ice(t), the lowering implied by ``truth`` for ``forcing`` (positive downward), sampled
    and with Gaussian noise.

    Returns a frame with ``time`` (UTC) and ``z_ice_m`` (0 at the forcing's start) and the
    noise-free ``z_true_m``. ``daylight_hours_utc`` keeps observations in that window of
    hours (a time-lapse camera sees nothing at night); None keeps all.
    """
    rng = np.random.default_rng(seed)
    model = parse_model(truth.model)
    t = np.arange(obs_step_s, forcing.edges_s[-1] + 1e-9, obs_step_s)
    times = origin + pd.to_timedelta(t, unit="s")
    if daylight_hours_utc is not None:
        keep = (times.hour >= daylight_hours_utc[0]) & (times.hour <= daylight_hours_utc[1])
        t, times = t[keep], times[keep]
    z_true = -ice_height_m(model, forcing, truth.params(), t, T_mean_C=forcing.mean(
        forcing.air_temperature_C, t[0], t[-1]))
    z_obs = z_true + rng.normal(0.0, noise_m, t.size)
    return pd.DataFrame({"time": times, "z_ice_m": z_obs, "z_true_m": z_true})


def write_ablation_csv(obs: pd.DataFrame, path: str | os.PathLike,
                       comments: tuple[str, ...] = ()) -> Path:
    """Write ``time,z_ice_m`` (ISO 8601 UTC; z_ice: lowering in metres, positive downward)
    with ``#`` comment lines."""
    with atomic_write(path, "w", encoding="utf-8", newline="") as fh:
        for c in comments:
            fh.write(f"# {c}\n")
        fh.write("time,z_ice_m\n")
        for t, z in zip(obs["time"], obs["z_ice_m"], strict=True):
            fh.write(f"{pd.Timestamp(t).strftime('%Y-%m-%dT%H:%M:%SZ')},{z:.4f}\n")
    return Path(path)


SITE_TEMPLATE = """\
# Demo site for the weather and melt-fit commands (synthetic; regenerate with
#   python -m dirtcone.weather.synthetic {folder} --seed {seed}
# ). The truth that made ablation.csv is in truth.json.
[site]
name = "aws_demo"
altitude_m = {site_altitude_m}

[weather]
file = "station.dat"
format = "toa5"
station_altitude_m = {station_altitude_m}
timezone = "UTC"
lapse_rate_K_per_km = {lapse_rate}

[weather.columns]
time = "TIMESTAMP"
air_temperature = "Tair_Avg"
surface_downwelling_shortwave_flux_in_air = "SWin_Avg"
surface_upwelling_shortwave_flux_in_air = "SWout_Avg"
wind_speed = "Wspeed"
relative_humidity = "Hum_Avg"
air_pressure = "Press_Avg"

[weather.units]
air_temperature = "degC"
"""


def make_demo(folder: str | os.PathLike, *, seed: int = 2019, days: float = 12.0,
              truth: Truth | None = None, site_altitude_m: float = 2000.0,
              station_altitude_m: float = 2600.0, lapse_rate: float = 6.5) -> dict:
    """Write a demo site: site.toml, station.dat (TOA5), ablation.csv, truth.json."""
    folder = Path(folder)
    truth = truth or Truth(model="wind")
    station = synthetic_station(days=days, seed=seed)
    write_toa5(station.frame, folder / "station.dat")
    forcing, origin = truth_forcing(station, station_altitude_m=station_altitude_m,
                                    site_altitude_m=site_altitude_m,
                                    lapse_rate_K_per_km=lapse_rate)
    obs = synthetic_ablation(forcing, origin, truth, seed=seed + 1)
    write_ablation_csv(obs, folder / "ablation.csv", comments=(
        "synthetic z_ice: bare-ice lowering (m, positive downward, 0 at the log's start) "
        "at UTC times",
        f"made by python -m dirtcone.weather.synthetic {folder} --seed {seed}"))
    with atomic_write(folder / "site.toml", "w", encoding="utf-8") as fh:
        fh.write(SITE_TEMPLATE.format(folder=folder, seed=seed, site_altitude_m=site_altitude_m,
                                      station_altitude_m=station_altitude_m,
                                      lapse_rate=lapse_rate))
    names = parse_model(truth.model).param_names
    record = {"truth": {"model": truth.model, **dict(zip(names, truth.params(), strict=True))},
              "seed": seed, "days": days,
              "noise_m": 0.005, "site_altitude_m": site_altitude_m,
              "station_altitude_m": station_altitude_m, "lapse_rate_K_per_km": lapse_rate,
              "mean_h_eff_W_m2K": (truth.h0_W_m2K + truth.beta_J_m3K
                                   * float(np.mean(station.truth["wind_speed"])))
              if truth.model.startswith("wind") else truth.h_eff_W_m2K}
    write_json(folder / "truth.json", record)
    return record


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Write the synthetic demo weather site.")
    parser.add_argument("folder")
    parser.add_argument("--seed", type=int, default=2019)
    parser.add_argument("--days", type=float, default=12.0)
    args = parser.parse_args(argv)
    record = make_demo(args.folder, seed=args.seed, days=args.days)
    print(json.dumps(record, indent=2))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())


# ---------------------------------------------------------------- a realistic field case


@dataclass(frozen=True)
class Ingredients:
    """What a realistic synthetic field case adds to the ideal one (each can be switched
    off to find which one biases a fit).

    Attributes
    ----------
    station_above_m : Height of the station above the site (lapse-rate corrected). [m]
    logger_gap_minutes : A run of records missing from the log around midday of the
        middle day (bridged by the melt fit's linear interpolation). [min]
    sensor_noise : Sensor noise, small negative night shortwave, short NaN runs.
    frame_offset_s : The camera's frames are taken this long after the logger's grid
        times (a camera clock is never on the logger's). [s]
    white_noise_m : Independent error of each tracked z_ice. [m]
    ar1_sigma_m, ar1_tau_h : A drifting tracker error: AR(1) in continuous time, standard
        deviation and e-folding time. [m], [h]
    """

    station_above_m: float = 600.0
    logger_gap_minutes: float = 90.0
    sensor_noise: bool = True
    frame_offset_s: float = 0.0
    white_noise_m: float = 0.002
    ar1_sigma_m: float = 0.004
    ar1_tau_h: float = 3.0


@dataclass(frozen=True)
class FieldCase:
    """A synthetic field case: the station log as logged, the tracked z_ice at the frame
    times (``lowering_m``, positive downward, from the 10-min truth), and the truth."""

    station: SyntheticStation
    frames: pd.DataFrame          #: time (UTC), z_ice_m (lowering, +down), z_true_m
    truth: Truth
    ingredients: Ingredients
    site_altitude_m: float
    station_altitude_m: float


def field_case(seed: int, *, truth: Truth | None = None,
               ingredients: Ingredients | None = None, days: float = 12.0,
               site_altitude_m: float = 2000.0, frame_hours_utc: tuple[int, int] = (4, 20),
               ) -> FieldCase:
    """A realistic synthetic field case (station + tracked cones); see :class:`Ingredients`.

    The truth: the melt model ``truth`` driven by the noise-free 10-min station series,
    corrected to the site with the same lapse rate the fit will use, integrated exactly
    (Q piecewise constant on the logger's intervals) and read at the frame times, hourly
    in ``frame_hours_utc``. <T_air> of a constant-T truth is the mean over the observed
    period (first to last frame), as the fit takes it.
    """
    truth = truth or Truth(model="constant-T")
    ing = ingredients or Ingredients()
    rng = np.random.default_rng([seed, 7])
    station = synthetic_station(days=days, seed=seed, gaps=False)
    frame = station.frame
    if not ing.sensor_noise:
        tr = station.truth
        frame = frame.assign(
            Tair_Avg=tr["air_temperature"].to_numpy(),
            SWin_Avg=tr["surface_downwelling_shortwave_flux_in_air"].to_numpy(),
            SWout_Avg=tr["surface_upwelling_shortwave_flux_in_air"].to_numpy(),
            Wspeed=tr["wind_speed"].to_numpy())
    else:
        for _ in range(max(1, int(days // 3))):      # short NaN runs in SWin
            i = int(rng.integers(0, len(frame) - 6))
            frame.loc[i:i + int(rng.integers(1, 4)), "SWin_Avg"] = np.nan
    if ing.logger_gap_minutes > 0:
        n_gap = round(ing.logger_gap_minutes * 60 / station.step_s)
        stamps = pd.DatetimeIndex(pd.to_datetime(frame["TIMESTAMP"]))
        middle = stamps[0].normalize() + pd.Timedelta(days=days // 2, hours=11)
        i0 = int(np.searchsorted(stamps, middle))
        frame = frame.drop(index=frame.index[i0:i0 + n_gap]).reset_index(drop=True)
    station = SyntheticStation(frame=frame, truth=station.truth, step_s=station.step_s,
                               seed=seed)
    station_altitude_m = site_altitude_m + ing.station_above_m
    forcing, origin = truth_forcing(station, station_altitude_m=station_altitude_m,
                                    site_altitude_m=site_altitude_m)
    model = parse_model(truth.model)
    t = np.arange(3600.0, forcing.edges_s[-1] - 3600.0, 3600.0) + ing.frame_offset_s
    times = origin + pd.to_timedelta(t, unit="s")
    keep = (times.hour >= frame_hours_utc[0]) & (times.hour <= frame_hours_utc[1])
    t, times = t[keep], times[keep]
    height = ice_height_m(model, forcing, truth.params(), t,
                     T_mean_C=forcing.mean(forcing.air_temperature_C, t[0], t[-1]))
    lowering_true = height[0] - height           # positive downward, 0 at the first frame
    dt_h = np.diff(t, prepend=t[0]) / 3600.0
    e = np.empty(t.size)
    e[0] = rng.normal(0.0, ing.ar1_sigma_m)
    phi = np.exp(-dt_h / ing.ar1_tau_h) if ing.ar1_tau_h > 0 else np.zeros(t.size)
    shocks = rng.normal(0.0, 1.0, t.size)
    for i in range(1, t.size):
        e[i] = phi[i] * e[i - 1] + ing.ar1_sigma_m * math.sqrt(1 - phi[i] ** 2) * shocks[i]
    e += rng.normal(0.0, ing.white_noise_m, t.size)
    frames = pd.DataFrame({"time": times, "z_ice_m": lowering_true + e,
                           "z_true_m": lowering_true})
    return FieldCase(station=station, frames=frames, truth=truth, ingredients=ing,
                     site_altitude_m=site_altitude_m, station_altitude_m=station_altitude_m)
