"""One interface to the two theories of dirt cones.

- ``"paper"``: the project's model (:mod:`~dirtcone.model.cone`, Eqs. 3-5, 8): insulation
  and a cone of fixed angle theta whose cover thins as it spreads; H depends on time only
  through the bare-ice lowering z_ice; a steady state e_t,inf = delta (K - 1)/A.
- ``"transport"``: Strickland & Covington's debris transport (:mod:`~dirtcone.model.transport`):
  melt damped by the debris, debris moved by slope-dependent nonlinear diffusion; two
  clocks (melt b_0 and diffusion D), no steady state (the apex cover thins to nothing).

:class:`TheoryResult` holds either one's H, e_t, ice height h, width and theta against z_ice
(and t where a melt rate is given). :func:`fit_transport` fits the transport model's own
parameters (D, S_c) to an observed H(z_ice), with the standard error of
:mod:`~dirtcone.model.fitting` (Jacobian, residual variance, AR(1) inflation).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from dirtcone.errors import ConfigError, ModelDomainError
from dirtcone.model.cone import ConeParameters, cone_curve
from dirtcone.model.transport import TransportParameters, TransportRun, run_axisymmetric

THEORIES = ("paper", "transport")


@dataclass(frozen=True)
class TheoryResult:
    """A cone's evolution under one theory, on one axis of bare-ice lowering z_ice.

    ``t_day`` is None for the paper's model without a melt rate (its clock is z_ice).
    ``width_m``: the paper's cone is 2 max(R0, H/tan theta) wide (the footprint of a cone
    of slope theta and height H; the pile's own width before); the transport model's is
    the span where h > 1 mm. ``theta_deg``: the paper's fixed angle in the cone regime (NaN
    in the transition), the transport model's flank angle.
    """

    theory: str
    z_ice_m: np.ndarray
    H_m: np.ndarray
    e_t_m: np.ndarray
    h_m: np.ndarray                 #: ice surface at the apex above the bare ice
    width_m: np.ndarray
    theta_deg: np.ndarray
    t_day: np.ndarray | None
    params: object = field(repr=False)
    end_z_ice_m: float | None = None   #: transport: where the stop rule ended the run

    @property
    def H_max_m(self) -> float:
        return float(np.nanmax(self.H_m))


def paper_result(p: ConeParameters, z_ice_m=None, *, v_ice_m_per_day: float | None = None,
                 height_gained: bool = False, **curve_kwargs) -> TheoryResult:
    """The paper's model (:func:`~dirtcone.model.cone.cone_curve`, unchanged) as a result.

    ``height_gained``: report H - e_t0 and h - e_t0 (the height gained over the initial
    top), the form in which a pile laid in a pit flush with the ice (H = 0 at z_ice = 0)
    compares with a pile on the ice.
    """
    c = cone_curve(p, z_ice_m, **curve_kwargs)
    cone = np.isin(c.regime, ("cone", "steady"))
    theta = np.where(cone, p.theta_deg, np.nan)
    R0 = p.R0_m if p.R0_m is not None else (
        (p.V0_m3 / (math.pi * p.e_t0_m)) ** 0.5 if p.geometry == "3d" else p.V0_m3 / (2 * p.e_t0_m))
    width = 2.0 * np.maximum(R0, c.H_m / math.tan(math.radians(p.theta_deg)))
    off = p.e_t0_m if height_gained else 0.0
    t = None if v_ice_m_per_day is None else c.z_ice_m / float(v_ice_m_per_day)
    return TheoryResult("paper", c.z_ice_m, c.H_m - off, c.e_t_m, c.h_m - off, width, theta,
                        t, p)


def transport_result(p: TransportParameters, run: TransportRun | None = None,
                     **run_kwargs) -> TheoryResult:
    """The transport model (:func:`~dirtcone.model.transport.run_axisymmetric`) as a result."""
    r = run_axisymmetric(p, **run_kwargs) if run is None else run
    end = p.b_0_m_per_day * r.duration_day if r.stopped else None
    return TheoryResult("transport", r.z_ice_m, r.H_m, r.e_t_m, r.ice_height_m, r.width_m,
                        r.theta_deg, r.t_day, p, end)


# --------------------------------------------------------------------------------------
# Fitting the transport model
# --------------------------------------------------------------------------------------

#: The transport parameters :func:`fit_transport` can adjust, with default search bounds.
TRANSPORT_FITTABLE = {"D_m2_per_day": (1e-4, 0.05), "S_c": (0.3, 3.0),
                      "h_c_m": (0.005, 0.5)}


@dataclass(frozen=True)
class TransportFit:
    """A least-squares fit of transport parameters to H(z_ice)."""

    names: tuple[str, ...]
    values: tuple[float, ...]
    stderr: tuple[float, ...]
    rmse_m: float
    n_obs: int
    params: TransportParameters
    residuals_m: np.ndarray = field(repr=False)
    n_evaluations: int = 0
    warnings: tuple[str, ...] = ()

    def as_dict(self) -> dict:
        return {"names": list(self.names), "values": list(self.values),
                "stderr": list(self.stderr), "rmse_m": self.rmse_m, "n_obs": self.n_obs,
                "n_evaluations": self.n_evaluations, "warnings": list(self.warnings)}


def transport_H_of_z(p: TransportParameters, z_ice_m, *, dx_m: float = 0.025,
                     dt_day: float = 0.01) -> np.ndarray:
    """The transport model's H at the given z_ice (run past the stop rule to max z). [m]"""
    z = np.asarray(z_ice_m, dtype=float)
    t_end = float(np.max(z)) / p.b_0_m_per_day
    n = max(1, round(0.1 / dt_day))
    r = run_axisymmetric(p, dx_m=dx_m, dt_day=dt_day, record_dt_day=n * dt_day,
                         t_end_day=t_end)
    return np.interp(z, r.z_ice_m, r.H_m)


def fit_transport(p: TransportParameters, z_ice_m, H_m, *,
                  names: Sequence[str] = ("D_m2_per_day", "S_c"),
                  bounds: dict | None = None, dx_m: float = 0.025,
                  dt_day: float = 0.01) -> TransportFit:
    """Fit transport parameters (default D and S_c) to an observed H(z_ice).

    Bounded least squares (:func:`scipy.optimize.least_squares`, in log of each parameter)
    after a coarse scan; the standard errors are those of :func:`~dirtcone.model.fitting.
    fit_parameter`: sqrt(diag(s^2 (J^T J)^-1)), s^2 the residual variance, inflated by
    sqrt((1 + rho)/(1 - rho)) for a positive lag-1 autocorrelation rho of the residuals.
    """
    from scipy.optimize import least_squares

    names = tuple(names)
    for n in names:
        if n not in TRANSPORT_FITTABLE:
            raise ConfigError(f"fit: cannot fit {n!r}; choose from "
                              f"{', '.join(TRANSPORT_FITTABLE)}")
    z = np.asarray(z_ice_m, dtype=float)
    H = np.asarray(H_m, dtype=float)
    if z.shape != H.shape or z.ndim != 1:
        raise ModelDomainError("z_ice_m and H_m must be 1D arrays of the same length")
    keep = np.isfinite(z) & np.isfinite(H)
    z, H = z[keep], H[keep]
    if z.size <= len(names):
        raise ModelDomainError(f"fitting {len(names)} parameters needs more than "
                               f"{len(names)} finite observations")
    bnd = {**TRANSPORT_FITTABLE, **(bounds or {})}
    lo = np.log([bnd[n][0] for n in names])
    hi = np.log([bnd[n][1] for n in names])
    count = [0]

    def residuals(x):
        count[0] += 1
        q = replace(p, **{n: float(math.exp(v)) for n, v in zip(names, x, strict=True)})
        try:
            return transport_H_of_z(q, z, dx_m=dx_m, dt_day=dt_day) - H
        except ConfigError:        # an initial slope beyond a trial S_c cannot occur (flat)
            return np.full_like(H, 1e3)

    x0 = np.clip(np.log([getattr(p, n) for n in names]), lo + 1e-9, hi - 1e-9)
    # a coarse scan (3 points per parameter around the start) guards against a far start
    grid = [x0]
    for i in range(len(names)):
        for f in (0.25, 0.75):
            g = x0.copy()
            g[i] = lo[i] + f * (hi[i] - lo[i])
            grid.append(g)
    costs = [float(np.sum(residuals(g) ** 2)) for g in grid]
    x0 = grid[int(np.argmin(costs))]
    sol = least_squares(residuals, x0, bounds=(lo, hi), x_scale=1.0, diff_step=1e-3,
                        xtol=1e-8, ftol=1e-10)
    r = sol.fun
    dof = max(z.size - len(names), 1)
    s2 = float(np.dot(r, r) / dof)
    J = sol.jac / np.exp(sol.x)[None, :]        # d r / d value = (d r / d log value) / value
    warnings = []
    try:
        cov = s2 * np.linalg.inv(J.T @ J)
        se = np.sqrt(np.clip(np.diag(cov), 0, None))
    except np.linalg.LinAlgError:
        se = np.full(len(names), math.inf)
        warnings.append("the parameters are not identifiable from these data (singular J^T J)")
    rho = float(np.dot(r[1:], r[:-1]) / np.dot(r, r)) if r.size > 3 and np.dot(r, r) > 0 \
        else 0.0
    if 0 < rho < 0.999:
        se = se * math.sqrt((1 + rho) / (1 - rho))
    for n, v, a, b in zip(names, np.exp(sol.x), np.exp(lo), np.exp(hi), strict=True):
        if math.log(v) - math.log(a) < 1e-6 or math.log(b) - math.log(v) < 1e-6:
            warnings.append(f"{n} = {v:.4g} sits at the edge of its search interval "
                            f"[{a:.4g}, {b:.4g}]")
    values = tuple(float(v) for v in np.exp(sol.x))
    fitted = replace(p, **dict(zip(names, values, strict=True)))
    return TransportFit(names, values, tuple(float(s) for s in se),
                        float(np.sqrt(np.mean(r ** 2))), int(z.size), fitted, r, count[0],
                        tuple(warnings))
