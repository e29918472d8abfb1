"""Manual picks: ``frame,cone,point,x_px,y_px`` CSV files to seed, override or validate
the tracker, and the same form exported for correction.

Pick coordinates are pixels of the frame they were picked on (as a person clicks on the
raw image); the tracker converts them with that frame's stabilisation matrix. ``point``
is one of ``top``, ``left_base``, ``right_base``.
"""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path

from dirtcone.errors import InputDataError
from dirtcone.timelapse.site import POINT_NAMES

PICK_COLUMNS = ("frame", "cone", "point", "x_px", "y_px")

Picks = dict[tuple[str, str, str], tuple[float, float]]


def read_picks(path: str | os.PathLike, *, cones: tuple[str, ...] | None = None) -> Picks:
    """Read a picks CSV (``#`` comment lines allowed); rows with an empty coordinate
    are skipped (a point the person left unpicked)."""
    path = Path(path)
    if not path.is_file():
        raise InputDataError("picks file not found", path=path)
    picks: Picks = {}
    with open(path, newline="", encoding="utf-8") as fh:
        lines = [(i + 1, line) for i, line in enumerate(fh) if not line.startswith("#")]
    if not lines:
        raise InputDataError(f"empty picks file; expected the header {','.join(PICK_COLUMNS)}",
                             path=path)
    reader = csv.DictReader([line for _, line in lines])
    missing = [c for c in PICK_COLUMNS if c not in (reader.fieldnames or [])]
    if missing:
        raise InputDataError(f"missing column(s) {', '.join(missing)}; expected "
                             f"{','.join(PICK_COLUMNS)}", path=path, line=lines[0][0])
    for (line_no, _), row in zip(lines[1:], reader, strict=False):
        if row["point"] not in POINT_NAMES:
            raise InputDataError(f"unknown point {row['point']!r}; use one of "
                                 f"{', '.join(POINT_NAMES)}", path=path, line=line_no,
                                 column="point")
        if cones is not None and row["cone"] not in cones:
            raise InputDataError(f"unknown cone {row['cone']!r}; the site file has "
                                 f"{', '.join(cones)}", path=path, line=line_no, column="cone")
        if not row["x_px"].strip() and not row["y_px"].strip():
            continue
        try:
            x, y = float(row["x_px"]), float(row["y_px"])
        except ValueError:
            raise InputDataError(f"not a number: x_px={row['x_px']!r}, y_px={row['y_px']!r}",
                                 path=path, line=line_no, column="x_px") from None
        if not (math.isfinite(x) and math.isfinite(y)):
            continue
        picks[(row["frame"], row["cone"], row["point"])] = (x, y)
    return picks


def write_picks_rows(writer, frame: str, cone: str, points: dict[str, tuple[float, float]]):
    """Rows of one frame and cone (NaN -> empty fields, to be picked by hand)."""
    for name in POINT_NAMES:
        x, y = points[name]
        ok = math.isfinite(x) and math.isfinite(y)
        writer.writerow([frame, cone, name, f"{x:.3f}" if ok else "", f"{y:.3f}" if ok else ""])
