"""The tracked ice-surface series the melt fit reads: averaged over the cones, and
restricted to the period the weather series covers."""

from __future__ import annotations

from pathlib import Path

import numpy as np

#: cones' lowering series agree when they differ by at most this many combined sigmas ...
AGREEMENT_SIGMAS = 3.0
#: ... or by at most this fraction of the other cones' lowering (the ice melts at
#: slightly different rates at the cones' spots: a real difference, not an error)
AGREEMENT_FRACTION = 0.25


def cone_outliers(tracks_csv: Path) -> tuple[list[str], dict[str, float]]:
    """The cones whose z_ice series disagrees with the other cones' (a wrong scale:
    distance_m 40 for 4.0, a mis-clicked rod), and each cone's disagreement.

    For each cone, at the times it shares with the others: d = its z_ice minus the median
    over the cones (which one outlier among three or more cannot move), s = the combined
    1-sigma (its z_ice_sigma_m and the cones' median one). Over the later half of those times (where the lowering has grown), the median of
    |d| / s is its disagreement; a cone disagrees when that exceeds
    :data:`AGREEMENT_SIGMAS` and |d| also exceeds :data:`AGREEMENT_FRACTION` of the
    median lowering. Needs three cones (with two, which is wrong cannot be told) and the
    ``z_ice_sigma_m`` column; otherwise nothing is flagged."""
    import pandas as pd

    t = pd.read_csv(tracks_csv, comment="#")
    if not {"time", "cone", "z_ice_m", "z_ice_sigma_m"} <= set(t.columns):
        return [], {}
    z = t.pivot_table(index="time", columns="cone", values="z_ice_m", aggfunc="first")
    s = t.pivot_table(index="time", columns="cone", values="z_ice_sigma_m", aggfunc="first")
    z = z.apply(pd.to_numeric, errors="coerce")
    s = s.apply(pd.to_numeric, errors="coerce").reindex_like(z)
    cones = [str(c) for c in z.columns]
    if len(cones) < 3:
        return [], {}
    score: dict[str, float] = {}
    ref = z.median(axis=1)            # of every cone: one outlier of three cannot move it
    ref_sigma = s.median(axis=1)
    for c in z.columns:
        ok = z[c].notna() & ref.notna() & s[c].notna() & ref_sigma.notna()
        if ok.sum() < 2:
            continue
        d = (z[c] - ref)[ok].to_numpy(float)
        sigma = np.hypot(s[c][ok].to_numpy(float), ref_sigma[ok].to_numpy(float))
        mag = np.abs(ref[ok].to_numpy(float))
        late = slice(len(d) // 2, None)
        ratio = np.abs(d[late]) / np.maximum(sigma[late], 1e-12)
        excess = np.abs(d[late]) > AGREEMENT_FRACTION * mag[late]
        score[str(c)] = float(np.median(np.where(excess, ratio, 0.0)))
    bad = [c for c, v in score.items() if v > AGREEMENT_SIGMAS]
    if len(bad) * 2 >= len(cones):         # no majority to hold on to: not one outlier
        return [], score
    return bad, score


def _without_cones(tracks_csv: Path, cones: list[str], folder: Path) -> Path:
    """A copy of ``tracks_csv`` in ``folder`` with the z_ice of ``cones`` emptied (every
    line kept, so that messages name the original's lines)."""
    import csv
    import io

    lines = Path(tracks_csv).read_text(encoding="utf-8").splitlines(keepends=True)
    out, header = [], None
    for line in lines:
        if line.startswith("#") or not line.strip():
            out.append(line)
            continue
        row = next(csv.reader([line]))
        if header is None:
            header = row
            out.append(line)
            continue
        fields = dict(zip(header, row, strict=False))
        if fields.get("cone") in cones:
            for key in ("z_ice_m", "z_ice_sigma_m"):
                if key in header and header.index(key) < len(row):
                    row[header.index(key)] = ""
            buf = io.StringIO()
            csv.writer(buf, lineterminator="\n").writerow(row)
            line = buf.getvalue()
        out.append(line)
    path = folder / Path(tracks_csv).name
    path.write_text("".join(out), encoding="utf-8")
    return path


def ablation_from_tracks(tracks_csv: Path, notes: list[str] | None = None):
    """The ablation series the melt fit uses (:mod:`dirtcone.weather.ablation`): z_ice
    averaged over the cones per frame (with the 1-sigma of that mean), frames far outside
    the bulk of the sequence's times (:func:`~dirtcone.weather.ablation.time_outliers`)
    flagged ``time_outlier`` and left out, with a note appended to ``notes``.

    Before the average, the cones' series must agree (:func:`cone_outliers`): a cone that
    does not is named in a note (``cone_outlier``) and left out of the average."""
    import dataclasses
    import logging
    import tempfile

    from dirtcone.weather.ablation import ablation_from_tracks as from_tracks

    tracks_csv = Path(tracks_csv)
    bad, score = cone_outliers(tracks_csv) if tracks_csv.is_file() else ([], {})
    if not bad:
        return from_tracks(tracks_csv, notes=notes)
    note = ("cone_outlier: the ice lowering of cone(s) "
            + ", ".join(f"{c} ({score[c]:.1f} sigma)" for c in bad)
            + f" disagrees with the other cones' by more than {AGREEMENT_SIGMAS:g} combined "
              f"sigmas (and {AGREEMENT_FRACTION:.0%} of their lowering): left out of the "
              f"average the melt fit uses; check that cone's scale (distance_m, scale, "
              f"px_per_m) and its base points")
    logging.getLogger(__name__).warning("%s", note)
    if notes is not None:
        notes.append(note)
    with tempfile.TemporaryDirectory(prefix="dirtcone-tracks-") as tmp:
        ab = from_tracks(_without_cones(tracks_csv, bad, Path(tmp)), notes=notes)
    return dataclasses.replace(ab, path=tracks_csv)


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
