"""The paper's model of a debris pile becoming a cone (Sec. IV and the appendix).

Two regimes, in terms of the bare-ice lowering z_ice (the model's "time"):

1. **Transition** (0 <= z_ice < z1). The top of the pile stays flat, e_t = e_t0, and the
   ice under its centre melts at v_t0, so the ice foot grows as dh/dz_ice = 1 - v_t0/v_ice
   (Eq. 3) with v_t0/v_ice from Eq. (2) (lab) or Eq. (7) (field, with the sun). The paper's
   H = Bi/(1+Bi) z_ice (Eq. 4) is the height *gained*; this module reports the absolute
   height H = h + e_t, so H = e_t0 at z_ice = 0. The transition ends when h reaches h1
   (Eqs. 18-19), at z1 = h1 / (1 - v_t0/v_ice).
2. **Cone regime** (z_ice >= z1). The dirt volume V = f V0 is conserved on a cone of slope
   theta with e_s = A e_t on its sides (Eqs. 9, 13), which ties e_t to h, and

       dh/dz_ice = 1 - K / (1 + A e_t(h) / delta)                    (Eqs. 5 and 8)

   with K = 1/cos(theta) in the lab (Eq. 5) and
   K = (1/cos theta) (1 + (1-alpha_dirt)<Phi~> cos theta) / (1 + (1-alpha_ice)<Phi~>)
   in the field (Eq. 8). The steady state is e_t,inf = delta (K - 1)/A (closed form, the
   paper's e_t,inf = delta (1/cos theta - 1)/A in the lab), reached when K > 1.

**Exact solution.** With e_t as the variable, dz/de_t = (dh/de_t) (1 + a e)/(a e + p),
a = A/delta, p = 1 - K, is a rational function of e (2D) or of x = sqrt(e) (3D), so
z_ice(e_t) has a closed form (partial fractions; see :func:`z_of_e_t`). H(z_ice) is then
found by a safeguarded vectorised Newton iteration on z_ice(e_t), to machine precision.
:func:`cone_curve` uses it by default (``method="exact"``); ``method="ode"`` integrates
Eq. (5)/(8) with scipy's ``solve_ivp`` instead (benchmarks/bench_cone.py compares them).

Outcomes (``ConeState.outcome``): ``grows`` (e_t0 > e_t,inf, or no steady state at all),
``shrinks`` (the pile is already thinner than its steady thickness: the cone overshoots in
the transition and then loses height to H_inf), ``no-cone`` (covered ice melts at least
as fast as bare ice: Bi -> 0, or a thin dark layer in the sun). Parameters with no answer
(theta outside (0, 90) deg, a pile too thin for a trapezoid, too little dirt for a cone,
...) raise :class:`~dirtcone.errors.ConfigError` or :class:`~dirtcone.errors.ModelDomainError`.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass

import numpy as np

from dirtcone.config import require
from dirtcone.errors import ModelDomainError
from dirtcone.model import geometry as geo
from dirtcone.model.insulation import cone_factor, solar_factor

#: Regime labels used in curves and CSV files.
REGIMES = ("transition", "cone", "steady", "no-cone")
#: Fraction of H_inf within which a point of the cone regime is labelled "steady".
STEADY_LABEL_TOLERANCE = 0.01
#: v_t0/v_ice closer to 1 than this counts as "no cone" (Bi -> 0).
NO_CONE_TOLERANCE = 1e-12


@dataclass(frozen=True)
class ConeParameters:
    """Inputs of the cone model (SI units, angles in degrees).

    Give either ``V0_m3`` or both ``R0_m`` and ``theta0_deg`` (V0 then follows from
    Eq. 16/17). Without the three solar parameters it is the lab model (Eq. 5); with all
    three it is the field model (Eqs. 7, 8).

    Attributes
    ----------
    geometry : "2d" (a ridge; volumes per unit depth) or "3d" (a cone of revolution).
    e_t0_m : Initial thickness of the pile. [m]
    theta_deg : Slope of the cone in the cone regime (the model's adjustable angle). [deg]
    A : Ratio e_s / e_t of side to top dirt thickness (paper: 0.6 +- 0.1). [-]
    delta_m : Thermal length delta = lambda / h_eff of the dirt. [m]
    R0_m : Base half-width (2D) or radius (3D) of the initial pile. [m]
    theta0_deg : Side angle of the initial pile. [deg]
    V0_m3 : Initial dirt volume (m^3; in 2D m^2, per unit depth). [m^3]
    alpha_ice, alpha_dirt : Albedos of bare ice and of the dirt. [-]
    phi_tilde : <Phi~> = <Phi>/(h_eff (<T_air> - T_ice)). [-]
    f : Decompaction factor V / V0 in the cone regime (field; 1 in the lab). [-]
    """

    geometry: str
    e_t0_m: float
    theta_deg: float
    A: float
    delta_m: float
    R0_m: float | None = None
    theta0_deg: float | None = None
    V0_m3: float | None = None
    alpha_ice: float | None = None
    alpha_dirt: float | None = None
    phi_tilde: float | None = None
    f: float = 1.0

    def __post_init__(self):
        require(str(self.geometry).lower() in geo.GEOMETRIES, "geometry",
                f"must be '2d' or '3d', got {self.geometry!r}")
        object.__setattr__(self, "geometry", str(self.geometry).lower())
        _positive_finite(self.e_t0_m, "e_t0_m")
        _positive_finite(self.delta_m, "delta_m")
        _positive_finite(self.A, "A")
        _positive_finite(self.f, "f")
        require(math.isfinite(self.theta_deg) and 0.0 < self.theta_deg < 90.0, "theta_deg",
                f"the cone angle must lie strictly between 0 and 90 deg, got {self.theta_deg}")
        if self.V0_m3 is not None:
            _positive_finite(self.V0_m3, "V0_m3")
        else:
            require(self.R0_m is not None and self.theta0_deg is not None, "V0_m3",
                    "give V0_m3, or R0_m and theta0_deg to compute it")
        if self.R0_m is not None:
            _positive_finite(self.R0_m, "R0_m")
        if self.theta0_deg is not None:
            require(math.isfinite(self.theta0_deg) and 0.0 < self.theta0_deg < 90.0,
                    "theta0_deg", f"the pile's side angle must lie strictly between 0 and "
                                  f"90 deg, got {self.theta0_deg}")
        solar = (self.alpha_ice, self.alpha_dirt, self.phi_tilde)
        given = [v is not None for v in solar]
        if any(given) and not all(given):
            missing = [n for n, v in zip(("alpha_ice", "alpha_dirt", "phi_tilde"), solar,
                                         strict=True) if v is None]
            require(False, missing[0], "the solar correction needs alpha_ice, alpha_dirt and "
                                       f"phi_tilde together; missing: {', '.join(missing)}")
        if all(given):
            for name in ("alpha_ice", "alpha_dirt"):
                value = getattr(self, name)
                require(math.isfinite(value) and 0.0 <= value <= 1.0, name,
                        f"an albedo lies in [0, 1], got {value}")
            require(math.isfinite(self.phi_tilde) and self.phi_tilde >= 0.0, "phi_tilde",
                    f"must be >= 0, got {self.phi_tilde}")

    @property
    def solar(self) -> bool:
        """True for the field model with the solar correction (Eqs. 7, 8)."""
        return self.phi_tilde is not None

    @property
    def theta_rad(self) -> float:
        return math.radians(self.theta_deg)

    def replace(self, **changes) -> ConeParameters:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)


def _positive_finite(value, key):
    require(value is not None and math.isfinite(value) and value > 0.0, key,
            f"must be a positive number, got {value}")


@dataclass(frozen=True)
class ConeState:
    """The scalars that define a cone's evolution (all derived from ConeParameters)."""

    V0_m3: float          #: initial dirt volume (Eq. 16/17 or given)
    V_m3: float           #: cone-regime volume f V0
    Bi: float             #: Biot number e_t0 / delta
    vt0_over_vice: float  #: Eq. (2) or Eq. (7)
    K: float              #: cone-regime factor of Eq. (5)/(8): dh/dz = 1 - K/(1 + A e/delta)
    k_volume: float       #: conserved C (2D) or D (3D), see geometry.volume_constant
    h1_m: float           #: ice height at the end of the transition (Eq. 18/19)
    z1_m: float | None    #: end of the transition, h1 / (1 - v_t0/v_ice); None: no cone
    e_t_inf_m: float | None  #: steady thickness delta (K-1)/A; None: no steady state
    h_inf_m: float | None
    H_inf_m: float | None
    z95_m: float | None   #: z_ice where H first reaches 95 % of H_inf
    outcome: str          #: "grows", "shrinks" or "no-cone"
    note: str             #: why, in words
    z_settle_m: float | None = None   #: z_ice beyond which H stays within 5 % of H_inf
    z_vanish_m: float | None = None   #: z_ice where a shrinking cone's ice reaches h = 0
    e_t_vanish_m: float | None = None  #: e_t on the volume curve at h = 0


def _cone_factor(p: ConeParameters) -> float:
    """K of Eqs. (5) and (8)."""
    return cone_factor(p.theta_deg, p.alpha_dirt, p.alpha_ice, p.phi_tilde)


def _vt0_over_vice(p: ConeParameters) -> float:
    """Eq. (2) (lab) or Eq. (7) (field)."""
    ratio = 1.0 / (1.0 + p.e_t0_m / p.delta_m)
    if p.solar:
        ratio *= float(solar_factor(p.alpha_dirt, p.alpha_ice, p.phi_tilde))
    return ratio


def initial_volume_m3(p: ConeParameters) -> float:
    """V0: as given, or from R0, e_t0, theta0 (Eq. 16 corrected / Eq. 17)."""
    if p.V0_m3 is not None:
        return float(p.V0_m3)
    return float(geo.initial_volume(p.geometry, p.R0_m, p.e_t0_m, math.radians(p.theta0_deg)))


def cone_state(p: ConeParameters) -> ConeState:
    """All regime scalars of the model in closed form (h1, z1, e_t,inf, H_inf, z95, outcome)."""
    V0 = initial_volume_m3(p)
    V = p.f * V0
    th = p.theta_rad
    k = float(geo.volume_constant(p.geometry, V, th, p.A))
    h1 = float(geo.h1_m(p.geometry, V, p.e_t0_m, th, p.A))
    if h1 <= 0.0:
        # V needed for a cone with e_t0 on top and h = 0:
        v_min = float(geo.cone_volume(p.geometry, 0.0, p.e_t0_m, th, p.A))
        raise ModelDomainError(
            f"too little dirt for a cone: V = f V0 = {V:.4g} m^3 cannot cover a cone of slope "
            f"theta = {p.theta_deg} deg with e_t0 = {p.e_t0_m} m on top and A e_t0 on its "
            f"sides (h1 = {h1:.3g} m <= 0; it needs V > {v_min:.4g}); a larger pile or angle "
            f"theta, or a thinner pile, is required")
    ratio = _vt0_over_vice(p)
    K = _cone_factor(p)
    a = p.A / p.delta_m
    e_inf = (K - 1.0) / a if K > 1.0 else None
    h_inf = float(geo.h_of_e_t(p.geometry, e_inf, k)) if e_inf is not None else None
    H_inf = h_inf + e_inf if e_inf is not None else None
    rate = 1.0 - ratio
    Bi = p.e_t0_m / p.delta_m
    if rate <= NO_CONE_TOLERANCE:
        if p.solar and ratio > 1.0:
            e_c = p.delta_m * (float(solar_factor(p.alpha_dirt, p.alpha_ice, p.phi_tilde)) - 1)
            note = (f"no cone: the dirt layer (e_t0 = {p.e_t0_m} m) is thinner than the "
                    f"critical thickness {e_c:.4g} m below which its low albedo makes the "
                    f"covered ice melt faster than bare ice (<v_t0/v_ice> = {ratio:.4f} > 1, "
                    f"Eq. 7): the pile sinks instead")
        else:
            note = (f"no cone: Bi = e_t0/delta = {Bi:.3g} is too small for the layer to "
                    f"insulate (v_t0/v_ice = {ratio:.12f}, Eq. 2/7)")
        # No cone, hence no steady state of one: the 1D layer simply melts in (or sinks).
        return ConeState(V0, V, Bi, ratio, K, k, h1, None, None, None, None, None,
                         "no-cone", note)
    z1 = h1 / rate
    if e_inf is None:
        outcome = "grows"
        note = (f"grows without bound: no steady state, since K = {K:.4f} <= 1 makes the "
                f"growth law dh/dz_ice >= 1 - K > 0 for any thickness (Eq. 8: the sun on the "
                f"bright dirt outweighs its insulation)")
    elif math.isclose(p.e_t0_m, e_inf, rel_tol=1e-12):
        outcome = "grows"
        note = ("the pile starts at its steady thickness: H grows in the transition and stays "
                "at H(z1) in the cone regime")
    elif p.e_t0_m > e_inf:
        outcome = "grows"
        note = (f"grows to a steady state: e_t0 = {p.e_t0_m:.4g} m thins to "
                f"e_t,inf = {e_inf:.4g} m")
    else:
        outcome = "shrinks"
        note = (f"shrinks: the pile (e_t0 = {p.e_t0_m:.4g} m) is already thinner than its "
                f"steady thickness e_t,inf = {e_inf:.4g} m, so after the transition the "
                f"cone loses height down to H_inf while e_t thickens")
    z_zero = e_zero = None
    if h_inf is not None and h_inf <= 0.0:
        # The volume-conservation curve reaches h = 0 before e_t = e_t,inf: the ice cone
        # vanishes and the model's cone geometry no longer applies.
        e_zero = float(geo.e_t_of_h(p.geometry, np.array([0.0]), k)[0])
        st0 = ConeState(V0, V, Bi, ratio, K, k, h1, z1, e_inf, None, None, None, outcome, "")
        z_zero = float(z_of_e_t(p, np.array([e_zero]), st0)[0])
        note = (f"shrinks and vanishes: the pile (e_t0 = {p.e_t0_m:.4g} m) is far thinner "
                f"than its steady thickness e_t,inf = {e_inf:.4g} m; the ice cone is gone "
                f"(h = 0) at z_ice = {z_zero:.4g} m, before any steady state. Beyond that "
                f"the model's cone geometry does not apply: the curve holds the flat layer "
                f"(h = 0, e_t = {e_zero:.4g} m) and labels it 'no-cone'")
        h_inf = H_inf = None
    state = ConeState(V0, V, Bi, ratio, K, k, h1, z1, e_inf, h_inf, H_inf, None, outcome, note,
                      z_vanish_m=z_zero, e_t_vanish_m=e_zero)
    if H_inf is not None:
        state = dataclasses.replace(state, z95_m=_z_first_reach(p, state, 0.95),
                                    z_settle_m=_z_within(p, state, 0.05))
    return state


# --------------------------------------------------------------------------------------
# Exact z_ice(e_t) in the cone regime
# --------------------------------------------------------------------------------------

_SERIES_SWITCH = 0.05
_N_SERIES = 16


def _psi(u):
    """psi(u) = (ln|1+u| - u) / u^2, with its series near 0 (-> -1/2)."""
    u = np.asarray(u, dtype=float)
    out = np.empty_like(u)
    small = np.abs(u) < _SERIES_SWITCH
    if np.any(small):
        us = u[small]
        acc = np.zeros_like(us)
        for n in range(_N_SERIES + 1, 1, -1):          # Horner on sum_{n>=2} (-1)^(n+1) u^(n-2)/n
            acc = acc * us + (-1.0) ** (n + 1) / n
        out[small] = acc
    big = ~small
    if np.any(big):
        ub = u[big]
        with np.errstate(divide="ignore"):     # u = -1 is e_t = e_t,inf: z -> infinity
            out[big] = (np.log(np.abs(1.0 + ub)) - ub) / (ub * ub)
    return out


def _chi(w):
    """chi(w) = (T(sqrt w)/sqrt w - 1)/w with T = arctan (w > 0) or artanh/arcoth (w < 0)."""
    w = np.asarray(w, dtype=float)
    out = np.empty_like(w)
    small = np.abs(w) < _SERIES_SWITCH
    if np.any(small):
        ws = w[small]
        acc = np.zeros_like(ws)
        for n in range(_N_SERIES, 0, -1):              # sum_{n>=1} (-1)^n w^(n-1)/(2n+1)
            acc = acc * ws + (-1.0) ** n / (2 * n + 1)
        out[small] = acc
    pos = (~small) & (w > 0)
    if np.any(pos):
        s = np.sqrt(w[pos])
        out[pos] = (np.arctan(s) / s - 1.0) / w[pos]
    neg = (~small) & (w < 0)
    if np.any(neg):
        s = np.sqrt(-w[neg])
        with np.errstate(divide="ignore"):     # s = 1 is e_t = e_t,inf: z -> infinity
            ath = 0.5 * np.log(np.abs((1.0 + s) / (1.0 - s)))
        out[neg] = (ath / s - 1.0) / w[neg]
    return out


def _antiderivative(geometry, e, k, K, a, p):
    """F with dF/de = -(dz/de) in the cone regime, so z(e) = z1 - (F(e) - F(e_t0))."""
    e = np.asarray(e, dtype=float)
    with np.errstate(divide="ignore"):
        log_term = K / (2.0 * a) * np.log(np.abs(a * e + p))
    if geometry == "2d":
        return -k / e + e / 2.0 + K * k * _psi(p / (a * e)) / (a * e * e) + log_term
    x = np.sqrt(e)
    return -k / x + e / 2.0 + K * k * _chi(p / (a * e)) / (a * e * x) + log_term


def _dz_de(geometry, e, k, K, a, p):
    """dz_ice/de_t in the cone regime: (dh/de_t) / (dh/dz_ice)."""
    e = np.asarray(e, dtype=float)
    if geometry == "2d":
        dh_de = -k / (e * e) - 0.5
    else:
        dh_de = -k / (2.0 * e * np.sqrt(e)) - 0.5
    return dh_de * (1.0 + a * e) / (a * e + p)


def z_of_e_t(p: ConeParameters, e_t_m, state: ConeState | None = None):
    """Exact bare-ice lowering at which the top thickness is e_t, in the cone regime. [m]

    Integrates dz/de_t = (dh/de_t)(1 + a e)/(a e + p) in closed form (a = A/delta,
    p = 1 - K; h(e_t) from Eq. 11 (2D) or Eq. 15 (3D)):

    2D: F(e) = -C/e + e/2 + K C psi(p/(a e))/(a e^2) + K/(2a) ln|a e + p|
    3D: F(e) = -D/sqrt(e) + e/2 + K D chi(p/(a e))/(a e^1.5) + K/(2a) ln|a e + p|

    with psi(u) = (ln|1+u| - u)/u^2 and chi(w) = (arctan(sqrt w)/sqrt w - 1)/w (artanh for
    w < 0), both evaluated by series near 0 so that K -> 1 loses no digits; then
    z = z1 - (F(e) - F(e_t0)). Valid for e_t between e_t0 and e_t,inf.
    """
    st = cone_state(p) if state is None else state
    if st.z1_m is None:
        raise ModelDomainError("no cone regime: " + st.note)
    a = p.A / p.delta_m
    P = 1.0 - st.K
    F0 = _antiderivative(p.geometry, np.array([p.e_t0_m]), st.k_volume, st.K, a, P)[0]
    F = _antiderivative(p.geometry, e_t_m, st.k_volume, st.K, a, P)
    return st.z1_m - (F - F0)


def _e_t_from_y(y, e0, e_inf):
    """e_t = e_inf + (e0 - e_inf) exp(y), in the form that keeps its digits at both ends."""
    y = np.asarray(y, dtype=float)
    near_start = y > -0.6931471805599453              # exp(y) > 1/2: e_t close to e_t0
    return np.where(near_start, e0 + (e_inf - e0) * -np.expm1(y),
                    e_inf + (e0 - e_inf) * np.exp(y))


def e_t_of_z_exact(p: ConeParameters, z_ice_m, state: ConeState | None = None,
                   *, rtol: float = 1e-14, max_iter: int = 100):
    """Invert the exact z_ice(e_t) for z_ice >= z1 (vectorised, safeguarded Newton). [m]

    The unknown is y = ln((e_t - e_inf)/(e_t0 - e_inf)) (e_inf = 0 without steady state),
    in which z_ice grows almost linearly, so Newton converges in a few steps even close
    to the steady state; bisection keeps each step inside its bracket.
    """
    st = cone_state(p) if state is None else state
    z = np.asarray(z_ice_m, dtype=float)
    if st.z1_m is None:
        raise ModelDomainError("no cone regime: " + st.note)
    if np.any(z < st.z1_m * (1 - 1e-12)):
        raise ModelDomainError("e_t_of_z_exact is for the cone regime, z_ice >= z1")
    e0 = p.e_t0_m
    e_inf = st.e_t_inf_m if st.e_t_inf_m is not None else 0.0
    if math.isclose(e0, e_inf, rel_tol=1e-12):
        return np.full_like(z, e0)
    a = p.A / p.delta_m
    P = 1.0 - st.K
    geom, k, K = p.geometry, st.k_volume, st.K
    F0 = _antiderivative(geom, np.array([e0]), k, K, a, P)[0]

    def z_of_y(y):
        return st.z1_m - (_antiderivative(geom, _e_t_from_y(y, e0, e_inf), k, K, a, P) - F0)

    # Bracket: y in [lo, 0], z(0) = z1, z(lo) >= z for every target.
    z_target = np.maximum(z, st.z1_m)
    lo_val = -1.0
    while float(z_of_y(np.array([lo_val]))[0]) < float(z_target.max()) and lo_val > -700:
        lo_val *= 2.0
    lo = np.full_like(z_target, lo_val)
    hi = np.zeros_like(z_target)
    # Initial guess: interpolate y(z) from a coarse table of the exact z(y); Newton
    # then needs only two or three steps.
    y_tab = np.linspace(lo_val, 0.0, 48)
    z_tab = z_of_y(y_tab)
    finite = np.isfinite(z_tab)
    y = np.interp(z_target, z_tab[finite][::-1], y_tab[finite][::-1])
    scale = np.maximum(np.abs(z_target), 1e-300)
    active = np.ones(z_target.shape, dtype=bool)
    for _ in range(max_iter):
        ya = y[active]
        e = _e_t_from_y(ya, e0, e_inf)
        resid = z_of_y(ya) - z_target[active]        # z grows as y decreases
        lo_a = np.where(resid > 0, ya, lo[active])    # resid > 0: y went too far down
        hi_a = np.where(resid <= 0, ya, hi[active])
        with np.errstate(divide="ignore", invalid="ignore"):   # e = e_inf: bisect instead
            dz_dy = _dz_de(geom, e, k, K, a, P) * (e0 - e_inf) * np.exp(ya)
            y_new = ya - resid / dz_dy
        bad = ~np.isfinite(y_new) | (y_new < lo_a) | (y_new > hi_a)
        y_new = np.where(bad, 0.5 * (lo_a + hi_a), y_new)
        done = (np.abs(resid) <= rtol * scale[active]) | (
            np.abs(y_new - ya) <= 4 * np.finfo(float).eps * (1.0 + np.abs(ya)))
        y[active] = np.where(done, ya, y_new)
        lo[active], hi[active] = lo_a, hi_a
        idx = np.flatnonzero(active)
        active[idx[done]] = False
        if not active.any():
            break
    return _e_t_from_y(y, e0, e_inf)


# --------------------------------------------------------------------------------------
# Curves
# --------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ConeCurve:
    """H(z_ice), h and e_t along a grid of z_ice, with a regime label per point."""

    z_ice_m: np.ndarray
    h_m: np.ndarray
    e_t_m: np.ndarray
    H_m: np.ndarray
    regime: np.ndarray
    state: ConeState
    params: ConeParameters
    method: str

    def summary(self) -> dict:
        """The contract's summary keys (null where there is no value)."""
        st = self.state
        return {
            "h1_m": st.h1_m,
            "z1_m": st.z1_m,
            "vt0_over_vice": st.vt0_over_vice,
            "e_t_inf_m": st.e_t_inf_m,
            "H_inf_m": st.H_inf_m,
            "z95_m": st.z95_m,
            "z_settle_m": st.z_settle_m,
            "z_vanish_m": st.z_vanish_m,
            "outcome": st.outcome,
            "note": st.note,
        }


def growth_rate(p: ConeParameters, e_t_m, state: ConeState | None = None):
    """dh/dz_ice in the cone regime, Eq. (5) (lab) or Eq. (8) (field). [-]

    dh/dz_ice = 1 - K / (1 + A e_t / delta)
    """
    st = cone_state(p) if state is None else state
    return 1.0 - st.K / (1.0 + p.A * np.asarray(e_t_m, dtype=float) / p.delta_m)


def default_zmax_m(p: ConeParameters, state: ConeState | None = None) -> float:
    """A z_ice range that shows the whole story: past 99 % of the way to the steady state."""
    st = cone_state(p) if state is None else state
    if st.z1_m is None:
        return 1.0
    if st.z_vanish_m is not None:
        return 1.2 * st.z_vanish_m
    if st.e_t_inf_m is None or math.isclose(p.e_t0_m, st.e_t_inf_m, rel_tol=1e-12):
        return 5.0 * st.z1_m
    e99 = st.e_t_inf_m + 0.01 * (p.e_t0_m - st.e_t_inf_m)
    return 1.1 * float(z_of_e_t(p, np.array([e99]), st)[0])


def cone_curve(p: ConeParameters, z_ice_m=None, *, zmax_m: float | None = None,
               n_points: int = 401, method: str = "exact", rtol: float = 1e-10) -> ConeCurve:
    """The model's H(z_ice), h(z_ice), e_t(z_ice) and regime labels.

    Parameters
    ----------
    p : The cone's parameters.
    z_ice_m : Bare-ice lowering values to evaluate (>= 0). [m] Default: ``n_points``
        values from 0 to ``zmax_m`` (default :func:`default_zmax_m`), plus z1.
    method : "exact" (closed form + Newton, machine precision) or "ode" (scipy
        ``solve_ivp`` with DOP853 at ``rtol``), or "ode-RK45", "ode-LSODA", ... to pick
        the integrator.
    """
    st = cone_state(p)
    if z_ice_m is None:
        zmax = default_zmax_m(p, st) if zmax_m is None else float(zmax_m)
        if not (math.isfinite(zmax) and zmax > 0):
            raise ModelDomainError(f"zmax_m must be a positive number, got {zmax_m}")
        z = np.linspace(0.0, zmax, n_points)
        if st.z1_m is not None and 0 < st.z1_m < zmax:
            z = np.unique(np.append(z, st.z1_m))
    else:
        z = np.atleast_1d(np.asarray(z_ice_m, dtype=float))
        if z.ndim != 1 or not np.all(np.isfinite(z)) or np.any(z < 0):
            raise ModelDomainError("z_ice_m must be a 1D array of finite values >= 0")
    e_t = np.full_like(z, p.e_t0_m)
    h = (1.0 - st.vt0_over_vice) * z
    regime = np.full(z.shape, "no-cone" if st.z1_m is None else "transition", dtype=object)
    if st.z1_m is not None:
        cone = z >= st.z1_m
        if np.any(cone):
            if method == "exact":
                e_c = e_t_of_z_exact(p, z[cone], st)
                h_c = geo.h_of_e_t(p.geometry, e_c, st.k_volume)
            elif method.startswith("ode"):
                solver = method.split("-", 1)[1] if "-" in method else "DOP853"
                h_c, e_c = _cone_regime_ode(p, st, z[cone], solver=solver, rtol=rtol)
            else:
                raise ModelDomainError(f"unknown method {method!r}: use 'exact' or 'ode'")
            if st.z_vanish_m is not None:
                gone = z[cone] >= st.z_vanish_m
                h_c = np.where(gone, 0.0, h_c)
                e_c = np.where(gone, st.e_t_vanish_m, e_c)
            e_t[cone] = e_c
            h[cone] = h_c
            regime[cone] = "cone"
            if st.z_vanish_m is not None:
                regime[np.flatnonzero(cone)[z[cone] >= st.z_vanish_m]] = "no-cone"
            if st.H_inf_m is not None:
                H_c = h_c + e_c
                near = np.abs(H_c - st.H_inf_m) <= STEADY_LABEL_TOLERANCE * abs(st.H_inf_m)
                regime[np.flatnonzero(cone)[near]] = "steady"
    H = h + e_t
    return ConeCurve(z, h, e_t, H, regime.astype(str), st, p, method)


def _cone_regime_ode(p, st, z, *, solver="DOP853", rtol=1e-10):
    """Integrate dh/dz = 1 - K/(1 + A e_t(h)/delta) from (z1, h1) with solve_ivp."""
    from scipy.integrate import solve_ivp

    a = p.A / p.delta_m
    K, k, geom = st.K, st.k_volume, p.geometry

    def rhs(_z, y):
        e = geo.e_t_of_h(geom, y, k)
        return 1.0 - K / (1.0 + a * e)

    z_sorted = np.unique(z)
    if z_sorted[-1] <= st.z1_m:
        h = np.full_like(z, st.h1_m)
    else:
        sol = solve_ivp(rhs, (st.z1_m, z_sorted[-1]), [st.h1_m], method=solver, rtol=rtol,
                        atol=rtol * max(st.h1_m, p.e_t0_m), t_eval=z_sorted, dense_output=False)
        if not sol.success:
            raise ModelDomainError(f"the ODE solver failed: {sol.message}")
        h = np.interp(z, sol.t, sol.y[0])
    return h, geo.e_t_of_h(geom, h, k)


def z_within_steady_m(p: ConeParameters, fraction: float,
                      state: ConeState | None = None) -> float | None:
    """z_ice [m] beyond which the model's H stays within ``fraction`` of its steady H_inf.

    H_inf = h_inf + e_t,inf with e_t,inf = delta (K - 1) / A (Eq. 5/8 at dh/dz_ice = 0,
    the paper's steady state, Sec. III C); ``fraction`` 0.05 gives
    :attr:`ConeState.z_settle_m`. None when the cone has no steady state (no cone, or one
    that shrinks away)."""
    if not (0.0 < fraction < 1.0):
        raise ModelDomainError(f"fraction must be between 0 and 1, got {fraction}")
    st = cone_state(p) if state is None else state
    if st.H_inf_m is None or st.e_t_inf_m is None or st.z1_m is None:
        return None
    return _z_within(p, st, fraction)


def _z_first_reach(p: ConeParameters, st: ConeState, fraction: float) -> float:
    """z_ice where H first reaches ``fraction`` H_inf (the contract's z95 for 0.95).

    H rises linearly in the transition; in the cone regime of a growing cone it can first
    dip (a low cone whose cover thins faster than its ice grows) and then rises
    monotonically to H_inf, so the crossing is unique there.
    """
    from scipy.optimize import brentq

    target = fraction * st.H_inf_m
    e0 = p.e_t0_m
    if e0 >= target:
        return 0.0
    H1 = st.h1_m + e0
    if H1 >= target:
        return (target - e0) / (1.0 - st.vt0_over_vice)
    e_inf = st.e_t_inf_m                 # growing cone that has not yet reached the target

    def H_minus_target(y):
        e = _e_t_from_y(np.array([y]), e0, e_inf)
        return float(geo.h_of_e_t(p.geometry, e, st.k_volume)[0] + e[0]) - target

    lo = -1.0
    while H_minus_target(lo) < 0 and lo > -700:
        lo *= 2.0
    y = brentq(H_minus_target, lo, 0.0, xtol=1e-14, rtol=1e-14)
    return float(z_of_e_t(p, _e_t_from_y(np.array([y]), e0, e_inf), st)[0])


def _z_within(p: ConeParameters, st: ConeState, fraction: float) -> float | None:
    """z_ice beyond which H stays within ``fraction`` of H_inf (the paper's "within 5 %").

    In the cone regime H(e_t) is monotone on each side of one turning point e* (where
    h = 0 in 2D, h = e_t/2 in 3D), so the last crossing of (1 -+ fraction) H_inf is found
    piece by piece; if the cone regime never leaves the band, the settling happens in
    the transition, where H rises linearly from e_t0.
    """
    from scipy.optimize import brentq

    H_inf, e_inf = st.H_inf_m, st.e_t_inf_m
    e0 = p.e_t0_m
    lo_band, hi_band = (1.0 - fraction) * H_inf, (1.0 + fraction) * H_inf
    rate = 1.0 - st.vt0_over_vice
    if not math.isclose(e0, e_inf, rel_tol=1e-12):
        def H_of_y(y):
            e = _e_t_from_y(np.array([y]), e0, e_inf)
            return float(geo.h_of_e_t(p.geometry, e, st.k_volume)[0] + e[0])

        e_star = (math.sqrt(2.0 * st.k_volume) if p.geometry == "2d"
                  else st.k_volume ** (2.0 / 3.0))
        lo = -1.0
        while abs(H_of_y(lo) - H_inf) > 0.5 * fraction * abs(H_inf) and lo > -700:
            lo *= 2.0
        edges = [lo, 0.0]
        if min(e0, e_inf) < e_star < max(e0, e_inf):
            edges.insert(1, math.log((e_star - e_inf) / (e0 - e_inf)))
        roots = []
        for a, b in itertools.pairwise(edges):
            for target in (lo_band, hi_band):
                fa, fb = H_of_y(a) - target, H_of_y(b) - target
                if fa * fb < 0:
                    roots.append(brentq(lambda y, t=target: H_of_y(y) - t, a, b,
                                        xtol=1e-14, rtol=1e-14))
        if roots:
            e = _e_t_from_y(np.array([min(roots)]), e0, e_inf)
            return float(z_of_e_t(p, e, st)[0])
    # the cone regime stays inside the band: settle in the transition
    if e0 >= lo_band:
        return 0.0
    return (lo_band - e0) / rate
