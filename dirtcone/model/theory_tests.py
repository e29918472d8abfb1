"""Tests that tell the paper's theory from the transport theory, on observed series.

Each test returns a :class:`TheoryTest`: its statistic, a p-value for the null hypothesis
named in ``null`` and ``rejects_null`` at level ``alpha``. What each theory predicts:

- **T1 melt-rate collapse** (:func:`t1_melt_rate_collapse`): the paper's H depends on time
  only through z_ice (its clock is the bare-ice lowering), so the same pile under two melt
  rates gives one curve H(z_ice). The transport model has a second clock (D): the curves
  separate. Null: *collapse* (paper). Statistic: chi^2 = sum (H_1(z_i) - H_2(z_i))^2 /
  (sigma_1^2 + sigma_2^2) over the common z range (series 2 interpolated linearly onto
  series 1's z), against chi^2 with n degrees of freedom.
- **T2 angle vs melt rate** (:func:`t2_angle_vs_melt_rate`): the paper's theta is a property
  of the grains (Table 1), independent of the melt rate; the transport model's cones steepen
  as b_0/D grows. Null: *no trend* (paper). Statistic: the t of the slope of theta on
  ln(melt rate) (ordinary least squares; the measurement sigma when given, else the
  residual's).
- **T3 end state** (:func:`t3_end_state`): the paper's cone reaches a steady state (e_t ->
  e_t,inf > 0, H -> H_inf and stays); the transport model has none: the apex cover keeps
  thinning at a finite rate until the run ends. Null: *steady end* (paper). Statistic: the
  t of the slope of e_t on z_ice over the last ``tail`` fraction of the series (one-sided:
  thinning).
- **T4 approach law** (:func:`t4_apex_melt_law`): the melt ratio at the apex,
  v_t/v_ice = 1 - dh/dz_ice, follows v_ice/v_t = (1 + A e_t/delta)/K in the paper's cone
  regime (K = 1/cos theta > 1, Eq. 5) and v_ice/v_t = 1 + e_t/h_c exactly in the transport
  model (vertical melt under a flat apex). A straight line of v_ice/v_t on e_t has
  intercept 1/K = cos theta < 1 (paper) or 1 (transport). Null: *intercept 1* (transport);
  one-sided, a small intercept rejects it. Rates from a local linear fit of h(z_ice) over
  ``window`` points.

The functions are plain (arrays in, a result out); their power and false-positive rates on
synthetic series of both theories are measured by ``benchmarks/bench_theories.py --power``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dirtcone.errors import ModelDomainError


@dataclass(frozen=True)
class TheoryTest:
    name: str
    statistic: float
    p_value: float
    alpha: float
    null: str                 #: the theory the null hypothesis stands for
    note: str = ""

    @property
    def rejects_null(self) -> bool:
        return bool(self.p_value < self.alpha)

    @property
    def favours(self) -> str:
        """The theory the data favour at level alpha (the null's, unless rejected)."""
        other = {"paper": "transport", "transport": "paper"}[self.null]
        return other if self.rejects_null else self.null


def _arr(x, key):
    a = np.asarray(x, dtype=float)
    if a.ndim != 1:
        raise ModelDomainError(f"{key} must be a 1D array")
    return a


def t1_melt_rate_collapse(z1_m, H1_m, z2_m, H2_m, *, sigma_H_m: float,
                          alpha: float = 0.05) -> TheoryTest:
    """T1: do two H(z_ice) series of one pile under different melt rates collapse?

    sigma_H_m is the 1-sigma of each H measurement. [m]
    """
    from scipy.stats import chi2

    z1, H1, z2, H2 = (_arr(v, k) for v, k in ((z1_m, "z1_m"), (H1_m, "H1_m"),
                                              (z2_m, "z2_m"), (H2_m, "H2_m")))
    if not sigma_H_m > 0:
        raise ModelDomainError(f"sigma_H_m must be > 0, got {sigma_H_m}")
    order = np.argsort(z2)
    z2, H2 = z2[order], H2[order]
    sel = (z1 >= z2[0]) & (z1 <= z2[-1])
    if sel.sum() < 3:
        raise ModelDomainError("T1 needs the two series to overlap in z_ice (3 points)")
    d = H1[sel] - np.interp(z1[sel], z2, H2)
    stat = float(np.sum(d ** 2) / (2 * sigma_H_m ** 2))
    n = int(sel.sum())
    return TheoryTest("T1 melt-rate collapse", stat, float(chi2.sf(stat, n)), alpha, "paper",
                      f"{n} points in common")


def t2_angle_vs_melt_rate(melt_rate_m_per_day, theta_deg, *, sigma_theta_deg=None,
                          alpha: float = 0.05) -> TheoryTest:
    """T2: does the cone angle change with the melt rate (cones of one material)?"""
    from scipy.stats import norm
    from scipy.stats import t as student

    v = _arr(melt_rate_m_per_day, "melt_rate_m_per_day")
    th = _arr(theta_deg, "theta_deg")
    ok = np.isfinite(v) & np.isfinite(th) & (v > 0)
    v, th = v[ok], th[ok]
    if v.size < 3 or np.ptp(np.log(v)) == 0:
        raise ModelDomainError("T2 needs at least 3 cones at 2 or more melt rates")
    x = np.log(v)
    X = np.column_stack([np.ones_like(x), x])
    coef, *_ = np.linalg.lstsq(X, th, rcond=None)
    resid = th - X @ coef
    sxx = float(np.sum((x - x.mean()) ** 2))
    if sigma_theta_deg is not None:
        se = float(sigma_theta_deg) / math.sqrt(sxx)
        tstat = coef[1] / se
        p = 2 * norm.sf(abs(tstat))
    else:
        dof = v.size - 2
        s2 = float(resid @ resid) / dof
        se = math.sqrt(s2 / sxx) if s2 > 0 else 1e-300
        tstat = coef[1] / se
        p = 2 * student.sf(abs(tstat), dof)
    return TheoryTest("T2 angle vs melt rate", float(tstat), float(p), alpha, "paper",
                      f"d theta / d ln v = {coef[1]:.3g} deg")


def t3_end_state(z_ice_m, e_t_m, *, sigma_e_m: float, tail: float = 0.25,
                 alpha: float = 0.05) -> TheoryTest:
    """T3: is the apex cover still thinning at the end of the series (no steady state)?"""
    from scipy.stats import norm

    z, e = _arr(z_ice_m, "z_ice_m"), _arr(e_t_m, "e_t_m")
    n = z.size
    k = max(3, math.ceil(tail * n))
    if n < k or not sigma_e_m > 0:
        raise ModelDomainError("T3 needs >= 3 points in its tail and sigma_e_m > 0")
    zt, et = z[-k:], e[-k:]
    sxx = float(np.sum((zt - zt.mean()) ** 2))
    if sxx == 0:
        raise ModelDomainError("T3: the tail has no spread in z_ice")
    slope = float(np.sum((zt - zt.mean()) * (et - et.mean())) / sxx)
    tstat = slope / (sigma_e_m / math.sqrt(sxx))
    return TheoryTest("T3 end state", tstat, float(norm.cdf(tstat)), alpha, "paper",
                      f"tail slope d e_t/d z_ice = {slope:.3g}")


def t4_apex_melt_law(z_ice_m, h_m, e_t_m, *, sigma_h_m: float, window: int = 9,
                     tail: float = 0.5, alpha: float = 0.05) -> TheoryTest:
    """T4: is the intercept of v_ice/v_t against e_t below 1 (the paper's K > 1)?

    h_m: the ice at the apex above the bare ice; the last ``tail`` fraction of the series
    (the cone regime) is used.
    """
    from scipy.stats import norm

    z, h, e = _arr(z_ice_m, "z_ice_m"), _arr(h_m, "h_m"), _arr(e_t_m, "e_t_m")
    n = z.size
    start = int((1 - tail) * n)
    half = window // 2
    ratios, es, var = [], [], []
    for i in range(max(start, half), n - half, window):
        zz, hh = z[i - half:i + half + 1], h[i - half:i + half + 1]
        sxx = float(np.sum((zz - zz.mean()) ** 2))
        if sxx == 0:
            continue
        dh = float(np.sum((zz - zz.mean()) * (hh - hh.mean())) / sxx)
        vt = 1.0 - dh                                  # v_t / v_ice
        if vt <= 0.05:
            continue
        ratios.append(1.0 / vt)
        es.append(float(np.mean(e[i - half:i + half + 1])))
        var.append((sigma_h_m ** 2 / sxx) / vt ** 4)   # var(1/vt) by the delta method
    if len(ratios) < 3:
        raise ModelDomainError("T4 needs >= 3 independent rate windows in the cone regime")
    y, x, w = np.array(ratios), np.array(es), 1.0 / np.array(var)
    X = np.column_stack([np.ones_like(x), x])
    cov = np.linalg.inv(X.T @ (X * w[:, None]))
    coef = cov @ (X.T @ (w * y))
    se = math.sqrt(cov[0, 0])
    zstat = (coef[0] - 1.0) / se
    return TheoryTest("T4 apex melt law", float(zstat), float(norm.cdf(zstat)), alpha,
                      "transport", f"intercept {coef[0]:.3f} +- {se:.3f}, slope "
                                   f"{coef[1]:.3g} /m ({len(y)} windows)")
