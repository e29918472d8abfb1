"""Regression statistics the melt fit uses: covariance and correlation from a Jacobian,
the lag-1 autocorrelation, the bootstrap's block length, AR(1) whitening (bidiagonal and
Kalman) and pooled cross-validation errors. Pure numpy (and numba)."""

from __future__ import annotations

import math

import numba
import numpy as np


def ar1_whiten(x, phi, scale):
    """e_0, (e_i - phi_i e_{i-1}) / sqrt(1 - phi_i^2): AR(1) residuals made independent."""
    out = np.empty_like(x)
    out[0] = x[0]
    if x.ndim == 1:
        out[1:] = (x[1:] - phi * x[:-1]) / scale
    else:
        out[1:] = (x[1:] - phi[:, None] * x[:-1]) / scale[:, None]
    return out


def kalman_gains(phi, ar_var, white_var):
    """Gains and innovation standard deviations of x_i = phi_i x_(i-1) + q_i (stationary
    variance ``ar_var``), y_i = x_i + v_i (variance ``white_var``: one for all points, or
    one per point)."""
    phi = np.asarray(phi, float)
    white = np.ascontiguousarray(np.broadcast_to(np.asarray(white_var, float), (phi.size + 1,)))
    return kalman_gains_kernel(phi, float(ar_var), white)


@numba.njit(cache=True)
def kalman_gains_kernel(phi, ar_var, white_var):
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
def kalman_whiten(x, phi, gain, sd):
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


def covariance(jac, s2):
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


def correlation(cov, n_par):
    d = np.sqrt(np.clip(np.diag(cov), 0, None))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(d, d)
    corr = np.where(np.isfinite(corr), corr, 0.0)
    np.fill_diagonal(corr, 1.0)
    return np.clip(corr, -1.0, 1.0).reshape(n_par, n_par)


def lag1(r):
    r = r - r.mean()
    denom = float(r @ r)
    return float(r[1:] @ r[:-1] / denom) if denom > 0 else 0.0


def block_length(r):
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
