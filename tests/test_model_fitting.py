"""Fits of theta, f and delta, prediction bands, the inverse use, the thermal length."""

from __future__ import annotations

import numpy as np
import pytest

from dirtcone.errors import ConfigError, ModelDomainError
from dirtcone.model.cone import ConeParameters, cone_curve, cone_state
from dirtcone.model.fitting import (
    delta_from_steady_state,
    fit_delta,
    fit_f,
    fit_theta,
    model_e_t_of_h,
    prediction_band,
    valid_bounds,
)
from dirtcone.model.insulation import (
    fit_thermal_length,
    temperature_factor_as_printed,
    temperature_factor_mm_we_per_day_K,
)

LAB_3D = ConeParameters(geometry="3d", R0_m=0.055, e_t0_m=0.012, theta0_deg=36.0,
                        theta_deg=23.5, A=0.6, delta_m=0.0108)
FIELD = ConeParameters(geometry="3d", R0_m=0.26, e_t0_m=0.10, theta0_deg=55.0, theta_deg=49.0,
                       A=0.6, delta_m=0.0493, V0_m3=0.019, alpha_ice=0.32, alpha_dirt=0.20,
                       phi_tilde=2.4, f=1.4)


def _noisy(p, z, sigma, seed):
    c = cone_curve(p, z)
    rng = np.random.default_rng(seed)
    return c, c.H_m + rng.normal(0, sigma, z.size)


def test_fit_theta_recovers_the_angle_from_H_and_e_t():
    z = np.linspace(0, 0.12, 40)
    c, H = _noisy(LAB_3D, z, 5e-4, 1)
    e_obs = c.e_t_m + np.random.default_rng(2).normal(0, 2e-4, z.size)
    fit = fit_theta(LAB_3D.replace(theta_deg=35.0), z, H, h_m=c.h_m, e_t_m=e_obs)
    assert abs(fit.value - 23.5) < 2 * fit.stderr + 1e-9
    assert 0 < fit.stderr < 2.0 and not fit.at_bound and fit.n_obs == 80
    assert fit.rmse_m == pytest.approx(5e-4, rel=0.5)


def test_fit_f_recovers_decompaction_within_two_sigma():
    z = np.linspace(0, 1.3, 60)
    hits = 0
    for seed in range(20):
        _, H = _noisy(FIELD, z, 0.01, seed)
        fit = fit_f(FIELD.replace(f=1.0), z, H)
        hits += abs(fit.value - 1.4) < fit.stderr
    assert 8 <= hits <= 19          # ~68 % of 1-sigma intervals hold the truth


def test_fit_delta_is_the_inverse_use():
    z = np.linspace(0, 1.5, 60)
    _, H = _noisy(FIELD, z, 0.005, 3)
    fit = fit_delta(FIELD.replace(delta_m=0.1), z, H)
    assert abs(fit.value - 0.0493) < 3 * fit.stderr


def test_fit_reports_an_unconstrained_parameter():
    z = np.linspace(0, 0.05, 10)    # transition only: H does not depend on f at all
    _, H = _noisy(FIELD, z, 0.002, 0)
    fit = fit_f(FIELD, z, H)
    assert fit.warnings and ("identifiable" in fit.warnings[0] or "edge" in fit.warnings[0])


def test_valid_bounds_excludes_angles_without_a_cone():
    lo, hi = valid_bounds(LAB_3D, "theta_deg", (0.01, 85.0))
    assert lo > 0.01 and hi == 85.0
    cone_state(LAB_3D.replace(theta_deg=lo))                # valid just inside
    with pytest.raises(ModelDomainError):
        cone_state(LAB_3D.replace(theta_deg=lo * 0.99))


def test_fit_rejects_bad_requests():
    with pytest.raises(ConfigError, match="cannot fit 'R0_m'"):
        from dirtcone.model.fitting import fit_parameter
        fit_parameter(LAB_3D, "R0_m", [0, 1], [0.01, 0.02])
    with pytest.raises(ModelDomainError, match="same length"):
        fit_theta(LAB_3D, [0, 1, 2], [0.01, 0.02])


def test_model_e_t_of_h_is_flat_then_volume_conserving():
    s = cone_state(LAB_3D)
    e = model_e_t_of_h(LAB_3D, np.array([0.0, 0.5 * s.h1_m, 2 * s.h1_m]))
    assert e[0] == e[1] == LAB_3D.e_t0_m and e[2] < LAB_3D.e_t0_m


def test_bands_monte_carlo_and_linear_agree_and_bracket_the_prediction():
    z = np.linspace(0, 2.0, 30)
    sig = {"V0_m3": 0.004, "e_t0_m": 0.005}
    mc = prediction_band(FIELD, z, sig, n_samples=300, seed=4)
    lin = prediction_band(FIELD, z, sig, method="linear")
    assert np.all(mc.H_lower_m <= mc.H_central_m + 1e-3)
    assert np.all(mc.H_upper_m >= mc.H_central_m - 1e-3)
    width_mc = mc.H_upper_m[-1] - mc.H_lower_m[-1]
    width_lin = lin.H_upper_m[-1] - lin.H_lower_m[-1]
    assert width_mc == pytest.approx(width_lin, rel=0.25)
    assert mc.n_rejected == 0
    # 15-20 % on V0 is the paper's main source of uncertainty: the band is not thin
    assert width_mc / mc.H_central_m[-1] > 0.05


def test_band_refuses_unknown_parameter():
    with pytest.raises(ConfigError, match="V0"):
        prediction_band(LAB_3D, [0.0, 0.1], {"V0_m3": 1e-5})     # LAB_3D has no V0


def test_delta_from_steady_state_round_trip():
    s = cone_state(FIELD)
    est = delta_from_steady_state(s.e_t_inf_m, 49.0, 0.6, alpha_ice=0.32, alpha_dirt=0.2,
                                  phi_tilde=2.4, lambda_W_mK=0.73,
                                  sigmas={"e_t_inf_m": 0.002, "theta_deg": 4.0, "A": 0.1})
    assert est.delta_m == pytest.approx(0.0493, rel=1e-12)
    assert est.h_eff_W_m2K == pytest.approx(0.73 / 0.0493, rel=1e-12)
    assert 0 < est.stderr_m < est.delta_m
    lab = delta_from_steady_state(cone_state(LAB_3D).e_t_inf_m, 23.5, 0.6)
    assert lab.delta_m == pytest.approx(0.0108, rel=1e-12)
    with pytest.raises(ModelDomainError, match="no steady state"):
        delta_from_steady_state(0.02, 49.0, 0.6, alpha_ice=0.2, alpha_dirt=0.9, phi_tilde=5)


def test_thermal_length_fit_recovers_delta():
    rng = np.random.default_rng(0)
    e = np.linspace(0.013, 0.034, 8)
    delta, T_air = 0.0108, 24.6
    # (Ts - 0)/(Ta - Ts) = e/delta  =>  Ts = Ta e / (e + delta)
    Ts = T_air * e / (e + delta) + rng.normal(0, 0.05, e.size)
    fit = fit_thermal_length(e, Ts, T_air)
    assert abs(fit.delta_m - delta) < 3 * fit.delta_stderr_m
    assert 0 < fit.delta_stderr_m < 1e-3
    with pytest.raises(ModelDomainError, match="strictly between"):
        fit_thermal_length(e, Ts + 30, T_air)


def test_temperature_factor_conversion():
    # 14.8 W m-2 K-1 melts 14.8/303e6 m of ice per second per K = 4.22 mm ice/day/K,
    # i.e. h_eff / (334 kJ/kg x 1000 kg/m3) = 3.83 mm w.e./day/K (rho_ice = 907 kg/m3, the
    # density that the paper's L_fus implies)
    tf = float(temperature_factor_mm_we_per_day_K(14.8))
    assert tf == pytest.approx(14.8 / (334e3 * 1000.0) * 86400e3, rel=1e-12)
    assert tf == pytest.approx(3.83, abs=0.005)
    assert float(temperature_factor_as_printed(14.8)) == pytest.approx(tf / 0.907**2, rel=1e-3)


def test_input_uncertainty_of_f_follows_its_inverse_scaling_with_V0():
    # the model uses the volume only as f * V0, so the fitted f scales as 1/V0 exactly:
    # moving V0 by +-sigma moves f by f V0 sigma / (V0^2 - sigma^2)
    from dirtcone.model.fitting import propagate_input_uncertainty

    p = ConeParameters(geometry="3d", R0_m=0.26, e_t0_m=0.10, V0_m3=0.019, theta0_deg=55,
                       theta_deg=49, A=0.6, delta_m=0.0493, alpha_ice=0.32, alpha_dirt=0.20,
                       phi_tilde=2.4, f=1.4)
    z = np.linspace(0.0, 0.8, 40)
    H = cone_curve(p, z).H_m + np.random.default_rng(1).normal(0.0, 1e-3, z.size)
    fit = fit_f(p.replace(f=1.0), z, H)
    prop = propagate_input_uncertainty(fit, z, H, {"V0_m3": 0.004, "delta_m": 0.002,
                                                   "f": 0.3})
    V0, s = 0.019, 0.004
    assert prop.contributions["V0_m3"] == pytest.approx(fit.value * V0 * s / (V0**2 - s**2),
                                                        rel=1e-6)
    assert "f" not in prop.contributions                 # the fitted one is not an input
    assert 0 < prop.contributions["delta_m"] < prop.contributions["V0_m3"]
    assert prop.stderr_total == pytest.approx(np.sqrt(
        fit.stderr**2 + sum(c**2 for c in prop.contributions.values())))
    assert prop.stderr_fit == fit.stderr and not prop.failed


def test_input_uncertainty_records_a_side_where_the_model_has_no_answer():
    from dirtcone.model.fitting import propagate_input_uncertainty

    p = ConeParameters(geometry="2d", R0_m=0.055, e_t0_m=0.01, theta0_deg=36.0,
                       theta_deg=23.5, A=0.6, delta_m=0.0108)
    z = np.linspace(0.0, 0.05, 30)
    fit = fit_theta(p.replace(theta_deg=30.0), z, cone_curve(p, z).H_m)
    prop = propagate_input_uncertainty(fit, z, cone_curve(p, z).H_m, {"A": 0.6})
    assert "A-sigma" in prop.failed                      # A = 0: no cone model
    assert prop.contributions["A"] > 0                   # the other side still counts
