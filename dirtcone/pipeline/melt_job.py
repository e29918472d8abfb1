"""The melt-fit job: site weather + an observed z_ice(t) -> fit.json (and a plot).

``dirtcone fit-melt SITE.toml --ablation OBS.csv [--model ...] --out fit.json`` calls
:func:`run_fit_melt`. The weather comes from :func:`dirtcone.weather.station.load_weather`
(read, checked, corrected to the site); the physics from :mod:`dirtcone.model.melt`.
"""

from __future__ import annotations

import json
import math
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import xarray as xr

from dirtcone.config import to_mapping
from dirtcone.errors import (
    ConfigError,
    DirtconeWarning,
    InputDataError,
    InputNotFoundError,
    ModelDomainError,
)
from dirtcone.io import write_json
from dirtcone.model.melt import (
    MeltForcing,
    mean_phi_tilde,
    measured_albedo,
    parse_model,
    temperature_factor,
)
from dirtcone.model.melt_fit import MeltFit, albedo_check, fit_melt
from dirtcone.model.melt_select import select_melt_model
from dirtcone.provenance import provenance
from dirtcone.weather.qc import qc_summary
from dirtcone.weather.readers import localize
from dirtcone.weather.site import load_site
from dirtcone.weather.station import load_weather, refuse_overwriting_inputs

SW_IN = "surface_downwelling_shortwave_flux_in_air"
SW_OUT = "surface_upwelling_shortwave_flux_in_air"


@dataclass(frozen=True)
class Ablation:
    """An observed ablation series: UTC times, z_ice (the bare-ice lowering since the
    reference, positive downward, as in the paper) and their lines in the file."""

    path: Path
    times: np.ndarray  # datetime64[ns], UTC
    z_ice_m: np.ndarray
    lines: np.ndarray
    #: The zone applied to times written without a UTC offset (None: every time had one).
    naive_timezone: str | None = None


def read_ablation(path: str | os.PathLike, *, timezone: str = "UTC") -> Ablation:
    """Read a ``time,z_ice_m`` CSV (format: docs/weather.md, "The ablation file").

    ``#`` comment lines may precede the header. Times are ISO 8601; one with a UTC offset
    (``Z``, ``+01:00``) is taken as written, one without is local time in ``timezone``
    (IANA name; ``[site] timezone`` in the site file, default UTC). Heights are in metres,
    z_ice_m is the bare-ice lowering (metres, positive downward, any origin), so it rises
    as the ice melts: a series that falls significantly is refused as a flipped sign.
    """
    path = Path(path)
    if not path.is_file():
        raise InputNotFoundError("ablation file", path)
    if path.stat().st_size == 0:
        raise InputDataError("the file is empty (0 bytes): expected a header 'time,z_ice_m' "
                             "and one row per observation", path=path, line=1)
    n_comments = 0
    with open(path, encoding="utf-8", errors="replace") as fh:
        for raw in fh:
            if not raw.startswith("#"):
                break
            n_comments += 1
    header_line = n_comments + 1
    try:
        frame = pd.read_csv(path, skiprows=n_comments, dtype=str, keep_default_na=False,
                            skip_blank_lines=False)
    except pd.errors.EmptyDataError:
        raise InputDataError("no header line (expected 'time,z_ice_m')", path=path,
                             line=header_line) from None
    except pd.errors.ParserError as exc:
        raise InputDataError(f"cannot parse as CSV: {exc}", path=path) from None
    frame.columns = [c.strip() for c in frame.columns]
    for col in ("time", "z_ice_m"):
        if col not in frame.columns:
            raise InputDataError(f"missing column {col!r} (header has: "
                                 f"{', '.join(frame.columns)}); the ablation file needs "
                                 f"'time,z_ice_m'", path=path, line=header_line, column=col)
    while len(frame) and (frame.iloc[-1] == "").all():
        frame = frame.iloc[:-1]
    if len(frame) == 0:
        raise InputDataError("the file has a header but no observations", path=path,
                             line=header_line + 1)
    first = header_line + 1
    lines = np.arange(len(frame)) + first
    text = frame["time"].str.strip()
    # an offset follows a time of day ("2019-06-07" alone ends in "-07" but has none)
    naive = ~text.str.contains(r"\d\d:\d\d(?::\d\d(?:\.\d+)?)?\s*(?:[Zz]|[+-]\d\d(?::?\d\d)?)$",
                               regex=True).to_numpy()
    times = pd.Series(pd.NaT, index=text.index, dtype="datetime64[ns, UTC]")
    if (~naive).any():
        times[~naive] = pd.to_datetime(text[~naive], format="ISO8601", errors="coerce",
                                       utc=True)
    if naive.any():
        local = pd.to_datetime(text[naive], format="ISO8601", errors="coerce")
        ok = local.notna().to_numpy()
        placed = localize(pd.DatetimeIndex(local[ok]), timezone, path=path, column="time",
                          lines=lines[naive][ok]).tz_convert("UTC")
        times[text.index[naive][ok]] = placed.as_unit("ns")
    bad = np.flatnonzero(times.isna().to_numpy())
    if bad.size:
        i = int(bad[0])
        raise InputDataError(f"unparseable timestamp {text.iloc[i]!r} (expected ISO 8601, "
                             f"e.g. 2019-06-07T12:00:00Z)", path=path, line=int(lines[i]),
                             column="time")
    z = pd.to_numeric(frame["z_ice_m"].str.strip(), errors="coerce").to_numpy(dtype=float)
    bad = np.flatnonzero(~np.isfinite(z))
    if bad.size:
        i = int(bad[0])
        raise InputDataError(f"not a finite number: {frame['z_ice_m'].iloc[i]!r} (z_ice in "
                             f"metres; drop rows without a measurement)", path=path,
                             line=int(lines[i]), column="z_ice_m")
    t = times.dt.tz_localize(None).to_numpy().astype("datetime64[ns]")
    step = np.diff(t.astype(np.int64))
    bad = np.flatnonzero(step <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise InputDataError(f"time {text.iloc[i]!r} does not come after the previous row's "
                             f"(times must increase)", path=path, line=int(lines[i]),
                             column="time")
    if t.size < 5:
        raise InputDataError(f"only {t.size} observations: a melt fit needs at least 5",
                             path=path, line=first)
    _check_height_steps(path, t, z, lines)
    _check_lowering_rises(path, t, z, header_line)
    return Ablation(path=path, times=t, z_ice_m=z, lines=lines,
                    naive_timezone=timezone if naive.any() else None)


#: the fastest an ice surface changes: 1 m per day (the paper's ~5 cm/day), and the noise
#: of two readings close in time that is not taken for a change
MAX_ICE_RATE_M_PER_DAY = 1.0
HEIGHT_NOISE_M = 0.05


def _check_height_steps(path: Path, t: np.ndarray, z: np.ndarray, lines: np.ndarray) -> None:
    """Refuse a height that jumps from the previous one by more than the ice can change
    (a sentinel such as -9999, heights in mm or cm), naming its line."""
    days = np.diff(t.astype(np.int64)) / 86400e9
    dz = np.abs(np.diff(z))
    bad = np.flatnonzero(dz > np.maximum(HEIGHT_NOISE_M, MAX_ICE_RATE_M_PER_DAY * days))
    if bad.size:
        i = int(bad[0])
        raise InputDataError(
            f"the height changes from {z[i]:g} to {z[i + 1]:g} m in {days[i] * 24:.3g} h "
            f"(line {int(lines[i])} to this one): an ice surface changes by less than "
            f"{MAX_ICE_RATE_M_PER_DAY:g} m per day; is it a missing-value code (-9999), or are "
            f"the heights in mm or cm? Give metres, and drop rows without a measurement",
            path=path, line=int(lines[i + 1]), column="z_ice_m")


def _check_lowering_rises(path: Path, t: np.ndarray, z: np.ndarray, header_line: int) -> None:
    """Refuse a z_ice series that falls significantly: the sign convention is flipped.

    The trend is a least-squares line; it counts as falling when its slope is negative by
    more than two standard errors (a flat, noisy series is left to the fit).
    """
    x = (t - t[0]).astype("timedelta64[ns]").astype(np.int64) / 86400e9  # [d]
    xc = x - x.mean()
    sxx = float(xc @ xc)
    if sxx <= 0:
        return
    slope = float(xc @ (z - z.mean())) / sxx  # [m d-1]
    resid = z - z.mean() - slope * xc
    se = math.sqrt(float(resid @ resid) / max(z.size - 2, 1) / sxx)
    if slope < 0 and -slope > 2.0 * se:
        raise InputDataError(
            f"z_ice falls by {-slope * 1e3:.1f} +- {se * 1e3:.1f} mm per day over the "
            f"series: z_ice_m is the bare-ice lowering since the reference (metres, positive "
            f"downward, as in the paper), which rises as the ice melts; did you give the "
            f"height of the ice surface (up positive, e.g. an old tracks.csv)? Then negate "
            f"the column", path=path, line=header_line, column="z_ice_m")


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
    for name in ("air_temperature", SW_IN, "wind_speed", SW_OUT):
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
    forcing = MeltForcing(edges_s=edges.astype("timedelta64[ns]").astype(np.int64) / 1e9,
                          shortwave_W_m2=arrays[SW_IN],
                          air_temperature_C=arrays["air_temperature"],
                          wind_speed_m_s=arrays["wind_speed"],
                          upwelling_shortwave_W_m2=arrays[SW_OUT])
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


def ablation_from_sensor(ds: xr.Dataset, sensor) -> tuple[Ablation, list[str]]:
    """z_ice from the station's own ablation sensor (``[melt] ablation_column``).

    The reading (a sonic ranger's distance to the surface, corrected for the speed of
    sound when the weather was loaded, or a stake's exposed length) grows as the ice
    lowers: z_ice = D(t) - D(t_first). Each reading is placed at the middle of its
    averaging interval. A jump between consecutive valid readings larger than
    ``sensor.reset_threshold_m`` is a maintenance reset: the later readings are shifted
    so that the lowering continues across it at the rate of the last 6 h before it (the
    joins are listed in the returned notes). A reset whose readings on either side lie
    more than ``sensor.max_reset_gap_hours`` apart, or with fewer than 3 readings before
    it to give that rate, cannot be joined: an error naming the file, the line of the
    first reading after it and the column.
    """
    from dirtcone.weather.vocabulary import DISTANCE_TO_SURFACE

    weather_path = ds.attrs.get("source_file", "weather")
    column = sensor.ablation_column
    if DISTANCE_TO_SURFACE not in ds:
        raise InputDataError(f"[melt] ablation_column = {column!r} was not read from the "
                             f"station log", path=weather_path, column=column)
    d = ds[DISTANCE_TO_SURFACE].values.astype(float)
    times = ds["time"].values.astype("datetime64[ns]")
    lines = (ds["source_line"].values if "source_line" in ds.coords
             else np.full(times.size, -1))
    ok = np.flatnonzero(np.isfinite(d))
    if ok.size < 5:
        raise InputDataError(f"the ablation sensor has {ok.size} valid readings (a melt fit "
                             f"needs at least 5)", path=weather_path, column=column)
    summary = qc_summary(ds) if "qc_summary" in ds.attrs else {}
    step_s = summary.get("nominal_interval_s") or float(
        np.median(np.diff(times.astype(np.int64))) / 1e9)
    half = np.timedelta64(round(step_s * 5e8), "ns")
    mid = times - half if ds.attrs.get("time_label", "end") == "end" else times + half
    t, x = mid[ok], d[ok].copy()
    t_h = (t - t[0]).astype(np.int64) / 3600e9
    notes = []
    jumps = np.flatnonzero(np.abs(np.diff(x)) > sensor.reset_threshold_m)
    for j in jumps:
        after = j + 1
        line = int(lines[ok[after]])
        where = {"path": weather_path, "line": line if line > 0 else None, "column": column}
        gap_h = t_h[after] - t_h[j]
        if gap_h > sensor.max_reset_gap_hours:
            raise InputDataError(
                f"the ablation sensor jumps by {x[after] - x[j]:+.3f} m (a maintenance reset) "
                f"across {gap_h:.1f} h without readings: the melt across it is unknown, so "
                f"the two parts cannot be joined (max_reset_gap_hours = "
                f"{sensor.max_reset_gap_hours:g}); split the period there or give the "
                f"lowering as an ablation file", **where)
        before = np.flatnonzero((t_h <= t_h[j]) & (t_h >= t_h[j] - 6.0))
        prior = jumps[jumps < j]
        if prior.size:
            before = before[before > prior[-1]]
        if before.size < 3:
            raise InputDataError(
                f"the ablation sensor jumps by {x[after] - x[j]:+.3f} m (a maintenance reset) "
                f"with only {before.size} readings since the previous reset or the start: no "
                f"rate to join the two parts with; remove the readings between the resets "
                f"or raise reset_threshold_m", **where)
        rate = float(np.polyfit(t_h[before], x[before], 1)[0]) if np.ptp(t_h[before]) > 0 \
            else 0.0
        shift = x[j] + rate * gap_h - x[after]
        x[after:] += shift
        notes.append(f"ablation sensor reset at {str(t[after])[:16].replace('T', ' ')} UTC "
                     f"(line {line}): a jump of {-shift + rate * gap_h:+.3f} m joined, the "
                     f"later readings shifted by {shift:+.3f} m")
    abl = Ablation(path=Path(weather_path), times=t, z_ice_m=x - x[0],
                   lines=lines[ok].astype(int))
    return abl, notes


def _runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    padded = np.concatenate(([False], mask, [False])).astype(np.int8)
    d = np.diff(padded)
    start = np.flatnonzero(d == 1)
    end = np.flatnonzero(d == -1)
    return start, end - start


def obs_seconds(ablation: Ablation, origin: np.datetime64) -> np.ndarray:
    return (ablation.times - origin).astype("timedelta64[ns]").astype(np.int64) / 1e9


def fit_summary(fit: MeltFit) -> dict:
    """The JSON form of one candidate fit."""
    params = {}
    for i, name in enumerate(fit.param_names):
        entry = {"value": float(fit.values[i]), "stderr": float(fit.stderr[i]),
                 "stderr_covariance": float(fit.stderr_covariance[i])}
        if fit.stderr_bootstrap is not None:
            entry["stderr_bootstrap"] = float(fit.stderr_bootstrap[i])
        params[name] = entry
    return {"model": fit.model.name, "params": params, "n_params": fit.n_params,
            "rmse_m": fit.rmse_m, "cv_rmse_m": fit.cv_rmse_m, "cv_rmse_se_m": fit.cv_rmse_se_m,
            "aic": fit.aic, "bic": fit.bic, "warnings": list(fit.warnings)}


def fit_melt_series(ds: xr.Dataset, ablation: Ablation, *, model: str = "auto",
                    bootstrap: int = 200, seed: int = 0, max_fill_gap_minutes: float = 120.0,
                    ) -> tuple[dict, dict]:
    """Fit ``model`` (or ``auto``) to ``ablation`` with the forcing of ``ds``.

    Returns (the fit.json content without provenance, plotting data).
    """
    forcing, origin, notes = forcing_from_weather(ds, ablation,
                                                  max_fill_gap_minutes=max_fill_gap_minutes)
    t = obs_seconds(ablation, origin)
    heights = -ablation.z_ice_m      # the melt model works on the ice surface's height
    # leave-one-day-out groups: the UTC day of each observation
    groups = ablation.times.astype("datetime64[D]").astype(np.int64)
    caught: list[str] = []
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always", DirtconeWarning)
        if model == "auto":
            n_days = np.unique(groups).size
            if n_days < 3:
                raise InputDataError(f"--model auto chooses by leave-one-day-out "
                                     f"cross-validation, which needs observations on at "
                                     f"least 3 UTC days; these span {n_days}: give a longer "
                                     f"series or name a model (--model constant-T)",
                                     path=ablation.path, column="time")
            try:
                sel = select_melt_model(forcing, t, heights, groups,
                                        bootstrap=bootstrap, seed=seed)
            except ModelDomainError as exc:
                raise InputDataError(f"--model auto: {exc}", path=ablation.path) from None
            chosen, candidates, reason = sel.chosen, sel.candidates, sel.reason
        else:
            spec = parse_model(model)
            chosen = fit_melt(spec, forcing, t, heights, cv_groups=groups,
                              bootstrap=bootstrap, seed=seed)
            candidates, reason = (chosen,), f"{spec.name} was asked for (--model)"
    caught = [str(w.message) for w in rec if issubclass(w.category, DirtconeWarning)]
    t0, t1 = float(t[0]), float(t[-1])
    albedo = None
    if forcing.upwelling_shortwave_W_m2 is not None:
        try:
            albedo = station_albedo(ds, forcing, origin, t0, t1)
        except ModelDomainError as exc:      # no daytime interval: nothing to compare
            notes.append(f"measured albedo: {exc}")
        else:
            msg = albedo_check(chosen, albedo[0], albedo[1])
            if msg:
                notes.append(msg)
    tf, tf_se = temperature_factor(chosen, forcing, t0, t1)
    h_mean, h_se = chosen.mean_h_eff_W_m2K(forcing, t0, t1)
    site_notes = json.loads(ds.attrs.get("site_correction", "{}")).get("warnings", [])
    if ablation.naive_timezone is not None:
        notes.insert(0, f"{Path(ablation.path).name}: times without a UTC offset were taken "
                        f"as local time in {ablation.naive_timezone!r} ([site] timezone; "
                        f"default UTC)")
    all_warnings = list(dict.fromkeys([*site_notes, *notes, *chosen.warnings, *caught]))
    try:
        phi_t = mean_phi_tilde(chosen, forcing, t0, t1)
    except ModelDomainError as exc:
        phi_t = None
        all_warnings.append(f"phi_tilde_mean undefined: {exc}")
    result = {
        "model": chosen.model.name,
        "selection_reason": reason,
        "params": fit_summary(chosen)["params"],
        "stderr_method": chosen.stderr_method,
        "correlation": {"names": list(chosen.param_names),
                        "matrix": chosen.correlation.tolist()},
        "rmse_m": chosen.rmse_m,
        "cv_rmse_m": chosen.cv_rmse_m,
        "cv_rmse_se_m": chosen.cv_rmse_se_m,
        "cv_days": chosen.cv_days,
        "aic": chosen.aic,
        "bic": chosen.bic,
        "n_obs": chosen.n_obs,
        "h_eff_mean_W_m2K": {"value": h_mean, "stderr": h_se},
        "TF_mm_we_per_day_K": tf,
        "TF_stderr_mm_we_per_day_K": tf_se,
        "phi_tilde_mean": phi_t,
        "T_air_mean_C": forcing.mean(forcing.air_temperature_C, t0, t1),
        "shortwave_mean_W_m2": forcing.mean(forcing.shortwave_W_m2, t0, t1),
        "period_utc": [str(ablation.times[0])[:19], str(ablation.times[-1])[:19]],
        "ablation_naive_timezone": ablation.naive_timezone,
        "residual_lag1_autocorrelation": chosen.residual_lag1_autocorrelation,
        "nuisance": {"z0_m": {"value": -chosen.z0_m, "stderr": chosen.z0_stderr_m,
                              "meaning": "z_ice (lowering, +down, on the file's origin) at "
                                         "the start of the forcing window"}},
        "melt_rule": "ice melts only while the net flux Q is positive: dz/dt = -max(Q,0)/L_fus",
        "L_fus_J_m3": 303e6,
        "warnings": all_warnings,
        "candidates": [fit_summary(f) for f in candidates],
    }
    if albedo is not None:
        result["measured_albedo"] = {
            "value": albedo[0], "stderr": albedo[1], "days": albedo[2],
            "source": "station's up/down shortwave: sum(SW_out) / sum(SW_in) over the "
                      "intervals with SW_in > 50 W m-2 in the observed period; stderr from "
                      "the spread of the daily ratios"}
    if chosen.model.measured_albedo:
        # the cone model downstream needs an ice albedo: the one the station measured
        sw_in = forcing.mean(forcing.shortwave_W_m2, t0, t1)
        sw_out = forcing.mean(forcing.upwelling_shortwave_W_m2, t0, t1)
        result["effective_albedo"] = {
            "value": 1.0 - (sw_in - sw_out) / sw_in if sw_in > 0 else None,
            "source": "station-measured: 1 - sum(SW_in - SW_out) / sum(SW_in) over the "
                      "observed period (the surface under the station's upward-facing "
                      "pyranometer, not fitted)"}
    plot_data = {"times": ablation.times, "z_obs": ablation.z_ice_m,
                 "fits": {f.model.name: -f.fitted_m for f in candidates},
                 "chosen": chosen.model.name}
    return result, plot_data


def side_by_side(ds: xr.Dataset, sensor, result: dict, sensor_abl: Ablation | None = None,
                 sensor_notes: list[str] | None = None, **kwargs) -> dict:
    """The fit to the station's ablation sensor beside ``result`` (the fit to the tracked
    or filed z_ice), for fit.json's ``side_by_side``."""
    if sensor_abl is None:
        sensor_abl, sensor_notes = ablation_from_sensor(ds, sensor)
    other, _ = fit_melt_series(ds, sensor_abl, **kwargs)
    keys = ("model", "params", "rmse_m", "cv_rmse_m", "n_obs")
    return {"observed": {k: result[k] for k in keys},
            "station_sensor": {"column": sensor.ablation_column,
                               "sensor": sensor.ablation_sensor,
                               **{k: other[k] for k in (*keys, "selection_reason")},
                               "warnings": [*(sensor_notes or []), *other["warnings"]]}}


def run_fit_melt(site_path: str | os.PathLike, ablation_path: str | os.PathLike | None, *,
                 out: str | os.PathLike, model: str = "auto", plot: str | os.PathLike | None = None,
                 bootstrap: int = 200, seed: int = 0, max_bootstrap: int = 10_000) -> dict:
    """The ``fit-melt`` command: load, fit, write ``out`` (JSON) and optionally a plot.

    The observation is ``ablation_path`` (a ``time,z_ice_m`` file) or, where the site file
    names one, the station's own ablation sensor (``[melt] ablation_column``); with both,
    the file's fit is the main one and the sensor's is reported beside it
    (``side_by_side``).
    """
    from dirtcone.config import check_int
    from dirtcone.pipeline.site import check_bootstrap

    check_int(bootstrap, "--bootstrap", low=0, high=2**31 - 1,
              why="the number of bootstrap refits; 0 turns the bootstrap off")
    check_int(seed, "--seed", low=0, high=2**32 - 1, why="numpy's seeds")
    check_bootstrap(bootstrap, max_bootstrap, n_models=6 if model == "auto" else 1,
                    key="--bootstrap", raise_with="--max-bootstrap")
    if model != "auto":
        parse_model(model)  # fail before reading anything
    if plot is not None:
        from dirtcone.pipeline.plots_melt import check_plot_path

        check_plot_path(plot)
    site = load_site(site_path)
    if ablation_path is None and site.sensor is None:
        raise ConfigError(f"{site.path.name}: no observation to fit: give --ablation OBS.csv "
                          f"or name the station's ablation sensor ([melt] ablation_column)")
    inputs = [site.path, site.weather_file] + ([ablation_path] if ablation_path else [])
    for target in (out, plot):
        if target is not None:
            refuse_overwriting_inputs(target, *inputs)
    ds = load_weather(site)
    sensor_abl, sensor_notes = (ablation_from_sensor(ds, site.sensor) if site.sensor
                                else (None, []))
    from dirtcone.pipeline.ablation import ablation_from_tracks, is_tracks_csv

    if ablation_path is None:
        ablation = sensor_abl
    elif is_tracks_csv(ablation_path):  # the tracker's output: the cones' mean lowering
        ablation = ablation_from_tracks(ablation_path)
    else:
        ablation = read_ablation(ablation_path, timezone=site.site.timezone or "UTC")
    kwargs = dict(model=model, bootstrap=bootstrap, seed=seed,
                  max_fill_gap_minutes=site.weather.qc.max_fill_gap_minutes)
    result, plot_data = fit_melt_series(ds, ablation, **kwargs)
    if ablation is sensor_abl:
        result["ablation_source"] = (f"station sensor {site.sensor.ablation_column!r} "
                                     f"({site.sensor.ablation_sensor})")
        result["warnings"] = [*sensor_notes, *result["warnings"]]
    elif sensor_abl is not None:
        result["side_by_side"] = side_by_side(ds, site.sensor, result, sensor_abl,
                                              sensor_notes, **kwargs)
    result["provenance"] = provenance(
        config={"site": to_mapping(site.site), "weather": to_mapping(site.weather),
                "sensor": to_mapping(site.sensor) if site.sensor else None,
                "model": model, "bootstrap": bootstrap},
        inputs=inputs, seeds={"bootstrap": seed},
        command=f"dirtcone fit-melt {site_path}"
                + (f" --ablation {ablation_path}" if ablation_path else "")
                + f" --model {model}")
    if plot is not None:  # drawn first: a failure leaves no fit.json without its figure
        from dirtcone.pipeline.plots_melt import plot_melt_fit

        plot_melt_fit(plot_data, plot, title=f"{site.site.name or site.path.stem}: "
                      f"{result['model']}")
    write_json(out, result)
    return result


def field_case_inputs(case, folder: str | os.PathLike, *, lapse_rate_K_per_km: float = 6.5
                      ) -> tuple[MeltForcing, np.ndarray, np.ndarray]:
    """A synthetic field case (:func:`dirtcone.weather.synthetic.field_case`) through the
    real chain: its log written as TOA5 in ``folder``, read, checked, corrected to the
    site and bridged over gaps. Returns (forcing, observation times [s], ice heights [m]:
    minus the tracked lowering)."""
    from dirtcone.weather.correction import site_correct
    from dirtcone.weather.qc import quality_control
    from dirtcone.weather.readers import read_toa5
    from dirtcone.weather.site import SiteConfig, WeatherConfig
    from dirtcone.weather.synthetic import write_toa5

    path = write_toa5(case.station.frame, Path(folder) / f"case_{case.station.seed}.dat")
    weather = WeatherConfig(file=path, station_altitude_m=case.station_altitude_m,
                            lapse_rate_K_per_km=lapse_rate_K_per_km)
    ds = site_correct(quality_control(read_toa5(path)), SiteConfig(case.site_altitude_m),
                      weather)
    times = pd.DatetimeIndex(case.frames["time"]).as_unit("ns").to_numpy()
    ablation = Ablation(path=Path("frames"), times=times,
                        z_ice_m=case.frames["z_ice_m"].to_numpy(),
                        lines=np.arange(times.size) + 2)
    forcing, origin, _ = forcing_from_weather(ds, ablation)
    return forcing, obs_seconds(ablation, origin), -ablation.z_ice_m


def fit_field_case(case, folder: str | os.PathLike, *, model: str = "constant-T",
                   uncertainty: str = "auto", bootstrap: int = 200, seed: int = 0,
                   inputs: tuple | None = None) -> MeltFit:
    """Fit a synthetic field case through the real chain (:func:`field_case_inputs`;
    ``inputs``: its result, to fit one case several ways)."""
    forcing, t, heights = inputs or field_case_inputs(case, folder)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DirtconeWarning)
        return fit_melt(model, forcing, t, heights, uncertainty=uncertainty,
                        bootstrap=bootstrap, seed=seed)
