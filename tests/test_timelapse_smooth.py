"""The robust smoother over time (dirtcone/timelapse/smooth.py): on series whose truth is
known, it must fill the frames that gave no value, leave out the values that jump, and
give sigmas that cover."""

from __future__ import annotations

import numpy as np
import pytest

from dirtcone.timelapse.process import SMOOTH_COLUMNS, TRACK_COLUMNS, add_smoothed
from dirtcone.timelapse.smooth import smooth_series

DAY = 86400.0


def _series(seed: int, n_days: int = 12, sigma: float = 0.004):
    """A cone's height growing by day and resting by night (frames every 3 h, 05-20 h),
    measured with noise ``sigma`` [m]."""
    rng = np.random.default_rng(seed)
    t = np.array([d * DAY + h * 3600.0 for d in range(n_days) for h in (5, 8, 11, 14, 17, 20)])
    hours = (t / 3600.0) % 24
    melt = np.clip(np.sin(np.pi * (hours - 6) / 12), 0, None)  # the daytime cycle
    rate = 0.03 * melt * (1 + 0.3 * rng.standard_normal())      # m/day
    truth = 0.1 + np.concatenate([[0.0], np.cumsum(rate[1:] * np.diff(t) / DAY)])
    y = truth + sigma * rng.standard_normal(len(t))
    return t, truth, y, np.full(len(t), sigma)


def test_it_fills_gaps_and_covers_the_truth():
    cover1, cover2, errs = [], [], []
    for seed in range(20):
        t, truth, y, s = _series(seed)
        y[[7, 8, 20, 41]] = np.nan           # frames that gave no value
        res = smooth_series(t, y, s)
        assert np.all(np.isfinite(res.value))
        e = res.value - truth
        errs.append(e)
        cover1.append(np.mean(np.abs(e) <= res.sigma))
        cover2.append(np.mean(np.abs(e) <= 2 * res.sigma))
    errs = np.concatenate(errs)
    # smoothing beats a frame's own noise (4 mm), and its sigmas cover about as a Gaussian
    assert np.sqrt(np.mean(errs**2)) < 0.004
    assert 0.55 <= np.mean(cover1) <= 0.9
    assert np.mean(cover2) >= 0.88


def test_values_that_jump_are_left_out_and_named():
    t, truth, y, s = _series(3)
    y[[15, 40]] += np.array([0.05, -0.08])  # 12 and 20 sigma off
    res = smooth_series(t, y, s)
    assert set(np.flatnonzero(res.outlier)) == {15, 40}
    assert np.max(np.abs(res.value - truth)) < 0.01


def test_sigmas_too_small_are_scaled_up_by_what_the_series_shows():
    t, truth, y, s = _series(5, sigma=0.006)
    res = smooth_series(t, y, s / 3)  # the frames claim 2 mm, they scatter by 6
    assert 2.0 < res.sigma_scale < 4.5
    assert np.mean(np.abs(res.value - truth) <= 2 * res.sigma) >= 0.85


def test_too_few_values_give_nan_not_a_guess():
    t = np.array([0.0, 3600.0, 7200.0])
    res = smooth_series(t, np.array([0.1, np.nan, np.nan]), np.full(3, 0.001))
    assert np.all(np.isnan(res.value))


def test_tracks_rows_get_the_smoothed_columns_and_flags():
    t, _, y, s = _series(1, n_days=3)
    y[4] = np.nan
    y[9] += 0.1
    import datetime as dt

    rows = []
    for ti, yi, si in zip(t, y, s, strict=True):
        time = dt.datetime.fromtimestamp(1.56e9 + ti, dt.UTC).isoformat()
        rows.append([time, f"f{ti:.0f}.jpg", "c", *["1.0"] * 6, f"{yi:.5f}", "0.01000",
                     "0.9", "ok", f"{si:.5f}", "0.00100", "single", "0.00050"])
    rows.append(["", "broken.jpg", "c", *["nan"] * 9, "unreadable", "nan", "nan", "single",
                 "nan"])
    add_smoothed(rows, ["c"])
    assert all(len(r) == len(TRACK_COLUMNS) for r in rows)
    at = {c: TRACK_COLUMNS.index(c) for c in SMOOTH_COLUMNS}
    assert rows[4][at["smooth_flag"]] == "H: smoothed"
    assert np.isfinite(float(rows[4][at["H_smooth_m"]]))
    assert rows[9][at["smooth_flag"]] == "H: outlier"
    assert rows[0][at["smooth_flag"]] == "ok"
    assert rows[-1][at["H_smooth_m"]] == "nan" and rows[-1][at["smooth_flag"]] == ""
    # running it again gives the same rows (the columns are replaced, not added twice)
    again = [list(r) for r in rows]
    add_smoothed(again, ["c"])
    assert again == rows


@pytest.mark.parametrize("bad", [np.array([0.0, 2.0, 1.0]) * DAY])
def test_times_out_of_order_are_not_smoothed(bad):
    res = smooth_series(bad, np.array([0.1, 0.2, 0.3]), np.full(3, 0.001))
    assert np.all(np.isnan(res.value))
