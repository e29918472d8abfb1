"""One interface to both theories (dirtcone.model.theories) and the tests that tell them
apart (dirtcone.model.theory_tests)."""

from __future__ import annotations

import numpy as np
import pytest

from dirtcone.errors import ConfigError
from dirtcone.model import theory_tests as tt
from dirtcone.model.cone import ConeParameters, cone_curve, default_zmax_m
from dirtcone.model.theories import (
    fit_transport,
    paper_result,
    transport_H_of_z,
    transport_result,
)
from dirtcone.model.transport import TransportParameters

PILE = ConeParameters(geometry="3d", e_t0_m=0.3, V0_m3=np.pi * 0.3 ** 2 * 0.3,
                      theta_deg=30.0, A=0.6, delta_m=0.08)
TRANSPORT = TransportParameters(0.01, 0.08, 1.15, 0.04, 0.125, 0.25)


def test_paper_result_is_the_cone_curve_unchanged():
    z = np.linspace(0, 1.0, 50)
    res = paper_result(PILE, z, v_ice_m_per_day=0.04)
    c = cone_curve(PILE, z)
    np.testing.assert_array_equal(res.H_m, c.H_m)
    np.testing.assert_array_equal(res.e_t_m, c.e_t_m)
    np.testing.assert_allclose(res.t_day, z / 0.04)
    gained = paper_result(PILE, z, height_gained=True)
    np.testing.assert_allclose(gained.H_m, c.H_m - PILE.e_t0_m)


def test_transport_result_carries_the_run():
    res = transport_result(TRANSPORT)
    assert res.theory == "transport"
    assert res.end_z_ice_m == pytest.approx(0.04 * res.t_day[-1], abs=0.04 * 0.01)
    assert res.e_t_m[-1] <= 0.01 + 1e-12 and res.H_m[0] == 0.0


def test_fit_transport_recovers_D_from_its_own_series():
    z = np.linspace(0.0, 0.6, 40)
    truth = TransportParameters(0.004, 0.08, 1.15, 0.04, 0.125, 0.25)
    H = transport_H_of_z(truth, z, dx_m=0.05)
    start = TransportParameters(0.0015, 0.08, 1.15, 0.04, 0.125, 0.25)
    fit = fit_transport(start, z, H, names=("D_m2_per_day",), dx_m=0.05)
    assert fit.values[0] == pytest.approx(0.004, rel=0.01)
    assert fit.rmse_m < 1e-3


def test_fit_transport_refuses_an_unknown_parameter():
    with pytest.raises(ConfigError, match="b_0"):
        fit_transport(TRANSPORT, [0, 0.1, 0.2], [0, 0.01, 0.02], names=("b_0_m_per_day",))


def test_T1_collapse_holds_for_the_paper_model_and_fails_for_transport():
    rng = np.random.default_rng(3)
    z = np.linspace(0, 0.8, 60)
    H = cone_curve(PILE, z).H_m
    wrong = sum(tt.t1_melt_rate_collapse(z, H + rng.normal(0, 0.005, z.size), z,
                                         H + rng.normal(0, 0.005, z.size),
                                         sigma_H_m=0.005).rejects_null for _ in range(100))
    assert wrong <= 12          # alpha = 0.05: 5 expected, 12 is beyond 3 sigma
    slow = transport_result(TransportParameters(0.005, 0.08, 1.15, 0.02, 0.25, 0.25),
                            record_dt_day=0.1)
    fast = transport_result(TransportParameters(0.005, 0.08, 1.15, 0.06, 0.25, 0.25),
                            record_dt_day=0.1)
    b = tt.t1_melt_rate_collapse(slow.z_ice_m, slow.H_m, fast.z_ice_m, fast.H_m,
                                 sigma_H_m=0.005)
    assert b.favours == "transport"


def test_T2_detects_a_trend_and_not_a_constant():
    v = np.array([0.02, 0.03, 0.04, 0.05, 0.06])
    assert tt.t2_angle_vs_melt_rate(v, [30, 30.5, 29.6, 30.2, 29.9],
                                    sigma_theta_deg=2.0).favours == "paper"
    assert tt.t2_angle_vs_melt_rate(v, [20, 24, 27, 29, 31],
                                    sigma_theta_deg=1.0).favours == "transport"


def test_T3_and_T4_on_noise_free_series_of_each_theory():
    z = np.linspace(0, 1.5 * default_zmax_m(PILE), 120)    # into the steady state
    c = cone_curve(PILE, z)
    assert tt.t3_end_state(z, c.e_t_m, sigma_e_m=0.002).favours == "paper"
    assert tt.t4_apex_melt_law(z, c.h_m, c.e_t_m, sigma_h_m=0.002).favours == "paper"
    r = transport_result(TransportParameters(0.005, 0.08, 1.15, 0.04, 0.25, 0.5),
                         record_dt_day=0.5)
    assert tt.t3_end_state(r.z_ice_m, r.e_t_m, sigma_e_m=0.002).favours == "transport"
    t4 = tt.t4_apex_melt_law(r.z_ice_m, r.h_m, r.e_t_m, sigma_h_m=0.002)
    assert t4.favours == "transport"
