"""Why the cone model may use 1D heat conduction: the 2D flux at the centre of a pile.

The cone model (Eqs. 2, 7, 8) takes the heat through the dirt as 1D, j = j_bare /
(1 + e_t/delta). :func:`centre_flux_2d_over_1d` solves the steady 2D conduction through
the pile's cross-section (:func:`dirtcone.model.dem.heat.solve_layer_heat`) and compares
the flux into the ice at its centre with the 1D law: close to 1 for a wide, flat pile
(R0 >> e_t0), above 1 for a narrow one, whose sides let heat in. The site run's report
shows it per cone. Pure: no file is read.
"""

from __future__ import annotations

import math

import numpy as np

from dirtcone.errors import DirtconeError


def centre_flux_2d_over_1d(R0_m: float, e_t0_m: float, theta0_deg: float,
                           delta_m: float) -> float | None:
    """2D (cross-section) over 1D heat flux into the ice at the centre of a flat pile: the
    evidence for the cone model's 1D conduction (Eqs. 2, 7, 8) that the report shows; None
    when the 2D solve has no answer.

    Parameters
    ----------
    R0_m : The pile's base radius (half-width). [m]
    e_t0_m : Its thickness. [m]
    theta0_deg : Its side angle. [deg]
    delta_m : The dirt's thermal length lambda / h_eff. [m]
    """
    from dirtcone.model.dem.heat import HeatParams, solve_layer_heat

    try:
        hp = HeatParams(lambda_W_mK=delta_m * 10.0, h_eff_W_m2K=10.0, T_air_C=10.0)
        x = np.linspace(-1.5 * R0_m, 1.5 * R0_m, 601)
        top = np.clip(np.minimum(e_t0_m, (R0_m - np.abs(x)) *
                                 math.tan(math.radians(theta0_deg))), 0.0, None)
        sol = solve_layer_heat(x, np.zeros_like(x), top, hp, n_layers=24)
    except DirtconeError:
        return None
    j_1d = hp.bare_flux_W_m2 / (1.0 + e_t0_m / delta_m)
    return float(np.interp(0.0, sol.x_m, sol.j_c_W_m2) / j_1d)


def pile_heat_evidence(p) -> float | None:
    """:func:`centre_flux_2d_over_1d` for a cone's initial pile (ConeParameters); None when
    the pile's R0, e_t0, theta0 or delta is not set."""
    if not (p.R0_m and p.e_t0_m and p.theta0_deg and p.delta_m):
        return None
    return centre_flux_2d_over_1d(p.R0_m, p.e_t0_m, p.theta0_deg, p.delta_m)
