"""The transport model (dirtcone.model.transport): analytic limits, conservation, the slope
singularity, convergence, the errors, and two of the published runs."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from dirtcone.errors import ConfigError
from dirtcone.model.transport import (
    TransportError,
    TransportParameters,
    run_axisymmetric,
    run_raster,
)

PUB = dict(h_c_m=0.08, b_0_m_per_day=0.04)


def _params(**kw):
    base = dict(D_m2_per_day=0.01, h_c_m=0.08, S_c=1.15, b_0_m_per_day=0.04,
                pit_radius_m=0.125, pit_depth_m=0.25)
    base.update(kw)
    return TransportParameters(**base)


def test_pure_melt_without_transport_follows_the_melt_law_exactly():
    p = _params(D_m2_per_day=0.0)
    r = run_axisymmetric(p, outer_radius_m=1.0, t_end_day=5.0, record_dt_day=0.5,
                         keep_profiles=True)
    b_pit = p.b_0_m_per_day * p.h_c_m / (p.h_c_m + p.pit_depth_m)
    # the debris does not move: H grows at (b_0 - b_pit), the apex ice sinks at b_pit
    np.testing.assert_allclose(r.H_m, (p.b_0_m_per_day - b_pit) * r.t_day, rtol=1e-12,
                               atol=1e-14)
    np.testing.assert_allclose(r.e_t_m, p.pit_depth_m, rtol=0, atol=0)
    np.testing.assert_allclose(r.ice_height_m, -p.pit_depth_m + (p.b_0_m_per_day - b_pit)
                               * r.t_day, rtol=1e-12, atol=1e-14)
    assert r.s_final_m[-1] == pytest.approx(-p.b_0_m_per_day * 5.0, rel=1e-13)


def _gaussian_run(dx, t_end=2.0, D=0.01):
    """Linear diffusion of a low bump on a thick, fully mobile layer (h >> h_c, S << S_c,
    negligible melt): dh/dt = D lap h, whose 2D Gaussian solution is exact."""
    L = 1.5
    n = round(L / dx)
    r_c = (np.arange(n) + 0.5) * dx
    sig2_0 = 0.1 ** 2
    amp = 0.01
    h0 = 1.0 + amp * np.exp(-r_c ** 2 / (2 * sig2_0))
    p = TransportParameters(D, 1e-4, 1e6, 1e-12, 0.1, 0.5)
    run = run_axisymmetric(p, dx_m=dx, dt_day=0.01, outer_radius_m=L, s0_m=np.zeros(n),
                           h0_m=h0, t_end_day=t_end, record_dt_day=0.01, keep_profiles=True)
    sig2 = sig2_0 + 2 * D * t_end
    exact = 1.0 + amp * sig2_0 / sig2 * np.exp(-r_c ** 2 / (2 * sig2))
    return float(np.max(np.abs(run.h_final_m - exact))), amp


def test_linear_diffusion_limit_matches_the_gaussian_and_converges():
    err_coarse, amp = _gaussian_run(0.02)
    err_fine, _ = _gaussian_run(0.01)
    assert err_coarse < 0.01 * amp
    assert err_fine < 0.5 * err_coarse        # at least first order (finite volume: ~2nd)


@pytest.mark.parametrize("D,Sc,b0", [(0.01, 1.15, 0.04), (0.001, 0.9, 0.06)])
def test_debris_volume_is_conserved_to_rounding(D, Sc, b0):
    p = _params(D_m2_per_day=D, S_c=Sc, b_0_m_per_day=b0, pit_radius_m=0.25,
                pit_depth_m=0.5)
    r = run_axisymmetric(p, t_end_day=30.0)
    v0 = math.pi * 0.25 ** 2 * 0.5
    assert r.volume_m3[0] == pytest.approx(v0, rel=1e-12)
    np.testing.assert_allclose(r.volume_m3, v0, rtol=1e-12)
    assert r.max_slope_ratio < 1.0


def test_raster_conserves_volume_and_melts_exactly_without_transport():
    p = _params(D_m2_per_day=0.0, pit_radius_m=0.1)
    r = run_raster(p, half_width_m=0.3, t_max_day=2.0)
    b_pit = p.b_0_m_per_day * p.h_c_m / (p.h_c_m + p.pit_depth_m)
    np.testing.assert_allclose(r.H_m, (p.b_0_m_per_day - b_pit) * r.t_day, rtol=1e-9,
                               atol=1e-12)
    q = _params(pit_radius_m=0.1)
    rr = run_raster(q, half_width_m=0.6, t_max_day=3.0)
    np.testing.assert_allclose(rr.volume_m3, rr.volume_m3[0], rtol=1e-12)


def test_slopes_near_the_critical_slope_stay_stable_and_the_limiter_is_reported():
    # a steep ridge of debris on flat ice, its flanks at 0.95 S_c
    dx, L = 0.01, 1.0
    n = round(L / dx)
    r_c = (np.arange(n) + 0.5) * dx
    Sc = 1.0
    h0 = np.clip(0.3 - 0.95 * Sc * np.abs(r_c - 0.3), 0.0, None)
    p = TransportParameters(0.01, 0.08, Sc, 0.04, 0.3, 0.3)
    r = run_axisymmetric(p, dx_m=dx, outer_radius_m=L, s0_m=np.zeros(n), h0_m=h0,
                         t_end_day=1.0, record_dt_day=0.01, keep_profiles=True)
    assert np.all(np.isfinite(r.h_final_m)) and r.h_final_m.min() > -1e-12
    assert r.max_slope_ratio < 1.0 and r.n_capped == 0
    np.testing.assert_allclose(r.volume_m3, r.volume_m3[0], rtol=1e-12)
    capped = run_axisymmetric(p, dx_m=dx, outer_radius_m=L, s0_m=np.zeros(n), h0_m=h0,
                              t_end_day=0.2, slope_cap=0.5, record_dt_day=0.01)
    assert capped.n_capped > 0
    np.testing.assert_allclose(capped.volume_m3, capped.volume_m3[0], rtol=1e-12)


def test_halving_dx_converges():
    p = _params()
    H = [run_axisymmetric(p, dx_m=dx).H_max_m for dx in (0.05, 0.025, 0.0125)]
    assert abs(H[2] - H[1]) < abs(H[1] - H[0])


@pytest.mark.parametrize("key,kw", [("S_c", {"S_c": 0.0}), ("S_c", {"S_c": -1.0}),
                                    ("D_m2_per_day", {"D_m2_per_day": -0.01}),
                                    ("h_c_m", {"h_c_m": 0.0}),
                                    ("pit_depth_m", {"pit_depth_m": 0.005})])
def test_bad_parameters_name_the_key(key, kw):
    with pytest.raises(TransportError, match=key) as info:
        _params(**kw)
    assert isinstance(info.value, ConfigError)


def test_an_initial_slope_at_the_critical_slope_is_refused():
    p = _params(S_c=0.5)
    n = 40
    h0 = np.zeros(n)
    h0[:10] = 0.1            # a step of 0.1 m over one 0.025 m ring: slope 4 > S_c
    with pytest.raises(TransportError, match="S_c"):
        run_axisymmetric(p, outer_radius_m=1.0, s0_m=np.zeros(n), h0_m=h0)


def _row(ref, table, number):
    cols = ref[table]["columns"]
    for row in ref[table]["rows"]:
        if row[0] == number:
            return dict(zip(cols, row, strict=True))
    raise KeyError(number)


@pytest.mark.parametrize("table,number", [("volume_runs", 1), ("ell_runs_Sc_14", 21)])
def test_published_runs_agree(shared_dir, table, number):
    with open(shared_dir / "reference" / "strickland_covington_2024.toml", "rb") as fh:
        ref = tomllib.load(fh)
    d = _row(ref, table, number)
    p = TransportParameters(d["D"], d["h_c"], d["S_c"], d["b_0"], d["debris_radius"],
                            d["debris_depth"])
    r = run_axisymmetric(p)
    assert r.stopped
    assert r.H_max_m == pytest.approx(d["cone_height"], rel=0.03)
    assert r.duration_day == pytest.approx(d["days"], rel=0.05)
