"""Enhanced temperature-index melt of bare ice and its fit to an observed z_ice(t).

The supplement ("Ice melting models, determination of alpha_ice and h_eff") writes the
heat flux into the ice as

    Q(t) = (1 - alpha_ice) Phi(t) + h_eff [<T_air> - T_ice]                 (Eq. S-Qice)

(the paper's model: the air temperature replaced by its mean over the period), and a
refined form with the time-dependent temperature and a wind-dependent exchange

    Q(t) = (1 - alpha_ice) Phi(t) + h_eff(u(t)) [T_air(t) - T_ice],
    h_eff(u) = h0 + beta u                                                  (Eq. S-Qice2)

Models here: ``constant-T`` (Eq. S-Qice), ``time-T`` (Eq. S-Qice2 with beta = 0),
``wind`` (Eq. S-Qice2). Each may add a constant flux ``offset_W_m2`` (``+offset``: e.g.
a net longwave deficit) and may use the measured net shortwave Phi - Phi_up in place of
(1 - alpha_ice) Phi where an upwelling sensor exists (``+measured-albedo``).

Ice melts only while the net flux is positive; a negative flux (a cold night) does not
refreeze or build ice, it only stops melt (the cold content is neglected):

    dz_ice/dt = - max(Q(t), 0) / L_fus,   L_fus = 303e6 J m-3.

The forcing is piecewise constant on intervals (a logger's averages); the lowering is
integrated exactly on that grid and interpolated linearly to the observation times.

Everything here is pure: SI floats and numpy arrays in, dataclasses out; no file I/O.
This module holds the physics (forcing, models, flux, melt, heights, <Phi~>); the fit is
:mod:`~dirtcone.model.melt_fit`, the model selection :mod:`~dirtcone.model.melt_select`,
and the regression statistics they share :mod:`~dirtcone.model._regression`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from dirtcone.errors import ModelDomainError
from dirtcone.model.constants import L_FUS_J_M3, SECONDS_PER_DAY, T_ICE_C
from dirtcone.model.insulation import phi_tilde, temperature_factor_mm_we_per_day_K

if TYPE_CHECKING:
    from dirtcone.model.melt_fit import MeltFit

# ---------------------------------------------------------------------------- forcing


@dataclass(frozen=True)
class MeltForcing:
    """Forcing on intervals [edges_s[i], edges_s[i+1]) (piecewise constant).

    Attributes
    ----------
    edges_s : Interval edges, increasing, n + 1 values. [s, any origin]
    shortwave_W_m2 : Incoming shortwave Phi on each interval (n). [W m-2]
    air_temperature_C : Air temperature on each interval (n). [°C]
    wind_speed_m_s : Wind speed (n), or None. [m s-1]
    upwelling_shortwave_W_m2 : Reflected shortwave (n), or None. [W m-2]
    """

    edges_s: np.ndarray
    shortwave_W_m2: np.ndarray
    air_temperature_C: np.ndarray
    wind_speed_m_s: np.ndarray | None = None
    upwelling_shortwave_W_m2: np.ndarray | None = None
    #: measured net longwave LW_in - LW_out (n), or None [W m-2]
    net_longwave_W_m2: np.ndarray | None = None
    #: bulk sensible + latent flux onto the ice (n; :mod:`~dirtcone.model.melt_seb`) [W m-2]
    turbulent_W_m2: np.ndarray | None = None

    def __post_init__(self):
        edges = np.asarray(self.edges_s, dtype=float)
        object.__setattr__(self, "edges_s", edges)
        n = edges.size - 1
        if n < 1 or np.any(np.diff(edges) <= 0):
            raise ModelDomainError("MeltForcing.edges_s must increase strictly (n + 1 >= 2 "
                                   "values)")
        for name in ("shortwave_W_m2", "air_temperature_C", "wind_speed_m_s",
                     "upwelling_shortwave_W_m2", "net_longwave_W_m2", "turbulent_W_m2"):
            value = getattr(self, name)
            if value is None:
                continue
            arr = np.asarray(value, dtype=float)
            if arr.shape != (n,):
                raise ModelDomainError(f"MeltForcing.{name} must have {n} values (one per "
                                       f"interval), got shape {arr.shape}")
            if not np.all(np.isfinite(arr)):
                bad = int(np.flatnonzero(~np.isfinite(arr))[0])
                raise ModelDomainError(f"MeltForcing.{name} is not finite on interval {bad}: "
                                       f"fill or reject gaps before modelling")
            object.__setattr__(self, name, arr)

    @property
    def dt_s(self) -> np.ndarray:
        return np.diff(self.edges_s)

    def mean(self, values: np.ndarray, t0_s: float, t1_s: float) -> float:
        """Time-weighted mean of an interval quantity over [t0_s, t1_s]."""
        lo = np.clip(self.edges_s[:-1], t0_s, t1_s)
        hi = np.clip(self.edges_s[1:], t0_s, t1_s)
        w = hi - lo
        if w.sum() <= 0:
            raise ModelDomainError("the averaging window does not overlap the forcing")
        return float(np.dot(w, values) / w.sum())


# ---------------------------------------------------------------------------- models


@dataclass(frozen=True)
class MeltModel:
    """Which melt model: temperature ``constant`` or ``time``; wind; offset; albedo."""

    temperature: str = "constant"
    wind: bool = False
    offset: bool = False
    measured_albedo: bool = False
    #: Pellicciotti et al. (2005): no melt while T_air <= THRESHOLD_C (time-T only)
    threshold: bool = False
    #: ``seb``: the surface energy balance (measured longwave, bulk turbulent fluxes)
    energy_balance: bool = False

    def __post_init__(self):
        if self.temperature not in ("constant", "time"):
            raise ModelDomainError(f"temperature must be 'constant' or 'time', got "
                                   f"{self.temperature!r}")
        if self.wind and self.temperature != "time":
            raise ModelDomainError("the wind model uses the time-dependent temperature")
        if self.threshold and (self.temperature != "time" or self.wind):
            raise ModelDomainError("+threshold applies to time-T (a constant temperature "
                                   "is always above or always below it)")

    @property
    def name(self) -> str:
        if self.energy_balance:
            return "seb" + ("+measured-albedo" if self.measured_albedo else "")
        base = "wind" if self.wind else f"{self.temperature}-T"
        return base + ("+threshold" if self.threshold else "") + (
            "+offset" if self.offset else "") + (
            "+measured-albedo" if self.measured_albedo else "")

    @property
    def param_names(self) -> tuple[str, ...]:
        names = [] if self.measured_albedo else ["alpha_ice"]
        if self.energy_balance:
            return (*names, "turbulent_factor")
        names += ["h0_W_m2K", "beta_J_m3K"] if self.wind else ["h_eff_W_m2K"]
        if self.offset:
            names.append("offset_W_m2")
        return tuple(names)

    @property
    def complexity(self) -> tuple[int, int, int]:
        """Sort key for 'simplest': number of parameters, then constant < time <
        time+threshold < wind, an empirical offset last at the same count."""
        rank = 4 if self.energy_balance else 3 if self.wind else (
            2 if self.threshold else 1 if self.temperature == "time" else 0)
        return (len(self.param_names), int(self.offset), rank)


#: The models that ``auto`` compares, simplest first. The ``+measured-albedo`` ones (alpha_ice
#: fixed by the station's own up/down shortwave) are tried where that is measured.
AUTO_CANDIDATES = ("constant-T", "time-T", "wind", "constant-T+measured-albedo",
                   "time-T+measured-albedo", "wind+measured-albedo", "time-T+threshold",
                   "time-T+threshold+measured-albedo", "time-T+offset",
                   "time-T+offset+measured-albedo", "seb", "seb+measured-albedo")
#: The threshold temperature of Pellicciotti et al. (2005)'s enhanced temperature index:
#: no melt at or below it. [°C]
THRESHOLD_C = 1.0
MODEL_NAMES = ("constant-T", "time-T", "wind")


def parse_model(name: str) -> MeltModel:
    """``constant-T``, ``time-T`` or ``wind``, optionally ``+offset``, ``+measured-albedo``."""
    parts = [p.strip() for p in name.split("+")]
    base, extras = parts[0], set(parts[1:])
    if base == "seb":
        if extras - {"measured-albedo"}:
            raise ModelDomainError(f"unknown melt model {name!r}: seb takes only "
                                   f"'+measured-albedo'")
        return MeltModel(temperature="time", energy_balance=True,
                         measured_albedo="measured-albedo" in extras)
    unknown = extras - {"offset", "measured-albedo", "threshold"}
    if base not in MODEL_NAMES or unknown:
        raise ModelDomainError(f"unknown melt model {name!r}: use one of "
                               f"{', '.join(MODEL_NAMES)} (or auto), optionally with "
                               f"'+offset', '+threshold' (time-T) and/or '+measured-albedo'")
    return MeltModel(temperature="constant" if base == "constant-T" else "time",
                     wind=base == "wind", offset="offset" in extras,
                     measured_albedo="measured-albedo" in extras,
                     threshold="threshold" in extras)


def _absorbed_and_partials(model: MeltModel, forcing: MeltForcing, T_mean_C: float,
                           params: np.ndarray, T_ice_C: float, u_ref: float = 0.0):
    """Net flux Q on each interval and dQ/dparam (n x p).

    For the wind model the exchange parameter is h(u_ref) = h0 + beta u_ref (h0 itself
    with the default u_ref = 0): the fit takes u_ref = the lowest observed wind, so that
    the box bounds h(u_ref) >= 0 and beta >= 0 keep h(u) >= 0 over the whole observed
    range.
    """
    phi = forcing.shortwave_W_m2
    T = (np.full(phi.shape, T_mean_C) if model.temperature == "constant"
         else forcing.air_temperature_C)
    dT = T - T_ice_C
    cols = []
    i = 0
    if model.measured_albedo:
        if forcing.upwelling_shortwave_W_m2 is None:
            raise ModelDomainError("the +measured-albedo model needs the upwelling shortwave "
                                   "(surface_upwelling_shortwave_flux_in_air)")
        q = phi - forcing.upwelling_shortwave_W_m2
    else:
        alpha = params[i]
        i += 1
        q = (1.0 - alpha) * phi
        cols.append(-phi)
    if model.energy_balance:
        if forcing.turbulent_W_m2 is None or forcing.net_longwave_W_m2 is None:
            raise ModelDomainError("the seb model needs the measured longwave in and out, "
                                   "humidity, pressure and wind (the turbulent fluxes)")
        q = q + forcing.net_longwave_W_m2 + params[i] * forcing.turbulent_W_m2
        cols.append(forcing.turbulent_W_m2)
        return q, np.column_stack(cols)
    if model.wind:
        if forcing.wind_speed_m_s is None:
            raise ModelDomainError("the wind model needs wind_speed in the forcing")
        u = forcing.wind_speed_m_s
        h_ref, beta = params[i], params[i + 1]
        i += 2
        q = q + (h_ref + beta * (u - u_ref)) * dT
        cols += [dT, (u - u_ref) * dT]
    else:
        h = params[i]
        i += 1
        q = q + h * dT
        cols.append(dT)
    if model.offset:
        q = q + params[i]
        cols.append(np.ones_like(phi))
    jac = np.column_stack(cols)
    if model.threshold:
        # Pellicciotti et al. (2005): no melt while T_air <= T_T
        warm = T > THRESHOLD_C
        q = np.where(warm, q, 0.0)
        jac = jac * warm[:, None]
    return q, jac


def net_flux_W_m2(model: MeltModel, forcing: MeltForcing, params: Sequence[float], *,
                  T_mean_C: float | None = None, T_ice_C: float = T_ICE_C) -> np.ndarray:
    """Q on each forcing interval (Eqs. S-Qice / S-Qice2, + offset). [W m-2]

    Parameters
    ----------
    model : The model.
    forcing : The forcing.
    params : Values in the order of ``model.param_names`` (alpha_ice [-], h_eff or h0
        [W m-2 K-1], beta [J m-3 K-1], offset [W m-2]).
    T_mean_C : <T_air> for the constant-T model (default: mean over the forcing). [°C]
    T_ice_C : Ice temperature. [°C]
    """
    if T_mean_C is None:
        T_mean_C = forcing.mean(forcing.air_temperature_C, forcing.edges_s[0],
                                forcing.edges_s[-1])
    q, _ = _absorbed_and_partials(model, forcing, T_mean_C, np.asarray(params, float),
                                  T_ice_C)
    return q


def cumulative_melt_m(q_W_m2: np.ndarray, dt_s: np.ndarray,
                      L_fus_J_m3: float = L_FUS_J_M3) -> np.ndarray:
    """Ice lowered since the first edge, at each edge: sum of max(Q, 0) dt / L_fus. [m]"""
    melt = np.maximum(q_W_m2, 0.0) * dt_s / L_fus_J_m3
    out = np.empty(melt.size + 1)
    out[0] = 0.0
    np.cumsum(melt, out=out[1:])
    return out


def ice_height_m(model: MeltModel, forcing: MeltForcing, params: Sequence[float], t_obs_s,
                 *, z0_m: float = 0.0, T_mean_C: float | None = None,
                 T_ice_C: float = T_ICE_C, L_fus_J_m3: float = L_FUS_J_M3) -> np.ndarray:
    """Ice-surface height at ``t_obs_s``: z0 - integral of max(Q, 0) / L_fus dt. [m]

    ``z0_m`` is the height at the first forcing edge. The files dirtcone reads and writes
    carry z_ice, the lowering (positive downward): z_ice = -height + const; the fit works
    on the height (``fit_melt``'s ``z_obs_m``), the readers negate.
    """
    q = net_flux_W_m2(model, forcing, params, T_mean_C=T_mean_C, T_ice_C=T_ice_C)
    cum = cumulative_melt_m(q, forcing.dt_s, L_fus_J_m3)
    return z0_m - np.interp(np.asarray(t_obs_s, float), forcing.edges_s, cum)




def measured_albedo(forcing: MeltForcing, t0_s: float, t1_s: float, *,
                    min_shortwave_W_m2: float = 50.0, day_s: float = SECONDS_PER_DAY,
                    ) -> tuple[float, float, int]:
    """The station's albedo over [t0, t1]: sum(SW_out dt) / sum(SW_in dt) over the
    intervals with SW_in above ``min_shortwave_W_m2`` (night and twilight, where the ratio
    of two small, offset numbers means nothing, are left out), its standard error from the
    spread of the daily ratios (std / sqrt(days); NaN with fewer than 2 days) and the
    number of days. Raises :class:`ModelDomainError` without upwelling shortwave or without
    a daytime interval. [-]
    """
    if forcing.upwelling_shortwave_W_m2 is None:
        raise ModelDomainError("no upwelling shortwave: the albedo is not measured")
    e = forcing.edges_s
    lo, hi = np.clip(e[:-1], t0_s, t1_s), np.clip(e[1:], t0_s, t1_s)
    w = (hi - lo) * (forcing.shortwave_W_m2 > min_shortwave_W_m2)
    if w.sum() <= 0:
        raise ModelDomainError(f"no interval with SW_in above {min_shortwave_W_m2:g} W m-2 in "
                               f"the observed period: the albedo cannot be measured")
    sw_in, sw_out = forcing.shortwave_W_m2 * w, forcing.upwelling_shortwave_W_m2 * w
    value = float(sw_out.sum() / sw_in.sum())
    day = np.floor((e[:-1] - e[0]) / day_s).astype(int)
    daily = [float(sw_out[day == d].sum() / sw_in[day == d].sum())
             for d in np.unique(day[w > 0])]
    se = float(np.std(daily, ddof=1) / math.sqrt(len(daily))) if len(daily) > 1 else \
        float("nan")
    return value, se, len(daily)


def temperature_factor(fit: MeltFit, forcing: MeltForcing, t0_s: float, t1_s: float
                       ) -> tuple[float, float]:
    """TF and its standard error from <h_eff> (insulation.temperature_factor...). [mm w.e. d-1 K-1]"""
    h, h_se = fit.mean_h_eff_W_m2K(forcing, t0_s, t1_s)
    tf = float(temperature_factor_mm_we_per_day_K(h))
    return tf, float(tf / h * h_se) if h != 0 else float("nan")


def non_solar_flux(fit: MeltFit, forcing: MeltForcing, t0_s: float, t1_s: float,
                   T_ice_C: float = T_ICE_C) -> tuple[float, float, float]:
    """The cone model's non-solar flux onto bare ice, D = <h_eff> (<T_air> - T_ice) + O,
    its 1-sigma from the fit's covariance, and the offset O. [W m-2]

    This is the mapping of every melt model onto the paper's two terms: O is the fitted
    ``offset_W_m2`` (0 without one), an albedo-independent flux like the sensible one,
    so the cone model sees it as an air temperature raised by O / <h_eff>: <Phi~> =
    <Phi> / D. Gradient of D: (<T_air> - T_ice) for h_eff (and <u> (<T_air> - T_ice)
    for beta), 1 for the offset."""
    T_mean = forcing.mean(forcing.air_temperature_C, t0_s, t1_s)
    dT = T_mean - T_ice_C
    h, _ = fit.mean_h_eff_W_m2K(forcing, t0_s, t1_s)
    names = fit.param_names
    g = np.zeros(len(names))
    if fit.model.energy_balance:
        # the measured net longwave is the offset; c <H + LE> = h_eff' dT
        lw = forcing.mean(forcing.net_longwave_W_m2, t0_s, t1_s)
        turb = forcing.mean(forcing.turbulent_W_m2, t0_s, t1_s)
        k = names.index("turbulent_factor")
        g[k] = turb
        var = float(g @ fit.covariance @ g)
        return float(fit.values[k] * turb + lw), math.sqrt(max(var, 0.0)), float(lw)
    if "h_eff_W_m2K" in names:
        g[names.index("h_eff_W_m2K")] = dT
    if "h0_W_m2K" in names:
        g[names.index("h0_W_m2K")] = dT
        g[names.index("beta_J_m3K")] = dT * forcing.mean(forcing.wind_speed_m_s, t0_s, t1_s)
    offset = 0.0
    if "offset_W_m2" in names:
        offset = float(fit.values[names.index("offset_W_m2")])
        g[names.index("offset_W_m2")] = 1.0
    var = float(g @ fit.covariance @ g)
    return float(h * dT + offset), math.sqrt(max(var, 0.0)), offset


def _has_offset(fit) -> bool:
    """Whether the fit has an albedo-independent flux O (an offset, or seb's longwave)."""
    model = getattr(fit, "model", None)
    return bool(getattr(model, "offset", False) or getattr(model, "energy_balance", False))


def mean_phi_tilde(fit: MeltFit, forcing: MeltForcing, t0_s: float, t1_s: float,
                   T_ice_C: float = T_ICE_C) -> float:
    """<Phi~> = <Phi> / (<h_eff> (<T_air> - T_ice) + O) over [t0, t1] (below Eq. 7; O the
    fitted offset, :func:`non_solar_flux`). [-]"""
    phi_mean = forcing.mean(forcing.shortwave_W_m2, t0_s, t1_s)
    if not _has_offset(fit):
        h, _ = fit.mean_h_eff_W_m2K(forcing, t0_s, t1_s)
        T_mean = forcing.mean(forcing.air_temperature_C, t0_s, t1_s)
        return float(phi_tilde(phi_mean, h, T_mean, T_ice_C))
    d, _, _ = non_solar_flux(fit, forcing, t0_s, t1_s, T_ice_C)
    if d <= 0:
        raise ModelDomainError(f"the non-solar flux <h_eff> (<T_air> - T_ice) + offset = "
                               f"{d:.3g} W m-2 is not positive: <Phi~> is undefined")
    return float(phi_mean / d)


@dataclass(frozen=True)
class PhiTildeEstimate:
    """<Phi~> over a period with its propagated 1-sigma and the parts it is made of."""

    value: float
    stderr: float
    #: 1-sigma contributed by each input: ``h_eff`` (the melt fit's covariance) and
    #: ``station`` (the day-to-day spread of the station's mean <Phi> and <T_air>)
    contributions: dict[str, float]
    n_days: int


def mean_phi_tilde_with_stderr(fit: MeltFit, forcing: MeltForcing, t0_s: float,
                               t1_s: float, T_ice_C: float = T_ICE_C,
                               day_s: float = SECONDS_PER_DAY) -> PhiTildeEstimate:
    """<Phi~> = <Phi> / (<h_eff> (<T_air> - T_ice)) (below Eq. 7) with its uncertainty. [-]

    First-order propagation of two independent inputs:

    - <h_eff> and its standard error from the melt fit (its covariance, or the bootstrap /
      AR(1) error the fit reports): d<Phi~>/<Phi~> = -d<h_eff>/<h_eff>;
    - the station series: the period's <Phi> and <T_air> are means over D days, whose
      sampling error is the covariance of the daily means over D (days with less than
      half their length in [t0, t1] are left out); gradient (1/(h dT), -<Phi~>/dT),
      dT = <T_air> - T_ice. With fewer than 2 days this part is NaN and left out.

    stderr = sqrt(c_h^2 + c_station^2).
    """
    h, h_se = fit.mean_h_eff_W_m2K(forcing, t0_s, t1_s)
    phi_mean = forcing.mean(forcing.shortwave_W_m2, t0_s, t1_s)
    T_mean = forcing.mean(forcing.air_temperature_C, t0_s, t1_s)
    dT = T_mean - T_ice_C
    if _has_offset(fit):
        # the offset (seb: the net longwave) folds into the non-solar flux D = h dT + O
        d, d_se, _ = non_solar_flux(fit, forcing, t0_s, t1_s, T_ice_C)
        if d <= 0:
            raise ModelDomainError(f"the non-solar flux <h_eff> (<T_air> - T_ice) + offset "
                                   f"= {d:.3g} W m-2 is not positive: <Phi~> is undefined")
        value = float(phi_mean / d)
        h = d / dT            # the station part below: D as h_eff' dT
        h_se = d_se / dT
    else:
        value = float(phi_tilde(phi_mean, h, T_mean, T_ice_C))
    c_h = abs(value) * h_se / h if h > 0 and math.isfinite(h_se) else math.inf
    daily = []
    d0 = t0_s
    while d0 < t1_s:
        d1 = min(d0 + day_s, t1_s)
        if d1 - d0 >= 0.5 * day_s:
            daily.append((forcing.mean(forcing.shortwave_W_m2, d0, d1),
                          forcing.mean(forcing.air_temperature_C, d0, d1)))
        d0 += day_s
    c_station = math.nan
    if len(daily) >= 2:
        cov = np.cov(np.asarray(daily).T, ddof=1) / len(daily)
        g = np.array([1.0 / (h * dT), -value / dT])
        c_station = float(math.sqrt(max(g @ cov @ g, 0.0)))
    parts = {"h_eff": float(c_h), "station": c_station}
    total = math.sqrt(sum(v * v for v in parts.values() if math.isfinite(v))) \
        if math.isfinite(c_h) else math.inf
    return PhiTildeEstimate(value, total, parts, len(daily))


def day_groups(t_obs_s, day_origin_s: float = 0.0) -> np.ndarray:
    """Day index of each observation time (for leave-one-day-out cross-validation)."""
    return np.floor((np.asarray(t_obs_s, float) - day_origin_s) / SECONDS_PER_DAY).astype(int)
