"""The tracker's output as an ablation series: ``tracks.csv`` -> an ablation record.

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

import os
from pathlib import Path

import numpy as np

from dirtcone.errors import InputDataError, InputNotFoundError

#: the columns that make a CSV a tracks.csv (not an ablation file)
TRACKS_COLUMNS = ("time", "frame", "cone", "H_m", "z_ice_m")
#: the columns the series is made of
NEEDED_COLUMNS = ("time", "cone", "z_ice_m")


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
    """The :class:`~dirtcone.pipeline.melt_job.Ablation` of a ``tracks.csv``: per frame
    time, the mean over the cones of the good rows' z_ice (lowering); ``lines`` are each time's
    first line in the file (the cone count per time: :func:`cones_per_time`). Frames far
    outside the bulk of the sequence's times (:func:`time_outliers`) are flagged
    ``time_outlier`` and left out, with a note appended to ``notes`` (and logged).

    A tracks.csv of the old form (z_ice_m the ice-surface level, up positive), told apart
    by the missing ``# z_ice_m:`` header line that new files carry, is negated with a
    warning."""
    import pandas as pd

    from dirtcone.pipeline.melt_job import Ablation

    path = Path(tracks_csv)
    t = _good_rows(path, notes)
    g = t.groupby("time", sort=True)
    mean, line = g["z_ice_m"].mean(), g["line"].min()
    times = pd.to_datetime(mean.index, utc=True).tz_convert("UTC").tz_localize(None)
    return Ablation(path=path, times=times.to_numpy(dtype="datetime64[ns]"),
                    z_ice_m=mean.to_numpy(dtype=float),
                    lines=line.to_numpy(dtype=int))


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
    :class:`~dirtcone.pipeline.melt_job.Ablation`."""
    from dirtcone.io import atomic_write
    from dirtcone.provenance import csv_header_lines, provenance

    ablation = ablation_from_tracks(tracks_csv)
    n = cones_per_time(tracks_csv)
    record = provenance(inputs=[tracks_csv], command=command, extra={
        "what": "z_ice: bare-ice lowering since the reference frame, mean over the cones "
                "of tracks.csv's z_ice_m (good rows only), metres, positive downward"})
    with atomic_write(out, "w", encoding="utf-8", newline="") as fh:
        for line in csv_header_lines(record):
            fh.write(line + "\n")
        fh.write("time,z_ice_m,n_cones\n")
        for t, z, k in zip(np.asarray(ablation.times, dtype="datetime64[s]"),
                           ablation.z_ice_m, n, strict=True):
            fh.write(f"{t}Z,{z:.5f},{k}\n")
    return Path(out), ablation
