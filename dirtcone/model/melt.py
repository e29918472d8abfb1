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
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numba
import numpy as np
from scipy.optimize import least_squares

from dirtcone.errors import DirtconeWarning, ModelDomainError
from dirtcone.model.constants import L_FUS_J_M3, SECONDS_PER_DAY, T_ICE_C
from dirtcone.model.insulation import phi_tilde, temperature_factor_mm_we_per_day_K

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

    def __post_init__(self):
        edges = np.asarray(self.edges_s, dtype=float)
        object.__setattr__(self, "edges_s", edges)
        n = edges.size - 1
        if n < 1 or np.any(np.diff(edges) <= 0):
            raise ModelDomainError("MeltForcing.edges_s must increase strictly (n + 1 >= 2 "
                                   "values)")
        for name in ("shortwave_W_m2", "air_temperature_C", "wind_speed_m_s",
                     "upwelling_shortwave_W_m2"):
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

    def __post_init__(self):
        if self.temperature not in ("constant", "time"):
            raise ModelDomainError(f"temperature must be 'constant' or 'time', got "
                                   f"{self.temperature!r}")
        if self.wind and self.temperature != "time":
            raise ModelDomainError("the wind model uses the time-dependent temperature")

    @property
    def name(self) -> str:
        base = "wind" if self.wind else f"{self.temperature}-T"
        return base + ("+offset" if self.offset else "") + (
            "+measured-albedo" if self.measured_albedo else "")

    @property
    def param_names(self) -> tuple[str, ...]:
        names = [] if self.measured_albedo else ["alpha_ice"]
        names += ["h0_W_m2K", "beta_J_m3K"] if self.wind else ["h_eff_W_m2K"]
        if self.offset:
            names.append("offset_W_m2")
        return tuple(names)

    @property
    def complexity(self) -> tuple[int, int]:
        """Sort key for 'simplest': number of parameters, then constant < time < wind."""
        rank = 2 if self.wind else (1 if self.temperature == "time" else 0)
        return (len(self.param_names), rank)


#: The models that ``auto`` compares, simplest first. The ``+measured-albedo`` ones (alpha_ice
#: fixed by the station's own up/down shortwave) are tried where that is measured.
AUTO_CANDIDATES = ("constant-T", "time-T", "wind", "constant-T+measured-albedo",
                   "time-T+measured-albedo", "wind+measured-albedo")
MODEL_NAMES = ("constant-T", "time-T", "wind")

#: |correlation| above which two parameters are reported as not identifiable (a
#: DirtconeWarning; ``auto`` does not choose such a model) or as poorly separated (a note).
_UNIDENTIFIABLE_CORR = 0.9999
_POORLY_SEPARATED_CORR = 0.99

#: Physical bounds of the fitted parameters. The wind model is fitted as h(u_min) (the
#: exchange coefficient at the lowest observed wind, ``h0_W_m2K`` in this table) and
#: beta: h(u_min) >= 0 and beta >= 0 keep h(u) = h0 + beta u >= 0 over the observed range.
#: beta = rho_air c_p C_H (sensible) plus the latent part: with rho_air <= 1.3 kg m-3,
#: c_p = 1005 J kg-1 K-1 and C_H <= 5e-3 the sensible part is below 6.5 J m-3 K-1; 30
#: leaves room for the latent flux and rough ice. h_eff of the paper is 14.8 W m-2 K-1; a
#: value above 100 would mean a turbulent flux no glacier surface sees.
_BOUNDS = {"alpha_ice": (0.0, 1.0), "h_eff_W_m2K": (0.0, 100.0), "h0_W_m2K": (0.0, 100.0),
           "beta_J_m3K": (0.0, 30.0), "offset_W_m2": (-500.0, 500.0)}
_START = {"alpha_ice": 0.4, "h_eff_W_m2K": 10.0, "h0_W_m2K": 5.0, "beta_J_m3K": 1.0,
          "offset_W_m2": 0.0}


def parse_model(name: str) -> MeltModel:
    """``constant-T``, ``time-T`` or ``wind``, optionally ``+offset``, ``+measured-albedo``."""
    parts = [p.strip() for p in name.split("+")]
    base, extras = parts[0], set(parts[1:])
    unknown = extras - {"offset", "measured-albedo"}
    if base not in MODEL_NAMES or unknown:
        raise ModelDomainError(f"unknown melt model {name!r}: use one of "
                               f"{', '.join(MODEL_NAMES)} (or auto), optionally with "
                               f"'+offset' and/or '+measured-albedo'")
    return MeltModel(temperature="constant" if base == "constant-T" else "time",
                     wind=base == "wind", offset="offset" in extras,
                     measured_albedo="measured-albedo" in extras)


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
    return q, np.column_stack(cols)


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


# ---------------------------------------------------------------------------- fitting


@dataclass(frozen=True)
class MeltFit:
    """One model fitted to z_ice(t).

    ``stderr`` is the uncertainty the fit reports: the block-bootstrap standard error when
    the residuals are autocorrelated (lag-1 autocorrelation above 2/sqrt(n)), else the
    covariance one. Both are kept. ``correlation`` is over ``param_names``.
    """

    model: MeltModel
    param_names: tuple[str, ...]
    values: np.ndarray
    stderr: np.ndarray
    stderr_covariance: np.ndarray
    stderr_bootstrap: np.ndarray | None
    stderr_method: str
    correlation: np.ndarray
    z0_m: float
    z0_stderr_m: float
    rmse_m: float
    aic: float
    bic: float
    n_obs: int
    residual_lag1_autocorrelation: float
    block_length: int | None
    T_mean_C: float
    fitted_m: np.ndarray
    residuals_m: np.ndarray
    cv_rmse_m: float | None = None
    cv_rmse_se_m: float | None = None
    cv_days: int | None = None
    warnings: tuple[str, ...] = ()
    #: Parameters whose fit sits at a physical bound (the data push them outside).
    at_bound: tuple[str, ...] = ()
    #: The observed wind range [m s-1] over which the wind model keeps h(u) >= 0.
    wind_range_m_s: tuple[float, float] | None = None
    #: rho of the AR(1) likelihood (per median observation step), where it was used.
    ar1_rho: float | None = None

    @property
    def physical(self) -> bool:
        """Every parameter strictly inside its physical bounds."""
        return not self.at_bound

    @property
    def n_params(self) -> int:
        """Fitted parameters, the nuisance z0 included."""
        return len(self.param_names) + 1

    def param(self, name: str) -> tuple[float, float]:
        i = self.param_names.index(name)
        return float(self.values[i]), float(self.stderr[i])

    def mean_h_eff_W_m2K(self, forcing: MeltForcing, t0_s: float, t1_s: float
                         ) -> tuple[float, float]:
        """<h_eff> over [t0, t1] and its standard error (h0 + beta <u> for the wind model)."""
        if not self.model.wind:
            return self.param("h_eff_W_m2K")
        i0 = self.param_names.index("h0_W_m2K")
        u_mean = forcing.mean(forcing.wind_speed_m_s, t0_s, t1_s)
        g = np.zeros(len(self.param_names))
        g[i0], g[i0 + 1] = 1.0, u_mean
        cov = _cov_from(self.stderr, self.correlation)
        return (float(self.values[i0] + self.values[i0 + 1] * u_mean),
                float(math.sqrt(max(g @ cov @ g, 0.0))))


def _cov_from(stderr, corr):
    s = np.asarray(stderr, float)
    return corr * np.outer(s, s)


class _Problem:
    """Precomputed pieces of one fit (interpolation weights of the observation times)."""

    def __init__(self, model, forcing, t_obs_s, z_obs_m, T_mean_C, T_ice_C, L_fus_J_m3,
                 u_ref=0.0):
        self.model, self.forcing, self.u_ref = model, forcing, u_ref
        self.t, self.z = np.asarray(t_obs_s, float), np.asarray(z_obs_m, float)
        self.T_mean, self.T_ice, self.L = T_mean_C, T_ice_C, L_fus_J_m3
        edges = forcing.edges_s
        idx = np.clip(np.searchsorted(edges, self.t, side="right") - 1, 0, edges.size - 2)
        self.idx = idx
        self.w = (self.t - edges[idx]) / (edges[idx + 1] - edges[idx])
        self.dt = forcing.dt_s
        #: relative per-point weights 1/sqrt(d_i) (None: unweighted), d_i = variance shape
        self.wt = None
        self.d = None

    def weigh(self, x, rows=None):
        """Residuals (or Jacobian rows) divided by their relative standard deviation."""
        if self.wt is None:
            return x
        wt = self.wt if rows is None else self.wt[rows]
        return x * (wt if np.ndim(x) == 1 else wt[:, None])

    def _cum(self, q, dq):
        mask = q > 0.0
        melt = np.where(mask, q, 0.0) * self.dt / self.L
        g = dq * (mask * self.dt / self.L)[:, None]
        c = np.concatenate(([0.0], np.cumsum(melt)))
        cg = np.vstack((np.zeros((1, g.shape[1])), np.cumsum(g, axis=0)))
        w = self.w
        at = c[self.idx] * (1 - w) + c[self.idx + 1] * w
        at_g = cg[self.idx] * (1 - w)[:, None] + cg[self.idx + 1] * w[:, None]
        return at, at_g

    def predict(self, p, rows=None):
        # least_squares asks for the residuals and then the Jacobian at the same point:
        # both come from one pass, so keep the last one
        key = np.asarray(p, float).tobytes()
        if getattr(self, "_last_key", None) == key:
            z, jac = self._last
        else:
            q, dq = _absorbed_and_partials(self.model, self.forcing, self.T_mean, p[1:],
                                           self.T_ice, self.u_ref)
            at, at_g = self._cum(q, dq)
            z = p[0] - at
            jac = np.column_stack((np.ones_like(z), -at_g))
            self._last_key, self._last = key, (z, jac)
            self.last_melting = q > 0.0
        if rows is not None:
            return z[rows], jac[rows]
        return z, jac


def fit_melt(model: MeltModel | str, forcing: MeltForcing, t_obs_s, z_obs_m, *,
             T_ice_C: float = T_ICE_C, L_fus_J_m3: float = L_FUS_J_M3,
             cv_groups: np.ndarray | None = None, bootstrap: int = 200,
             block_length: int | None = None, seed: int = 0,
             uncertainty: str = "auto", z_sigma_m=None) -> MeltFit:
    """Least-squares fit of a melt model to observed ice-surface heights (-z_ice(t)).

    Fitted: the model's parameters and the nuisance z0 (the datum of the heights).
    <T_air> of the constant-T model is the mean over the observed period.

    Uncertainty: the covariance s^2 (J^T J)^-1 at the optimum (s^2 = RSS/(n - p)); a
    moving-block bootstrap of the residuals (``bootstrap`` refits, blocks of
    ``block_length`` observations, default from :func:`_block_length`: the lag where the
    residual autocorrelation falls below 2/sqrt(n) or the Politis-White AR(1) length,
    whichever is longer), which keeps the residuals' autocorrelation; or the likelihood
    with AR(1) plus white residuals (:func:`_ar1_fit`: generalised least squares, the
    noise parameters profiled), whose estimates and covariance replace the least-squares
    ones. ``uncertainty``: ``covariance``, ``bootstrap``, ``ar1`` or ``auto`` (when the
    residuals' lag-1 autocorrelation exceeds 2/sqrt(n): the AR(1) likelihood, with the
    bootstrap's standard errors kept beside it; else the covariance). Over 100 realistic
    synthetic field cases (benchmarks/bench_weather.py) the AR(1) intervals cover the
    truth 65 %/93 % (1/2 sigma), the bootstrap's 58 %/87 %, the covariance's 43 %/69 %.

    ``cv_groups`` (one label per observation, e.g. its day) adds leave-one-group-out
    cross-validation: each group is predicted from a fit to the others.

    ``z_sigma_m`` (1-sigma per observation, e.g. from tracks.csv's ``z_ice_sigma_m``)
    weighs the observations: their variances d_i = (sigma_i / median sigma)^2 shape the
    residuals' white part. Least squares and the bootstrap then work on e_i / sqrt(d_i);
    the AR(1) likelihood's white term becomes w d_i per point (the covariance s^2 [(1 - w)
    R(rho) + w D], s^2 still profiled). The weights are relative, so equal sigmas give
    the unweighted fit exactly. ``rmse_m`` stays the plain RMSE in metres; AIC and BIC use
    the weighted residuals.

    Warnings (in ``MeltFit.warnings``): parameters that cannot be separated
    (|correlation| > 0.9999 or a singular Jacobian; also issued as a
    :class:`DirtconeWarning`), poorly separated parameters (|correlation| > 0.99),
    parameters at a bound, a mean temperature not above T_ice.

    Parameters
    ----------
    model : A :class:`MeltModel` or its name (``constant-T``, ``time-T``, ``wind``...).
    forcing : The site-corrected forcing covering the observations.
    t_obs_s : Observation times on the forcing's time axis. [s]
    z_obs_m : Observed ice-surface heights (any datum, up positive: minus the lowering
        z_ice that the files carry). [m]
    """
    if isinstance(model, str):
        model = parse_model(model)
    if uncertainty not in ("auto", "covariance", "bootstrap", "ar1"):
        raise ModelDomainError(f"uncertainty must be auto, covariance, bootstrap or ar1, got "
                               f"{uncertainty!r}")
    t = np.asarray(t_obs_s, float)
    z = np.asarray(z_obs_m, float)
    if t.shape != z.shape or t.ndim != 1:
        raise ModelDomainError("t_obs_s and z_obs_m must be 1D arrays of the same length")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(z))):
        raise ModelDomainError("observation times and heights must be finite")
    if np.any(np.diff(t) <= 0):
        raise ModelDomainError("observation times must increase strictly")
    edges = forcing.edges_s
    if t[0] < edges[0] or t[-1] > edges[-1]:
        raise ModelDomainError(f"the observations ({t[0]:.0f}..{t[-1]:.0f} s) are not "
                               f"covered by the forcing ({edges[0]:.0f}..{edges[-1]:.0f} s)")
    n_par = len(model.param_names) + 1
    if t.size < n_par + 2:
        raise ModelDomainError(f"{model.name} has {n_par} parameters (with z0): it needs at "
                               f"least {n_par + 2} observations, got {t.size}")
    d_rel = None
    if z_sigma_m is not None:
        sig = np.asarray(z_sigma_m, float)
        if sig.shape != z.shape or not np.all(np.isfinite(sig)) or np.any(sig <= 0):
            raise ModelDomainError("z_sigma_m must give one positive, finite 1-sigma per "
                                   "observation")
        d_rel = (sig / float(np.median(sig))) ** 2
    notes: list[str] = []
    T_mean = forcing.mean(forcing.air_temperature_C, t[0], t[-1])
    if model.temperature == "constant" and T_mean <= T_ice_C:
        notes.append(f"<T_air> = {T_mean:.2f} °C is not above T_ice: the constant-T model "
                     f"has no temperature-driven melt")
    u_ref, wind_range = 0.0, None
    if model.wind:
        if forcing.wind_speed_m_s is None:
            raise ModelDomainError("the wind model needs wind_speed in the forcing")
        e = forcing.edges_s
        over = (e[1:] > t[0]) & (e[:-1] < t[-1])
        u_over = forcing.wind_speed_m_s[over]
        wind_range = (float(u_over.min()), float(u_over.max()))
        u_ref = wind_range[0]
    prob = _Problem(model, forcing, t, z, T_mean, T_ice_C, L_fus_J_m3, u_ref)
    if d_rel is not None:
        prob.d, prob.wt = d_rel, 1.0 / np.sqrt(d_rel)
    lo = np.array([-np.inf] + [_BOUNDS[n][0] for n in model.param_names])
    hi = np.array([np.inf] + [_BOUNDS[n][1] for n in model.param_names])
    p0 = np.array([0.0] + [_START[n] for n in model.param_names])
    z_start, _ = prob.predict(p0)
    p0[0] = float(np.mean(z - (z_start - p0[0])))
    # internal -> reported parameters: the wind model is fitted as h(u_min), reported as h0
    to_public = np.eye(n_par)
    if model.wind:
        k_h = model.param_names.index("h0_W_m2K") + 1
        to_public[k_h, k_h + 1] = -u_ref

    p_hat = _solve(prob, p0, lo, hi, z, None)
    z_fit, jac = prob.predict(p_hat)
    resid = z - z_fit
    n = z.size
    rss = float(resid @ resid)
    resid_w = prob.weigh(resid)
    rss_w = float(resid_w @ resid_w)
    dof = n - n_par
    s2 = rss_w / dof if dof > 0 else float("nan")

    cov_int, singular = _covariance(prob.weigh(jac), s2)
    cov = to_public @ cov_int @ to_public.T
    se_cov = np.sqrt(np.clip(np.diag(cov), 0, None))
    if singular:
        se_cov = np.full(n_par, np.inf)
    corr = _correlation(cov, n_par)
    names = model.param_names
    ident = []
    if singular:
        ident.append(f"{model.name}: the parameters cannot be separated by these data (the "
                     f"Jacobian is singular): fix one of them or use a simpler model")
    else:
        for i in range(1, n_par):
            for j in range(i + 1, n_par):
                r = corr[i, j]
                if abs(r) > _UNIDENTIFIABLE_CORR:
                    ident.append(f"{model.name}: {names[i - 1]} and {names[j - 1]} cannot be "
                                 f"separated by these data (correlation {r:+.5f}): fix one "
                                 f"or use a simpler model")
                elif abs(r) > _POORLY_SEPARATED_CORR:
                    notes.append(f"{model.name}: {names[i - 1]} and {names[j - 1]} are poorly "
                                 f"separated (correlation {r:+.3f}): their values trade off "
                                 f"and their standard errors are correspondingly large")
    at_bound = []
    for k, name in enumerate(names, start=1):
        span = hi[k] - lo[k]
        which = ("lower" if (p_hat[k] - lo[k]) < 1e-6 * span else
                 "upper" if (hi[k] - p_hat[k]) < 1e-6 * span else None)
        if which is None:
            continue
        bound = lo[k] if which == "lower" else hi[k]
        if model.wind and name == "h0_W_m2K":
            label = f"h(u) at the lowest observed wind (u = {u_ref:.2f} m/s)"
        else:
            label = name
        at_bound.append(name)
        notes.append(f"{model.name}: {label} = {p_hat[k]:.4g} sits at its physical "
                     f"{which} bound {bound:g}: the data push it outside the physical range "
                     f"[{lo[k]:g}, {hi[k]:g}] (a missing flux, a biased forcing or the wrong "
                     f"model); its standard error does not describe that")
    for msg in ident:
        warnings.warn(msg, DirtconeWarning, stacklevel=2)

    rho1 = _lag1(resid_w)
    if block_length is None:
        block_length = _block_length(resid_w)
    se_boot = None
    method = "covariance"
    autocorrelated = rho1 > 2.0 / math.sqrt(n)
    want_boot = uncertainty == "bootstrap" or (uncertainty == "auto" and autocorrelated)
    if want_boot and bootstrap > 1 and not singular:
        se_boot = _block_bootstrap(prob, p_hat, lo, hi, z_fit, resid_w, bootstrap,
                                   block_length, seed, to_public)
        method = f"block bootstrap ({bootstrap} refits, blocks of {block_length} obs)"
    se = se_boot if se_boot is not None else se_cov
    ar1_rho = None
    if (uncertainty == "ar1" or (uncertainty == "auto" and autocorrelated)) and not singular:
        ar1 = _ar1_fit(prob, p_hat, lo, hi, z, t)
        if ar1 is not None:
            p_hat, ar1_rho, white_share, cov_ar1 = ar1
            cov_ar1 = to_public @ cov_ar1 @ to_public.T
            se = np.sqrt(np.clip(np.diag(cov_ar1), 0, None))
            corr = _correlation(cov_ar1, n_par)
            z_fit, _ = prob.predict(p_hat)
            resid = z - z_fit
            rss = float(resid @ resid)
            resid_w = prob.weigh(resid)
            rss_w = float(resid_w @ resid_w)
            method = (f"AR(1) likelihood (continuous-time AR(1) plus white residuals, "
                      f"rho = {ar1_rho:.3f} per {float(np.median(np.diff(t))):g} s, white "
                      f"share {white_share:g}, profiled)")
    p_pub = to_public @ p_hat

    ll_term = n * math.log(rss_w / n) if rss_w > 0 else -np.inf
    aic = ll_term + 2 * n_par
    bic = ll_term + n_par * math.log(n)

    cv_rmse = cv_se = None
    cv_days = None
    if cv_groups is not None:
        cv_rmse, cv_se, cv_days = _cross_validate(prob, p_hat, lo, hi, z,
                                                  np.asarray(cv_groups), n_par)
        if cv_rmse is None:
            notes.append(f"{model.name}: too few groups for cross-validation")

    return MeltFit(
        model=model, param_names=names, values=p_pub[1:].copy(), stderr=se[1:].copy(),
        stderr_covariance=se_cov[1:].copy(),
        stderr_bootstrap=None if se_boot is None else se_boot[1:].copy(),
        stderr_method=method, correlation=corr[1:, 1:].copy(), z0_m=float(p_pub[0]),
        z0_stderr_m=float(se[0]), rmse_m=math.sqrt(rss / n), aic=aic, bic=bic, n_obs=n,
        residual_lag1_autocorrelation=rho1, block_length=block_length, T_mean_C=T_mean,
        fitted_m=z_fit, residuals_m=resid, cv_rmse_m=cv_rmse, cv_rmse_se_m=cv_se,
        cv_days=cv_days, warnings=tuple(ident + notes), at_bound=tuple(at_bound),
        wind_range_m_s=wind_range, ar1_rho=ar1_rho)


def _solve(prob: _Problem, p0, lo, hi, z, rows):
    zz = z if rows is None else z[rows]

    def fun(p):
        return prob.weigh(prob.predict(p, rows)[0] - zz, rows)

    def jac(p):
        # a copy: the cached one stays intact
        return prob.weigh(np.array(prob.predict(p, rows)[1]), rows)

    margin = np.where(np.isfinite(hi - lo), 1e-9 * (hi - lo), 0.0)
    p0 = np.clip(p0, lo + margin, hi - margin)
    res = least_squares(fun, p0, jac=jac, bounds=(lo, hi), method="trf", x_scale="jac",
                        xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=200)
    return res.x


def _refit(prob: _Problem, p_start, lo, hi, z, rows):
    """Refit from a nearby optimum (cross-validation folds, bootstrap draws).

    For a fixed set of melting intervals (Q > 0) the heights are affine in the
    parameters, so one Gauss-Newton step from ``p_start`` lands on the least-squares
    optimum of that set; if the set does not change there, that is the answer (one linear
    solve instead of a trust-region run). A step that changes the set is repeated (up to
    5 times); one that leaves the bounds, or a rank-deficient Jacobian, falls back to
    :func:`_solve`.
    """
    p = np.asarray(p_start, float)
    zz = z if rows is None else z[rows]
    z_p, jac = prob.predict(p, rows)
    melting = prob.last_melting
    for _ in range(5):
        step, _, rank, _ = np.linalg.lstsq(prob.weigh(jac, rows), prob.weigh(zz - z_p, rows),
                                           rcond=None)
        if rank < p.size:
            break
        p_new = p + step
        if np.any(p_new <= lo) or np.any(p_new >= hi):
            break
        z_p, jac = prob.predict(p_new, rows)
        if np.array_equal(prob.last_melting, melting):
            return p_new
        p, melting = p_new, prob.last_melting
    return _solve(prob, p_start, lo, hi, z, rows)


def _ar1_whiten(x, phi, scale):
    """e_0, (e_i - phi_i e_{i-1}) / sqrt(1 - phi_i^2): AR(1) residuals made independent."""
    out = np.empty_like(x)
    out[0] = x[0]
    if x.ndim == 1:
        out[1:] = (x[1:] - phi * x[:-1]) / scale
    else:
        out[1:] = (x[1:] - phi[:, None] * x[:-1]) / scale[:, None]
    return out


def _kalman_gains(phi, ar_var, white_var):
    """Gains and innovation standard deviations of x_i = phi_i x_(i-1) + q_i (stationary
    variance ``ar_var``), y_i = x_i + v_i (variance ``white_var``: one for all points, or
    one per point)."""
    phi = np.asarray(phi, float)
    white = np.ascontiguousarray(np.broadcast_to(np.asarray(white_var, float), (phi.size + 1,)))
    return _kalman_gains_kernel(phi, float(ar_var), white)


@numba.njit(cache=True)
def _kalman_gains_kernel(phi, ar_var, white_var):
    n = phi.size + 1
    gain = np.empty(n)
    sd = np.empty(n)
    P = ar_var
    for i in range(n):
        if i:
            P = phi[i - 1] ** 2 * P + ar_var * (1.0 - phi[i - 1] ** 2)
        S = P + white_var[i]
        gain[i] = P / S
        sd[i] = math.sqrt(S)
        P = (1.0 - gain[i]) * P
    return gain, sd


@numba.njit(cache=True)
def _kalman_whiten(x, phi, gain, sd):
    """Standardised Kalman innovations of each column of ``x`` (n x k)."""
    n, k = x.shape
    out = np.empty_like(x)
    m = np.zeros(k)
    for i in range(n):
        for j in range(k):
            if i:
                m[j] = phi[i - 1] * m[j]
            nu = x[i, j] - m[j]
            out[i, j] = nu / sd[i]
            m[j] = m[j] + gain[i] * nu
    return out


def _ar1_fit(prob: _Problem, p_start, lo, hi, z, t, rho_max: float = 0.98):
    """Generalised least squares with AR(1) plus white residuals, the noise profiled.

    The residuals are a continuous-time AR(1) (Ornstein-Uhlenbeck) process plus white
    noise, sampled at the observation times: corr(e_i, e_j) = (1 - w) rho^(|t_i - t_j| /
    dt_0) for i != j, dt_0 the median step (a night without frames decorrelates them) and
    w the white share of the variance (a tracker's drift plus its pixel noise). For given
    (rho, w) the residuals are whitened by the Kalman filter of that state-space model
    (its standardised innovations; for w = 0 the bidiagonal e_0, (e_i - phi_i e_{i-1}) /
    sqrt(1 - phi_i^2)), O(n), and the parameters fitted by least squares; the concentrated
    log-likelihood l = -n/2 ln(RSS_w / n) - sum ln sd_i (sd_i: the innovations' standard
    deviations in units of the residual's) is maximised over a grid of (rho, w), then over rho by
    a bounded scalar search. The covariance is s_w^2 (J_w^T J_w)^-1 at the optimum,
    s_w^2 = RSS_w / (n - p). Returns (parameters, rho, white share, covariance) or None
    when the whitened problem is singular.
    """
    from scipy.optimize import minimize_scalar

    dt = np.diff(t)
    d0 = float(np.median(dt))
    n, n_par = z.size, np.asarray(p_start).size
    cache = {}

    def whitener(rho, w):
        phi = rho ** (dt / d0)
        if w == 0.0:
            scale = np.sqrt(1.0 - phi ** 2)
            return (lambda x: _ar1_whiten(x, phi, scale)), float(np.log(scale).sum())
        # AR(1) + white: a scalar state-space model; its Kalman innovations, each divided
        # by its standard deviation, are the whitened residuals (gains do not depend on
        # the data, so one pass of gains serves the heights and every Jacobian column)
        white = np.full(n, w) if prob.d is None else w * prob.d
        gain, sd = _kalman_gains(phi, 1.0 - w, white)

        def wh(x):
            x = np.asarray(x, float)
            if x.ndim == 1:
                return _kalman_whiten(x[:, None], phi, gain, sd)[:, 0]
            return _kalman_whiten(np.ascontiguousarray(x), phi, gain, sd)

        return wh, float(np.log(sd).sum())

    def gls(rho, w):
        key = (round(float(rho), 10), w)
        if key in cache:
            return cache[key]
        wh, log_det = whitener(rho, w)
        zw = wh(z)
        p = np.asarray(p_start, float)
        ok = False
        for _ in range(8):                 # Gauss-Newton: the heights are piecewise affine
            zp, jac = prob.predict(p)
            step, _, rank, _ = np.linalg.lstsq(wh(jac), zw - wh(zp), rcond=None)
            if rank < n_par:
                break
            p_new = p + step
            if np.any(p_new <= lo) or np.any(p_new >= hi):
                break
            p = p_new
            if np.all(np.abs(step) <= 1e-10 * (1.0 + np.abs(p))):
                ok = True
                break
        else:
            ok = True
        if not ok:
            def fun(q):
                return wh(prob.predict(q)[0]) - zw

            def jacf(q):
                return wh(np.array(prob.predict(q)[1]))

            margin = np.where(np.isfinite(hi - lo), 1e-9 * (hi - lo), 0.0)
            p = least_squares(fun, np.clip(p, lo + margin, hi - margin), jac=jacf,
                              bounds=(lo, hi), method="trf", x_scale="jac", xtol=1e-12,
                              ftol=1e-12, gtol=1e-12, max_nfev=200).x
        zp, jac = prob.predict(p)
        rw = zw - wh(zp)
        rss = float(rw @ rw)
        ll = -0.5 * n * math.log(rss / n) - log_det if rss > 0 else np.inf
        cache[key] = (ll, p, rss, wh(jac))
        return cache[key]

    rhos = np.concatenate((np.linspace(0.0, 0.9, 10), [0.95, rho_max]))
    shares = (0.0, 0.1, 0.25, 0.5)
    best_ll, rho, w = -np.inf, 0.0, 0.0
    for share in shares:
        for r in rhos:
            ll = gls(r, share)[0]
            if ll > best_ll:
                best_ll, rho, w = ll, float(r), share
    k = int(np.flatnonzero(rhos == rho)[0])
    a, b = rhos[max(k - 1, 0)], rhos[min(k + 1, rhos.size - 1)]
    if b > a:
        found = minimize_scalar(lambda r: -gls(r, w)[0], bounds=(a, b), method="bounded",
                                options={"xatol": 1e-3})
        if -found.fun > best_ll:
            rho = float(found.x)
    _, p, rss, jw = gls(rho, w)
    cov, singular = _covariance(jw, rss / max(n - n_par, 1))
    if singular:
        return None
    return p, rho, w, cov


def _covariance(jac, s2):
    jtj = jac.T @ jac
    scale = np.sqrt(np.diag(jtj))
    scale[scale == 0] = 1.0
    normed = jtj / np.outer(scale, scale)
    try:
        cond = np.linalg.cond(normed)
    except np.linalg.LinAlgError:
        cond = np.inf
    singular = not np.isfinite(cond) or cond > 1e12
    inv = np.linalg.pinv(normed) / np.outer(scale, scale)
    return inv * s2, singular


def _correlation(cov, n_par):
    d = np.sqrt(np.clip(np.diag(cov), 0, None))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(d, d)
    corr = np.where(np.isfinite(corr), corr, 0.0)
    np.fill_diagonal(corr, 1.0)
    return np.clip(corr, -1.0, 1.0).reshape(n_par, n_par)


def _lag1(r):
    r = r - r.mean()
    denom = float(r @ r)
    return float(r[1:] @ r[:-1] / denom) if denom > 0 else 0.0


def _block_length(r):
    """Blocks of the residual bootstrap: the longer of the lag where the autocorrelation
    falls below 2/sqrt(n) and n^(1/3) (2 rho / (1 - rho^2))^(2/3), the AR(1) form of the
    Politis-White (2004) rule (rho: the lag-1 autocorrelation), at least n^(1/3) and at
    most n/4. Blocks as short as the first alone cover the truth only ~50 % of the time
    at rho = 0.8 (tests/test_melt_models.py); the second brings that to ~58 %.
    """
    n = r.size
    r = r - r.mean()
    denom = float(r @ r)
    base = math.ceil(n ** (1.0 / 3.0))
    if denom <= 0:
        return base
    limit = 2.0 / math.sqrt(n)
    lag = 1
    for lag in range(1, n // 4 + 1):
        if float(r[lag:] @ r[:-lag]) / denom < limit:
            break
    rho = min(max(float(r[1:] @ r[:-1]) / denom, 0.0), 0.95)
    politis_white = math.ceil(n ** (1.0 / 3.0) * (2.0 * rho / (1.0 - rho ** 2)) ** (2.0 / 3.0))
    return int(min(max(base, lag, politis_white), max(n // 4, 1)))


def _block_bootstrap(prob, p_hat, lo, hi, z_fit, resid, n_boot, block, seed,
                     to_public=None):
    """Moving-block (circular) bootstrap of the residuals: the spread of the refits.

    ``resid``: the weighted residuals e_i / sqrt(d_i) (the plain ones when unweighted);
    each draw is scaled back by sqrt(d_i) onto the fitted heights."""
    rng = np.random.default_rng(seed)
    n = resid.size
    centred = resid - resid.mean()
    n_blocks = math.ceil(n / block)
    ext = np.concatenate((centred, centred[:block]))
    draws = []
    for _ in range(n_boot):
        starts = rng.integers(0, n, n_blocks)
        sample = np.concatenate([ext[s:s + block] for s in starts])[:n]
        z_star = z_fit + (sample if prob.wt is None else sample / prob.wt)
        draws.append(_refit(prob, p_hat, lo, hi, z_star, None))
    draws = np.asarray(draws)
    if to_public is not None:
        draws = draws @ to_public.T
    return np.std(draws, axis=0, ddof=1)


def _cross_validate(prob, p_hat, lo, hi, z, groups, n_par):
    labels = np.unique(groups)
    if labels.size < 3:
        return None, None, None
    sq_sum = np.empty(labels.size)
    n_in = np.empty(labels.size)
    for k, g in enumerate(labels):
        test = groups == g
        train = ~test
        if train.sum() < n_par + 2:
            return None, None, None
        p = _refit(prob, p_hat, lo, hi, z, np.flatnonzero(train))
        pred, _ = prob.predict(p)
        sq_sum[k] = float(((pred - z)[test] ** 2).sum())
        n_in[k] = test.sum()
    rmse, se_rmse = cv_rmse_and_se(sq_sum, n_in)
    return rmse, se_rmse, int(labels.size)


def cv_rmse_and_se(sq_sum, n_obs) -> tuple[float, float]:
    """Pooled cross-validated RMSE and its standard error from per-group sums. [m]

    MSE = sum_g S_g / N (every observation weighs the same; S_g: group g's sum of squared
    prediction errors, n_g its observations, N = sum n_g). Its standard error treats the G
    groups as the independent units (the cluster, or ratio-estimator, form):
    SE(MSE)^2 = G / (G - 1) sum_g (n_g / N)^2 (S_g / n_g - MSE)^2, which is the plain
    standard error of the per-group means when all groups are the same size. The RMSE's
    is SE(MSE) / (2 RMSE) (delta method).
    """
    sq_sum = np.asarray(sq_sum, float)
    n_obs = np.asarray(n_obs, float)
    total = n_obs.sum()
    mse = float(sq_sum.sum() / total)
    rmse = math.sqrt(mse)
    g = sq_sum.size
    dev = n_obs / total * (sq_sum / n_obs - mse)
    se_mse = math.sqrt(g / (g - 1) * float(dev @ dev)) if g > 1 else float("nan")
    return rmse, (se_mse / (2.0 * rmse) if rmse > 0 else 0.0)


# ---------------------------------------------------------------------------- selection


@dataclass(frozen=True)
class MeltSelection:
    """Result of :func:`select_melt_model`: the chosen fit, all candidates, and why."""

    chosen: MeltFit
    candidates: tuple[MeltFit, ...]
    reason: str


def select_melt_model(forcing: MeltForcing, t_obs_s, z_obs_m, cv_groups, *,
                      candidates: Sequence[str] = AUTO_CANDIDATES, bootstrap: int = 200,
                      seed: int = 0, **kwargs) -> MeltSelection:
    """``auto``: the simplest model whose cross-validated RMSE is within one standard error
    of the best (the one-standard-error rule): no more model than the data support.

    Candidates whose forcing is missing (no wind, no upwelling shortwave for the
    ``+measured-albedo`` ones) are skipped; candidates whose parameters cannot be separated
    (or that could not be cross-validated), and then those with a parameter at a physical
    bound, are excluded before the rule, and the reason says so (when every candidate is
    at a bound the reason carries a WARNING); "simplest" orders by the number of
    parameters, then constant-T < time-T < wind.
    """
    fits = []
    skipped = []
    no_up = []
    for name in candidates:
        model = parse_model(name)
        if model.wind and forcing.wind_speed_m_s is None:
            skipped.append(name)
            continue
        if model.measured_albedo and forcing.upwelling_shortwave_W_m2 is None:
            no_up.append(name)
            continue
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DirtconeWarning)
            fits.append(fit_melt(model, forcing, t_obs_s, z_obs_m, cv_groups=cv_groups,
                                 bootstrap=0, uncertainty="covariance", seed=seed, **kwargs))
    scored = [f for f in fits if f.cv_rmse_m is not None]
    if not scored:
        raise ModelDomainError("auto needs leave-one-day-out cross-validation: the "
                               "observations must span at least 3 days")
    unscored = [f.model.name for f in fits if f.cv_rmse_m is None]
    separable = [f for f in scored
                 if not any("cannot be separated" in w for w in f.warnings)]
    inseparable = [f.model.name for f in scored if f not in separable]
    physical = [f for f in separable if f.physical]
    unphysical = [f for f in separable if not f.physical]
    # a fixed measured albedo that the free fit of the same model contradicts (a physical
    # fit, > 3 sigma away) is the albedo of another surface than the cones' ice: out
    contradicted = []
    t_arr = np.asarray(t_obs_s, float)
    free = {f.model.name: f for f in fits if not f.model.measured_albedo}
    for f in list(physical):
        if not f.model.measured_albedo:
            continue
        twin = free.get(f.model.name.replace("+measured-albedo", ""))
        if twin is None or not twin.physical:
            continue
        try:
            albedo, albedo_se, _ = measured_albedo(forcing, t_arr[0], t_arr[-1])
        except ModelDomainError:         # no daytime interval: nothing to compare with
            continue
        if albedo_check(twin, albedo, albedo_se) is not None:
            physical.remove(f)
            a, a_se = twin.param("alpha_ice")
            contradicted.append(f"{f.model.name} (the measured albedo {albedo:.3f} is "
                                f"{abs(a - albedo) / a_se:.1f} sigma from {twin.model.name}'s "
                                f"alpha_ice {a:.3f}: the station's sensor sees another "
                                f"surface)")
    ok = physical or separable or scored
    best = min(ok, key=lambda f: f.cv_rmse_m)
    threshold = best.cv_rmse_m + (best.cv_rmse_se_m or 0.0)
    eligible = sorted((f for f in ok if f.cv_rmse_m <= threshold),
                      key=lambda f: f.model.complexity)
    pick = eligible[0]
    if pick is best:
        reason = (f"{pick.model.name} has the lowest cross-validated RMSE "
                  f"({pick.cv_rmse_m * 1e3:.2f} mm) and no simpler model is within one "
                  f"standard error ({best.cv_rmse_se_m * 1e3:.2f} mm) of it")
    else:
        reason = (f"{pick.model.name} is the simplest model whose cross-validated RMSE "
                  f"({pick.cv_rmse_m * 1e3:.2f} mm) is within one standard error of the best "
                  f"({best.model.name}: {best.cv_rmse_m * 1e3:.2f} +- "
                  f"{best.cv_rmse_se_m * 1e3:.2f} mm): the data do not support the extra "
                  f"complexity")
    if inseparable and separable:
        reason += (f"; excluded {', '.join(inseparable)} (parameters cannot be separated by "
                   f"these data)")
    if not separable:
        reason += "; no candidate's parameters can be separated by these data: treat the " \
                  "choice with caution"
    if contradicted and physical:
        reason += "; excluded " + ", ".join(contradicted)
    if unphysical and physical:
        reason += "; excluded " + ", ".join(
            f"{f.model.name} ({', '.join(f.at_bound)} at a physical bound)" for f in unphysical)
    if separable and not physical:
        reason += ("; WARNING: every candidate has a parameter at a physical bound ("
                   + "; ".join(f"{f.model.name}: {', '.join(f.at_bound)}" for f in unphysical)
                   + f"), so {pick.model.name} is not a physical fit: the forcing or the "
                   f"observations are probably biased (check the station's correction to the "
                   f"site and the sign of z_ice)")
    if unscored:
        reason += f"; excluded {', '.join(unscored)} (too few days to cross-validate)"
    if skipped:
        reason += f"; skipped {', '.join(skipped)} (no wind speed in the forcing)"
    if no_up:
        reason += (f"; skipped {', '.join(no_up)} (no upwelling shortwave: no measured "
                   f"albedo)")
    chosen = fit_melt(pick.model, forcing, t_obs_s, z_obs_m, cv_groups=cv_groups,
                      bootstrap=bootstrap, seed=seed, **kwargs)
    cands = tuple(chosen if f.model == pick.model else f for f in fits)
    return MeltSelection(chosen=chosen, candidates=cands, reason=reason)


# ---------------------------------------------------------------------------- derived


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


def albedo_check(fit: MeltFit, albedo: float, albedo_se: float, *,
                 n_sigma: float = 3.0) -> str | None:
    """A warning when a fit's alpha_ice differs from the measured albedo by more than
    ``n_sigma`` combined standard errors (None when it does not, or has no alpha_ice)."""
    if "alpha_ice" not in fit.param_names:
        return None
    a, a_se = fit.param("alpha_ice")
    se = math.sqrt(a_se ** 2 + (albedo_se if math.isfinite(albedo_se) else 0.0) ** 2)
    if se <= 0 or not math.isfinite(se):
        return None
    z = (a - albedo) / se
    if abs(z) <= n_sigma:
        return None
    return (f"{fit.model.name}: the fitted alpha_ice = {a:.3f} +- {a_se:.3f} differs from the "
            f"albedo the station measures ({albedo:.3f} +- {albedo_se:.3f}, its up/down "
            f"shortwave) by {z:+.1f} sigma: either the surface under the station's sensor is "
            f"not the site's ice, or the fit trades alpha_ice against h_eff (compare the "
            f"+measured-albedo fit)")


def temperature_factor(fit: MeltFit, forcing: MeltForcing, t0_s: float, t1_s: float
                       ) -> tuple[float, float]:
    """TF and its standard error from <h_eff> (insulation.temperature_factor...). [mm w.e. d-1 K-1]"""
    h, h_se = fit.mean_h_eff_W_m2K(forcing, t0_s, t1_s)
    tf = float(temperature_factor_mm_we_per_day_K(h))
    return tf, float(tf / h * h_se) if h != 0 else float("nan")


def mean_phi_tilde(fit: MeltFit, forcing: MeltForcing, t0_s: float, t1_s: float,
                   T_ice_C: float = T_ICE_C) -> float:
    """<Phi~> = <Phi> / (<h_eff> (<T_air> - T_ice)) over [t0, t1] (below Eq. 7). [-]"""
    h, _ = fit.mean_h_eff_W_m2K(forcing, t0_s, t1_s)
    phi_mean = forcing.mean(forcing.shortwave_W_m2, t0_s, t1_s)
    T_mean = forcing.mean(forcing.air_temperature_C, t0_s, t1_s)
    return float(phi_tilde(phi_mean, h, T_mean, T_ice_C))


def day_groups(t_obs_s, day_origin_s: float = 0.0) -> np.ndarray:
    """Day index of each observation time (for leave-one-day-out cross-validation)."""
    return np.floor((np.asarray(t_obs_s, float) - day_origin_s) / SECONDS_PER_DAY).astype(int)


def replace(fit: MeltFit, **changes) -> MeltFit:
    """A copy of ``fit`` with fields changed (dataclasses.replace)."""
    return dataclasses.replace(fit, **changes)
