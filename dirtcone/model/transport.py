"""The debris-transport theory of dirt cones (Strickland & Covington 2024), as equations.

Written from the equations of /work/shared/reference/strickland_covington_2024.toml (their
notation), not from the authors' code. On an ice surface s and a debris thickness h
(vertical; the surface is z = s + h):

    b = b_0 h_c / (h_c + h)                                   melt rate (vertical) [m/day]
    q = -D (1 - exp(-h_eff / h_c)) grad z / (1 - (|grad z| / S_c)^2)   debris flux [m2/day]
    dh/dt = -div q,   ds/dt = -b

(the reference writes q without the minus sign, as a magnitude; the flux runs downslope).
``h_eff`` in the flux's factor is the debris above the *filled* ice surface: depressions of
s are filled to their spill level, so debris lying in a pit below the surrounding ice does
not move (the reference's pit rule). The melt uses the whole thickness h.

Initial state: a pit of radius R and depth d in flat ice, filled with debris flush with the
ice (s = -d, h = d for r < R; s = h = 0 outside; z = 0 everywhere). A run stops when the apex
debris is 1 cm thick or less (the reference's stop rule).

Two discretisations of the same equations:

- :func:`run_axisymmetric` (the main form): finite volumes on rings of width dr, exactly
  conservative (the fluxes through each face are shared by its two cells, zero at r = 0 and
  at the outer wall), explicit in time with adaptive sub-steps, numba. For a radially
  symmetric ice surface the only way out of a ring is outward, so the filled surface is
  the reverse cumulative maximum s_fill(r_i) = max_{j >= i} s_j.
- :func:`run_raster` (a check): the same on a square raster with D4 links (the slope of
  each link for |grad z|), the fill by a priority flood from the border; slow, small grids.

Discretisation choices (stated, not in the reference):

- **Donor cell**: a face's factor 1 - exp(-h_eff/h_c) takes h_eff of its upslope cell, so
  a cell with no mobile debris sends none.
- **Positivity**: if a cell's outgoing fluxes would take more debris than it holds in a
  sub-step, they are scaled down to what it holds (conservative: the receivers get the
  same scaled amounts).
- **The singularity at |grad z| = S_c**: the time step follows the local effective
  diffusivity D_eff = D f (1 + r^2)/(1 - r^2)^2 (r = |grad z|/S_c, f the debris factor), so
  the explicit update is stable as r -> 1 and the growing flux keeps the slope below S_c. As a
  stated limiter, r is capped at ``slope_cap`` (default 0.995) in the flux: beyond it the
  flux grows linearly with the slope at the capped rate (effective diffusivity at most
  1/(1 - 0.995^2) = 100x the linear one). :class:`TransportRun` reports the largest r
  reached and the number of face-steps at the cap, so a run where the limiter acted says so.
  An *initial* state with a slope at or beyond S_c is refused (:class:`TransportError`).

Outputs against t and z_ice (the bare-ice lowering b_0 t): H = max z above the surrounding
bare ice, the width = the span where h > 1 mm (2 x the outer radius of the last such ring, or
the raster's extent along x through the centre), e_t = the debris at the apex, theta = the
angle of the debris surface between 25 % and 75 % of H on the flank (a least-squares line).
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field

import numba
import numpy as np

from dirtcone.errors import ConfigError, ModelDomainError

#: The reference's stop rule: the run ends when the apex debris is this thin. [m]
STOP_DEBRIS_M = 0.01
#: The reference's width threshold: debris thicker than this counts as cone. [m]
WIDTH_DEBRIS_M = 0.001
#: The published runs' raster step and time step. [m], [day]
PUBLISHED_DX_M = 0.025
PUBLISHED_DT_DAY = 0.01


class TransportError(ConfigError):
    """A transport-model parameter or state has no meaningful run (names the key)."""


@dataclass(frozen=True)
class TransportParameters:
    """The transport model's inputs (lengths in m, times in days).

    Attributes
    ----------
    D_m2_per_day : Debris diffusivity D. [m2/day]
    h_c_m : Characteristic debris thickness h_c (of melt damping and of mobility). [m]
    S_c : Critical slope S_c. [-]
    b_0_m_per_day : Bare-ice melt rate b_0. [m/day]
    pit_radius_m : Radius R of the initial debris-filled pit. [m]
    pit_depth_m : Depth d of the pit (= initial debris thickness). [m]
    """

    D_m2_per_day: float
    h_c_m: float
    S_c: float
    b_0_m_per_day: float
    pit_radius_m: float
    pit_depth_m: float

    def __post_init__(self):
        def check(key, ok, what):
            value = getattr(self, key)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and ok(value)):
                raise TransportError(f"{key}: {what}, got {value!r}")

        check("D_m2_per_day", lambda v: v >= 0, "the diffusivity D must be >= 0 (m2/day)")
        check("S_c", lambda v: v > 0, "the critical slope S_c must be > 0 (the flux's "
                                      "denominator 1 - (|grad z|/S_c)^2 needs it)")
        check("h_c_m", lambda v: v > 0, "h_c must be > 0 (m)")
        check("b_0_m_per_day", lambda v: v > 0, "the bare-ice melt rate b_0 must be > 0 (m/day)")
        check("pit_radius_m", lambda v: v > 0, "the pit radius must be > 0 (m)")
        check("pit_depth_m", lambda v: v > STOP_DEBRIS_M,
              f"the pit depth must exceed the stop thickness {STOP_DEBRIS_M} m")


@dataclass(frozen=True)
class TransportRun:
    """One run's series (every ``record_dt``) and its end.

    The arrays share one time axis ``t_day``; ``z_ice_m`` = b_0 t is the bare-ice lowering.
    """

    params: TransportParameters
    t_day: np.ndarray
    z_ice_m: np.ndarray
    H_m: np.ndarray              #: max z above the surrounding bare ice
    e_t_m: np.ndarray            #: debris thickness at the apex
    width_m: np.ndarray          #: span where h > 1 mm
    theta_deg: np.ndarray        #: flank angle of the debris surface (NaN while H < 2 dx)
    ice_height_m: np.ndarray     #: ice surface at the apex above the bare ice
    volume_m3: np.ndarray        #: debris volume (the conservation check)
    duration_day: float          #: when the apex debris reached 1 cm (interpolated)
    stopped: bool                #: False: t_max reached before the stop rule
    dx_m: float
    n_substeps: int
    max_slope_ratio: float       #: largest |grad z|/S_c seen at a face
    n_capped: int                #: face-steps where the slope limiter acted
    r_m: np.ndarray | None = field(default=None, repr=False)   #: cell centres (axisym.)
    s_final_m: np.ndarray | None = field(default=None, repr=False)
    h_final_m: np.ndarray | None = field(default=None, repr=False)

    @property
    def H_max_m(self) -> float:
        return float(np.max(self.H_m))


# --------------------------------------------------------------------------------------
# Kernels
# --------------------------------------------------------------------------------------

@numba.njit(cache=True)
def _axi_advance(s, h, r_f, area, D, hc, Sc, b0, t_span, cfl, slope_cap, dr):
    """Advance (s, h) on rings by t_span days with adaptive explicit sub-steps.

    Returns (n_substeps, max slope ratio, n_capped)."""
    n = s.size
    s_fill = np.empty(n)
    F = np.zeros(n + 1)          # volume flux through face i (between cells i-1 and i), m3/day
    donor = np.zeros(n + 1, dtype=np.int64)
    out = np.empty(n)
    lam = np.empty(n)
    t = 0.0
    steps = 0
    rmax = 0.0
    capped = 0
    two_pi = 2.0 * math.pi
    while t < t_span * (1.0 - 1e-12):
        run = -1e300
        for i in range(n - 1, -1, -1):
            if s[i] > run:
                run = s[i]
            s_fill[i] = run
        dmax = 0.0
        for i in range(1, n):
            zl = s[i - 1] + h[i - 1]
            zr = s[i] + h[i]
            S = (zr - zl) / dr
            k = i - 1 if zl > zr else i
            donor[i] = k
            he = s[k] + h[k] - s_fill[k]
            fac = 1.0 - math.exp(-he / hc) if he > 0.0 else 0.0
            r = abs(S) / Sc
            if r > rmax:
                rmax = r
            if r >= slope_cap:
                capped += 1
                r = slope_cap
                deff = D * fac / (1.0 - r * r)
                q = -D * fac * S / (1.0 - r * r)
            else:
                deff = D * fac * (1.0 + r * r) / ((1.0 - r * r) ** 2)
                q = -D * fac * S / (1.0 - r * r)
            if deff > dmax:
                dmax = deff
            F[i] = two_pi * r_f[i] * q
        dt = t_span - t
        if dmax > 0.0:
            dt = min(dt, cfl * dr * dr / (2.0 * dmax))
        for i in range(n):
            out[i] = 0.0
        for i in range(1, n):
            if F[i] > 0.0:
                out[i - 1] += F[i]
            elif F[i] < 0.0:
                out[i] -= F[i]
        for i in range(n):
            v = area[i] * h[i]
            if out[i] * dt > v:
                lam[i] = v / (out[i] * dt) if out[i] > 0.0 else 0.0
            else:
                lam[i] = 1.0
        for i in range(1, n):
            F[i] *= lam[donor[i]]
        for i in range(n):
            hi = h[i] if h[i] > 0.0 else 0.0
            s[i] -= dt * b0 * hc / (hc + hi)
            h[i] -= dt * (F[i + 1] - F[i]) / area[i]
        t += dt
        steps += 1
    return steps, rmax, capped


def _check_initial_slope(z, dx, Sc, where):
    g = np.abs(np.diff(z)) / dx
    if g.size and float(g.max()) >= Sc:
        raise TransportError(f"S_c: the initial surface has a slope {float(g.max()):.4g} "
                             f"at or beyond S_c = {Sc} ({where}); the flux "
                             f"q ~ 1/(1 - (|grad z|/S_c)^2) is undefined there")


def _flank_theta_deg(x_m, z_rel_m, H_m, dx):
    """Angle of a least-squares line through the flank points with 0.25 H <= z <= 0.75 H."""
    if not np.isfinite(H_m) or H_m < 2 * dx:
        return math.nan
    top = int(np.argmax(z_rel_m))
    xs, zs = x_m[top:], z_rel_m[top:]
    sel = (zs >= 0.25 * H_m) & (zs <= 0.75 * H_m)
    if sel.sum() < 2:
        return math.nan
    slope = np.polyfit(xs[sel], zs[sel], 1)[0]
    return math.degrees(math.atan(abs(slope)))


def _default_outer_radius_m(p: TransportParameters) -> float:
    return 2.5 + 3.0 * p.pit_radius_m + 2.0 * p.pit_depth_m


def run_axisymmetric(p: TransportParameters, *, dx_m: float = PUBLISHED_DX_M,
                     dt_day: float = PUBLISHED_DT_DAY, outer_radius_m: float | None = None,
                     record_dt_day: float = 0.5, t_max_day: float = 2000.0,
                     cfl: float = 0.5, slope_cap: float = 0.995,
                     s0_m=None, h0_m=None, keep_profiles: bool = False,
                     t_end_day: float | None = None) -> TransportRun:
    """Run the transport model on rings r in [0, outer_radius_m] until the apex debris is 1 cm.

    Parameters
    ----------
    p : The model's parameters.
    dx_m : Ring width dr. [m]
    dt_day : The outer step: the stop rule and the records are checked at multiples of it
        (the explicit sub-steps inside it are as small as stability needs). [day]
    outer_radius_m : The domain (a zero-flux wall; the run refuses to go on once debris
        reaches its outer 10 %, 1 mm above what was there at the start). Default 2.5 m + 3 R + 2 d. [m]
    record_dt_day : Spacing of the recorded series (a multiple of ``dt_day``). [day]
    cfl : Fraction of the explicit stability limit dr^2/(2 D_eff) used per sub-step.
    slope_cap : The limiter: |grad z|/S_c is capped at this value in the flux.
    s0_m, h0_m : Optional initial ice surface and debris on the cell centres (default: the
        reference's flush pit). [m]
    t_end_day : Run to this time instead of stopping at the stop rule (the duration is
        still the first time the apex debris reached 1 cm; NaN if it did not). [day]
    """
    if not (0 < slope_cap < 1):
        raise TransportError(f"slope_cap: must lie in (0, 1), got {slope_cap}")
    if not (dx_m > 0 and dt_day > 0):
        raise TransportError(f"dx_m, dt_day: must be > 0, got {dx_m}, {dt_day}")
    L = _default_outer_radius_m(p) if outer_radius_m is None else float(outer_radius_m)
    n = round(L / dx_m)
    r_f = np.arange(n + 1) * dx_m
    r_c = 0.5 * (r_f[1:] + r_f[:-1])
    area = math.pi * (r_f[1:] ** 2 - r_f[:-1] ** 2)
    if s0_m is None:
        inside = r_c < p.pit_radius_m
        s = np.where(inside, -p.pit_depth_m, 0.0)
        h = np.where(inside, p.pit_depth_m, 0.0)
    else:
        s = np.array(s0_m, dtype=float)
        h = np.array(h0_m, dtype=float)
        if s.shape != (n,) or h.shape != (n,):
            raise TransportError(f"s0_m, h0_m: need {n} values (one per ring), got "
                                 f"{s.shape}, {h.shape}")
        if np.any(h < 0):
            raise TransportError("h0_m: debris thickness must be >= 0")
    _check_initial_slope(s + h, dx_m, p.S_c, "rings")
    n_sub = round(record_dt_day / dt_day)
    if n_sub < 1 or not math.isclose(n_sub * dt_day, record_dt_day, rel_tol=1e-9):
        raise TransportError(f"record_dt_day: must be a multiple of dt_day, got "
                             f"{record_dt_day} and {dt_day}")
    rec = {k: [] for k in ("t", "H", "e", "w", "th", "ice", "V")}
    wall = int(0.9 * n)
    h_wall0 = h[wall:].copy()

    def record(t):
        z = s + h
        base = s[-1]
        H = float(z.max() - base)
        rec["t"].append(t)
        rec["H"].append(H)
        rec["e"].append(float(h[0]))
        cov = np.flatnonzero(h > WIDTH_DEBRIS_M)
        rec["w"].append(2.0 * float(r_f[cov[-1] + 1]) if cov.size else 0.0)
        rec["th"].append(_flank_theta_deg(r_c, z - base, H, dx_m))
        rec["ice"].append(float(s[0] - base))
        rec["V"].append(float(np.dot(area, h)))

    record(0.0)
    t = 0.0
    steps = capped = 0
    rmax = 0.0
    e_prev, t_prev = float(h[0]), 0.0
    duration = math.nan
    stopped = False
    k = 0
    t_stop = t_max_day if t_end_day is None else float(t_end_day) + dt_day
    while t < t_stop:
        ns, rm, nc = _axi_advance(s, h, r_f, area, p.D_m2_per_day, p.h_c_m, p.S_c,
                                  p.b_0_m_per_day, dt_day, cfl, slope_cap, dx_m)
        steps += ns
        capped += nc
        rmax = max(rmax, rm)
        k += 1
        t = k * dt_day
        if np.any(h[wall:] > h_wall0 + WIDTH_DEBRIS_M):
            raise ModelDomainError(f"outer_radius_m: debris reached the outer 10 % of the "
                                   f"domain ({L} m) at t = {t:.2f} day; give a larger one")
        e = float(h[0])
        if e <= STOP_DEBRIS_M and not stopped:
            duration = t_prev + (e_prev - STOP_DEBRIS_M) / (e_prev - e) * (t - t_prev) \
                if e_prev > e else t
            stopped = True
            if t_end_day is None:
                record(t)
                break
        if t_end_day is not None and t >= t_end_day * (1 - 1e-12):
            record(t)
            break
        if k % n_sub == 0:
            record(t)
        e_prev, t_prev = e, t
    if not stopped:
        duration = t if t_end_day is None else math.nan
    arr = {k_: np.asarray(v, dtype=float) for k_, v in rec.items()}
    return TransportRun(p, arr["t"], p.b_0_m_per_day * arr["t"], arr["H"], arr["e"],
                        arr["w"], arr["th"], arr["ice"], arr["V"], float(duration), stopped,
                        dx_m, steps, rmax, capped,
                        r_c if keep_profiles else None, s.copy() if keep_profiles else None,
                        h.copy() if keep_profiles else None)


# --------------------------------------------------------------------------------------
# The raster check
# --------------------------------------------------------------------------------------

@numba.njit(cache=True)
def _priority_flood(s):
    """Fill the depressions of s (a raster) to their spill level, draining at the border."""
    ny, nx = s.shape
    fill = np.full((ny, nx), np.inf)
    done = np.zeros((ny, nx), dtype=np.bool_)
    heap = [(0.0, 0, 0)]
    heap.pop()
    for j in range(ny):
        for i in range(nx):
            if j == 0 or i == 0 or j == ny - 1 or i == nx - 1:
                fill[j, i] = s[j, i]
                done[j, i] = True
                heapq.heappush(heap, (s[j, i], j, i))
    dj = (1, -1, 0, 0)
    di = (0, 0, 1, -1)
    while len(heap) > 0:
        v, j, i = heapq.heappop(heap)
        for k in range(4):
            jj = j + dj[k]
            ii = i + di[k]
            if 0 <= jj < ny and 0 <= ii < nx and not done[jj, ii]:
                done[jj, ii] = True
                f = s[jj, ii] if s[jj, ii] > v else v
                fill[jj, ii] = f
                heapq.heappush(heap, (f, jj, ii))
    return fill


@numba.njit(cache=True)
def _raster_advance(s, h, s_fill, D, hc, Sc, b0, t_span, cfl, slope_cap, dx, full_gradient):
    """Advance a raster by t_span days (D4 links, zero flux at the border); s_fill fixed."""
    ny, nx = s.shape
    Fx = np.zeros((ny, nx + 1))      # flux through the face left of (j, i), m/day * dx
    Fy = np.zeros((ny + 1, nx))
    out = np.empty((ny, nx))
    lam = np.empty((ny, nx))
    t = 0.0
    steps = 0
    rmax = 0.0
    capped = 0
    while t < t_span * (1.0 - 1e-12):
        dmax = 0.0
        for axis in range(2):
            for j in range(ny if axis == 0 else ny - 1):
                for i in range(nx - 1 if axis == 0 else nx):
                    j2 = j if axis == 0 else j + 1
                    i2 = i + 1 if axis == 0 else i
                    za = s[j, i] + h[j, i]
                    zb = s[j2, i2] + h[j2, i2]
                    S = (zb - za) / dx
                    St = 0.0
                    if full_gradient:
                        # the slope across the link: mean of the two cells' central
                        # differences (one-sided at the border)
                        if axis == 0:
                            jm, jp = max(j - 1, 0), min(j + 1, ny - 1)
                            St = 0.5 * ((s[jp, i] + h[jp, i] - s[jm, i] - h[jm, i])
                                        + (s[jp, i2] + h[jp, i2] - s[jm, i2] - h[jm, i2])) \
                                / ((jp - jm) * dx)
                        else:
                            im, ip = max(i - 1, 0), min(i + 1, nx - 1)
                            St = 0.5 * ((s[j, ip] + h[j, ip] - s[j, im] - h[j, im])
                                        + (s[j2, ip] + h[j2, ip] - s[j2, im] - h[j2, im])) \
                                / ((ip - im) * dx)
                    if za > zb:
                        he = za - s_fill[j, i]
                    else:
                        he = zb - s_fill[j2, i2]
                    fac = 1.0 - math.exp(-he / hc) if he > 0.0 else 0.0
                    r = math.sqrt(S * S + St * St) / Sc
                    if r > rmax:
                        rmax = r
                    if r >= slope_cap:
                        capped += 1
                        r = slope_cap
                        deff = D * fac / (1.0 - r * r)
                    else:
                        deff = D * fac * (1.0 + r * r) / ((1.0 - r * r) ** 2)
                    q = -D * fac * S / (1.0 - r * r)
                    if deff > dmax:
                        dmax = deff
                    if axis == 0:
                        Fx[j, i + 1] = q
                    else:
                        Fy[j + 1, i] = q
        dt = t_span - t
        if dmax > 0.0:
            dt = min(dt, cfl * dx * dx / (4.0 * dmax))
        for j in range(ny):
            for i in range(nx):
                o = 0.0
                if Fx[j, i + 1] > 0.0:
                    o += Fx[j, i + 1]
                if Fx[j, i] < 0.0:
                    o -= Fx[j, i]
                if Fy[j + 1, i] > 0.0:
                    o += Fy[j + 1, i]
                if Fy[j, i] < 0.0:
                    o -= Fy[j, i]
                out[j, i] = o
                v = h[j, i] * dx
                lam[j, i] = 1.0 if o * dt <= v else (v / (o * dt) if o > 0.0 else 0.0)
        for j in range(ny):
            for i in range(1, nx):
                Fx[j, i] *= lam[j, i - 1] if Fx[j, i] > 0.0 else lam[j, i]
        for j in range(1, ny):
            for i in range(nx):
                Fy[j, i] *= lam[j - 1, i] if Fy[j, i] > 0.0 else lam[j, i]
        for j in range(ny):
            for i in range(nx):
                hij = h[j, i] if h[j, i] > 0.0 else 0.0
                s[j, i] -= dt * b0 * hc / (hc + hij)
                h[j, i] -= dt * (Fx[j, i + 1] - Fx[j, i] + Fy[j + 1, i] - Fy[j, i]) / dx
        t += dt
        steps += 1
    return steps, rmax, capped


def run_raster(p: TransportParameters, *, dx_m: float = PUBLISHED_DX_M,
               dt_day: float = PUBLISHED_DT_DAY, half_width_m: float | None = None,
               record_dt_day: float = 0.5, t_max_day: float = 2000.0, cfl: float = 0.5,
               slope_cap: float = 0.995, slope: str = "link") -> TransportRun:
    """The same model on a square raster (a check of :func:`run_axisymmetric`; slow).

    The pit is centred on a node; cells with centre distance < R are pit. The filled ice
    surface (priority flood) is updated once per ``dt_day``. ``slope``: "link" takes for
    |grad z| in the flux's denominator the slope along each D4 link (the component; the
    usual raster discretisation), "gradient" the magnitude of the whole gradient at the
    link (its component across the link from the neighbouring cells' central
    differences), as the continuous equation and the axisymmetric form have it. Width: the extent along x, through the centre row, of cells with h > 1 mm
    (count x dx).
    """
    if slope not in ("link", "gradient"):
        raise TransportError(f"slope: 'link' or 'gradient', got {slope!r}")
    L = (_default_outer_radius_m(p) if half_width_m is None else float(half_width_m))
    m = round(L / dx_m)
    x = np.arange(-m, m + 1) * dx_m
    X, Y = np.meshgrid(x, x)
    inside = np.hypot(X, Y) < p.pit_radius_m
    s = np.where(inside, -p.pit_depth_m, 0.0)
    h = np.where(inside, p.pit_depth_m, 0.0)
    n_sub = round(record_dt_day / dt_day)
    rec = {k: [] for k in ("t", "H", "e", "w", "th", "ice", "V")}
    c = m

    def record(t):
        z = s + h
        base = s[0, 0]
        H = float(z.max() - base)
        rec["t"].append(t)
        rec["H"].append(H)
        rec["e"].append(float(h[c, c]))
        row = h[c] > WIDTH_DEBRIS_M
        rec["w"].append(float(row.sum()) * dx_m)
        rec["th"].append(_flank_theta_deg(x[c:], z[c, c:] - base, H, dx_m))
        rec["ice"].append(float(s[c, c] - base))
        rec["V"].append(float(h.sum()) * dx_m * dx_m)

    record(0.0)
    t, k = 0.0, 0
    steps = capped = 0
    rmax = 0.0
    e_prev, t_prev = float(h[c, c]), 0.0
    duration, stopped = math.nan, False
    while t < t_max_day:
        fill = _priority_flood(s)
        ns, rm, nc = _raster_advance(s, h, fill, p.D_m2_per_day, p.h_c_m, p.S_c,
                                     p.b_0_m_per_day, dt_day, cfl, slope_cap, dx_m,
                                     slope == "gradient")
        steps += ns
        capped += nc
        rmax = max(rmax, rm)
        k += 1
        t = k * dt_day
        edge = max(1, m // 10)
        if (np.any(h[:edge] > WIDTH_DEBRIS_M) or np.any(h[-edge:] > WIDTH_DEBRIS_M)
                or np.any(h[:, :edge] > WIDTH_DEBRIS_M) or np.any(h[:, -edge:] > WIDTH_DEBRIS_M)):
            raise ModelDomainError(f"half_width_m: debris reached the border ({L} m) at "
                                   f"t = {t:.2f} day; give a larger one")
        e = float(h[c, c])
        if e <= STOP_DEBRIS_M:
            duration = t_prev + (e_prev - STOP_DEBRIS_M) / (e_prev - e) * (t - t_prev) \
                if e_prev > e else t
            stopped = True
            record(t)
            break
        if k % n_sub == 0:
            record(t)
        e_prev, t_prev = e, t
    if not stopped:
        duration = t
    arr = {k_: np.asarray(v, dtype=float) for k_, v in rec.items()}
    return TransportRun(p, arr["t"], p.b_0_m_per_day * arr["t"], arr["H"], arr["e"],
                        arr["w"], arr["th"], arr["ice"], arr["V"], float(duration), stopped,
                        dx_m, steps, rmax, capped)
