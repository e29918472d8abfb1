"""The fit of a melt model (:mod:`dirtcone.model.melt`) to an observed z_ice(t).

:func:`fit_melt`: least squares on the heights with the nuisance datum z0, its uncertainty
(covariance, moving-block bootstrap, or the AR(1)-plus-white likelihood), identifiability
warnings, physical bounds, AIC/BIC and leave-one-day-out cross-validation; per-point
weights from the observations' 1-sigma. Pure: no file I/O.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from dirtcone.errors import DirtconeWarning, ModelDomainError
from dirtcone.model._regression import (
    ar1_whiten,
    correlation,
    covariance,
    cv_rmse_and_se,
    kalman_gains,
    kalman_whiten,
    lag1,
)
from dirtcone.model._regression import block_length as _block_length_of
from dirtcone.model.constants import L_FUS_J_M3, T_ICE_C
from dirtcone.model.melt import (
    MeltForcing,
    MeltModel,
    _absorbed_and_partials,
    parse_model,
)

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
           "beta_J_m3K": (0.0, 30.0), "offset_W_m2": (-500.0, 500.0),
           "turbulent_factor": (0.0, 5.0)}
_START = {"alpha_ice": 0.4, "h_eff_W_m2K": 10.0, "h0_W_m2K": 5.0, "beta_J_m3K": 1.0,
          "offset_W_m2": 0.0, "turbulent_factor": 1.0}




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
    #: The MCMC posterior (:class:`MeltPosterior`) where the quadratic test chose it.
    posterior: MeltPosterior | None = None
    #: Why the posterior was or was not sampled (:func:`needs_posterior`).
    posterior_test: str = ""

    @property
    def covariance(self) -> np.ndarray:
        """The covariance of ``values`` (from ``stderr`` and ``correlation``)."""
        return _cov_from(self.stderr, self.correlation)

    def joint_deviation(self, reference: dict[str, float]) -> JointDeviation | None:
        """The joint (Mahalanobis) distance of the fitted parameters from ``reference``
        (name -> value; the parameters both have), with the fit's covariance."""
        names = [n for n in self.param_names if n in reference]
        if not names:
            return None
        idx = [self.param_names.index(n) for n in names]
        return joint_deviation(self.values[idx], self.covariance[np.ix_(idx, idx)],
                               [reference[n] for n in names], names=names)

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
        """<h_eff> over [t0, t1] and its standard error (h0 + beta <u> for the wind model;
        for seb the turbulent exchange per degree, c sum(H + LE) / sum(T_air - T_ice))."""
        if self.model.energy_balance:
            c, c_se = self.param("turbulent_factor")
            turb = forcing.mean(forcing.turbulent_W_m2, t0_s, t1_s)
            dT = forcing.mean(forcing.air_temperature_C, t0_s, t1_s) - T_ICE_C
            ratio = turb / dT if dT else float("nan")
            return float(c * ratio), float(abs(c_se * ratio))
        if not self.model.wind:
            return self.param("h_eff_W_m2K")
        i0 = self.param_names.index("h0_W_m2K")
        u_mean = forcing.mean(forcing.wind_speed_m_s, t0_s, t1_s)
        g = np.zeros(len(self.param_names))
        g[i0], g[i0 + 1] = 1.0, u_mean
        cov = _cov_from(self.stderr, self.correlation)
        return (float(self.values[i0] + self.values[i0 + 1] * u_mean),
                float(math.sqrt(max(g @ cov @ g, 0.0))))


@dataclass(frozen=True)
class JointDeviation:
    """The Mahalanobis distance of an estimate from a reference point (a truth, a
    measurement): d2 = (x - x_ref)^T C^-1 (x - x_ref), chi-square with ``dof`` degrees of
    freedom for a correct Gaussian C. ``p_value`` = P(chi2_dof > d2); ``sigma_equivalent``
    the one-parameter deviation as improbable (|z| with P(|N(0,1)| > z) = p)."""

    names: tuple[str, ...]
    d2: float
    dof: int
    p_value: float
    sigma_equivalent: float

    @property
    def sqrt_d2(self) -> float:
        return math.sqrt(self.d2)

    @property
    def verdict(self) -> str:
        """The one-parameter verdict's levels carried over by probability: "agrees" within
        the 2-sigma region (p >= 0.0455), "marginal" to the 3-sigma one (p >= 0.0027),
        else "differs"."""
        return ("agrees" if self.p_value >= _P_2SIGMA else
                "marginal" if self.p_value >= _P_3SIGMA else "differs")

    def text(self) -> str:
        return (f"d2 = {self.d2:.1f} over {self.dof} parameters (sqrt(d2) = "
                f"{self.sqrt_d2:.1f}, p = {self.p_value:.2g}: as improbable as "
                f"{self.sigma_equivalent:.1f} sigma in one)")


#: two-sided tail probabilities of 2 and 3 sigma in one parameter
_P_2SIGMA = math.erfc(2 / math.sqrt(2))
_P_3SIGMA = math.erfc(3 / math.sqrt(2))


def joint_deviation(values, cov, reference, *, names=()) -> JointDeviation:
    """Mahalanobis distance d2 = (x - x_ref)^T C^-1 (x - x_ref) of ``values`` from
    ``reference`` with covariance ``cov``, its chi-square tail probability and the
    equivalent one-parameter sigma (:class:`JointDeviation`). A singular ``cov`` uses
    its pseudo-inverse (the unconstrained directions do not count)."""
    from scipy.stats import chi2, norm

    x = np.atleast_1d(np.asarray(values, float)) - np.atleast_1d(np.asarray(reference,
                                                                            float))
    c = np.atleast_2d(np.asarray(cov, float))
    if c.shape != (x.size, x.size):
        raise ModelDomainError(f"cov must be {x.size} x {x.size}, got {c.shape}")
    d2 = float(x @ np.linalg.pinv(c, hermitian=True) @ x)
    p = float(chi2.sf(d2, x.size))
    return JointDeviation(tuple(names), d2, int(x.size), p,
                          float(norm.isf(p / 2)) if p > 0 else math.inf)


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
             uncertainty: str = "auto", z_sigma_m=None, posterior: str = "never"
             ) -> MeltFit:
    """Least-squares fit of a melt model to observed ice-surface heights (-z_ice(t)).

    Fitted: the model's parameters and the nuisance z0 (the datum of the heights).
    <T_air> of the constant-T model is the mean over the observed period.

    Uncertainty: the covariance s^2 (J^T J)^-1 at the optimum (s^2 = RSS/(n - p)); a
    moving-block bootstrap of the residuals (``bootstrap`` refits, blocks of
    ``block_length`` observations, default from :func:`block_length`: the lag where the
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

    ``posterior`` (default ``never``; ``fit-melt`` and ``run`` fit the chosen model with
    ``auto``): ``auto`` samples the posterior by MCMC (:func:`_sample_posterior`,
    emcee; flat priors inside the physical bounds, the likelihood of the fit's noise
    model) where :func:`needs_posterior` finds the quadratic (covariance) form wrong: a
    parameter within 2 sigma of a bound, or a likelihood whose drop 2 sigma along the
    ridge differs from the quadratic one by more than 25 %. There the reported stderr and
    correlation are the posterior's (the values stay the maximum-likelihood ones).
    ``never`` / ``always`` skip or force it.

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

    cov_int, singular = covariance(prob.weigh(jac), s2)
    cov = to_public @ cov_int @ to_public.T
    se_cov = np.sqrt(np.clip(np.diag(cov), 0, None))
    if singular:
        se_cov = np.full(n_par, np.inf)
    corr = correlation(cov, n_par)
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
                                 f"separated (correlation {r:+.3f}): they lie on a ridge, "
                                 f"each standard error is the marginal one, and a pair of "
                                 f"values within 1 sigma of each can still lie far outside "
                                 f"their joint region: compare them jointly (the Mahalanobis "
                                 f"distance with the covariance, joint_deviation)")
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

    whiten = prob.weigh
    rho1 = lag1(resid_w)
    if block_length is None:
        block_length = _block_length_of(resid_w)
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
            p_hat, ar1_rho, white_share, cov_ar1, whiten, s2 = ar1
            cov_int = cov_ar1
            cov_ar1 = to_public @ cov_ar1 @ to_public.T
            se = np.sqrt(np.clip(np.diag(cov_ar1), 0, None))
            corr = correlation(cov_ar1, n_par)
            z_fit, _ = prob.predict(p_hat)
            resid = z - z_fit
            rss = float(resid @ resid)
            resid_w = prob.weigh(resid)
            rss_w = float(resid_w @ resid_w)
            method = (f"AR(1) likelihood (continuous-time AR(1) plus white residuals, "
                      f"rho = {ar1_rho:.3f} per {float(np.median(np.diff(t))):g} s, white "
                      f"share {white_share:g}, profiled)")
    p_pub = to_public @ p_hat
    post, post_test = None, "not tested"
    if posterior not in ("auto", "never", "always"):
        raise ModelDomainError(f"posterior must be auto, never or always, got {posterior!r}")
    if posterior != "never" and not singular:
        run, post_test = needs_posterior(prob, p_hat, lo, hi, z, whiten, s2, cov_int,
                                         noise_sampled=ar1_rho is not None)
        if run or posterior == "always":
            post = _sample_posterior(prob, p_hat, lo, hi, z, whiten, s2, cov_int, to_public,
                                     names, seed=seed, reason=post_test,
                                     noise=None if ar1_rho is None else
                                     (t, ar1_rho, white_share))
            se = se.copy()
            se[1:] = post.stderr
            full = np.eye(n_par)
            full[1:, 1:] = post.correlation
            corr = full
            method += (f"; MCMC posterior (emcee, {post.n_samples} samples; "
                       f"{post_test})")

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
        wind_range_m_s=wind_range, ar1_rho=ar1_rho, posterior=post,
        posterior_test=post_test)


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
            return (lambda x: ar1_whiten(x, phi, scale)), float(np.log(scale).sum())
        # AR(1) + white: a scalar state-space model; its Kalman innovations, each divided
        # by its standard deviation, are the whitened residuals (gains do not depend on
        # the data, so one pass of gains serves the heights and every Jacobian column)
        white = np.full(n, w) if prob.d is None else w * prob.d
        gain, sd = kalman_gains(phi, 1.0 - w, white)

        def wh(x):
            x = np.asarray(x, float)
            if x.ndim == 1:
                return kalman_whiten(x[:, None], phi, gain, sd)[:, 0]
            return kalman_whiten(np.ascontiguousarray(x), phi, gain, sd)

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
    s2 = rss / max(n - n_par, 1)
    cov, singular = covariance(jw, s2)
    if singular:
        return None
    return p, rho, w, cov, whitener(rho, w)[0], s2


@dataclass(frozen=True)
class MeltPosterior:
    """An MCMC sample of the posterior of a melt fit's parameters (z0 marginalised)."""

    names: tuple[str, ...]
    median: np.ndarray
    p16: np.ndarray
    p84: np.ndarray
    mean: np.ndarray
    stderr: np.ndarray
    correlation: np.ndarray
    n_samples: int
    acceptance: float
    autocorr_steps: float | None
    reason: str
    samples: np.ndarray = dataclasses.field(repr=False)

    @property
    def covariance(self) -> np.ndarray:
        return _cov_from(self.stderr, self.correlation)

    def summary(self) -> dict:
        return {"reason": self.reason, "n_samples": self.n_samples,
                "acceptance": self.acceptance, "autocorr_steps": self.autocorr_steps,
                "params": {n: {"median": float(self.median[i]), "p16": float(self.p16[i]),
                               "p84": float(self.p84[i]), "mean": float(self.mean[i]),
                               "stderr": float(self.stderr[i])}
                           for i, n in enumerate(self.names)},
                "correlation": self.correlation.tolist(),
                "prior": "flat inside the physical bounds; z0 flat",
                "likelihood": "Gaussian with the fit's noise model (AR(1)+white or white, "
                              "its variance fixed at the fit's)"}


def _chi2(prob, p, z, whiten, s2):
    zp, _ = prob.predict(p)
    r = whiten(z - zp)
    return float(r @ r) / s2


def needs_posterior(prob, p_hat, lo, hi, z, whiten, s2, cov_int, *,
                    noise_sampled: bool = False) -> tuple[bool, str]:
    """Whether the covariance (quadratic) description of the likelihood fails, so that the
    posterior must be sampled. Two checks: (1) a parameter within 2 marginal sigma of a
    physical bound (the Gaussian region leaves the allowed box); (2) along the
    covariance's longest axis (the ridge) the chi-square 2 sigma out on either side rises
    by 4 for a quadratic likelihood: a rise off by more than 25 % (a curved or kinked
    ridge: the melt threshold max(Q, 0)) fails; (3) with the AR(1)-plus-white noise model
    (``noise_sampled``), a ridge (|correlation| > 0.99): its short axis rests on the
    noise parameters, fixed at their best values in the profile, which the posterior
    samples (with white noise and a quadratic chi-square the covariance is already the
    posterior). Returns (run, the test's text)."""
    se = np.sqrt(np.clip(np.diag(cov_int), 0, None))
    k = np.arange(1, p_hat.size)
    corr = correlation(cov_int, p_hat.size)[1:, 1:]
    off_diag = np.abs(corr - np.eye(corr.shape[0]))
    ridge = float(off_diag.max()) if off_diag.size else 0.0
    near = [int(i) for i in k if (np.isfinite(lo[i]) and p_hat[i] - lo[i] < 2 * se[i]) or
            (np.isfinite(hi[i]) and hi[i] - p_hat[i] < 2 * se[i])]
    if near:
        return True, (f"bound test: parameter(s) {near} within 2 sigma of a physical bound "
                      f"(index in z0, params)")
    vals, vecs = np.linalg.eigh(cov_int)
    axis = vecs[:, -1] * math.sqrt(max(vals[-1], 0.0))
    base = _chi2(prob, p_hat, z, whiten, s2)
    rises = []
    for sign in (1.0, -1.0):
        p = p_hat + 2.0 * sign * axis
        if np.any(p <= lo) or np.any(p >= hi):
            return True, "bound test: the 2-sigma ridge leaves the physical bounds"
        rises.append(_chi2(prob, p, z, whiten, s2) - base)
    off = max(abs(r - 4.0) / 4.0 for r in rises)
    if off > 0.25:
        return True, (f"curvature test: chi-square rises {rises[0]:.2f} and {rises[1]:.2f} "
                      f"2 sigma along the ridge (4 if quadratic): off by {off:.0%} > 25 %")
    if ridge > _POORLY_SEPARATED_CORR and noise_sampled:
        return True, (f"ridge test: |correlation| {ridge:.3f} > {_POORLY_SEPARATED_CORR} "
                      f"(the short axis of the region rests on the noise model's "
                      f"parameters, which the posterior samples)")
    return False, (f"quadratic: chi-square rises {rises[0]:.2f} and {rises[1]:.2f} 2 sigma "
                   f"along the ridge (4 expected), |correlation| {ridge:.3f} <= "
                   f"{_POORLY_SEPARATED_CORR}, no bound within 2 sigma")


def _ar1_log_like_parts(prob, t, rho, w):
    """(whitener, sum ln sd_i) of the AR(1)-plus-white noise model (:func:`_ar1_fit`)."""
    dt = np.diff(t)
    phi = rho ** (dt / float(np.median(dt)))
    white = np.full(t.size, w) if prob.d is None else w * prob.d
    gain, sd = kalman_gains(phi, 1.0 - w, white)

    def wh(x):
        x = np.asarray(x, float)
        return kalman_whiten(x[:, None], phi, gain, sd)[:, 0]

    return wh, float(np.log(sd).sum())


def _sample_posterior(prob, p_hat, lo, hi, z, whiten, s2, cov_int, to_public, names, *,
                      seed=0, n_walkers=None, n_steps=1500, burn=500, reason="",
                      noise=None) -> MeltPosterior:
    """emcee's affine-invariant ensemble sampler, flat priors inside the physical bounds.

    Without ``noise``: log L = -chi2 / 2 (the whitened residuals over the fit's s^2).
    With ``noise`` = (t, rho, w) (the fit used the AR(1)-plus-white likelihood) the noise
    parameters are sampled too (rho in [0, 0.995], w in [0.001, 0.95], flat) and the
    scale s is integrated out under its 1/s prior: log p = -n/2 ln RSS_w - sum ln sd_i,
    so the intervals carry the uncertainty of the noise model (the profile at the best
    rho does not). Walkers start in a small ball (0.1 sigma) around the optimum, inside
    the bounds. Reported over the public parameters (h0, beta for the wind model)."""
    import emcee

    rng = np.random.default_rng(seed)
    n_p = p_hat.size
    vals, vecs = np.linalg.eigh(cov_int)
    sd = vecs * np.sqrt(np.clip(vals, 0, None))
    if noise is None:
        lo_x, hi_x, x0, sd_x = lo, hi, p_hat, sd

        def log_prob(x):
            if np.any(x < lo_x) or np.any(x > hi_x):
                return -np.inf
            return -0.5 * _chi2(prob, x, z, whiten, s2)
    else:
        t, rho0, w0 = noise
        lo_x = np.concatenate((lo, [0.0, 1e-3]))
        hi_x = np.concatenate((hi, [0.995, 0.95]))
        x0 = np.concatenate((p_hat, [min(rho0, 0.99), min(max(w0, 0.01), 0.9)]))
        sd_x = np.zeros((n_p + 2, n_p + 2))
        sd_x[:n_p, :n_p] = sd
        sd_x[n_p, n_p] = sd_x[n_p + 1, n_p + 1] = 0.02
        n = z.size

        def log_prob(x):
            if np.any(x < lo_x) or np.any(x > hi_x):
                return -np.inf
            wh, log_det = _ar1_log_like_parts(prob, t, x[n_p], x[n_p + 1])
            zp, _ = prob.predict(x[:n_p])
            r = wh(z - zp)
            return -0.5 * n * math.log(float(r @ r)) - log_det

    ndim = x0.size
    n_walkers = n_walkers or max(4 * ndim, 16)
    start = x0 + 0.1 * rng.standard_normal((n_walkers, ndim)) @ sd_x.T
    # a small spread of its own along every axis (a ridge's covariance is nearly
    # singular, and emcee refuses walkers that span fewer dimensions than there are)
    scale = np.maximum(np.sqrt(np.sum(sd_x**2, axis=1)), 1e-3 * np.abs(x0) + 1e-6)
    start = start + 1e-2 * scale * rng.standard_normal((n_walkers, ndim))
    span = np.where(np.isfinite(hi_x - lo_x), hi_x - lo_x, 1.0)
    # walkers drawn beyond a bound (a fit at its bound) are mirrored into the interior,
    # not clipped onto the bound, which would collapse them onto one plane
    start = np.where(start < lo_x, 2 * lo_x - start, start)
    start = np.where(start > hi_x, 2 * hi_x - start, start)
    start = np.clip(start, lo_x + 1e-6 * span, hi_x - 1e-6 * span)
    # emcee prints a traceback for any exception raised in the likelihood (its wrapper's
    # bare except), an interrupt (SIGTERM, Ctrl-C) of the run included: the likelihood
    # catches it, the walkers' remaining calls of that step return at once, and it is
    # raised again after the step, as it was
    raised: list[BaseException] = []

    def guarded(x):
        if raised:
            return -np.inf
        try:
            return log_prob(x)
        except BaseException as exc:  # re-raised after the step
            raised.append(exc)
            return -np.inf

    sampler = emcee.EnsembleSampler(n_walkers, ndim, guarded)
    sampler.random_state = np.random.RandomState(int(rng.integers(2**31))).get_state()
    for _ in sampler.sample(start, iterations=n_steps, progress=False):
        if raised:
            raise raised[0]
    chain = sampler.get_chain(discard=burn, flat=True)[:, :n_p] @ to_public.T
    import logging

    emcee_log = logging.getLogger("emcee")
    level = emcee_log.level
    emcee_log.setLevel(logging.ERROR)     # its "chain shorter than 50 tau" note
    try:
        tau = float(np.max(sampler.get_autocorr_time(discard=burn, quiet=True)))
    except Exception:  # emcee's estimate can fail on short chains
        tau = None
    finally:
        emcee_log.setLevel(level)
    x = chain[:, 1:]
    cov = np.atleast_2d(np.cov(x.T))
    sd_x = np.sqrt(np.diag(cov))
    corr = cov / np.outer(sd_x, sd_x)
    p16, med, p84 = np.percentile(x, [15.865, 50, 84.135], axis=0)
    return MeltPosterior(names=tuple(names), median=med, p16=p16, p84=p84,
                         mean=x.mean(axis=0), stderr=sd_x, correlation=corr,
                         n_samples=int(x.shape[0]),
                         acceptance=float(np.mean(sampler.acceptance_fraction)),
                         autocorr_steps=tau, reason=reason, samples=x[::10].copy())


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
    ridge = ridge_at_albedo(fit, albedo)
    ridge_text = ""
    if ridge is not None:
        name, h_c, h_c_se, lower = ridge
        ridge_text = (f"; along the fit's ridge (correlation "
                      f"{fit.correlation[0, 1]:+.3f}) alpha_ice = {albedo:.3f} puts {name} at "
                      f"{h_c:.3g} +- {h_c_se:.2g}"
                      + (f", below its physical bound {lower:g}: this model has no term that "
                         f"reconciles the two (a negative energy term such as a net longwave "
                         f"deficit is missing; compare +offset or the energy balance)"
                         if h_c < lower else ""))
    return (f"{fit.model.name}: the fitted alpha_ice = {a:.3f} +- {a_se:.3f} differs from the "
            f"albedo the station measures ({albedo:.3f} +- {albedo_se:.3f}, its up/down "
            f"shortwave) by {z:+.1f} sigma (d2 = {z * z:.1f}, one parameter: the marginal "
            f"distance){ridge_text}: either the surface under the station's sensor is "
            f"not the site's ice, or the fit trades alpha_ice against h_eff (compare the "
            f"+measured-albedo fit)")


def ridge_at_albedo(fit: MeltFit, albedo: float) -> tuple[str, float, float, float] | None:
    """Where the fit's Gaussian ridge puts the exchange coefficient when alpha_ice is set
    to ``albedo``: the conditional mean h + C_ah / C_aa (albedo - alpha) and its
    conditional sigma sqrt(C_hh - C_ah^2 / C_aa) (h_eff, or h0 for the wind model).
    Returns (name, value, sigma, the name's lower bound) or None without alpha_ice."""
    if "alpha_ice" not in fit.param_names:
        return None
    ia = fit.param_names.index("alpha_ice")
    name = "h_eff_W_m2K" if "h_eff_W_m2K" in fit.param_names else "h0_W_m2K"
    ih = fit.param_names.index(name)
    c = fit.covariance
    if not (c[ia, ia] > 0 and math.isfinite(c[ia, ia])):
        return None
    h_c = float(fit.values[ih] + c[ih, ia] / c[ia, ia] * (albedo - fit.values[ia]))
    var = float(c[ih, ih] - c[ih, ia] ** 2 / c[ia, ia])
    return name, h_c, math.sqrt(max(var, 0.0)), _BOUNDS[name][0]


def replace(fit: MeltFit, **changes) -> MeltFit:
    """A copy of ``fit`` with fields changed (dataclasses.replace)."""
    return dataclasses.replace(fit, **changes)
