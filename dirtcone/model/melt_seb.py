"""The surface energy balance's turbulent fluxes over melting ice: bulk formulas with a
bulk-Richardson stability correction. Pure: SI floats and numpy arrays in and out.

    H  = rho c_p C u (T_a - T_s) f(Ri_b)
    LE = rho L C u (0.622 / p) (e_a - e_s) f(Ri_b)
    C  = kappa^2 / ln(z / z0)^2,   rho = p / (R_d T_a)
    Ri_b = g z (T_a - T_s) / (T_a u^2)
    f = (1 - 5 Ri_b)^2 for 0 <= Ri_b < 0.2, 0 above (stable; Oerlemans 2000, as in most
        glacier energy-balance models); (1 - 16 Ri_b)^0.75 for Ri_b < 0 (unstable)

T_s, the surface temperature, from the measured outgoing longwave, (LW_out / (eps
sigma))^(1/4) capped at 0 °C; e_s saturation over ice at T_s; L the latent heat of
sublimation below 0 °C surface and of vaporisation at 0 °C (deposition/condensation of
the same sign rules).
"""

from __future__ import annotations

import numpy as np

KAPPA = 0.4
CP_J_KGK = 1005.0
R_D_J_KGK = 287.05
G_M_S2 = 9.81
L_V_J_KG = 2.501e6
L_S_J_KG = 2.834e6
SIGMA_W_M2K4 = 5.670374419e-8
#: emissivity of ice and snow (pypromice's L1 to L2 uses 0.97)
EMISSIVITY_ICE = 0.97


def saturation_vapour_pressure_hPa(T_C, *, over_ice: bool = True) -> np.ndarray:
    """Magnus form (Alduchov & Eskridge 1996): over ice 6.1121 exp(22.587 T / (273.86 + T)),
    over water 6.1094 exp(17.625 T / (243.04 + T)). [hPa]"""
    T = np.asarray(T_C, float)
    if over_ice:
        return 6.1121 * np.exp(22.587 * T / (273.86 + T))
    return 6.1094 * np.exp(17.625 * T / (243.04 + T))


def surface_temperature_C(longwave_out_W_m2, *, emissivity: float = EMISSIVITY_ICE
                          ) -> np.ndarray:
    """T_s = (LW_out / (eps sigma))^(1/4), at most 0 °C (ice cannot be warmer). [°C]"""
    lw = np.clip(np.asarray(longwave_out_W_m2, float), 1.0, None)
    return np.minimum((lw / (emissivity * SIGMA_W_M2K4)) ** 0.25 - 273.15, 0.0)


def stability_factor(Ri_b) -> np.ndarray:
    """f(Ri_b): (1 - 5 Ri)^2 for 0 <= Ri < 0.2, 0 above; (1 - 16 Ri)^0.75 below 0. [-]"""
    Ri = np.asarray(Ri_b, float)
    stable = np.where(Ri < 0.2, (1.0 - 5.0 * np.clip(Ri, 0, 0.2)) ** 2, 0.0)
    unstable = (1.0 - 16.0 * np.minimum(Ri, 0.0)) ** 0.75
    return np.where(Ri >= 0, stable, unstable)


def turbulent_flux_W_m2(air_temperature_C, relative_humidity_pct, air_pressure_hPa,
                        wind_speed_m_s, surface_temperature_C, *, z_m: float = 2.0,
                        z0_m: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
    """Sensible and latent heat flux onto the surface (positive: into the ice). [W m-2]

    Parameters
    ----------
    air_temperature_C : Air temperature at ``z_m``. [°C]
    relative_humidity_pct : Relative humidity (over water, as sensors report it). [%]
    air_pressure_hPa : Air pressure. [hPa]
    wind_speed_m_s : Wind speed at ``z_m``. [m s-1]
    surface_temperature_C : Surface temperature (:func:`surface_temperature_C`). [°C]
    z_m : Height of the sensors above the surface. [m]
    z0_m : Roughness length (momentum, heat and moisture alike; ~1 mm for ice). [m]
    """
    Ta = np.asarray(air_temperature_C, float)
    Ts = np.asarray(surface_temperature_C, float)
    p = np.asarray(air_pressure_hPa, float)
    u = np.maximum(np.asarray(wind_speed_m_s, float), 0.1)
    Ta_K = Ta + 273.15
    rho = p * 100.0 / (R_D_J_KGK * Ta_K)
    C = KAPPA ** 2 / np.log(z_m / z0_m) ** 2
    Ri = G_M_S2 * z_m * (Ta - Ts) / (Ta_K * u ** 2)
    f = stability_factor(Ri)
    e_a = np.asarray(relative_humidity_pct, float) / 100.0 * \
        saturation_vapour_pressure_hPa(Ta, over_ice=False)
    e_s = saturation_vapour_pressure_hPa(Ts, over_ice=True)
    L = np.where(Ts < 0.0, L_S_J_KG, L_V_J_KG)
    H = rho * CP_J_KGK * C * u * (Ta - Ts) * f
    LE = rho * L * C * u * 0.622 * (e_a - e_s) / p * f
    return H, LE
