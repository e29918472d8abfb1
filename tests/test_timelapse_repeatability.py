"""The base level's repeatability from a cone's series (timelapse/process.py), and the
error bars it widens in tracks.csv's rows."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dirtcone.timelapse.process import (
    MIN_OFFSET_FRAMES,
    add_base_repeatability,
    base_repeatability_px,
    reference_offset_px,
)


def _series(sigma_px, n=200, seed=1, gaps=True):
    rng = np.random.default_rng(seed)
    hours = np.array([d * 24 + h for d in range(n // 14 + 1) for h in range(6, 20)])[:n]
    if gaps:
        hours = np.delete(hours, rng.choice(len(hours), 10, replace=False))
    t = hours * 3600.0
    trend = 300 + 0.8 * hours + 0.002 * hours ** 2  # the base sinks as the ice melts
    return t, trend + rng.normal(0, sigma_px, len(t))


@pytest.mark.parametrize("sigma", [0.05, 0.2, 1.0])
def test_repeatability_recovers_the_scatter_not_the_trend(sigma):
    t, y = _series(sigma)
    assert base_repeatability_px(t, y) == pytest.approx(sigma, rel=0.2)


def test_repeatability_needs_enough_frames():
    assert math.isnan(base_repeatability_px([0, 3600, 7200], [1.0, 2.0, 3.0]))
    t, y = _series(0.1, n=40)
    y[::3] = np.nan  # NaN values are skipped
    assert np.isfinite(base_repeatability_px(t, y))


def _rows(t, y, z_sigma="0.00100"):
    import datetime as dt

    rows = []
    for i, (ti, yi) in enumerate(zip(t, y, strict=True)):
        when = dt.datetime.fromtimestamp(ti, dt.UTC).isoformat()
        rows.append([when, f"f{i}.jpg", "c", "0", "0", "0", f"{yi:.4f}", "0", f"{yi:.4f}",
                     "0.3", "0.01", "0.9", "ok", "0.00100", z_sigma, "single"])
    return rows


def test_rows_are_widened_by_the_excess_over_the_assumed_precision():
    t, y = _series(0.3, n=120)
    rows = _rows(t, y)
    rows[0][14] = "0.00000"  # the reference frame: z_ice = 0 exactly
    sigma = add_base_repeatability(rows, {"c": 100.0}, "f0.jpg")["c"]
    assert sigma == pytest.approx(0.3, rel=0.2)
    extra = 2 * (sigma ** 2 - 0.5 * 0.1 ** 2) / 100.0 ** 2
    assert float(rows[5][14]) == pytest.approx(math.sqrt(1e-6 + extra), abs=1e-5)
    assert float(rows[5][13]) == pytest.approx(math.sqrt(1e-6 + 0.5 * extra), abs=1e-5)
    assert rows[0][14] == "0.00000"
    # a series more precise than assumed is left alone
    t, y = _series(0.02, n=120)
    rows = _rows(t, y)
    add_base_repeatability(rows, {"c": 100.0}, "f0.jpg")
    assert all(r[14] == "0.00100" and r[13] == "0.00100" for r in rows)


def test_the_reference_offset_is_the_gaps_line_at_the_reference_time():
    # silhouette errors e_s(t) ~ N(0.1, 0.15), its reference frame's e_s(ref) = -0.15
    # (other light); templates e_T(t) ~ N(0, 0.05); a drift between the two of 0.3 px
    # a day (a template on the growing pile's foot): the gaps, hourly over 12 days
    rng = np.random.default_rng(3)
    t = np.arange(1, 12 * 24) * 3600.0
    drift = 0.3 * t / 86400.0
    gaps = rng.normal(0.1, 0.15, len(t)) + 0.15 - rng.normal(0.0, 0.05, len(t)) + drift
    assert reference_offset_px(t, gaps, 0.0) == pytest.approx(0.25, abs=0.06)
    assert np.median(gaps) > 1.5  # what the whole series' median would have said
    # the reference frame in the middle of the series: the window either side of it
    assert reference_offset_px(t, gaps - 0.3 * 6, 6 * 86400.0) == pytest.approx(0.25,
                                                                                abs=0.06)
    # not enough frames in the window (or the silhouette off: no gaps): unknown
    assert math.isnan(reference_offset_px(t[:MIN_OFFSET_FRAMES - 1],
                                          gaps[:MIN_OFFSET_FRAMES - 1], 0.0))
    assert math.isnan(reference_offset_px(t, np.full(len(t), math.nan), 0.0))
    assert math.isnan(reference_offset_px(t + 5 * 86400.0, gaps, 0.0))


def test_the_reference_frames_offset_widens_z_ice_only():
    t, y = _series(0.02, n=120)  # a precise series: the repeatability adds nothing
    rows = _rows(t, y)
    add_base_repeatability(rows, {"c": 100.0}, "f0.jpg", reference_offset_px={"c": 0.3})
    extra = (0.3 ** 2 - 0.5 * 0.1 ** 2) / 100.0 ** 2  # the reference frame's term
    assert float(rows[5][14]) == pytest.approx(math.sqrt(1e-6 + extra), abs=1e-5)
    assert rows[5][13] == "0.00100"  # H does not use the reference frame
    assert rows[0][14] == "0.00100"  # the reference frame's own z_ice is not widened
    # an offset within the repeatability changes nothing
    rows = _rows(t, y)
    add_base_repeatability(rows, {"c": 100.0}, "f0.jpg", reference_offset_px={"c": 0.01})
    assert all(r[14] == "0.00100" and r[13] == "0.00100" for r in rows)
