"""Ice and grain-top profiles of a simulated pile, and the cone diagnostics.

Definitions (paper Fig. 1, Sec. III): the ice line is the line through the centres of
the fixed grains (the grains glued to the ice); the grain top is the upper envelope of the
mobile disks seen by a rolling probe of radius ``<r>`` (it bridges the dips between
surface grains); ``h`` is the height of the ice dome above the bare ice far away, ``e_t``
the vertical thickness of grains at the dome's summit, ``H = h + e_t``, ``theta`` the
slope angle of the ice cone's flanks, ``e_s`` the layer thickness on the flanks measured
normal to them, ``A = e_s / e_t``, ``theta0`` the side angle of the settled initial pile.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit


@njit(cache=True)
def _probe_envelope(xg, x, y, r, mobile, probe, lx, out):
    dxg = xg[1] - xg[0]
    ng = xg.shape[0]
    for g in range(ng):
        out[g] = -1e300
    for i in range(x.shape[0]):
        if not mobile[i]:
            continue
        reach = r[i] + probe
        g0 = math.floor((x[i] - reach - xg[0]) / dxg)
        g1 = math.ceil((x[i] + reach - xg[0]) / dxg)
        for gg in range(g0, g1 + 1):
            g = gg % ng
            dx = xg[0] + gg * dxg - x[i]
            d2 = reach * reach - dx * dx
            if d2 > 0.0:
                yt = y[i] + math.sqrt(d2) - probe
                if yt > out[g]:
                    out[g] = yt


def grid_for(width_m: float, spacing_m: float) -> np.ndarray:
    """Evenly spaced abscissae covering the periodic width ``[0, width)``. [m]"""
    n = max(round(width_m / spacing_m), 8)
    return (np.arange(n) + 0.5) * (width_m / n)


def ice_line(xg, x_fixed_m, y_fixed_m, width_m: float) -> np.ndarray:
    """Height of the ice line at ``xg`` (periodic linear interpolation of fixed grains)."""
    order = np.argsort(x_fixed_m)
    xs, ys = np.asarray(x_fixed_m)[order], np.asarray(y_fixed_m)[order]
    return np.interp(xg, xs, ys, period=width_m)


def grain_top(xg, x_m, y_m, radius_m, mobile, *, probe_m: float, width_m: float,
              y_ice_m) -> np.ndarray:
    """Upper envelope of the mobile grains seen by a probe disk; ``y_ice`` where none."""
    out = np.empty(xg.size)
    _probe_envelope(np.asarray(xg, float), np.asarray(x_m, float), np.asarray(y_m, float),
                    np.asarray(radius_m, float), np.asarray(mobile, np.bool_), float(probe_m),
                    float(width_m), out)
    return np.maximum(out, y_ice_m)


@dataclass(frozen=True)
class ConeDiagnostics:
    """The scalar diagnostics of one profile pair (SI; angles in degrees; NaN = n/a)."""

    h_m: float
    e_t_m: float
    H_m: float
    e_s_m: float
    A: float
    theta_deg: float
    theta_top_deg: float
    x_summit_m: float
    base_level_m: float


def _flank_slope(xg, yv, lo, hi):
    sel = slice(lo, hi)
    if hi - lo < 3:
        return math.nan
    return float(np.polyfit(xg[sel], yv[sel], 1)[0])


def cone_diagnostics(xg, y_ice, y_top, *, base_level_m: float, min_height_m: float,
                     window_m: float) -> ConeDiagnostics:
    """h, e_t, H, e_s, A and theta from one pair of profiles (see module docstring).

    ``base_level_m`` is the bare-ice level; ``min_height_m`` the dome height below which
    flank angles are not measured (NaN); ``window_m`` the half-width over which ``e_t`` is
    averaged around the summit. The flanks are the stretches from the summit to the foot
    (where the ice comes back within 10 % of h of the base level); slopes are fitted on
    their middle half (25-75 % of the horizontal extent).
    """
    thick = y_top - y_ice
    covered = thick > 0
    dxg = xg[1] - xg[0]
    nwin = max(int(window_m / dxg), 1)
    if not covered.any():
        nan = math.nan
        return ConeDiagnostics(0.0, 0.0, 0.0, nan, nan, nan, nan, nan, base_level_m)
    # summit: highest point of the smoothed ice line under the grains
    kernel = np.ones(2 * nwin + 1) / (2 * nwin + 1)
    smooth = np.convolve(np.pad(y_ice, nwin, mode="wrap"), kernel, mode="valid")
    # ties (a flat ice line) go to the thickest column, so the summit starts at the centre
    cand = np.where(covered, smooth + 1e-6 * thick, -np.inf)
    s = int(np.argmax(cand))
    h = float(smooth[s] - base_level_m)
    idx = np.arange(s - nwin, s + nwin + 1) % xg.size
    e_t = float(np.mean(thick[idx]))
    nan = math.nan
    theta = theta_top = e_s = nan
    if h >= min_height_m:
        above = (y_ice - base_level_m) > 0.1 * h
        right = s
        while right + 1 < xg.size and above[right + 1]:
            right += 1
        left = s
        while left - 1 >= 0 and above[left - 1]:
            left -= 1
        slopes, slopes_top, es = [], [], []
        for a, b, sign in ((left, s, 1.0), (s, right, -1.0)):
            n = b - a
            lo, hi = a + n // 4, a + (3 * n) // 4
            m_ice = _flank_slope(xg, y_ice, lo, hi)
            m_top = _flank_slope(xg, y_top, lo, hi)
            if math.isfinite(m_ice) and sign * m_ice > 0:
                ang = math.atan(abs(m_ice))
                slopes.append(ang)
                es.append(float(np.mean(thick[lo:hi])) * math.cos(ang))
            if math.isfinite(m_top):
                slopes_top.append(math.atan(abs(m_top)))
        if slopes:
            theta = math.degrees(float(np.mean(slopes)))
            e_s = float(np.mean(es))
        if slopes_top:
            theta_top = math.degrees(float(np.mean(slopes_top)))
    A = e_s / e_t if (math.isfinite(e_s) and e_t > 0) else nan
    return ConeDiagnostics(h, e_t, h + e_t, e_s, A, theta, theta_top, float(xg[s]),
                           base_level_m)


def pile_side_angles_deg(xg, y_ice, y_top, band=(0.2, 0.8)) -> tuple[float, float]:
    """(left, right) side angles of a pile: slope of the grain top fitted (least squares)
    where the layer is between ``band[0]`` and ``band[1]`` of its maximum thickness, on
    each side of its flat top; NaN for a side with fewer than 3 samples. [deg]"""
    thick = y_top - y_ice
    emax = thick.max()
    if emax <= 0:
        return math.nan, math.nan
    c = int(np.argmax(thick >= 0.99 * emax))
    c2 = len(thick) - 1 - int(np.argmax(thick[::-1] >= 0.99 * emax))
    sel_band = (thick > band[0] * emax) & (thick < band[1] * emax)
    out = []
    for sel in (sel_band & (np.arange(thick.size) < c),
                sel_band & (np.arange(thick.size) > c2)):
        if sel.sum() >= 3:
            m = np.polyfit(xg[sel], y_top[sel], 1)[0]
            out.append(math.degrees(math.atan(abs(m))))
        else:
            out.append(math.nan)
    return out[0], out[1]


def pile_side_angle_deg(xg, y_ice, y_top, band=(0.2, 0.8)) -> float:
    """Side angle of a pile (mean of both sides): slope of the grain top where the layer
    is between 20 % and 80 % of its maximum thickness (``band``), on each side of its
    centre (see :func:`pile_side_angles_deg`). [deg]"""
    angles = [a for a in pile_side_angles_deg(xg, y_ice, y_top, band) if math.isfinite(a)]
    return float(np.mean(angles)) if angles else math.nan


def smooth_periodic(values, half_width: int) -> np.ndarray:
    """Moving average over ``2 half_width + 1`` samples of a periodic profile."""
    v = np.asarray(values, float)
    if half_width <= 0:
        return v.copy()
    kernel = np.ones(2 * half_width + 1) / (2 * half_width + 1)
    return np.convolve(np.pad(v, half_width, mode="wrap"), kernel, mode="valid")


def layer_profiles(xg, x_m, y_m, radius_m, mobile, *, width_m: float, mean_radius_m: float,
                   probe_over_r: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """(ice line, grain top) at ``xg`` as the simulator uses them for the heat solve.

    The grain top is the envelope of a probe of radius ``probe_over_r <r>`` averaged over
    +- one probe radius (so the air does not reach into the gaps between surface grains).
    """
    mobile = np.asarray(mobile, bool)
    fixed = ~mobile
    y_ice = ice_line(xg, np.asarray(x_m)[fixed], np.asarray(y_m)[fixed], width_m)
    probe = probe_over_r * mean_radius_m
    y_top = grain_top(xg, x_m, y_m, radius_m, mobile, probe_m=probe, width_m=width_m,
                      y_ice_m=y_ice)
    n_smooth = max(round(probe / (xg[1] - xg[0])), 0)
    return y_ice, np.maximum(smooth_periodic(y_top, n_smooth), y_ice)


def foot_half_width_m(x_m: np.ndarray, y_ice_m: np.ndarray, y_top_m: np.ndarray,
                      fraction: float = 0.05) -> float:
    """Half-width of the pile's foot: half the extent of the contiguous stretch, around
    the thickest column, where the layer is thicker than ``fraction`` of its maximum
    (grains that rolled away alone do not count) [m]; NaN without a layer."""
    thick = np.asarray(y_top_m) - np.asarray(y_ice_m)
    if not thick.size or not thick.max() > 0:
        return math.nan
    covered = thick > fraction * thick.max()
    i = int(np.argmax(thick))
    lo, hi = i, i
    while lo > 0 and covered[lo - 1]:
        lo -= 1
    while hi < covered.size - 1 and covered[hi + 1]:
        hi += 1
    return 0.5 * float(x_m[hi] - x_m[lo])
