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
from dirtcone.errors import DirtconeWarning, InputDataError, InputNotFoundError, ModelDomainError
from dirtcone.io import write_json
from dirtcone.model.melt import (
    MeltFit,
    MeltForcing,
    fit_melt,
    mean_phi_tilde,
    parse_model,
    select_melt_model,
    temperature_factor,
)
from dirtcone.provenance import provenance
from dirtcone.weather.qc import qc_summary
from dirtcone.weather.readers import localize
from dirtcone.weather.site import load_site
from dirtcone.weather.station import load_weather, refuse_overwriting_inputs

SW_IN = "surface_downwelling_shortwave_flux_in_air"
SW_OUT = "surface_upwelling_shortwave_flux_in_air"


@dataclass(frozen=True)
class Ablation:
    """An observed ice-surface series: UTC times, heights and their lines in the file."""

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
    any datum, increasing upward, so falling as the ice melts: a series that rises
    significantly is refused as a flipped sign.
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
        raise InputDataError(f"not a finite number: {frame['z_ice_m'].iloc[i]!r} (heights in "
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
    _check_heights_fall(path, t, z, header_line)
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


def _check_heights_fall(path: Path, t: np.ndarray, z: np.ndarray, header_line: int) -> None:
    """Refuse a series whose heights rise significantly: the sign convention is flipped.

    The trend is a least-squares line; it counts as rising when its slope is positive by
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
    if slope > 0 and slope > 2.0 * se:
        raise InputDataError(
            f"the heights rise by {slope * 1e3:.1f} +- {se * 1e3:.1f} mm per day over the "
            f"series: z_ice_m is the height of the ice surface (metres, up positive), which "
            f"falls as the ice melts; did you give the ablation depth (positive downward)? "
            f"Then negate the column", path=path, line=header_line, column="z_ice_m")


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
                sel = select_melt_model(forcing, t, ablation.z_ice_m, groups,
                                        bootstrap=bootstrap, seed=seed)
            except ModelDomainError as exc:
                raise InputDataError(f"--model auto: {exc}", path=ablation.path) from None
            chosen, candidates, reason = sel.chosen, sel.candidates, sel.reason
        else:
            spec = parse_model(model)
            chosen = fit_melt(spec, forcing, t, ablation.z_ice_m, cv_groups=groups,
                              bootstrap=bootstrap, seed=seed)
            candidates, reason = (chosen,), f"{spec.name} was asked for (--model)"
    caught = [str(w.message) for w in rec if issubclass(w.category, DirtconeWarning)]
    t0, t1 = float(t[0]), float(t[-1])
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
        "nuisance": {"z0_m": {"value": chosen.z0_m, "stderr": chosen.z0_stderr_m,
                              "meaning": "ice height at the start of the forcing window"}},
        "melt_rule": "ice melts only while the net flux Q is positive: dz/dt = -max(Q,0)/L_fus",
        "L_fus_J_m3": 303e6,
        "warnings": all_warnings,
        "candidates": [fit_summary(f) for f in candidates],
    }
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
                 "fits": {f.model.name: f.fitted_m for f in candidates},
                 "chosen": chosen.model.name}
    return result, plot_data


def run_fit_melt(site_path: str | os.PathLike, ablation_path: str | os.PathLike, *,
                 out: str | os.PathLike, model: str = "auto", plot: str | os.PathLike | None = None,
                 bootstrap: int = 200, seed: int = 0, max_bootstrap: int = 10_000) -> dict:
    """The ``fit-melt`` command: load, fit, write ``out`` (JSON) and optionally a plot.
    ``bootstrap`` over ``max_bootstrap`` refits is refused with the time it would take."""
    from dirtcone.config import check_int
    from dirtcone.pipeline.site import check_bootstrap

    check_int(bootstrap, "--bootstrap", low=0, high=2**31 - 1,
              why="the number of bootstrap refits; 0 turns the bootstrap off")
    check_int(seed, "--seed", low=0, high=2**32 - 1, why="numpy's seeds")
    check_bootstrap(bootstrap, max_bootstrap, n_models=3 if model == "auto" else 1,
                    key="--bootstrap", raise_with="--max-bootstrap")
    if model != "auto":
        parse_model(model)  # fail before reading anything
    if plot is not None:
        from dirtcone.pipeline.plots_melt import check_plot_path

        check_plot_path(plot)
    site = load_site(site_path)
    for target in (out, plot):
        if target is not None:
            refuse_overwriting_inputs(target, site.path, site.weather_file, ablation_path)
    ds = load_weather(site)
    ablation = read_ablation(ablation_path, timezone=site.site.timezone or "UTC")
    result, plot_data = fit_melt_series(
        ds, ablation, model=model, bootstrap=bootstrap, seed=seed,
        max_fill_gap_minutes=site.weather.qc.max_fill_gap_minutes)
    result["provenance"] = provenance(
        config={"site": to_mapping(site.site), "weather": to_mapping(site.weather),
                "model": model, "bootstrap": bootstrap},
        inputs=[site.path, site.weather_file, ablation.path], seeds={"bootstrap": seed},
        command=f"dirtcone fit-melt {site_path} --ablation {ablation_path} --model {model}")
    if plot is not None:  # drawn first: a failure leaves no fit.json without its figure
        from dirtcone.pipeline.plots_melt import plot_melt_fit

        plot_melt_fit(plot_data, plot, title=f"{site.site.name or site.path.stem}: "
                      f"{result['model']}")
    write_json(out, result)
    return result
