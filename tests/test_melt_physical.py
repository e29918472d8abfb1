"""Physical bounds of the melt fit, the measured albedo against the fitted one, and what
``auto`` does with a fit at a bound."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from dirtcone.errors import ModelDomainError
from dirtcone.model.melt import (
    MeltForcing,
    ice_height_m,
    measured_albedo,
    net_flux_W_m2,
    parse_model,
)
from dirtcone.model.melt_fit import _BOUNDS, albedo_check, fit_melt
from dirtcone.model.melt_select import select_melt_model
from dirtcone.weather.synthetic import synthetic_station, truth_forcing


@pytest.fixture(scope="module")
def synth():
    st = synthetic_station(seed=11, days=12.0)
    return truth_forcing(st, station_altitude_m=2600.0, site_altitude_m=2000.0)


def _hourly(forcing):
    t = np.arange(3600.0, forcing.edges_s[-1], 3600.0)
    hour = (t / 3600.0) % 24
    return t[(hour >= 4) & (hour <= 20)]


def test_wind_fit_keeps_h_of_u_non_negative_over_the_observed_winds(synth):
    forcing, _ = synth
    t = _hourly(forcing)
    # an unphysical truth: h(u) = -6 + 3 u is negative below 2 m/s
    z = ice_height_m(parse_model("wind"), forcing, [0.35, -6.0, 3.0], t)
    fit = fit_melt("wind", forcing, t, z, uncertainty="covariance")
    h0, beta = fit.param("h0_W_m2K")[0], fit.param("beta_J_m3K")[0]
    u_lo, u_hi = fit.wind_range_m_s
    assert u_lo < 2.0 < u_hi
    assert h0 + beta * u_lo >= -1e-9 and h0 + beta * u_hi >= 0 and beta >= 0
    assert "h0_W_m2K" in fit.at_bound and not fit.physical
    assert any("lowest observed wind" in w and "physical lower bound 0" in w
               for w in fit.warnings)


def test_a_physical_truth_is_inside_the_bounds(synth):
    forcing, _ = synth
    t = _hourly(forcing)
    z = ice_height_m(parse_model("wind"), forcing, [0.32, 3.2, 2.5], t)
    fit = fit_melt("wind", forcing, t, z, uncertainty="covariance")
    assert fit.physical and fit.at_bound == ()
    np.testing.assert_allclose(fit.values, [0.32, 3.2, 2.5], rtol=1e-5)
    assert _BOUNDS["beta_J_m3K"][0] == 0.0 and _BOUNDS["h_eff_W_m2K"][0] == 0.0


def test_auto_excludes_a_fit_at_a_bound_and_says_so(synth):
    forcing, _ = synth
    t = _hourly(forcing)
    # melt beyond what sunshine can give at alpha >= 0 with a time-T exchange: an extra
    # constant flux that only the constant-T form (via h_eff <T>) can absorb
    q_extra = 120.0
    z = ice_height_m(parse_model("time-T"), forcing, [0.0, 2.0], t) - q_extra * t / 303e6
    rng = np.random.default_rng(0)
    z = z + rng.normal(0, 0.003, t.size)
    groups = (t // 86400).astype(int)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sel = select_melt_model(forcing, t, z, groups, bootstrap=0,
                                candidates=("constant-T", "time-T", "wind"))
    bound = [f for f in sel.candidates if not f.physical]
    assert bound, [f.at_bound for f in sel.candidates]
    if sel.chosen.physical:
        assert sel.chosen not in bound
        for f in bound:
            assert f"{f.model.name} (" in sel.reason and "at a physical bound" in sel.reason
    else:
        assert "WARNING: every candidate has a parameter at a physical bound" in sel.reason


def test_measured_albedo_and_its_check(synth):
    forcing, _ = synth
    t = _hourly(forcing)
    value, se, days = measured_albedo(forcing, t[0], t[-1])
    assert value == pytest.approx(0.25, abs=1e-9)   # the synthetic station's surface
    assert days >= 11 and se < 1e-6
    z = ice_height_m(parse_model("time-T"), forcing, [0.32, 14.8], t)
    z = z + np.random.default_rng(1).normal(0, 0.002, t.size)
    fit = fit_melt("time-T", forcing, t, z, uncertainty="covariance")
    msg = albedo_check(fit, value, se)
    assert msg is not None and "differs from the albedo the station measures" in msg
    assert albedo_check(fit, fit.param("alpha_ice")[0] + 2 * fit.param("alpha_ice")[1],
                        0.0) is None
    night = MeltForcing(edges_s=np.arange(5) * 600.0, shortwave_W_m2=np.zeros(4),
                        air_temperature_C=np.ones(4), upwelling_shortwave_W_m2=np.zeros(4))
    with pytest.raises(ModelDomainError, match="no interval with SW_in above 50"):
        measured_albedo(night, 0.0, 2400.0)


def test_fixed_measured_albedo_is_an_auto_candidate(synth):
    forcing, _ = synth
    t = _hourly(forcing)
    # a truth whose alpha_ice is the station's albedo: the measured-albedo form fits it
    # with one parameter less
    net = forcing.shortwave_W_m2 - forcing.upwelling_shortwave_W_m2
    z = ice_height_m(parse_model("time-T+measured-albedo"), forcing, [14.8], t)
    z = z + np.random.default_rng(2).normal(0, 0.003, t.size)
    groups = (t // 86400).astype(int)
    sel = select_melt_model(forcing, t, z, groups, bootstrap=0)
    names = [f.model.name for f in sel.candidates]
    assert "time-T+measured-albedo" in names and "constant-T+measured-albedo" in names
    assert sel.chosen.model.measured_albedo, sel.reason
    assert net.min() >= 0
    q = net_flux_W_m2(parse_model("time-T+measured-albedo"), forcing, [14.8])
    assert q.shape == net.shape
