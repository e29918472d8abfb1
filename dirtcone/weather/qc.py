"""Quality control of station series: flag, never silently fill.

:func:`quality_control` adds to each variable ``X`` an ancillary variable ``X_qc`` (CF:
``flag_masks``/``flag_values`` and ``flag_meanings``; a sample may carry several bits) and
links it through ``X.attrs["ancillary_variables"]``. Values that fail a check are
replaced by NaN (the raw value is gone from the output, its flag says why); the one
correction made is small negative shortwave at night, a known sensor offset, which is
set to 0 and flagged. The time axis is made regular on the logger's grid (its most common
step, at its most common phase): missing rows (gaps) become NaN rows flagged
``no_record``; a row stamped between the grid's times (a clock hiccup) cannot be placed on
it and is dropped, its line listed in the summary (its grid slot is then a flagged gap);
more than :data:`OFF_GRID_MAX_FRACTION` of such rows is an error naming the first one.

:func:`qc_summary` says how much of each variable was flagged, and why.
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pandas as pd
import xarray as xr

from dirtcone.errors import DirtconeWarning, InputDataError
from dirtcone.weather.site import QCConfig
from dirtcone.weather.vocabulary import QUANTITIES, SHORTWAVE

#: Flag bits, in order; ``flag_masks`` are 1, 2, 4, ...
FLAG_MEANINGS = (
    "missing_in_file",
    "no_record",
    "out_of_range",
    "spike",
    "stuck_sensor",
    "negative_shortwave_set_to_zero",
    "timestamp_out_of_order",
    "duplicate_timestamp",
)
FLAG = {name: np.uint8(1 << i) for i, name in enumerate(FLAG_MEANINGS)}
#: Flags whose value was removed (NaN) or never existed.
BAD = (FLAG["missing_in_file"] | FLAG["no_record"] | FLAG["out_of_range"] | FLAG["spike"]
       | FLAG["stuck_sensor"])

#: More rows off the logger's time grid than this fraction is an error, not a defect to
#: drop (a clock reset or a change of interval: the file needs splitting).
OFF_GRID_MAX_FRACTION = 0.01

#: Spike thresholds for variables other than temperature (canonical units).
_SPIKE_LIMITS = {"air_pressure": 5.0, "relative_humidity": 40.0}


def quality_control(ds: xr.Dataset, qc: QCConfig | None = None) -> xr.Dataset:
    """Check a series from :mod:`~dirtcone.weather.readers`; return it with flags.

    Checks, in order: timestamp order and duplicates (sorted; a repeated time keeps its
    first row), the time grid (the most common step and phase; rows off it dropped and
    listed), gaps (regular axis, ``no_record``), missing values, range
    (:data:`~dirtcone.weather.vocabulary.QUANTITIES`), small negative shortwave (set to 0),
    spikes (departure from the 7-sample running median; temperature by ``qc.spike_K``),
    stuck sensors (``qc.stuck_samples`` equal values in a row; shortwave at 0 and humidity at
    100 % exempt, wind at exactly 0 not: see :func:`_stuck`).
    """
    qc = qc or QCConfig()
    variables = [v for v in ds.data_vars if v in QUANTITIES]
    times = ds["time"].values
    n_in = times.size
    lines = ds["source_line"].values if "source_line" in ds.coords else np.full(n_in, -1)

    # --- timestamps: order and duplicates ---
    t_int = times.astype("datetime64[ns]").astype(np.int64)
    running_max = np.maximum.accumulate(t_int)
    out_of_order = np.zeros(n_in, bool)
    out_of_order[1:] = t_int[1:] < running_max[:-1]
    order = np.argsort(t_int, kind="stable")
    t_sorted = t_int[order]
    first = np.ones(n_in, bool)
    first[1:] = t_sorted[1:] != t_sorted[:-1]
    keep = order[first]
    dup_dropped = order[~first]
    had_dup = np.zeros(n_in, bool)
    # mark the kept row of each duplicated time
    dup_times = np.unique(t_sorted[~first])
    had_dup[keep] = np.isin(t_int[keep], dup_times)
    ds = ds.isel(time=keep)
    row_flags = np.zeros(keep.size, np.uint8)
    row_flags[out_of_order[keep]] |= FLAG["timestamp_out_of_order"]
    row_flags[had_dup[keep]] |= FLAG["duplicate_timestamp"]

    # --- regular axis: the most common step, on the most common phase ---
    t_kept = t_int[keep]
    lines_kept = lines[keep]
    step_ns = None
    gaps = []
    off_grid_lines: list[int] = []
    if t_kept.size >= 3:
        diffs = np.diff(t_kept)
        values, counts = np.unique(diffs, return_counts=True)
        step_ns = int(values[np.argmax(counts)])
        phases, counts = np.unique(t_kept % step_ns, return_counts=True)
        on_grid = (t_kept % step_ns) == phases[np.argmax(counts)]
        if not on_grid.all():
            off = np.flatnonzero(~on_grid)
            off_grid_lines = [int(x) for x in lines_kept[off]]
            if off.size > max(1, OFF_GRID_MAX_FRACTION * t_kept.size):
                raise InputDataError(
                    f"{off.size} of {t_kept.size} timestamps are not on the logger's "
                    f"{step_ns / 1e9:g}-s grid (the first: "
                    f"{str(np.datetime64(int(t_kept[off[0]]), 'ns'))[:19].replace('T', ' ')}): "
                    f"the clock was "
                    f"reset or the interval changed; split the file at that line or "
                    f"resample it to one interval",
                    path=ds.attrs.get("source_file"),
                    line=off_grid_lines[0] if off_grid_lines[0] > 0 else None,
                    column=_time_column(ds))
            # a row between the grid's times cannot be placed on the axis: it is dropped
            # (listed in the summary), and its grid slot becomes a flagged gap
            ds = ds.isel(time=np.flatnonzero(on_grid))
            row_flags = row_flags[on_grid]
            t_kept = t_kept[on_grid]
    if t_kept.size >= 2 and step_ns:
        diffs = np.diff(t_kept)
        # integer arithmetic: np.arange on ns epochs would round through float64
        full = t_kept[0] + step_ns * np.arange((t_kept[-1] - t_kept[0]) // step_ns + 1)
        big = np.flatnonzero(diffs > step_ns)
        gaps = [(int(t_kept[i]), int(t_kept[i + 1])) for i in big]
        if full.size != t_kept.size:
            idx = np.searchsorted(full, t_kept)
            flags_full = np.full(full.size, FLAG["no_record"], np.uint8)
            flags_full[idx] = row_flags
            ds = ds.reindex(time=full.astype("datetime64[ns]"))
            ds["source_line"] = ds["source_line"].fillna(-1).astype(np.int64)
            row_flags = flags_full
    out = ds.copy()
    summary: dict = {
        "n_records_in_file": int(n_in),
        "n_time_steps": int(out.sizes["time"]),
        "nominal_interval_s": None if step_ns is None else step_ns / 1e9,
        "n_out_of_order": int(out_of_order.sum()),
        "n_duplicate_rows_dropped": int(dup_dropped.size),
        "duplicate_lines_dropped": [int(x) for x in lines[dup_dropped][:20]],
        "n_off_grid_rows_dropped": len(off_grid_lines),
        "off_grid_lines_dropped": off_grid_lines[:20],
        "n_gaps": len(gaps),
        "longest_gap_s": (max(b - a for a, b in gaps) / 1e9) if gaps else 0.0,
        "gaps_utc": [[str(np.datetime64(a, "ns"))[:19], str(np.datetime64(b, "ns"))[:19]]
                     for a, b in gaps[:20]],
        "variables": {},
    }

    for name in variables:
        x = out[name].values.astype(float).copy()
        flags = row_flags.copy()
        q = QUANTITIES[name]
        missing = ~np.isfinite(x) & ((flags & FLAG["no_record"]) == 0)
        flags[missing] |= FLAG["missing_in_file"]
        if name in SHORTWAVE:
            small_neg = (x < 0.0) & (x >= qc.night_shortwave_floor_W_m2)
            x[small_neg] = 0.0
            flags[small_neg] |= FLAG["negative_shortwave_set_to_zero"]
            lo = qc.night_shortwave_floor_W_m2
        else:
            lo = q.valid_min
        with np.errstate(invalid="ignore"):
            bad_range = np.isfinite(x) & ((x < lo) | (x > q.valid_max))
        flags[bad_range] |= FLAG["out_of_range"]
        if bad_range.any():
            _warn_out_of_range(out, name, x, bad_range, lo, q)
        x[bad_range] = np.nan
        limit = qc.spike_K if name == "air_temperature" else _SPIKE_LIMITS.get(name)
        if limit is not None:
            med = pd.Series(x).rolling(7, center=True, min_periods=3).median().to_numpy()
            with np.errstate(invalid="ignore"):
                spike = np.abs(x - med) > limit
            flags[spike] |= FLAG["spike"]
            x[spike] = np.nan
        stuck = _stuck(x, qc.stuck_samples, _stuck_exempt(name, x))
        flags[stuck] |= FLAG["stuck_sensor"]
        x[stuck] = np.nan

        attrs = dict(out[name].attrs)
        attrs["ancillary_variables"] = f"{name}_qc"
        out[name] = ("time", x, attrs)
        out[f"{name}_qc"] = ("time", flags, {
            "long_name": f"quality flags of {name}",
            "standard_name": "status_flag",
            "flag_masks": np.array([FLAG[m] for m in FLAG_MEANINGS], np.uint8),
            "flag_values": np.array([FLAG[m] for m in FLAG_MEANINGS], np.uint8),
            "flag_meanings": " ".join(FLAG_MEANINGS),
        })
        n = int(x.size)
        counts = {m: int(np.count_nonzero(flags & FLAG[m])) for m in FLAG_MEANINGS}
        usable = int(np.count_nonzero(np.isfinite(x)))
        summary["variables"][name] = {
            "n": n, "n_usable": usable,
            "fraction_flagged_bad": 0.0 if n == 0 else round(1.0 - usable / n, 6),
            "flag_counts": {k: v for k, v in counts.items() if v},
        }
        if bad_range.any():
            src = out["source_line"].values if "source_line" in out.coords else None
            summary["variables"][name]["out_of_range_lines"] = (
                [] if src is None else [int(v) for v in src[bad_range][:20]])
    out.attrs["qc_summary"] = json.dumps(summary)
    out.attrs["qc_config"] = json.dumps({"night_shortwave_floor_W_m2":
                                         qc.night_shortwave_floor_W_m2,
                                         "spike_K": qc.spike_K,
                                         "stuck_samples": qc.stuck_samples})
    return out


#: Variables whose single out-of-range values also get a warning (besides the flag and the
#: count in the summary): an air temperature outside -60..+40 degC at a glacier station is
#: a sensor fault or a unit slip, and the melt models are driven by it (issue 16).
WARN_OUT_OF_RANGE = ("air_temperature",)


def _warn_out_of_range(ds: xr.Dataset, name: str, x: np.ndarray, bad: np.ndarray,
                       lo: float, q) -> None:
    """A :class:`~dirtcone.errors.DirtconeWarning` naming the file, the column and the
    first lines of ``name``'s values outside [``lo``, ``q.valid_max``] (they are flagged
    ``out_of_range`` and not used)."""
    if name not in WARN_OUT_OF_RANGE:
        return
    idx = np.flatnonzero(bad)
    src = ds["source_line"].values if "source_line" in ds.coords else np.full(x.size, -1)
    shown = ", ".join(f"line {int(src[i])}: {x[i]:g}" if src[i] > 0 else f"{x[i]:g}"
                      for i in idx[:5])
    more = f" and {idx.size - 5} more" if idx.size > 5 else ""
    where = ds.attrs.get("source_file", "the station log")
    column = ds[name].attrs.get("source_column", name)
    warnings.warn(
        f"{where}, column {column!r}: {idx.size} {q.long_name} value(s) outside the "
        f"plausible {lo:g} to {q.valid_max:g} {q.units} of a glacier station ({shown}{more}) "
        f"are flagged out_of_range and not used; check the sensor and the column's unit",
        DirtconeWarning, stacklevel=3)


def _time_column(ds: xr.Dataset) -> str | None:
    return ds["time"].attrs.get("source_column") or None


def qc_summary(ds: xr.Dataset) -> dict:
    """The summary that :func:`quality_control` recorded (how much was flagged, and why)."""
    if "qc_summary" not in ds.attrs:
        raise ValueError("this dataset has not been through quality_control()")
    return json.loads(ds.attrs["qc_summary"])


def _stuck_exempt(name: str, x: np.ndarray) -> np.ndarray:
    """Values that may legitimately repeat for hours, per variable (see :func:`_stuck`)."""
    with np.errstate(invalid="ignore"):
        if name in SHORTWAVE:
            return x == 0.0       # night (and night offsets set to 0)
        if name == "relative_humidity":
            return x >= 100.0     # saturation: fog or cloud pins the sensor at 100 %
        if name == "distance_to_surface":
            return np.ones(x.shape, bool)   # a stake read by hand repeats; no melt, no change
    return np.zeros(x.shape, bool)  # wind: a run of exact zeros is a frozen anemometer


def _stuck(x: np.ndarray, min_run: int, exempt: np.ndarray | None = None) -> np.ndarray:
    """Mask of runs of >= ``min_run`` equal, finite consecutive values, except ``exempt``.

    Rules (by :func:`_stuck_exempt`): shortwave exactly 0 is night, not a stuck sensor;
    relative humidity at or above 100 % is saturation (fog); every other value, zero
    included, counts: a wind speed of exactly 0 for hours is a frozen or iced anemometer
    (a real calm still shows the sensor's noise and gusts).
    """
    n = x.size
    if n < min_run:
        return np.zeros(n, bool)
    change = np.ones(n, bool)
    change[1:] = ~(x[1:] == x[:-1])
    run_id = np.cumsum(change) - 1
    run_len = np.bincount(run_id)
    long_run = run_len[run_id] >= min_run
    out = long_run & np.isfinite(x)
    if exempt is not None:
        out &= ~exempt
    return out


def decode_flags(flags: np.ndarray) -> list[list[str]]:
    """The flag meanings set in each value of a ``*_qc`` array."""
    return [[m for m in FLAG_MEANINGS if int(f) & int(FLAG[m])] for f in np.asarray(flags)]
