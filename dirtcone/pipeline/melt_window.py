"""The tracked ice-surface series the melt fit reads: averaged over the cones, and
restricted to the period the weather series covers."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def ablation_from_tracks(tracks_csv: Path, notes: list[str] | None = None):
    """The ablation series the melt fit uses (:mod:`dirtcone.weather.ablation`): z_ice
    averaged over the cones per frame (with the 1-sigma of that mean), frames far outside
    the bulk of the sequence's times (:func:`~dirtcone.weather.ablation.time_outliers`)
    flagged ``time_outlier`` and left out, with a note appended to ``notes``."""
    from dirtcone.weather.ablation import ablation_from_tracks as from_tracks

    return from_tracks(tracks_csv, notes=notes)


def weather_window(ds) -> tuple[np.datetime64, np.datetime64]:
    """The period the weather series covers (the start of its first averaging interval to
    the end of its last), as the melt fit reads it."""
    times = ds["time"].values.astype("datetime64[ns]")
    step = np.median(np.diff(times)) if times.size > 1 else np.timedelta64(0, "ns")
    label = ds.attrs.get("time_label", "end")
    return (times[0] - step, times[-1]) if label == "end" else (times[0], times[-1] + step)


def trim_to_weather(ablation, ds) -> tuple[object, str | None]:
    """The tracked series restricted to the weather's period, and a warning naming what was
    dropped (None when nothing was). No overlap at all is left to the fit's own error."""
    w0, w1 = weather_window(ds)
    inside = (ablation.times >= w0) & (ablation.times <= w1)
    if inside.all() or not inside.any() or inside.sum() < 2:
        return ablation, None
    dropped = ablation.times[~inside]

    def fmt(t):
        return str(t)[:16].replace("T", " ")

    periods = []
    if (ablation.times < w0).any():
        periods.append(f"{fmt(dropped.min())} to {fmt(ablation.times[ablation.times < w0][-1])}")
    if (ablation.times > w1).any():
        periods.append(f"{fmt(ablation.times[ablation.times > w1][0])} to {fmt(dropped.max())}")
    message = (f"the weather covers only part of the tracked period: the melt fit uses the "
               f"{int(inside.sum())} frames from {fmt(ablation.times[inside][0])} to "
               f"{fmt(ablation.times[inside][-1])} UTC and leaves out {dropped.size} frames "
               f"({' and '.join(periods)} UTC, outside the station series {fmt(w0)} to "
               f"{fmt(w1)} UTC); extend the station log to use them")
    return ablation.subset(inside), message
