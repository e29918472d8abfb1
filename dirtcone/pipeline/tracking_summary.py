"""What the tracker lost, per cone, in words a field user can act on.

``tracks.csv`` carries a flag on every (frame, cone) row: ``ok``, a frame-level reason
(``dark``, ``unreadable``, ``truncated``, ``foggy`` ...: the whole frame was skipped), or
point-level reasons (``top: ambiguous_peak (ratio 0.95); left_base: ...``: the frame was
good but that cone's value was not). ``stabilization.csv`` has a row for every file,
including those without a usable time (``no_timestamp``), which tracks.csv cannot hold.
This module tallies both and turns the cases a user must know about into warnings for the
run's log and the report: files skipped for a reason the user can fix (no timestamp,
unreadable or truncated, another frame size), a cone whose values are lost in many good
frames, and a cone whose points leave the image. Night, glare, blur and fog frames are
expected in a season and only counted.
"""

from __future__ import annotations

import re
from collections import Counter
from dataclasses import dataclass, field

from dirtcone.timelapse.site import POINT_NAMES

#: the point names of tracks.csv's point-level flags
POINTS = POINT_NAMES

#: a cone whose value is missing in more than this fraction of its good frames is reported
LOST_WARNING_FRACTION = 0.2

#: frame-level reasons that a user can fix, with what to do
FIXABLE_FRAME_REASONS = {
    "no_timestamp": "set [camera] timestamp to a strptime pattern of the file names, or "
                    "restore the files' EXIF DateTimeOriginal",
    "unreadable": "the files are not images or are damaged: copy them again from the card",
    "truncated": "the files end early (an interrupted copy): copy them again from the card",
    "size_changed": "the frame size changed (another camera or setting): split the sequence "
                    "into two sites with their own reference frame and points",
}


@dataclass
class ConeTrackingSummary:
    """One cone's tally over the sequence."""

    cone: str
    n_frames: int = 0
    n_good_frames: int = 0          #: frames that passed the frame checks
    n_values: int = 0               #: good frames with a finite H
    reasons: Counter = field(default_factory=Counter)   #: point-level reasons, by name
    near_edge_frames: int = 0       #: good frames where a point's window left the image

    @property
    def n_lost(self) -> int:
        return self.n_good_frames - self.n_values

    def as_row(self) -> list:
        top = ", ".join(f"{k} {v}" for k, v in self.reasons.most_common(3))
        return [self.cone, self.n_frames, self.n_good_frames, self.n_values, self.n_lost,
                top or "-"]


def _reason_names(flag: str) -> list[str]:
    """``'top: ambiguous_peak (ratio 0.95); left_base: window_edge'`` ->
    ``['top: ambiguous_peak', 'left_base: window_edge']``."""
    names = []
    for part in flag.split(";"):
        part = part.strip()
        m = re.match(r"(\w+): (\w+)", part)
        if m and m.group(1) in POINTS:
            names.append(f"{m.group(1)}: {m.group(2)}")
    return names


def summarize_tracks(tracks) -> dict[str, ConeTrackingSummary]:
    """Tally a tracks table (a pandas DataFrame of tracks.csv) per cone."""
    import numpy as np

    out: dict[str, ConeTrackingSummary] = {}
    for row in tracks.itertuples(index=False):
        s = out.setdefault(row.cone, ConeTrackingSummary(row.cone))
        s.n_frames += 1
        flag = str(row.flag) if isinstance(row.flag, str) else "ok"
        names = _reason_names(flag)
        frame_level = flag != "ok" and not names and not np.isfinite(row.H_m)
        if frame_level:
            continue
        s.n_good_frames += 1
        if np.isfinite(row.H_m):
            s.n_values += 1
        s.reasons.update(names)
        if "near_image_edge" in flag:
            s.near_edge_frames += 1
    return out


def tracking_warnings(summaries: dict[str, ConeTrackingSummary]) -> list[str]:
    """The warnings a user must see: points that leave the image, and cones whose values
    are lost in more than :data:`LOST_WARNING_FRACTION` of their good frames."""
    warnings = []
    for s in summaries.values():
        if s.near_edge_frames:
            warnings.append(
                f"{s.cone}: its points leave the image in {s.near_edge_frames} of "
                f"{s.n_good_frames} good frames (near_image_edge), so H and z_ice are "
                f"missing there: the ice lowering or the camera's motion carried the cone "
                f"out of the frame. Aim the camera lower, or give a later reference frame "
                f"([camera] reference_frame) and pick the points there")
        if s.n_good_frames and s.n_lost > LOST_WARNING_FRACTION * s.n_good_frames:
            reasons = ", ".join(f"{k} ({v})" for k, v in s.reasons.most_common(3))
            warnings.append(
                f"{s.cone}: H is missing in {s.n_lost} of {s.n_good_frames} good frames "
                f"(the tracker flagged the points: {reasons or 'no reason recorded'}); "
                f"check the contact sheet (qa/); copy picks_export.csv next to the site "
                f"file, correct it, and name the copy in [camera] picks (docs/timelapse.md)")
    return warnings


def frame_reason(flag: str) -> str:
    """``'dark (median grey 8 < 30)'`` -> ``'dark'``; ``'unreadable: x.jpg: ...'`` ->
    ``'unreadable'``."""
    m = re.match(r"\s*([a-z_]+)", flag or "")
    return m.group(1) if m else "unknown"


def summarize_frames(stabilization) -> tuple[Counter, dict[str, list[str]]]:
    """Frame-level reasons in a stabilization table (a DataFrame of stabilization.csv):
    the count per reason (``ok`` included) and the frame names per reason."""
    counts: Counter = Counter()
    names: dict[str, list[str]] = {}
    for frame, flag in zip(stabilization["frame"], stabilization["flag"], strict=True):
        reason = frame_reason(str(flag))
        counts[reason] += 1
        names.setdefault(reason, []).append(str(frame))
    return counts, names


def frame_warnings(stabilization, *, show: int = 3) -> list[str]:
    """One warning per fixable frame-level reason, naming the first frames and the fix."""
    counts, names = summarize_frames(stabilization)
    out = []
    for reason, advice in FIXABLE_FRAME_REASONS.items():
        if counts.get(reason):
            first = ", ".join(names[reason][:show])
            more = f" and {counts[reason] - show} more" if counts[reason] > show else ""
            out.append(f"{counts[reason]} frame(s) skipped ({reason}): {first}{more}; "
                       f"{advice} (stabilization.csv lists every file with its reason)")
    return out


def stabilization_line(stabilization) -> str:
    """``8 frames: 6 registered (reference included), 2 flagged (low_contrast 1,
    stabilization_failed 1)``, from a DataFrame of stabilization.csv."""
    counts, _ = summarize_frames(stabilization)
    n = sum(counts.values())
    ok = counts.get("ok", 0)
    flagged = ", ".join(f"{k} {v}" for k, v in counts.most_common() if k != "ok")
    return (f"{n} frames: {ok} registered (reference included), {n - ok} flagged"
            + (f" ({flagged})" if flagged else ""))


def tracking_line(tracks) -> str:
    """``cone-1 180 of 190 good frames with H, cone-2 ...``, from a DataFrame of
    tracks.csv."""
    parts = [f"{s.cone} H in {s.n_values} of {s.n_good_frames} good frames"
             for s in summarize_tracks(tracks).values()]
    return "; ".join(parts)
