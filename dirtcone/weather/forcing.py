"""The weather at the model boundary: a site-corrected CF Dataset -> the melt forcing.

:func:`forcing_from_weather` checks the names and the time steps once, where the station's
data enter the melt model (:class:`dirtcone.model.melt.MeltForcing`): the observed period,
the logger's grid, short gaps bridged, long ones refused or the variable left out.
:func:`station_albedo` is the station's measured albedo with its sanity check.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import xarray as xr

from dirtcone.errors import InputDataError
from dirtcone.model.melt import MeltForcing, measured_albedo
from dirtcone.weather.ablation import Ablation
from dirtcone.weather.qc import qc_summary

SW_IN = "surface_downwelling_shortwave_flux_in_air"
SW_OUT = "surface_upwelling_shortwave_flux_in_air"
LW_IN = "surface_downwelling_longwave_flux_in_air"
LW_OUT = "surface_upwelling_longwave_flux_in_air"


def forcing_from_weather(ds: xr.Dataset, ablation: Ablation, *,
                         max_fill_gap_minutes: float = 120.0
                         ) -> tuple[MeltForcing, np.datetime64, list[str]]:
    """The melt forcing over the observed period, on seconds since ``origin``.

    Short gaps (missing or flagged values, up to ``max_fill_gap_minutes``) are bridged by
    linear interpolation and reported; a longer gap in the shortwave or temperature inside
    the observed period is an error. Wind and upwelling shortwave with long gaps are left
    out (the models that need them are then not available), with a note.
    """
    weather_path = ds.attrs.get("source_file", "weather")
    times = ds["time"].values.astype("datetime64[ns]")
    if times.size < 2:
        raise InputDataError("the weather series has fewer than 2 time steps",
                             path=weather_path)
    summary = qc_summary(ds) if "qc_summary" in ds.attrs else {}
    step_s = summary.get("nominal_interval_s") or float(
        np.median(np.diff(times.astype(np.int64))) / 1e9)
    step = np.timedelta64(round(step_s * 1e9), "ns")
    label = ds.attrs.get("time_label", "end")
    starts = times - step if label == "end" else times
    ends = starts + step
    w0, w1 = starts[0], ends[-1]
    a0, a1 = ablation.times[0], ablation.times[-1]

    def fmt(t):
        return str(t)[:19].replace("T", " ")

    if a1 < w0 or a0 > w1:
        raise InputDataError(f"the ablation series ({fmt(a0)} to {fmt(a1)} UTC) does not "
                             f"overlap the weather series of {weather_path} ({fmt(w0)} to "
                             f"{fmt(w1)} UTC): check the dates and the time zones",
                             path=ablation.path, line=int(ablation.lines[0]), column="time")
    outside = np.flatnonzero((ablation.times < w0) | (ablation.times > w1))
    if outside.size:
        i = int(outside[0])
        raise InputDataError(f"observation at {fmt(ablation.times[i])} UTC lies outside the "
                             f"weather series of {weather_path} ({fmt(w0)} to {fmt(w1)} UTC; "
                             f"{outside.size} such rows): trim the ablation file or extend "
                             f"the weather", path=ablation.path, line=int(ablation.lines[i]),
                             column="time")
    sel = np.flatnonzero((ends > a0) & (starts < a1))
    sel = np.arange(max(sel[0] - 1, 0), min(sel[-1] + 2, times.size))
    # the intervals must join up: a record that is missing or off the logger's grid would
    # otherwise stretch one value across the hole
    broken = np.flatnonzero(starts[sel[1:]] != ends[sel[:-1]])
    if broken.size:
        i = sel[int(broken[0]) + 1]
        line = int(ds["source_line"].values[i]) if "source_line" in ds.coords else -1
        raise InputDataError(f"the weather's time steps do not join up at {fmt(times[i])} UTC "
                             f"(the previous record is at {fmt(times[i - 1])}, the logger's "
                             f"interval is {step_s:g} s): the series has a gap or an off-grid "
                             f"timestamp that quality control did not regularise; load it with "
                             f"dirtcone.weather.station.load_weather",
                             path=weather_path, line=line if line > 0 else None,
                             column=ds["time"].attrs.get("source_column", "time"))
    notes: list[str] = []
    arrays: dict[str, np.ndarray | None] = {}
    max_gap = int(max_fill_gap_minutes * 60 // step_s)
    needed = ("air_temperature", SW_IN)
    for name in ("air_temperature", SW_IN, "wind_speed", SW_OUT, LW_IN, LW_OUT,
                 "relative_humidity", "air_pressure"):
        if name not in ds:
            if name in needed:
                raise InputDataError(f"the weather has no {name}: map it in [weather.columns]",
                                     path=weather_path)
            arrays[name] = None
            continue
        x = ds[name].values[sel].astype(float)
        bad = ~np.isfinite(x)
        if bad.any():
            run_start, run_len = _runs(bad)
            longest = int(run_len.max())
            if longest > max_gap:
                k = int(np.argmax(run_len))
                i0 = sel[run_start[k]]
                i1 = sel[run_start[k] + run_len[k] - 1]
                msg = (f"{name} has a gap of {longest * step_s / 60:.0f} min ({fmt(times[i0])} "
                       f"to {fmt(times[i1])} UTC) inside the observed period, longer than "
                       f"max_fill_gap_minutes = {max_fill_gap_minutes:g}")
                if name in needed:
                    lines = (ds["source_line"].values if "source_line" in ds.coords
                             else np.full(times.size, -1))
                    # a gap of missing rows has no line of its own: name where the file
                    # resumes
                    line = int(lines[i0]) if lines[i0] > 0 else int(
                        lines[min(i1 + 1, times.size - 1)])
                    raise InputDataError(msg + ": melt cannot be modelled across it; split the "
                                         "ablation series or raise [weather.qc] "
                                         "max_fill_gap_minutes",
                                         path=weather_path, line=line if line > 0 else None,
                                         column=ds[name].attrs.get("source_column", name))
                notes.append(msg + f": {name} left out (models that need it are skipped)")
                arrays[name] = None
                continue
            x = pd.Series(x).interpolate(limit_direction="both").to_numpy()
            notes.append(f"filled {int(bad.sum())} samples of {name} by linear interpolation "
                         f"(gaps up to {longest * step_s / 60:.0f} min)")
        arrays[name] = x
    origin = starts[sel[0]]
    edges = np.concatenate(((starts[sel] - origin), [ends[sel[-1]] - origin]))
    net_lw = turb = None
    seb_inputs = (LW_IN, LW_OUT, "relative_humidity", "air_pressure", "wind_speed")
    if all(arrays.get(k) is not None for k in seb_inputs):
        from dirtcone.model.melt_seb import surface_temperature_C, turbulent_flux_W_m2

        net_lw = arrays[LW_IN] - arrays[LW_OUT]
        H, LE = turbulent_flux_W_m2(arrays["air_temperature"], arrays["relative_humidity"],
                                    arrays["air_pressure"], arrays["wind_speed"],
                                    surface_temperature_C(arrays[LW_OUT]))
        turb = H + LE
    forcing = MeltForcing(edges_s=edges.astype("timedelta64[ns]").astype(np.int64) / 1e9,
                          shortwave_W_m2=arrays[SW_IN],
                          air_temperature_C=arrays["air_temperature"],
                          wind_speed_m_s=arrays["wind_speed"],
                          upwelling_shortwave_W_m2=arrays[SW_OUT],
                          net_longwave_W_m2=net_lw, turbulent_W_m2=turb)
    return forcing, origin, notes


def station_albedo(ds: xr.Dataset, forcing: MeltForcing, origin: np.datetime64, t0_s: float,
                   t1_s: float) -> tuple[float, float, int]:
    """The station's measured albedo over the observed period (value, stderr, days;
    :func:`dirtcone.model.melt.measured_albedo`). One outside 0..1 (a snow-covered or
    iced upward-facing sensor, a swapped pair of columns) is an error naming the weather
    file, the line of the first daytime sample whose ratio is outside 0..1 and the column.
    """
    value, se, days = measured_albedo(forcing, t0_s, t1_s)
    if 0.0 <= value <= 1.0:
        return value, se, days
    weather_path = ds.attrs.get("source_file", "weather")
    e = forcing.edges_s
    day = (forcing.shortwave_W_m2 > 50.0) & (e[1:] > t0_s) & (e[:-1] < t1_s)
    ratio = np.where(day, forcing.upwelling_shortwave_W_m2
                     / np.where(day, forcing.shortwave_W_m2, 1.0), 0.5)
    k = int(np.flatnonzero((ratio < 0) | (ratio > 1))[0]) if ((ratio < 0) | (ratio > 1)).any() \
        else int(np.flatnonzero(day)[0])
    when = origin + np.timedelta64(round(e[k + 1] * 1e9), "ns")   # the interval's end
    times = ds["time"].values.astype("datetime64[ns]")
    label = ds.attrs.get("time_label", "end")
    i = int(np.clip(np.searchsorted(times, when if label == "end" else
                                    when - np.timedelta64(round((e[k + 1] - e[k]) * 1e9),
                                                          "ns")), 0, times.size - 1))
    line = int(ds["source_line"].values[i]) if "source_line" in ds.coords else -1
    raise InputDataError(
        f"the station's measured albedo over the observed period is {value:.3f}, outside "
        f"0..1 (SW_out / SW_in over the daytime intervals; here {ratio[k]:.2f} at "
        f"{str(when)[:19].replace('T', ' ')} UTC): the upward-facing pyranometer is covered "
        f"(snow, frost) or the two shortwave columns are swapped; fix the column map or "
        f"leave surface_upwelling_shortwave_flux_in_air out of [weather.columns]",
        path=weather_path, line=line if line > 0 else None,
        column=ds[SW_OUT].attrs.get("source_column", SW_OUT) if SW_OUT in ds else SW_OUT)


def _runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    padded = np.concatenate(([False], mask, [False])).astype(np.int8)
    d = np.diff(padded)
    start = np.flatnonzero(d == 1)
    end = np.flatnonzero(d == -1)
    return start, end - start


def obs_seconds(ablation: Ablation, origin: np.datetime64) -> np.ndarray:
    return (ablation.times - origin).astype("timedelta64[ns]").astype(np.int64) / 1e9
