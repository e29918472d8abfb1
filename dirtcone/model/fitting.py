"""Fitting the cone model's adjustable parameter to observations, and prediction bands.

- :func:`fit_parameter` (and the wrappers :func:`fit_theta`, :func:`fit_f`,
  :func:`fit_delta`): least squares on H(z_ice) (and on e_t(h) where measured, as in the
  paper's Figs. 6-7), with the standard error from the Jacobian and the residual variance.
- :func:`prediction_band`: the band that input uncertainties (V0, e_t0, delta, ...) put
  around a prediction (the shaded areas of the paper's Fig. 5), by Monte Carlo sampling or
  by first-order (linear) propagation.
- :func:`delta_from_steady_state`: the inverse use the paper proposes in its conclusion:
  the thermal length (hence h_eff = lambda / delta) from an observed steady thickness.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from dirtcone.config import require
from dirtcone.errors import ConfigError, DirtconeError, ModelDomainError
from dirtcone.model import geometry as geo
from dirtcone.model.cone import ConeParameters, cone_curve, cone_state
from dirtcone.model.insulation import cone_factor

#: Parameters that :func:`fit_parameter` can adjust, with default search bounds.
FITTABLE = {
    "theta_deg": (0.5, 85.0),
    "f": (0.05, 20.0),
    "delta_m": (1e-5, 10.0),
    "A": (0.05, 2.0),
}


@dataclass(frozen=True)
class ParameterFit:
    """Result of a one-parameter least-squares fit of the cone model."""

    name: str
    value: float
    stderr: float
    rmse_m: float
    n_obs: int
    bounds: tuple[float, float]
    at_bound: bool
    params: ConeParameters
    residuals_m: np.ndarray = field(repr=False)
    warnings: tuple[str, ...] = ()
    stderr_iid: float | None = None          #: the standard error for independent residuals
    residual_lag1_autocorrelation: float | None = None

    def as_dict(self) -> dict:
        return {"name": self.name, "value": self.value, "stderr": self.stderr,
                "rmse_m": self.rmse_m, "n_obs": self.n_obs, "bounds": list(self.bounds),
                "at_bound": self.at_bound, "warnings": list(self.warnings),
                "stderr_iid": self.stderr_iid,
                "residual_lag1_autocorrelation": self.residual_lag1_autocorrelation}


def model_e_t_of_h(p: ConeParameters, h_m) -> np.ndarray:
    """The model's e_t(h): e_t0 during the transition (h < h1), Eq. (12)/(15) after. [m]"""
    st = cone_state(p)
    h = np.asarray(h_m, dtype=float)
    e_cone = geo.e_t_of_h(p.geometry, h, st.k_volume)
    return np.where(h < st.h1_m, p.e_t0_m, e_cone)


def _valid(p: ConeParameters) -> bool:
    try:
        cone_state(p)
    except (ModelDomainError, ConfigError):
        return False
    return True


def valid_bounds(p: ConeParameters, name: str, bounds: tuple[float, float]) -> tuple[float, float]:
    """Shrink ``bounds`` of parameter ``name`` to where the model has an answer.

    The model fails only at small theta, f or large A (too little dirt for a cone,
    h1 <= 0), monotonically, so the edge is found by bisection.
    """
    lo, hi = map(float, bounds)
    require(lo < hi, name, f"empty search interval {bounds}")
    increasing_ok = name != "A"      # larger theta/f/delta is safer; larger A is not
    ok_lo, ok_hi = _valid(p.replace(**{name: lo})), _valid(p.replace(**{name: hi}))
    if ok_lo and ok_hi:
        return lo, hi
    if not ok_lo and not ok_hi:
        raise ModelDomainError(f"the cone model has no solution for any {name} in {bounds}")
    a, b = (lo, hi) if increasing_ok else (hi, lo)    # a: invalid end, b: valid end
    for _ in range(60):
        mid = 0.5 * (a + b)
        if _valid(p.replace(**{name: mid})):
            b = mid
        else:
            a = mid
    margin = 1e-9 * max(abs(b), 1.0)
    return (b + margin, hi) if increasing_ok else (lo, b - margin)


def fit_parameter(p: ConeParameters, name: str, z_ice_m, H_m, *, h_m=None, e_t_m=None,
                  bounds: tuple[float, float] | None = None,
                  sigma_H_m: float | None = None, sigma_e_t_m: float | None = None,
                  H_sigma_m=None, z_ice_sigma_m=None,
                  ) -> ParameterFit:
    """Least-squares fit of one model parameter to observed H(z_ice) [and e_t(h)].

    Minimises sum(((H_model(z) - H_obs)/sigma_H)^2) + sum(((e_t_model(h) - e_t_obs)/sigma_e)^2)
    with :func:`scipy.optimize.least_squares` inside the bounds where the model has an
    answer. Without sigmas both residuals are in metres with unit weight. The standard
    error is sqrt(s^2 / (J^T J)), s^2 the residual variance (or 1 when sigmas are given,
    i.e. absolute weights), inflated by sqrt((1 + rho)/(1 - rho)) when the H residuals,
    ordered as given (in time), have a positive lag-1 autocorrelation rho.

    Parameters
    ----------
    p : Parameters; the fitted one's value is the starting guess.
    name : One of ``FITTABLE``: "theta_deg" (lab, simulation), "f" (field), "delta_m", "A".
    z_ice_m, H_m : Observed bare-ice lowering and cone height (same length). [m]
    h_m, e_t_m : Optional observed ice height and top thickness (same length). [m]
    H_sigma_m, z_ice_sigma_m : Optional 1-sigma of each observed H and z_ice (tracks.csv's
        ``H_sigma_m``, ``z_ice_sigma_m``; same length as ``H_m``). [m] They weigh the H
        residuals with errors in both variables, by the effective variance
        var_i = sigma_H,i^2 + (dH/dz_ice)_i^2 sigma_z,i^2 (the slope of the model at the
        current estimate; three passes, each refitted with the weights held fixed). The
        weights are relative, median(sd)/sd_i: the residual variance s^2 is still
        estimated from the data, so equal sigmas give the unweighted fit exactly.
    """
    from scipy.optimize import least_squares

    if name not in FITTABLE:
        raise ConfigError(f"cannot fit {name!r}: choose one of {', '.join(FITTABLE)}")
    z = np.asarray(z_ice_m, dtype=float)
    H = np.asarray(H_m, dtype=float)
    if z.shape != H.shape or z.ndim != 1:
        raise ModelDomainError("z_ice_m and H_m must be 1D arrays of the same length")
    sH = _per_point(H_sigma_m, z.shape, "H_sigma_m")
    sz = _per_point(z_ice_sigma_m, z.shape, "z_ice_sigma_m")
    keep = np.isfinite(z) & np.isfinite(H)
    if sH is not None:
        keep &= np.isfinite(sH) & (sH > 0)
    if sz is not None:
        keep &= np.isfinite(sz) & (sz >= 0)
    z, H = z[keep], H[keep]
    sH = None if sH is None else sH[keep]
    sz = None if sz is None else sz[keep]
    use_e = h_m is not None and e_t_m is not None
    if use_e:
        hh = np.asarray(h_m, dtype=float)
        ee = np.asarray(e_t_m, dtype=float)
        if hh.shape != ee.shape:
            raise ModelDomainError("h_m and e_t_m must have the same length")
        keep_e = np.isfinite(hh) & np.isfinite(ee)
        hh, ee = hh[keep_e], ee[keep_e]
    n_obs = z.size + (hh.size if use_e else 0)
    if n_obs < 2:
        raise ModelDomainError(f"fitting {name} needs at least two finite observations")
    if np.any(z < 0):
        raise ModelDomainError("z_ice_m must be >= 0 (the lowering since the pile was laid)")
    lo, hi = valid_bounds(p, name, bounds or FITTABLE[name])
    w_abs = 1.0 / sigma_H_m if sigma_H_m else 1.0
    we = 1.0 / sigma_e_t_m if sigma_e_t_m else 1.0
    wH = w_abs                   # the H weights: absolute, times the per-point relative ones

    def residuals(x):
        q = p.replace(**{name: float(x[0])})
        r = (cone_curve(q, z).H_m - H) * wH
        if use_e:
            r = np.concatenate([r, (model_e_t_of_h(q, hh) - ee) * we])
        return r

    def solve(x0):
        x0 = float(np.clip(x0, lo, hi))
        if not lo < x0 < hi:
            x0 = 0.5 * (lo + hi)
        # A coarse scan first: the misfit can have several minima in theta.
        grid = np.linspace(lo, hi, 41)[1:-1]
        costs = [float(np.sum(residuals([g]) ** 2)) for g in grid]
        best = grid[int(np.argmin(costs))]
        if float(np.sum(residuals([x0]) ** 2)) > min(costs):
            x0 = float(best)
        return least_squares(residuals, [x0], bounds=([lo], [hi]), x_scale="jac",
                             xtol=1e-12, ftol=1e-12, gtol=1e-12)

    x_start = getattr(p, name)
    if sH is None and sz is None:
        sol = solve(x_start)
    else:
        sd = np.full(z.shape, 0.0) if sH is None else sH ** 2
        sol = None
        for _ in range(3 if sz is not None and np.any(sz > 0) else 1):
            var = sd.copy()
            if sz is not None:
                q = p.replace(**{name: float(sol.x[0]) if sol is not None else
                                 float(np.clip(x_start, lo, hi))})
                var = var + (_slope_H_of_z(q, z) * sz) ** 2
            sd_i = np.sqrt(var)
            if not np.all(sd_i > 0):
                raise ModelDomainError("H_sigma_m and z_ice_sigma_m give a zero uncertainty "
                                       "to an observation: give H_sigma_m > 0")
            wH = w_abs * float(np.median(sd_i)) / sd_i
            sol = solve(sol.x[0] if sol is not None else x_start)
    value = float(sol.x[0])
    r = sol.fun
    dof = max(n_obs - 1, 1)
    s2 = 1.0 if (sigma_H_m or sigma_e_t_m) else float(np.dot(r, r) / dof)
    jtj = float(np.dot(sol.jac[:, 0], sol.jac[:, 0]))
    stderr_iid = math.sqrt(s2 / jtj) if jtj > 0 else math.inf
    # Residuals of a time series (tracked heights) are often correlated: inflate the
    # variance by the AR(1) factor (1 + rho)/(1 - rho), i.e. use the effective sample size.
    rH = r[: z.size]
    rho = 0.0
    if rH.size > 3 and np.dot(rH, rH) > 0:
        rho = float(np.dot(rH[1:], rH[:-1]) / np.dot(rH, rH))
    inflation = math.sqrt((1 + rho) / (1 - rho)) if 0.0 < rho < 0.999 else (
        math.sqrt(1999.0) if rho >= 0.999 else 1.0)
    stderr = stderr_iid * inflation
    warnings = []
    if inflation > 1.5:
        warnings.append(f"the residuals are correlated in z_ice (lag-1 autocorrelation "
                        f"{rho:.2f}): the standard error is inflated {inflation:.1f}x for it; "
                        f"a systematic misfit (bias in the data) is not covered")
    span = hi - lo
    at_bound = bool(value - lo < 1e-6 * span or hi - value < 1e-6 * span)
    if at_bound:
        warnings.append(f"{name} = {value:.6g} sits at the edge of its search interval "
                        f"[{lo:.6g}, {hi:.6g}]: the data do not constrain it inside")
    if not math.isfinite(stderr):
        warnings.append(f"{name} is not identifiable from these data (zero sensitivity)")
    raw = residuals([value])
    if sH is not None or sz is not None:        # the residuals with the absolute weight only
        raw[: z.size] = raw[: z.size] / wH * w_abs
        wH = w_abs
    rmse = float(np.sqrt(np.mean((raw[: z.size] / wH) ** 2)))
    return ParameterFit(name, value, stderr, rmse, int(n_obs), (lo, hi), at_bound,
                        p.replace(**{name: value}), raw, tuple(warnings), stderr_iid, rho)


def _per_point(values, shape, key):
    """A per-observation array of 1-sigma values, or None."""
    if values is None:
        return None
    arr = np.asarray(values, dtype=float)
    if arr.shape != shape:
        raise ModelDomainError(f"{key} must have one value per observation ({shape[0]}), got "
                               f"shape {arr.shape}")
    return arr


def _slope_H_of_z(p: ConeParameters, z_m: np.ndarray) -> np.ndarray:
    """dH/dz_ice of the model at each z (central differences, one-sided at 0). [-]"""
    step = 1e-6 * max(float(np.max(z_m, initial=0.0)), 1e-3)
    up = cone_curve(p, z_m + step).H_m
    lo_z = np.maximum(z_m - step, 0.0)
    dn = cone_curve(p, lo_z).H_m
    return (up - dn) / (z_m + step - lo_z)


@dataclass(frozen=True)
class InputPropagation:
    """A fit's standard error with the uncertainty of its fixed inputs added."""

    stderr_total: float                  #: sqrt(stderr_fit^2 + sum of contributions^2)
    stderr_fit: float                    #: the fit's own (conditional on the inputs)
    contributions: dict[str, float]      #: |d value / d input| * sigma_input, per input
    failed: dict[str, str]               #: inputs that could not be varied, and why

    def as_dict(self) -> dict:
        return {"stderr_total": self.stderr_total, "stderr_fit": self.stderr_fit,
                "contributions": dict(self.contributions), "failed": dict(self.failed)}


def propagate_input_uncertainty(fit: ParameterFit, z_ice_m, H_m,
                                sigmas: Mapping[str, float], **fit_kwargs) -> InputPropagation:
    """Add the 1-sigma uncertainties of the inputs held fixed in a fit to its standard error.

    A fit's ``stderr`` is conditional on the other parameters (for f in the field: delta
    and alpha_ice from the melt fit, the pile's V0, e_t0, R0). Each input k is moved by
    +-sigma_k, the fit is repeated from the fitted value, and the change of the fitted value
    gives c_k = |x(p_k + sigma_k) - x(p_k - sigma_k)| / 2 (one-sided where the model has no
    answer on one side). The inputs are taken as independent (a linear, first-order
    propagation): ``stderr_total = sqrt(stderr^2 + sum c_k^2)``.

    Parameters
    ----------
    fit : The fit, from :func:`fit_parameter` (its ``params`` hold the fitted value).
    z_ice_m, H_m : The observations it was fitted to. [m]
    sigmas : 1-sigma uncertainty of each fixed input, by ``ConeParameters`` field name
        (the fitted parameter itself, if present, is ignored).
    fit_kwargs : Passed on to :func:`fit_parameter` (``h_m``, ``e_t_m`` ...).
    """
    contributions, failed = {}, {}
    for key, sigma in sigmas.items():
        if key == fit.name or not sigma or getattr(fit.params, key, None) is None:
            continue
        base = float(getattr(fit.params, key))
        values = []
        for sign in (+1.0, -1.0):
            try:
                q = fit.params.replace(**{key: base + sign * float(sigma)})
                values.append((sign, fit_parameter(q, fit.name, z_ice_m, H_m,
                                                   **fit_kwargs).value))
            except (ModelDomainError, ConfigError) as exc:
                failed[f"{key}{'+' if sign > 0 else '-'}sigma"] = str(exc)
        if len(values) == 2:
            contributions[key] = abs(values[0][1] - values[1][1]) / 2.0
        elif len(values) == 1:
            contributions[key] = abs(values[0][1] - fit.value)
    total = math.sqrt(fit.stderr ** 2 + sum(c * c for c in contributions.values())) \
        if math.isfinite(fit.stderr) else math.inf
    return InputPropagation(total, fit.stderr, contributions, failed)


def fit_theta(p: ConeParameters, z_ice_m, H_m, **kwargs) -> ParameterFit:
    """Fit the cone angle theta (the paper's adjustable parameter in the lab and simulations)."""
    return fit_parameter(p, "theta_deg", z_ice_m, H_m, **kwargs)


def fit_f(p: ConeParameters, z_ice_m, H_m, **kwargs) -> ParameterFit:
    """Fit the decompaction factor f = V/V0 (the paper's adjustable parameter in the field)."""
    return fit_parameter(p, "f", z_ice_m, H_m, **kwargs)


def fit_delta(p: ConeParameters, z_ice_m, H_m, **kwargs) -> ParameterFit:
    """Fit the thermal length delta to a growth curve (the inverse use of the model)."""
    return fit_parameter(p, "delta_m", z_ice_m, H_m, **kwargs)


# --------------------------------------------------------------------------------------
# Bands
# --------------------------------------------------------------------------------------

@dataclass(frozen=True)
class PredictionBand:
    """Quantiles of H(z_ice) under input uncertainty."""

    z_ice_m: np.ndarray
    H_central_m: np.ndarray      #: the prediction at the nominal parameters
    H_lower_m: np.ndarray
    H_upper_m: np.ndarray
    method: str
    n_samples: int
    n_rejected: int              #: samples for which the model had no answer
    quantiles: tuple[float, float]


def prediction_band(p: ConeParameters, z_ice_m, sigmas: Mapping[str, float], *,
                    method: str = "montecarlo", n_samples: int = 400, seed: int = 0,
                    quantiles: tuple[float, float] = (0.16, 0.84)) -> PredictionBand:
    """The band that 1-sigma input uncertainties put around H(z_ice).

    Parameters
    ----------
    sigmas : 1-sigma uncertainty per parameter name (e.g. {"V0_m3": 0.004, "e_t0_m": 0.005}).
    method : "montecarlo" (independent normal draws; draws the model cannot use --
        non-physical or with no answer -- are rejected and counted) or "linear" (first-order
        propagation with central differences; quantiles from a normal approximation).
    """
    from scipy.stats import norm

    z = np.asarray(z_ice_m, dtype=float)
    central = cone_curve(p, z).H_m
    names = list(sigmas)
    for n in names:
        if not hasattr(p, n) or getattr(p, n) is None:
            raise ConfigError(f"uncertainty given for {n!r}, which this cone's parameters "
                              f"do not set")
    if method == "linear":
        var = np.zeros_like(z)
        for n in names:
            step = 1e-4 * max(abs(getattr(p, n)), 1e-12)
            up = cone_curve(p.replace(**{n: getattr(p, n) + step}), z).H_m
            dn = cone_curve(p.replace(**{n: getattr(p, n) - step}), z).H_m
            var += ((up - dn) / (2 * step) * sigmas[n]) ** 2
        sd = np.sqrt(var)
        ql, qh = norm.ppf(quantiles[0]), norm.ppf(quantiles[1])
        return PredictionBand(z, central, central + ql * sd, central + qh * sd, "linear", 0, 0,
                              quantiles)
    if method != "montecarlo":
        raise ConfigError(f"unknown band method {method!r}: 'montecarlo' or 'linear'")
    rng = np.random.default_rng(seed)
    curves = []
    rejected = 0
    for _ in range(n_samples):
        changes = {n: float(rng.normal(getattr(p, n), sigmas[n])) for n in names}
        try:
            curves.append(cone_curve(p.replace(**changes), z).H_m)
        except DirtconeError:
            rejected += 1
    if len(curves) < max(10, n_samples // 2):
        raise ModelDomainError(f"{rejected} of {n_samples} Monte Carlo draws had no model "
                               f"answer: the uncertainties are too wide for this cone")
    arr = np.array(curves)
    lower, upper = np.quantile(arr, quantiles, axis=0)
    return PredictionBand(z, central, lower, upper, "montecarlo", n_samples, rejected,
                          quantiles)


# --------------------------------------------------------------------------------------
# Inverse use: delta from a steady state
# --------------------------------------------------------------------------------------

@dataclass(frozen=True)
class DeltaEstimate:
    delta_m: float
    stderr_m: float
    h_eff_W_m2K: float | None
    h_eff_stderr_W_m2K: float | None


def delta_from_steady_state(e_t_inf_m: float, theta_deg: float, A: float, *,
                            alpha_ice: float | None = None, alpha_dirt: float | None = None,
                            phi_tilde: float | None = None, lambda_W_mK: float | None = None,
                            sigmas: Mapping[str, float] | None = None) -> DeltaEstimate:
    """Thermal length from an observed steady thickness, inverting e_t,inf = delta (K - 1)/A.

    delta = A e_t,inf / (K - 1), with K = 1/cos(theta) (lab, Eq. 5) or the solar K of
    Eq. (8); and h_eff = lambda / delta when the conductivity is known. ``sigmas`` (1-sigma
    per argument name, e.g. {"e_t_inf_m": 0.002, "theta_deg": 3, "A": 0.1}) are propagated
    to first order.
    """
    args = {"e_t_inf_m": e_t_inf_m, "theta_deg": theta_deg, "A": A, "alpha_ice": alpha_ice,
            "alpha_dirt": alpha_dirt, "phi_tilde": phi_tilde, "lambda_W_mK": lambda_W_mK}
    cone_factor(theta_deg, alpha_dirt, alpha_ice, phi_tilde)   # all three solar, or none

    def compute(a):
        K = cone_factor(a["theta_deg"], a["alpha_dirt"], a["alpha_ice"], a["phi_tilde"])
        if K <= 1.0:
            raise ModelDomainError(f"K = {K:.4f} <= 1: this model has no steady state, so a "
                                   f"steady thickness says nothing about delta")
        return a["A"] * a["e_t_inf_m"] / (K - 1.0)

    if e_t_inf_m <= 0:
        raise ModelDomainError(f"e_t_inf_m must be positive, got {e_t_inf_m}")
    delta = compute(args)
    var = 0.0
    for n, s in (sigmas or {}).items():
        if n == "lambda_W_mK":
            continue
        if args.get(n) is None:
            raise ConfigError(f"uncertainty given for {n!r}, which is not set")
        step = 1e-6 * max(abs(args[n]), 1e-9)
        up = compute({**args, n: args[n] + step})
        dn = compute({**args, n: args[n] - step})
        var += ((up - dn) / (2 * step) * s) ** 2
    sd = math.sqrt(var)
    h_eff = h_sd = None
    if lambda_W_mK is not None:
        h_eff = lambda_W_mK / delta
        rel = (sd / delta) ** 2
        if sigmas and "lambda_W_mK" in sigmas:
            rel += (sigmas["lambda_W_mK"] / lambda_W_mK) ** 2
        h_sd = h_eff * math.sqrt(rel)
    return DeltaEstimate(delta, sd, h_eff, h_sd)

