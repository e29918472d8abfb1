"""The station's checked series as a field scientist reads them: a figure and a QC table.

Used by ``dirtcone weather --plot`` and by the field report. The figure has one panel per
quantity that the series holds (shortwave in and out, the daily albedo, air temperature,
wind, relative humidity, pressure), each with the values quality control removed (red) or
corrected and kept (orange, e.g. a small negative night-time shortwave set to 0).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

#: CF name -> (short name, axis label)
PANELS = (
    ("surface_downwelling_shortwave_flux_in_air", "SW in", "shortwave (W m$^{-2}$)"),
    ("air_temperature", "T", "air temperature (°C)"),
    ("wind_speed", "wind", "wind (m s$^{-1}$)"),
    ("relative_humidity", "RH", "relative humidity (%)"),
    ("air_pressure", "p", "pressure (hPa)"),
)
SW_OUT = "surface_upwelling_shortwave_flux_in_air"
SW_IN = PANELS[0][0]

#: CF name -> short name, for tables and the summary line
SHORT = {name: short for name, short, _ in PANELS} | {SW_OUT: "SW out"}


def daily_albedo(ds) -> tuple[np.ndarray, np.ndarray]:
    """Days (datetime64[D]) and each day's albedo: sum of SW out over sum of SW in, over the
    steps with SW in above 50 W m-2 and both values finite. [-]"""
    t = ds["time"].values.astype("datetime64[ns]")
    sw_in = ds[SW_IN].values.astype(float)
    sw_out = ds[SW_OUT].values.astype(float)
    day = t.astype("datetime64[D]")
    ok = np.isfinite(sw_in) & np.isfinite(sw_out) & (sw_in > 50.0)
    days, albedo = [], []
    for d in np.unique(day[ok]):
        m = ok & (day == d)
        if m.sum() >= 3:
            days.append(d)
            albedo.append(float(sw_out[m].sum() / sw_in[m].sum()))
    return np.asarray(days, dtype="datetime64[D]"), np.asarray(albedo)


def station_figure(ds, *, title: str = ""):
    """The figure (matplotlib, Agg) of a checked series, or None when it holds nothing to
    draw."""
    from dirtcone.plotting import figures

    plt = figures()   # (no pyplot: the backend is left alone)

    if not any(n in ds for n, _, _ in PANELS):
        return None
    with plt.rc_context({"font.size": 10, "xtick.labelsize": 9, "ytick.labelsize": 9}):
        return _draw(ds, plt, title)


def _draw(ds, plt, title):
    from dirtcone.weather.qc import BAD

    present = [(n, s, lab) for n, s, lab in PANELS if n in ds]
    has_albedo = SW_IN in ds and SW_OUT in ds
    n_panels = len(present) + int(has_albedo)
    fig, axes = plt.subplots(n_panels, 1, figsize=(8.5, 1.8 * n_panels + 0.6), sharex=True,
                             squeeze=False, constrained_layout=True)
    axes = list(axes[:, 0])
    t = ds["time"].values
    for ax, (n, short, lab) in zip(axes, present, strict=False):
        series = [(n, short, "C0")]
        if n == SW_IN and SW_OUT in ds:
            series.append((SW_OUT, "SW out", "C1"))
        for name, label, color in series:
            v = ds[name].values.astype(float)
            ax.plot(t, v, lw=0.7, color=color, label=label)
            qc = ds.get(name + "_qc")
            if qc is None or name != n:
                continue
            flags = qc.values.astype(np.uint8)
            raw = ds[name + "_raw"].values if name + "_raw" in ds else v
            floor = np.nanmin(v) if np.isfinite(v).any() else 0.0
            removed = (flags & BAD) != 0
            kept = (flags != 0) & ~removed
            for mask, c, what in ((removed, "red", "removed by QC"),
                                  (kept, "0.6", "corrected by QC, kept (e.g. night set to 0)")):
                if mask.any():
                    ax.plot(t[mask], np.where(np.isfinite(raw[mask]), raw[mask], floor),
                            marker="|", linestyle="none", ms=5, color=c,
                            label=f"{what} ({int(mask.sum())})")
        ax.set_ylabel(lab, fontsize=9)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=9)
        if len(ax.get_lines()) > 1:
            ax.legend(fontsize=8, loc="upper left", ncols=3, framealpha=0.8)
    if has_albedo:
        ax = axes[-1]
        days, albedo = daily_albedo(ds)
        centres = days.astype("datetime64[ns]") + np.timedelta64(12, "h")
        ax.plot(centres, albedo, "o-", ms=3, color="C2", lw=0.8)
        ax.set_ylabel("daily albedo\nSW out / SW in", fontsize=9)
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=9)
    axes[-1].set_xlabel("time (UTC)", fontsize=9)
    fig.autofmt_xdate()
    if title:
        fig.suptitle(title, fontsize=9)
    return fig


def plot_station(ds, path: str | os.PathLike, *, title: str = "") -> Path:
    """Write :func:`station_figure` of ``ds`` to ``path`` (PNG, SVG or PDF)."""
    from dirtcone.errors import InputDataError
    from dirtcone.io import save_figure

    fig = station_figure(ds, title=title)
    if fig is None:
        raise InputDataError("the station series holds none of shortwave, temperature, "
                             "wind, humidity or pressure: nothing to plot")
    return save_figure(fig, path, dpi=110)


def qc_table(ds) -> tuple[list[str], list[list]]:
    """Header and rows of the QC count table: one row per variable, one column per flag
    (counts of time steps), the usable steps and the fraction removed."""
    summary = json.loads(ds.attrs.get("qc_summary", "{}")).get("variables", {})
    flags = sorted({f for v in summary.values() for f in v.get("flag_counts", {})})
    header = ["variable", "steps", "usable", "removed", *[f.replace("_", " ") for f in flags]]
    rows = []
    for name, v in summary.items():
        counts = v.get("flag_counts", {})
        rows.append([SHORT.get(name, name), v.get("n"), v.get("n_usable"),
                     f"{100 * v.get('fraction_flagged_bad', 0):.2g} %",
                     *[counts.get(f, 0) for f in flags]])
    return header, rows


def percent(fraction: float) -> str:
    """``0.0123`` -> ``'1.2 %'``; ``0`` -> ``'0 %'``."""
    return "0 %" if not fraction else f"{100 * fraction:.2g} %"


def summary_line(ds, path) -> str:
    """``wrote aws.nc: 1728 steps of 10 min, 2019-06-07 00:10 to 2019-06-19 00:00 UTC;
    removed by QC: T 0.17 %, SW in 0.98 %, ...``"""
    summary = json.loads(ds.attrs.get("qc_summary", "{}"))
    t = ds["time"].values.astype("datetime64[m]")
    step = summary.get("nominal_interval_s")
    removed = ", ".join(f"{SHORT.get(k, k)} {percent(v.get('fraction_flagged_bad', 0))}"
                        for k, v in summary.get("variables", {}).items())
    period = f"{str(t[0]).replace('T', ' ')} to {str(t[-1]).replace('T', ' ')} UTC"
    every = f" of {step / 60:g} min" if step else ""
    return (f"wrote {path}: {ds.sizes['time']} steps{every}, {period}; removed by QC: "
            f"{removed or 'nothing'}")
