"""Time as information: a robust Kalman (Rauch-Tung-Striebel) smoother for a tracked
series such as H(t) or z_ice(t).

H and z_ice change by millimetres per hour, so a frame's value that jumps by centimetres
from its neighbours is an outlier, and a frame that gave no value (a flagged top, a drop
on the lens) can still be estimated from the frames around it. The model is a local
linear trend: the state is the value and its rate [m, m/day]; the rate wanders as a
random walk whose spectral density ``q = rate_scale^2 / day`` lets it change by about
``rate_scale`` in a day (the day's melt starting and stopping). Each frame's own sigma is
its measurement noise.

Robustness: the smoother is run, each value's normalised residual (its distance from the
smoothed value of the other frames, over the combined sigma) is computed, values beyond
``outlier_sigma`` are left out as outliers, and the smoother is run again (a few rounds).
The frames' sigmas are scaled by the factor that makes the accepted residuals' robust
chi-square one per value (never below 1): where the per-frame sigmas are too small, the
smoothed sigma says so.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

DAY_S = 86400.0


@dataclasses.dataclass(frozen=True)
class SmoothedSeries:
    """The smoothed values and their 1-sigma [the series' unit], per frame (NaN before
    the first and after the last value), which frames were left out as outliers, and the
    factor applied to the frames' sigmas."""

    value: np.ndarray
    sigma: np.ndarray
    outlier: np.ndarray
    sigma_scale: float
    rate_scale_per_day: float


def _rts(t_day: np.ndarray, y: np.ndarray, r2: np.ndarray, q: float, rate0: float,
         rate0_sigma: float):
    """Kalman filter and RTS smoother of a local linear trend; ``y`` NaN where missing;
    the rate starts at ``rate0`` +- ``rate0_sigma`` [unit/day]. Returns the smoothed
    means and variances of the value."""
    n = len(t_day)
    first = int(np.flatnonzero(np.isfinite(y))[0])
    x = np.array([y[first], rate0])
    p = np.diag([r2[first], rate0_sigma**2])
    xs_f, ps_f, xs_p, ps_p, fs = [], [], [], [], []
    t_prev = t_day[0]
    for k in range(n):
        dt = t_day[k] - t_prev
        f = np.array([[1.0, dt], [0.0, 1.0]])
        qk = q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
        xp = f @ x
        pp = f @ p @ f.T + qk
        if np.isfinite(y[k]):
            s = pp[0, 0] + r2[k]
            gain = pp[:, 0] / s
            x = xp + gain * (y[k] - xp[0])
            p = pp - np.outer(gain, pp[0, :])
        else:
            x, p = xp, pp
        xs_p.append(xp)
        ps_p.append(pp)
        xs_f.append(x)
        ps_f.append(p)
        fs.append(f)
        t_prev = t_day[k]
    xs, ps = [None] * n, [None] * n
    xs[-1], ps[-1] = xs_f[-1], ps_f[-1]
    for k in range(n - 2, -1, -1):
        f = fs[k + 1]
        c = ps_f[k] @ f.T @ np.linalg.pinv(ps_p[k + 1])
        xs[k] = xs_f[k] + c @ (xs[k + 1] - xs_p[k + 1])
        ps[k] = ps_f[k] + c @ (ps[k + 1] - ps_p[k + 1]) @ c.T
    return np.array([v[0] for v in xs]), np.array([m[0, 0] for m in ps])


def smooth_series(t_s, value, sigma, *, rate_scale_per_day: float | None = None,
                  outlier_sigma: float = 4.0, rounds: int = 3) -> SmoothedSeries:
    """The robust smoother of the module docstring. ``t_s``: times [s], increasing;
    ``value``, ``sigma``: per frame, NaN where the frame gave none. ``rate_scale_per_day``:
    how much the rate may change in a day [unit/day]; default the series' own robust
    rate (the median absolute change per day between values), at least 1e-3."""
    t = np.asarray(t_s, float) / DAY_S
    y = np.asarray(value, float).copy()
    s = np.asarray(sigma, float)
    n = len(t)
    nan = np.full(n, np.nan)
    ok = np.isfinite(y) & np.isfinite(s) & (s > 0)
    if ok.sum() < 3 or np.any(np.diff(t) < 0):
        return SmoothedSeries(nan, nan, np.zeros(n, bool), math.nan, math.nan)
    tt, yy = t[ok], y[ok]
    rates = np.diff(yy) / np.maximum(np.diff(tt), 1e-3)
    if rate_scale_per_day is None:
        rate_scale_per_day = max(1e-3, float(np.median(np.abs(rates))))
    # the rate starts at the series' own median rate, within three of its scales
    rate0, rate0_sigma = float(np.median(rates)), 3 * rate_scale_per_day
    q = rate_scale_per_day**2
    outlier = np.zeros(n, bool)
    scale = 1.0
    for _ in range(rounds):
        use = ok & ~outlier
        if use.sum() < 3:
            break
        yv = np.where(use, y, np.nan)
        m, v = _rts(t, yv, (scale * s) ** 2, q, rate0, rate0_sigma)
        # each value against the others: remove its own weight from the smoothed value
        # (for a Gaussian update, the leave-one-out residual is r / (1 - v / sigma^2))
        r2 = (scale * s) ** 2
        loo = np.where(ok, (y - m) / np.maximum(1e-12, 1 - np.minimum(v / r2, 0.999)), np.nan)
        z = loo / np.sqrt(r2 + v)
        new_scale = max(1.0, math.sqrt(float(np.nanmedian(z[use] ** 2)) / 0.455))
        new_out = ok & (np.abs(z) > outlier_sigma)
        if np.array_equal(new_out, outlier) and abs(new_scale - scale) < 0.05:
            break
        outlier, scale = new_out, scale * new_scale
    yv = np.where(ok & ~outlier, y, np.nan)
    m, v = _rts(t, yv, (scale * s) ** 2, q, rate0, rate0_sigma)
    known = np.flatnonzero(ok & ~outlier)
    inside = (np.arange(n) >= known[0]) & (np.arange(n) <= known[-1])
    return SmoothedSeries(np.where(inside, m, np.nan), np.where(inside, np.sqrt(v), np.nan),
                          outlier, scale, rate_scale_per_day)
