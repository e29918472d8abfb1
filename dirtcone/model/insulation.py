"""One-dimensional insulation by a debris layer (Sec. IV A-B and suppl. S-1 of the paper).

Plain functions on SI floats or numpy arrays. Equation numbers follow the order of the
numbered equations in ``dirt_cones_paper.tex`` (Eq. 1 is Q = h_eff (T_room - T_ice)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dirtcone.errors import ConfigError, ModelDomainError
from dirtcone.model.constants import L_FUS_J_M3, RHO_ICE_KG_M3, RHO_WATER_KG_M3, SECONDS_PER_DAY


def biot_number(e_m, delta_m):
    """Bi = e / delta, the debris thickness in thermal lengths (below Eq. 2). [-]

    Parameters
    ----------
    e_m : Debris thickness. [m]
    delta_m : Thermal length delta = lambda / h_eff. [m]
    """
    delta_m = np.asarray(delta_m, dtype=float)
    if np.any(delta_m <= 0):
        raise ModelDomainError(f"delta_m must be positive, got {delta_m}")
    return np.asarray(e_m, dtype=float) / delta_m


def thermal_length_m(lambda_W_mK, h_eff_W_m2K):
    """delta = lambda / h_eff (below Eq. 2). [m]

    Parameters
    ----------
    lambda_W_mK : Effective thermal conductivity of the debris. [W m-1 K-1]
    h_eff_W_m2K : Effective heat exchange coefficient. [W m-2 K-1]
    """
    return np.asarray(lambda_W_mK, dtype=float) / np.asarray(h_eff_W_m2K, dtype=float)


def vt0_over_vice_lab(e_m, delta_m):
    """Melt-rate ratio under a flat debris layer, lab conditions, Eq. (2) [eq_vt_vice_0]:

    v_t0 / v_ice = 1 / (1 + e/delta)

    Parameters
    ----------
    e_m : Debris thickness. [m]
    delta_m : Thermal length. [m]
    """
    return 1.0 / (1.0 + biot_number(e_m, delta_m))


def solar_factor(alpha_dirt, alpha_ice, phi_tilde, cos_theta=1.0):
    """Albedo correction of the melt ratio, the last factor of Eqs. (7) and (8):

    S = (1 + (1 - alpha_dirt) <Phi~> cos(theta)) / (1 + (1 - alpha_ice) <Phi~>)

    With ``cos_theta = 1`` it is the flat-layer factor of Eq. (7) [eq_vt_vice_0_sun]; on a
    cone's side the daily solar flux is reduced by cos(theta), Eq. (8) [eq_dHdzice_sun].
    S > 1 when the dirt is darker than the ice: the sun then partly offsets insulation.

    Parameters
    ----------
    alpha_dirt : Albedo of the debris. [-]
    alpha_ice : Albedo of bare ice. [-]
    phi_tilde : <Phi~> = <Phi> / (h_eff (<T_air> - T_ice)), the daily-mean solar flux in
        units of the temperature-driven flux. [-]
    cos_theta : Cosine of the surface slope. [-]
    """
    return ((1.0 + (1.0 - alpha_dirt) * phi_tilde * cos_theta)
            / (1.0 + (1.0 - alpha_ice) * phi_tilde))


def cone_factor(theta_deg, alpha_dirt=None, alpha_ice=None, phi_tilde=None):
    """K of the cone-regime growth law dh/dz_ice = 1 - K / (1 + A e_t / delta):

    K = 1 / cos(theta)                                   (lab, Eq. 5)
    K = S(alpha_dirt, alpha_ice, <Phi~>, cos theta) / cos(theta)   (field, Eq. 8)

    with S the :func:`solar_factor`. The solar form needs all three of ``alpha_dirt``,
    ``alpha_ice`` and ``phi_tilde``; none of them gives the lab form.

    Parameters
    ----------
    theta_deg : Slope of the cone. [deg]
    alpha_dirt, alpha_ice : Albedos of the debris and of bare ice. [-]
    phi_tilde : <Phi~>, the daily-mean solar flux in units of the temperature-driven one. [-]
    """
    solar = (alpha_dirt, alpha_ice, phi_tilde)
    given = [v is not None for v in solar]
    if any(given) and not all(given):
        missing = [n for n, g in zip(("alpha_dirt", "alpha_ice", "phi_tilde"), given,
                                     strict=True) if not g]
        raise ConfigError("the solar correction needs alpha_ice, alpha_dirt and phi_tilde "
                          f"together; missing: {', '.join(missing)}")
    c = math.cos(math.radians(theta_deg))
    if not all(given):
        return 1.0 / c
    return float(solar_factor(alpha_dirt, alpha_ice, phi_tilde, c)) / c


def vt0_over_vice_solar(e_m, delta_m, alpha_dirt, alpha_ice, phi_tilde):
    """Daily-mean melt-rate ratio under a flat debris layer in the sun, Eq. (7):

    <v_t0 / v_ice> = 1/(1 + Bi) * (1 + (1 - alpha_dirt) <Phi~>) / (1 + (1 - alpha_ice) <Phi~>)

    This is the paper's debris-covered melt ratio as a function of thickness (insulation
    times albedo correction). A value above 1 means the covered ice melts faster than bare
    ice (a thin, dark layer): no cone forms.

    Parameters
    ----------
    e_m : Debris thickness. [m]
    delta_m : Thermal length. [m]
    alpha_dirt, alpha_ice : Albedos of debris and ice. [-]
    phi_tilde : Dimensionless daily-mean solar flux <Phi~>. [-]
    """
    return vt0_over_vice_lab(e_m, delta_m) * solar_factor(alpha_dirt, alpha_ice, phi_tilde)


def critical_thickness_m(delta_m, alpha_dirt, alpha_ice, phi_tilde):
    """Thickness below which covered ice melts faster than bare ice, from Eq. (7). [m]

    Solves <v_t0/v_ice> = 1: e_c = delta (S - 1), zero when the dirt is not darker.
    """
    s = solar_factor(alpha_dirt, alpha_ice, phi_tilde)
    return np.maximum(np.asarray(delta_m, dtype=float) * (s - 1.0), 0.0)


def phi_tilde(phi_mean_W_m2, h_eff_W_m2K, T_air_mean_C, T_ice_C=0.0):
    """<Phi~> = <Phi> / (h_eff (<T_air> - T_ice)), below Eq. (7). [-]

    Parameters
    ----------
    phi_mean_W_m2 : Mean incoming shortwave flux over the period. [W m-2]
    h_eff_W_m2K : Effective heat exchange coefficient. [W m-2 K-1]
    T_air_mean_C : Mean air temperature. [°C]
    T_ice_C : Ice temperature. [°C]
    """
    dT = np.asarray(T_air_mean_C, dtype=float) - T_ice_C
    if np.any(dT <= 0):
        raise ModelDomainError(
            f"<Phi~> needs a mean air temperature above the ice's ({T_ice_C} °C); got "
            f"<T_air> = {T_air_mean_C} °C: the temperature-index split is undefined")
    return np.asarray(phi_mean_W_m2, dtype=float) / (np.asarray(h_eff_W_m2K) * dT)


def temperature_factor_mm_we_per_day_K(h_eff_W_m2K, *, L_fus_J_m3=L_FUS_J_M3,
                                       rho_ice_kg_m3=RHO_ICE_KG_M3,
                                       rho_water_kg_m3=RHO_WATER_KG_M3):
    """Temperature factor TF of glaciology, from h_eff (suppl., "Ice melting models"). [mm w.e. d-1 K-1]

    h_eff / L_fus is the ice-thickness melt rate per kelvin [m ice s-1 K-1]; a thickness
    of ice is a water-equivalent thickness times rho_water / rho_ice, so

    TF = h_eff / L_fus * rho_ice / rho_water  (converted to mm per day).

    The supplement prints TF = h_eff rho_water / (L_fus rho_ice), the inverse density
    ratio; :func:`temperature_factor_as_printed` evaluates that form for comparison.
    """
    return (np.asarray(h_eff_W_m2K, dtype=float) / L_fus_J_m3 * rho_ice_kg_m3
            / rho_water_kg_m3 * SECONDS_PER_DAY * 1e3)


def temperature_factor_as_printed(h_eff_W_m2K, *, L_fus_J_m3=L_FUS_J_M3,
                                  rho_ice_kg_m3=RHO_ICE_KG_M3,
                                  rho_water_kg_m3=RHO_WATER_KG_M3):
    """TF with the supplement's printed density ratio, rho_water / rho_ice (see above)."""
    return (np.asarray(h_eff_W_m2K, dtype=float) / L_fus_J_m3 * rho_water_kg_m3
            / rho_ice_kg_m3 * SECONDS_PER_DAY * 1e3)


@dataclass(frozen=True)
class ThermalLengthFit:
    """Result of :func:`fit_thermal_length`."""

    delta_m: float
    delta_stderr_m: float
    n_points: int
    rmse: float


def fit_thermal_length(e_m, T_surf_C, T_air_C, T_ice_C=0.0) -> ThermalLengthFit:
    """Thermal length from surface temperatures over layers of thickness e, Eq. (S-1):

    (T_surf - T_ice) / (T_air - T_surf) = e / delta

    A least-squares line through the origin gives the slope 1/delta; its standard error is
    propagated to delta (first order: sigma_delta = delta^2 sigma_slope).

    Parameters
    ----------
    e_m : Layer thicknesses. [m]
    T_surf_C : Measured surface temperatures (same length). [°C]
    T_air_C : Air temperature (scalar or per point). [°C]
    T_ice_C : Ice temperature at the bottom. [°C]
    """
    e = np.asarray(e_m, dtype=float)
    ts = np.asarray(T_surf_C, dtype=float)
    ta = np.broadcast_to(np.asarray(T_air_C, dtype=float), ts.shape)
    if e.shape != ts.shape or e.ndim != 1:
        raise ModelDomainError("e_m and T_surf_C must be 1D arrays of the same length")
    if e.size < 2:
        raise ModelDomainError("fit_thermal_length needs at least two thicknesses")
    if np.any(ta <= ts) or np.any(ts <= T_ice_C):
        raise ModelDomainError("each surface temperature must lie strictly between the ice "
                               "and the air temperature")
    y = (ts - T_ice_C) / (ta - ts)
    slope = float(np.dot(e, y) / np.dot(e, e))
    if slope <= 0:
        raise ModelDomainError("the fitted slope 1/delta is not positive")
    resid = y - slope * e
    dof = e.size - 1
    s2 = float(np.dot(resid, resid) / dof) if dof > 0 else 0.0
    slope_se = np.sqrt(s2 / np.dot(e, e))
    delta = 1.0 / slope
    return ThermalLengthFit(delta_m=delta, delta_stderr_m=float(delta**2 * slope_se),
                            n_points=int(e.size), rmse=float(np.sqrt(np.mean(resid**2))))
