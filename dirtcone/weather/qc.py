"""Quality control of station series: flag, never silently fill.

:func:`quality_control` adds to each variable ``X`` an ancillary variable ``X_qc`` (CF:
``flag_masks``/``flag_values`` and ``flag_meanings``; a sample may carry several bits) and
links it through ``X.attrs["ancillary_variables"]``. Values that fail a check are
replaced by NaN (the raw value is gone from the output, its flag says why); the one
correction made is small negative shortwave at night, a known sensor offset, which is
set to 0 and flagged. Missing rows (gaps in the time axis) become NaN rows flagged
``no_record`` so that the axis is regular.

:func:`qc_summary` says how much of each variable was flagged, and why.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import xarray as xr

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

#: Spike thresholds for variables other than temperature (canonical units).
_SPIKE_LIMITS = {"air_pressure": 5.0, "relative_humidity": 40.0}


def quality_control(ds: xr.Dataset, qc: QCConfig | None = None) -> xr.Dataset:
    """Check a series from :mod:`~dirtcone.weather.readers`; return it with flags.

    Checks, in order: timestamp order and duplicates (sorted; a repeated time keeps its
    first row), gaps (regular axis, ``no_record``), missing values, range
    (:data:`~dirtcone.weather.vocabulary.QUANTITIES`), small negative shortwave (set to 0),
    spikes (departure from the 7-sample running median; temperature by ``qc.spike_K``),
    stuck sensors (``qc.stuck_samples`` equal non-zero values in a row).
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

    # --- regular axis ---
    t_kept = t_int[keep]
    step_ns = None
    gaps = []
    if t_kept.size >= 3:
        diffs = np.diff(t_kept)
        values, counts = np.unique(diffs, return_counts=True)
        step_ns = int(values[np.argmax(counts)])
        if step_ns > 0 and np.all((t_kept - t_kept[0]) % step_ns == 0):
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
        else:
            step_ns = None
    out = ds.copy()
    summary: dict = {
        "n_records_in_file": int(n_in),
        "n_time_steps": int(out.sizes["time"]),
        "nominal_interval_s": None if step_ns is None else step_ns / 1e9,
        "n_out_of_order": int(out_of_order.sum()),
        "n_duplicate_rows_dropped": int(dup_dropped.size),
        "duplicate_lines_dropped": [int(x) for x in lines[dup_dropped][:20]],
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
        x[bad_range] = np.nan
        limit = qc.spike_K if name == "air_temperature" else _SPIKE_LIMITS.get(name)
        if limit is not None:
            med = pd.Series(x).rolling(7, center=True, min_periods=3).median().to_numpy()
            with np.errstate(invalid="ignore"):
                spike = np.abs(x - med) > limit
            flags[spike] |= FLAG["spike"]
            x[spike] = np.nan
        stuck = _stuck(x, qc.stuck_samples)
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
    out.attrs["qc_summary"] = json.dumps(summary)
    out.attrs["qc_config"] = json.dumps({"night_shortwave_floor_W_m2":
                                         qc.night_shortwave_floor_W_m2,
                                         "spike_K": qc.spike_K,
                                         "stuck_samples": qc.stuck_samples})
    return out


def qc_summary(ds: xr.Dataset) -> dict:
    """The summary that :func:`quality_control` recorded (how much was flagged, and why)."""
    if "qc_summary" not in ds.attrs:
        raise ValueError("this dataset has not been through quality_control()")
    return json.loads(ds.attrs["qc_summary"])


def _stuck(x: np.ndarray, min_run: int) -> np.ndarray:
    """Mask of runs of >= ``min_run`` equal, finite, non-zero consecutive values."""
    n = x.size
    if n < min_run:
        return np.zeros(n, bool)
    change = np.ones(n, bool)
    change[1:] = ~(x[1:] == x[:-1])
    run_id = np.cumsum(change) - 1
    run_len = np.bincount(run_id)
    long_run = run_len[run_id] >= min_run
    return long_run & np.isfinite(x) & (x != 0.0)


def decode_flags(flags: np.ndarray) -> list[list[str]]:
    """The flag meanings set in each value of a ``*_qc`` array."""
    return [[m for m in FLAG_MEANINGS if int(f) & int(FLAG[m])] for f in np.asarray(flags)]
