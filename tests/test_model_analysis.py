"""One cone analysis for every caller: analyse_cone and its record."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dirtcone.errors import ConfigError
from dirtcone.model.analysis import (
    FIT_ALIASES,
    ConeAnalysis,
    ConeObservations,
    ConeSpec,
    analyse_cone,
    cone_spec_from_mapping,
    fit_name,
    observed_zmax_m,
)
from dirtcone.model.cone import ConeParameters, cone_curve
from dirtcone.model.fitting import fit_parameter, prediction_band, propagate_input_uncertainty

LAB = ConeParameters(geometry="3d", R0_m=0.064, e_t0_m=0.012, theta0_deg=36.0, theta_deg=23.5,
                     A=0.6, delta_m=0.0108)


def _obs(seed=3):
    c = cone_curve(LAB, np.linspace(0, 0.08, 25))
    rng = np.random.default_rng(seed)
    return ConeObservations(c.z_ice_m, c.H_m + rng.normal(0, 3e-4, c.z_ice_m.size))


def test_analyse_cone_is_fit_then_curve_then_propagation_then_band():
    obs = _obs()
    sig = {"e_t0_m": 0.001, "alpha_ice": 0.01}       # alpha_ice: not set by this cone
    a = analyse_cone(LAB.replace(theta_deg=30.0), obs=obs, fit="theta", sigmas=sig,
                     n_points=101, band_samples=50, propagate_inputs=True)
    fit = fit_parameter(LAB.replace(theta_deg=30.0), "theta_deg", obs.z_ice_m, obs.H_m)
    assert a.fit.value == fit.value and a.params.theta_deg == fit.value
    curve = cone_curve(fit.params, zmax_m=1.1 * 0.08, n_points=101)
    np.testing.assert_array_equal(a.curve.H_m, curve.H_m)
    prop = propagate_input_uncertainty(fit, obs.z_ice_m, obs.H_m, {"e_t0_m": 0.001})
    assert a.fit_record["stderr"] == prop.stderr_total
    assert a.fit_record["stderr_fit"] == fit.stderr
    # the band: the inputs the cone sets, and the fit's own error
    assert a.band_sigmas == {"e_t0_m": 0.001, "theta_deg": fit.stderr}
    band = prediction_band(fit.params, curve.z_ice_m, a.band_sigmas, n_samples=50, seed=0)
    np.testing.assert_array_equal(a.band.H_upper_m, band.H_upper_m)


def test_the_curve_range_rule_is_one():
    assert observed_zmax_m([0.0, 0.02]) == 0.05           # at least 5 cm
    assert observed_zmax_m([0.0, 1.0]) == pytest.approx(1.1)
    assert observed_zmax_m([0.0, 1.0], zmax_m=3.0) == 3.0


def test_fit_aliases_are_one_table():
    assert fit_name("theta") == "theta_deg" and fit_name("f") == "f"
    assert fit_name("none") is None and FIT_ALIASES["delta"] == "delta_m"
    with pytest.raises(ConfigError, match="fit"):
        fit_name("thetaa")


def test_the_analysis_record_round_trips_through_json():
    a = analyse_cone(LAB, obs=_obs(), fit="theta", sigmas={"e_t0_m": 0.001},
                     band_samples=30, n_points=51)
    doc = json.loads(json.dumps(a.to_dict()))
    b = ConeAnalysis.from_dict(doc)
    for k in ("z_ice_m", "h_m", "e_t_m", "H_m"):
        np.testing.assert_array_equal(getattr(b.curve, k), getattr(a.curve, k))
    assert list(b.curve.regime) == list(a.curve.regime)
    np.testing.assert_array_equal(b.band.H_lower_m, a.band.H_lower_m)
    assert b.summary() == a.summary()
    assert b.fit_record == a.fit_record


def test_a_band_the_model_cannot_draw_is_noted_when_asked():
    wide = {"e_t0_m": 0.05, "V0_m3": 1.0}
    p = LAB.replace(V0_m3=2e-5)
    with pytest.raises(Exception, match="Monte Carlo draws had no model answer"):
        analyse_cone(p, sigmas=wide, band_samples=40)
    a = analyse_cone(p, sigmas=wide, band_samples=40, band_errors="note")
    assert a.band is None and "no uncertainty band drawn" in a.notes[0]


def test_a_cone_entry_merges_defaults_entry_and_overrides():
    spec = cone_spec_from_mapping(
        {"geometry": "3d", "theta_deg": 49.0, "A": 0.6, "delta_m": 0.05, "theta0_deg": 55.0,
         "sigma": {"V0_m3": 0.001}},
        {"name": "c", "R0_m": 0.24, "e_t0_m": 0.045, "sigma": {"e_t0_m": 0.002}},
        where="test", overrides={"f": 1.4})
    assert isinstance(spec, ConeSpec) and spec.f == 1.4 and spec.name == "c"
    assert dict(spec.sigma) == {"V0_m3": 0.001, "e_t0_m": 0.002}
    with pytest.raises(ConfigError, match=r"sigma\.R0_mx"):
        cone_spec_from_mapping({}, {"geometry": "3d", "e_t0_m": 0.05, "theta_deg": 40,
                                    "A": 0.6, "delta_m": 0.05, "V0_m3": 0.01,
                                    "sigma": {"R0_mx": 0.01}}, where="test")
