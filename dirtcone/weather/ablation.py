"""Observed ablation series: the file ``time,z_ice_m``, the tracker's ``tracks.csv``, the
station's ablation sensor -> an :class:`Ablation` (UTC times, z_ice lowering, file lines).

:func:`read_ablation` reads an ablation file (docs/weather.md, "The ablation file");
:func:`ablation_from_sensor` the station's own sonic ranger or stake;
:func:`ablation_from_tracks` the tracker's output, as follows.

``tracks.csv`` has one row per (frame, cone); the melt fit wants one z_ice per time (the
bare-ice lowering since the reference frame, positive downward, as in every dirtcone file).
The series is the mean over the cones of each frame's ``z_ice_m`` (as the paper averaged
its three cones' base points), over the good rows only: a row whose base points the
tracker flagged has no z_ice and is left out, and a frame with none left is dropped. The
frame of an unreadable file (no time) is dropped with it.

``fit-melt --ablation tracks.csv`` reads it this way, and ``dirtcone ablation tracks.csv
--out ablation.csv`` writes the series as an ordinary ablation file (``time,z_ice_m``).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from dirtcone.errors import InputDataError, InputNotFoundError
from dirtcone.weather.qc import qc_summary
from dirtcone.weather.readers import localize

if TYPE_CHECKING:
    import xarray as xr

#: the columns that make a CSV a tracks.csv (not an ablation file)
TRACKS_COLUMNS = ("time", "frame", "cone", "H_m", "z_ice_m")
#: the columns the series is made of
NEEDED_COLUMNS = ("time", "cone", "z_ice_m")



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
    #: 1-sigma of each z_ice (tracks.csv's z_ice_sigma_m, for the mean over the cones),
    #: or None when the source gives none; the melt fit weighs the points by it
    z_ice_sigma_m: np.ndarray | None = None

    def subset(self, keep: np.ndarray) -> Ablation:
        """The observations where ``keep`` (a boolean mask) is true."""
        import dataclasses

        return dataclasses.replace(
            self, times=self.times[keep], z_ice_m=self.z_ice_m[keep], lines=self.lines[keep],
            z_ice_sigma_m=None if self.z_ice_sigma_m is None else self.z_ice_sigma_m[keep])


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
    sigma = None
    if "z_ice_sigma_m" in frame.columns:
        sigma = pd.to_numeric(frame["z_ice_sigma_m"].str.strip(), errors="coerce"
                              ).to_numpy(dtype=float)
        bad = np.flatnonzero(~(np.isfinite(sigma) & (sigma > 0)))
        if bad.size:
            i = int(bad[0])
            raise InputDataError(f"not a positive number: {frame['z_ice_sigma_m'].iloc[i]!r} "
                                 f"(the 1-sigma of z_ice in metres; drop the column to fit "
                                 f"unweighted)", path=path, line=int(lines[i]),
                                 column="z_ice_sigma_m")
    return Ablation(path=path, times=t, z_ice_m=z, lines=lines,
                    naive_timezone=timezone if naive.any() else None, z_ice_sigma_m=sigma)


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
    if sensor.ablation_sensor == "depth":
        # a depth below the surface shrinks as the ice lowers: z_ice grows with -D
        x = -x
        spikes = _spikes(t_h, x, half_window_h=12.0, limit_m=DEPTH_SPIKE_M)
        if spikes.any():
            notes.append(f"ablation sensor: {int(spikes.sum())} reading(s) more than "
                         f"{DEPTH_SPIKE_M:g} m from the median of their 24 h neighbourhood "
                         f"dropped as spikes (first at line {int(lines[ok][spikes][0])})")
            keep = ~spikes
            t, x, t_h, ok = t[keep], x[keep], t_h[keep], ok[keep]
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



#: a pressure transducer's reading this far from its neighbours' median is a spike [m]
DEPTH_SPIKE_M = 0.1


def _spikes(t_h: np.ndarray, x: np.ndarray, *, half_window_h: float, limit_m: float
            ) -> np.ndarray:
    """Readings further than ``limit_m`` from the median of those within ``half_window_h``
    hours (itself included)."""
    out = np.zeros(x.size, bool)
    lo = np.searchsorted(t_h, t_h - half_window_h, side="left")
    hi = np.searchsorted(t_h, t_h + half_window_h, side="right")
    for i in range(x.size):
        out[i] = abs(x[i] - float(np.median(x[lo[i]:hi[i]]))) > limit_m
    return out


def _header(path: Path) -> list[str]:
    with open(path, encoding="utf-8", errors="replace") as fh:
        for line in fh:
            if not line.startswith("#") and line.strip():
                return [c.strip() for c in line.strip().split(",")]
    return []


def is_tracks_csv(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a ``tracks.csv`` of ``dirtcone track`` (by its header)."""
    p = Path(path)
    return p.is_file() and set(TRACKS_COLUMNS) <= set(_header(p))


def _data_lines(path: Path) -> np.ndarray:
    """File line numbers (1-based) of the data rows of a CSV with ``#`` comments."""
    lines, header_seen = [], False
    with open(path, encoding="utf-8") as fh:
        for number, text in enumerate(fh, start=1):
            if text.startswith("#") or not text.strip():
                continue
            if header_seen:
                lines.append(number)
            header_seen = True
    return np.asarray(lines, dtype=int)


def time_outliers(times) -> np.ndarray:
    """Which frames lie far outside the bulk of the sequence's times (a camera clock reset
    to 1970 after a flat battery, a year typed wrong): outside [t10 - w, t90 + w], with t10
    and t90 the 10th and 90th percentiles of the times and w = max(t90 - t10, 1 day). The
    ends of an evenly spaced sequence lie 0.125 w inside those bounds, so only a frame
    separated from the others by more than the sequence's own span is flagged. Fewer than
    5 frames: none is."""
    t = np.asarray(times, dtype="datetime64[ns]").astype(np.int64).astype(float)
    if t.size < 5:
        return np.zeros(t.size, bool)
    q10, q90 = np.percentile(t, [10, 90])
    w = max(q90 - q10, 86400e9)
    return (t < q10 - w) | (t > q90 + w)


def _has_header_line(path: Path, prefix: str) -> bool:
    """Whether one of the ``#`` lines at the top of a CSV starts with ``prefix``."""
    with open(path, encoding="utf-8", errors="replace") as fh:
        for text in fh:
            if not text.startswith("#"):
                return False
            if text.startswith(prefix):
                return True
    return False


def ablation_from_tracks(tracks_csv: str | os.PathLike, notes: list[str] | None = None):
    """The :class:`~dirtcone.weather.ablation.Ablation` of a ``tracks.csv``: per frame
    time, the mean over the cones of the good rows' z_ice (lowering); ``lines`` are each time's
    first line in the file (the cone count per time: :func:`cones_per_time`);
    ``z_ice_sigma_m`` the 1-sigma of that mean from the rows' ``z_ice_sigma_m`` (None when
    a row lacks one). Frames far
    outside the bulk of the sequence's times (:func:`time_outliers`) are flagged
    ``time_outlier`` and left out, with a note appended to ``notes`` (and logged).

    A tracks.csv of the old form (z_ice_m the ice-surface level, up positive), told apart
    by the missing ``# z_ice_m:`` header line that new files carry, is negated with a
    warning."""
    import pandas as pd

    path = Path(tracks_csv)
    t = _good_rows(path, notes)
    g = t.groupby("time", sort=True)
    mean, line = g["z_ice_m"].mean(), g["line"].min()
    times = pd.to_datetime(mean.index, utc=True).tz_convert("UTC").tz_localize(None)
    sigma = None
    if "z_ice_sigma_m" in t.columns:
        # the mean of n cones' z_ice: sqrt(sum sigma_i^2) / n (errors taken as independent)
        s = pd.to_numeric(t["z_ice_sigma_m"], errors="coerce")
        var = (s ** 2).groupby(t["time"], sort=True).sum(min_count=1)
        n = s.groupby(t["time"], sort=True).count()
        sig = (np.sqrt(var) / n).to_numpy(dtype=float)
        if np.all(np.isfinite(sig) & (sig > 0)) and (n == g["z_ice_m"].size()).all():
            sigma = sig
    return Ablation(path=path, times=times.to_numpy(dtype="datetime64[ns]"),
                    z_ice_m=mean.to_numpy(dtype=float),
                    lines=line.to_numpy(dtype=int), z_ice_sigma_m=sigma)


def cones_per_time(tracks_csv: str | os.PathLike) -> np.ndarray:
    """How many cones' good rows each time of :func:`ablation_from_tracks` averages."""
    return _good_rows(Path(tracks_csv)).groupby("time", sort=True)["z_ice_m"].size() \
        .to_numpy(dtype=int)


def _good_rows(path: Path, notes: list[str] | None = None):
    import pandas as pd

    if not path.is_file():
        raise InputNotFoundError("tracks file", path)
    t = pd.read_csv(path, comment="#")
    missing = [c for c in NEEDED_COLUMNS if c not in t.columns]
    if missing:
        raise InputDataError(f"not a tracks.csv of dirtcone track: missing column(s) "
                             f"{', '.join(missing)}", path=path, line=1)
    if not _has_header_line(path, "# z_ice_m:"):
        import logging
        import warnings

        from dirtcone.errors import DirtconeWarning

        message = (f"{path}: an old tracks.csv (no '# z_ice_m:' header line), whose z_ice_m "
                   f"is the ice-surface level (up positive): read as z_ice = -z_ice_m (the "
                   f"lowering, positive downward); re-run `dirtcone track` to write the "
                   f"current form")
        warnings.warn(message, DirtconeWarning, stacklevel=3)
        logging.getLogger(__name__).warning("%s", message)
        t["z_ice_m"] = -pd.to_numeric(t["z_ice_m"], errors="coerce")
    t["line"] = _data_lines(path)[:len(t)]
    t = t[t["time"].notna() & (t["time"].astype(str).str.strip() != "")]
    frame_times = t.groupby("time", sort=True)["frame"].first() if "frame" in t.columns \
        else t.groupby("time", sort=True)["cone"].first()
    outlier = time_outliers(pd.to_datetime(frame_times.index, utc=True).tz_convert(
        "UTC").tz_localize(None).to_numpy(dtype="datetime64[ns]"))
    if outlier.any():
        import logging

        bad = frame_times[outlier]
        note = (f"time_outlier: {len(bad)} frame(s) lie far outside the sequence's times and "
                f"are not used (a camera clock reset?): "
                + ", ".join(f"{f} ({str(k)[:19]})" for k, f in bad.items())
                + "; correct their time or remove them from the frames folder")
        logging.getLogger(__name__).warning("%s", note)
        if notes is not None:
            notes.append(note)
        t = t[~t["time"].isin(bad.index)]
    t = t[np.isfinite(pd.to_numeric(t["z_ice_m"], errors="coerce"))]
    if t.empty:
        raise InputDataError("no frame has a usable z_ice: the tracker flagged every base "
                             "point (see qa/contact_sheet.png)", path=path, column="z_ice_m")
    return t


def write_ablation_csv(tracks_csv: str | os.PathLike, out: str | os.PathLike, *,
                       command: str | None = None) -> tuple[Path, object]:
    """Write the series of a ``tracks.csv`` as an ablation file ``time,z_ice_m,n_cones``
    (UTC, ISO 8601 with ``Z``) with its provenance in ``#`` lines; return the path and the
    :class:`~dirtcone.weather.ablation.Ablation`."""
    from dirtcone.io import atomic_write
    from dirtcone.provenance import csv_header_lines, provenance

    ablation = ablation_from_tracks(tracks_csv)
    n = cones_per_time(tracks_csv)
    record = provenance(inputs=[tracks_csv], command=command, extra={
        "what": "z_ice: bare-ice lowering since the reference frame, mean over the cones "
                "of tracks.csv's z_ice_m (good rows only), metres, positive downward",
        "z_ice_sigma_m": "1-sigma of that mean, sqrt(sum sigma_i^2) / n over the cones' "
                         "z_ice_sigma_m (fit-melt weighs the points by it); absent when a "
                         "row of tracks.csv lacks one"})
    with atomic_write(out, "w", encoding="utf-8", newline="") as fh:
        for line in csv_header_lines(record):
            fh.write(line + "\n")
        sig = ablation.z_ice_sigma_m
        fh.write("time,z_ice_m,n_cones" + (",z_ice_sigma_m" if sig is not None else "") + "\n")
        # full precision: fit-melt on this file gives the fit of tracks.csv itself
        for i, (t, z, k) in enumerate(zip(np.asarray(ablation.times, dtype="datetime64[ns]"),
                                          ablation.z_ice_m, n, strict=True)):
            fh.write(f"{_iso_utc(t)},{float(z)!r},{k}"
                     + (f",{float(sig[i])!r}" if sig is not None else "")
                     + "\n")
    return Path(out), ablation


def _iso_utc(t: np.datetime64) -> str:
    """ISO 8601 with Z, to the second unless the time has a fraction of one."""
    whole = t.astype("datetime64[s]")
    return f"{whole if whole == t else t}Z"
