"""The cone-growth model (Sec. IV and appendix): equations, identities, limits, failures."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dirtcone.errors import ConfigError, DirtconeError, ModelDomainError
from dirtcone.model import geometry as geo
from dirtcone.model.cone import (
    ConeParameters,
    cone_curve,
    cone_state,
    e_t_of_z_exact,
    growth_rate,
    z_of_e_t,
)
from dirtcone.model.insulation import solar_factor, vt0_over_vice_lab, vt0_over_vice_solar

LAB_2D = dict(geometry="2d", R0_m=0.055, e_t0_m=0.010, theta0_deg=36.0, theta_deg=23.5,
              A=0.6, delta_m=0.0108)
FIELD_CONE2 = dict(geometry="3d", R0_m=0.26, e_t0_m=0.10, theta0_deg=55.0, theta_deg=49.0,
                   A=0.6, delta_m=0.73 / 14.8, V0_m3=0.019, alpha_ice=0.32, alpha_dirt=0.20,
                   phi_tilde=2.4, f=1.4)


def test_initial_volumes_by_hand():
    th0 = math.radians(55.0)
    top = 0.24 - 0.045 / math.tan(th0)
    by_hand = math.pi / 3 * math.tan(th0) * (0.24**3 - top**3)
    assert geo.initial_volume_3d(0.24, 0.045, th0) == pytest.approx(by_hand, rel=1e-14)
    assert by_hand == pytest.approx(0.00712, abs=5e-5)          # Table I: 7 +- 1 L
    # 2D: the whole trapezoid, base 2 R0 and top 2 (R0 - e/tan theta0)
    th0 = math.radians(36.0)
    area = 0.5 * (2 * 0.055 + 2 * (0.055 - 0.01 / math.tan(th0))) * 0.01
    assert geo.initial_volume_2d(0.055, 0.01, th0) == pytest.approx(area, rel=1e-14)


def test_h1_matches_the_papers_closed_forms():
    th, th0, A, R0, e0 = math.radians(23.5), math.radians(36.0), 0.6, 0.055, 0.01
    V0 = geo.initial_volume_2d(R0, e0, th0)
    eq18 = (R0 - e0 / (2 * math.tan(th0))) * math.sin(th) / A - e0 / 2
    assert geo.h1_m("2d", V0, e0, th, A) == pytest.approx(eq18, rel=1e-13)
    V0 = geo.initial_volume_3d(R0, e0, th0)
    eq19 = math.sqrt(V0 * math.sin(th) * math.tan(th) / (A * math.pi * e0)) - e0 / 2
    assert geo.h1_m("3d", V0, e0, th, A) == pytest.approx(eq19, rel=1e-13)
    # h1 is where a cone holds the whole volume with e_t0 on top
    h1 = geo.h1_m("3d", V0, e0, th, A)
    assert geo.cone_volume_3d(h1, e0, th, A) == pytest.approx(V0, rel=1e-13)


def test_insulation_and_steady_state_by_hand():
    p = ConeParameters(**LAB_2D)
    s = cone_state(p)
    assert s.vt0_over_vice == pytest.approx(1 / (1 + 0.010 / 0.0108), rel=1e-14)
    assert s.e_t_inf_m == pytest.approx(0.0108 * (1 / math.cos(math.radians(23.5)) - 1) / 0.6,
                                        rel=1e-13)
    assert s.z1_m == pytest.approx(s.h1_m / (1 - s.vt0_over_vice), rel=1e-14)
    # field: Eq. (7) and the steady state of Eq. (8)
    q = ConeParameters(**FIELD_CONE2)
    sq = cone_state(q)
    ratio = 1 / (1 + 0.10 / (0.73 / 14.8)) * (1 + 0.8 * 2.4) / (1 + 0.68 * 2.4)
    assert sq.vt0_over_vice == pytest.approx(ratio, rel=1e-13)
    c = math.cos(math.radians(49.0))
    K = (1 + 0.8 * 2.4 * c) / (1 + 0.68 * 2.4) / c
    assert sq.e_t_inf_m == pytest.approx((0.73 / 14.8) * (K - 1) / 0.6, rel=1e-13)
    assert float(growth_rate(q, sq.e_t_inf_m)) == pytest.approx(0.0, abs=1e-14)
    assert float(vt0_over_vice_solar(0.1, 0.73 / 14.8, 0.2, 0.32, 2.4)) == pytest.approx(ratio)


@pytest.mark.parametrize("geometry", ["2d", "3d"])
@pytest.mark.parametrize("method", ["exact", "ode"])
def test_volume_is_conserved_along_the_curve(geometry, method):
    p = ConeParameters(**{**LAB_2D, "geometry": geometry})
    c = cone_curve(p, method=method, rtol=1e-11)
    cone = c.z_ice_m >= c.state.z1_m
    V = geo.cone_volume(geometry, c.h_m[cone], c.e_t_m[cone], p.theta_rad, p.A)
    np.testing.assert_allclose(V, c.state.V_m3, rtol=1e-12)
    assert np.all(c.regime[~cone] == "transition")


def test_absolute_height_and_transition_slope():
    p = ConeParameters(**LAB_2D)
    c = cone_curve(p)
    s = c.state
    assert c.H_m[0] == pytest.approx(p.e_t0_m)          # H = h + e_t, = e_t0 at z = 0
    tr = c.z_ice_m < s.z1_m
    Bi = p.e_t0_m / p.delta_m
    np.testing.assert_allclose(c.H_m[tr] - p.e_t0_m, Bi / (1 + Bi) * c.z_ice_m[tr],
                               rtol=1e-13, atol=1e-16)   # Eq. (4): the height gained
    np.testing.assert_allclose(c.H_m, c.h_m + c.e_t_m, rtol=0, atol=1e-15)


@pytest.mark.parametrize("params", [LAB_2D, {**LAB_2D, "geometry": "3d"}, FIELD_CONE2])
def test_exact_solution_satisfies_the_growth_law(params):
    p = ConeParameters(**params)
    s = cone_state(p)
    z = np.linspace(s.z1_m * 1.01, 6 * s.z1_m, 50)
    e = e_t_of_z_exact(p, z)
    eps = 1e-5 * z

    def h_at(zz):
        return geo.h_of_e_t(p.geometry, e_t_of_z_exact(p, zz), s.k_volume)

    dh_dz = (h_at(z + eps) - h_at(z - eps)) / (2 * eps)      # central difference
    np.testing.assert_allclose(dh_dz, growth_rate(p, e), rtol=1e-7, atol=1e-9)
    # round trip z(e(z)) = z
    np.testing.assert_allclose(z_of_e_t(p, e), z, rtol=1e-12)


@pytest.mark.parametrize("params", [LAB_2D, {**LAB_2D, "geometry": "3d"}, FIELD_CONE2])
def test_exact_and_ode_agree_and_the_ode_converges(params):
    p = ConeParameters(**params)
    exact = cone_curve(p)
    errs = []
    for rtol in (1e-4, 1e-7, 1e-10):
        ode = cone_curve(p, exact.z_ice_m, method="ode-RK45", rtol=rtol)
        errs.append(np.max(np.abs(ode.H_m / exact.H_m - 1)))
    assert errs[2] < 1e-8
    assert errs[0] > errs[1] > errs[2]


def test_exact_integral_against_independent_quadrature():
    from scipy.integrate import quad

    p = ConeParameters(**FIELD_CONE2)
    s = cone_state(p)
    for e in (0.09, 0.05, 0.03, 0.026):
        def dz_de(x):
            dh_de = -s.k_volume / (2 * x**1.5) - 0.5
            return dh_de / float(growth_rate(p, x, s))
        ref = s.z1_m + quad(dz_de, p.e_t0_m, e, epsabs=0, epsrel=1e-13, limit=200)[0]
        assert float(z_of_e_t(p, np.array([e]))[0]) == pytest.approx(ref, rel=1e-10)


def test_near_steady_state_and_z95():
    p = ConeParameters(**FIELD_CONE2)
    s = cone_state(p)
    c = cone_curve(p, np.array([s.z95_m, 50.0, 500.0]))
    assert c.H_m[0] == pytest.approx(0.95 * s.H_inf_m, rel=1e-10)
    assert c.H_m[2] == pytest.approx(s.H_inf_m, rel=1e-9)
    assert c.regime[2] == "steady"
    assert np.all(np.diff(cone_curve(p, zmax_m=20).H_m) >= -1e-15)   # grows monotonically


# ---------------------------------------------------------------------------- limits

def test_bi_to_zero_gives_no_cone():
    z = np.array([0.0, 0.5, 1.0])
    prev = None
    for delta in (1.0, 1e2, 1e4):
        p = ConeParameters(**{**LAB_2D, "delta_m": delta})
        s = cone_state(p)
        assert s.outcome in ("grows", "shrinks")       # e_t,inf = delta (K-1)/A grows too
        if prev is not None:
            assert s.z1_m > prev
        prev = s.z1_m
        H = cone_curve(p, z).H_m
        assert np.all(np.abs(H - p.e_t0_m) <= 1.0 * p.e_t0_m / delta + 1e-15)
    s = cone_state(ConeParameters(**{**LAB_2D, "delta_m": 1e15}))
    assert s.outcome == "no-cone" and "too small" in s.note and s.z1_m is None


def test_no_sun_is_the_lab_model():
    lab = ConeParameters(**{**FIELD_CONE2, "alpha_ice": None, "alpha_dirt": None,
                            "phi_tilde": None})
    nosun = ConeParameters(**{**FIELD_CONE2, "phi_tilde": 0.0})
    a, b = cone_curve(lab), cone_curve(nosun, cone_curve(lab).z_ice_m)
    np.testing.assert_allclose(a.H_m, b.H_m, rtol=1e-14)
    assert cone_state(lab).e_t_inf_m == pytest.approx(cone_state(nosun).e_t_inf_m, rel=1e-14)
    assert float(solar_factor(0.3, 0.5, 0.0)) == 1.0
    assert float(vt0_over_vice_lab(0.1, 0.1)) == 0.5


# ---------------------------------------------------------------------------- failures

def test_no_steady_state_when_bright_dirt_in_the_sun():
    # alpha_dirt > alpha_ice: K < 1, growth never stops
    p = ConeParameters(**{**FIELD_CONE2, "alpha_dirt": 0.9, "alpha_ice": 0.2, "phi_tilde": 5})
    s = cone_state(p)
    assert s.K < 1 and s.e_t_inf_m is None and s.H_inf_m is None and s.z95_m is None
    assert s.outcome == "grows" and "no steady state" in s.note
    c = cone_curve(p, zmax_m=100.0)
    assert np.all(np.isfinite(c.H_m)) and np.all(np.diff(c.H_m) > 0)
    # the growth rate tends to 1 - K
    late = np.gradient(c.h_m, c.z_ice_m)[-5:]
    np.testing.assert_allclose(late, 1 - s.K, rtol=0.05)


def test_thin_dark_layer_melts_faster_no_cone():
    p = ConeParameters(**{**FIELD_CONE2, "e_t0_m": 0.002, "alpha_dirt": 0.05})
    s = cone_state(p)
    assert s.vt0_over_vice > 1 and s.outcome == "no-cone" and "critical thickness" in s.note
    c = cone_curve(p, np.linspace(0, 1, 11))
    assert np.all(c.regime == "no-cone") and np.all(np.diff(c.H_m) < 0)
    assert np.all(np.isfinite(c.H_m))


def test_pile_thinner_than_steady_state_shrinks():
    p = ConeParameters(**{**LAB_2D, "e_t0_m": 0.001, "R0_m": 0.2})
    s = cone_state(p)
    assert s.outcome == "shrinks" and p.e_t0_m < s.e_t_inf_m
    c = cone_curve(p, zmax_m=200 * s.z1_m, n_points=2001)
    after = c.z_ice_m >= s.z1_m
    assert np.all(np.diff(c.H_m[after]) <= 1e-15)            # loses height after z1
    assert c.H_m[-1] == pytest.approx(s.H_inf_m, rel=1e-3)
    assert np.all(np.diff(c.e_t_m[after]) >= -1e-15)         # e_t thickens
    assert cone_curve(p, np.array([s.z_settle_m])).H_m[0] == pytest.approx(1.05 * s.H_inf_m)
    assert cone_curve(p, np.array([s.z95_m])).H_m[0] == pytest.approx(0.95 * s.H_inf_m)


@pytest.mark.parametrize("theta", [0.0, 90.0, -5.0, 120.0, math.nan])
def test_theta_outside_0_90_is_a_clear_error(theta):
    with pytest.raises(ConfigError, match="theta_deg"):
        ConeParameters(**{**LAB_2D, "theta_deg": theta})


def test_theta_near_the_limits_answers_or_says_why():
    p = ConeParameters(**{**LAB_2D, "theta_deg": 89.9})
    c = cone_curve(p)
    assert np.all(np.isfinite(c.H_m)) and c.state.outcome == "shrinks"
    with pytest.raises(ModelDomainError, match="too little dirt for a cone"):
        cone_state(ConeParameters(**{**LAB_2D, "theta_deg": 0.01}))


def test_pile_too_thin_for_a_trapezoid():
    with pytest.raises(ModelDomainError, match=r"R0 = 0.01 m is too small.*e_t0/tan"):
        cone_state(ConeParameters(**{**LAB_2D, "R0_m": 0.01}))


def test_partial_solar_parameters_are_named():
    with pytest.raises(ConfigError, match="phi_tilde"):
        ConeParameters(**{**FIELD_CONE2, "phi_tilde": None})
    with pytest.raises(ConfigError, match="V0_m3: give V0_m3, or R0_m and theta0_deg"):
        ConeParameters(**{**LAB_2D, "R0_m": None})


def test_cubic_root_is_robust_everywhere():
    h = np.concatenate([-np.logspace(-8, 3, 200), [0.0], np.logspace(-12, 8, 300)])
    for D in (1e-6, 0.01, 3.0):
        e = geo.e_t_of_h("3d", h, D)
        x = np.sqrt(e)
        assert np.all(e > 0) and np.all(np.isfinite(e))
        # backward error of the cubic x^3 + 2 h x - 2 D = 0, relative to its terms
        resid = np.abs(x**3 + 2 * h * x - 2 * D)
        assert np.max(resid / (x**3 + 2 * np.abs(h) * x + 2 * D)) < 4e-16
        pos = h >= 0                  # there the volume identity itself is well conditioned
        np.testing.assert_allclose(x[pos] * (h[pos] + e[pos] / 2), D, rtol=1e-13)
    e2 = geo.e_t_of_h("2d", h, 0.01)
    resid = np.abs(e2 * e2 / 2 + h * e2 - 0.01)
    assert np.max(resid / (e2 * e2 / 2 + np.abs(h) * e2 + 0.01)) < 4e-16


# ---------------------------------------------------------------------------- property test

physical = st.fixed_dictionaries({
    "geometry": st.sampled_from(["2d", "3d"]),
    "R0_m": st.floats(0.02, 1.0),
    "e_t0_m": st.floats(0.001, 0.2),
    "theta0_deg": st.floats(20.0, 70.0),
    "theta_deg": st.floats(5.0, 60.0),
    "A": st.floats(0.4, 0.8),
    "delta_m": st.floats(0.005, 0.2),
    "f": st.floats(1.0, 2.0),
    "sun": st.booleans(),
    "alpha_ice": st.floats(0.1, 0.6),
    "alpha_dirt": st.floats(0.05, 0.6),
    "phi_tilde": st.floats(0.0, 5.0),
})


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(physical)
def test_property_curve_is_sane_or_the_model_says_why(d):
    sun = d.pop("sun")
    if not sun:
        d.update(alpha_ice=None, alpha_dirt=None, phi_tilde=None)
    try:
        p = ConeParameters(**d)
        c = cone_curve(p, n_points=101)
    except DirtconeError as exc:
        assert str(exc)                      # a clear message, never a crash or NaN
        return
    s = c.state
    assert s.outcome in ("grows", "shrinks", "no-cone")
    for arr in (c.H_m, c.h_m, c.e_t_m):
        assert np.all(np.isfinite(arr))
    assert np.all(c.e_t_m > 0)
    np.testing.assert_allclose(c.H_m, c.h_m + c.e_t_m, atol=1e-12)
    if s.z1_m is not None:
        cone = c.z_ice_m >= s.z1_m
        V = geo.cone_volume(p.geometry, c.h_m[cone], c.e_t_m[cone], p.theta_rad, p.A)
        np.testing.assert_allclose(V, s.V_m3, rtol=1e-9)
        tol = 1e-12 * max(1.0, abs(s.h1_m))
        # the ice cone grows while its cover thins (or the reverse); H = h + e_t follows
        # where the structure is a cone (h > e_t): below that a thinning (thickening)
        # layer can outweigh the ice (see docs/cone_model.md)
        sign = 1.0 if s.outcome == "grows" else -1.0
        assert np.all(sign * np.diff(c.h_m[cone]) >= -tol)
        assert np.all(sign * np.diff(c.e_t_m[cone]) <= tol)
        conelike = cone & (c.h_m > c.e_t_m)
        assert np.all(sign * np.diff(c.H_m[conelike]) >= -tol)
        if s.z_vanish_m is not None:      # the flat layer is held once the ice cone is gone
            gone = c.z_ice_m >= s.z_vanish_m
            assert np.all((c.regime == "no-cone") == gone)
            assert np.all(c.h_m[gone] == 0.0) and np.all(c.e_t_m[gone] == s.e_t_vanish_m)
        assert np.all(c.h_m >= 0.0) or s.outcome == "no-cone"
    if s.H_inf_m is not None and s.z1_m is not None:
        # close to the steady state the inverse z -> e_t still lands on H_inf
        e_near = s.e_t_inf_m + 1e-9 * (p.e_t0_m - s.e_t_inf_m)
        z_near = float(z_of_e_t(p, np.array([e_near]))[0])
        assert math.isfinite(z_near) and z_near > s.z1_m
        far = cone_curve(p, np.array([z_near]))
        H_near = float(geo.h_of_e_t(p.geometry, e_near, s.k_volume)) + e_near
        assert far.H_m[0] == pytest.approx(H_near, rel=1e-7, abs=1e-12)
        assert far.H_m[0] == pytest.approx(s.H_inf_m, rel=1e-4)


# ---------------------------------------------------------------------------- review additions

@pytest.mark.parametrize("geometry", ["2d", "3d"])
@pytest.mark.parametrize("k_minus_1", [-1e-2, -1e-3, -1e-6, 0.0, 1e-6, 1e-3, 1e-2])
def test_series_branch_near_k_equal_1_against_quadrature(geometry, k_minus_1):
    """|p/(a e)| < 0.05 uses the series of psi/chi: check it against quadrature."""
    from scipy.integrate import quad

    # K = (1 + (1-ad) P c)/((1 + (1-ai) P) c); pick alpha_dirt to set K - 1
    theta, ai, P = 30.0, 0.3, 2.0
    c = math.cos(math.radians(theta))
    K = 1.0 + k_minus_1
    ad = 1.0 - (K * c * (1 + (1 - ai) * P) - 1) / (P * c)
    p = ConeParameters(geometry=geometry, R0_m=0.5, e_t0_m=0.3, theta0_deg=40.0,
                       theta_deg=theta, A=0.6, delta_m=0.01, alpha_ice=ai, alpha_dirt=ad,
                       phi_tilde=P)
    s = cone_state(p)
    assert s.K == pytest.approx(K, abs=1e-12)
    for e in (0.25, 0.1, 0.03):
        if s.e_t_inf_m is not None and e <= s.e_t_inf_m:
            continue
        def dz_de(x):
            dh = -s.k_volume / x**2 - 0.5 if geometry == "2d" else \
                -s.k_volume / (2 * x**1.5) - 0.5
            return dh / float(growth_rate(p, x, s))
        ref = s.z1_m + quad(dz_de, p.e_t0_m, e, epsabs=0, epsrel=1e-13, limit=200)[0]
        assert float(z_of_e_t(p, np.array([e]))[0]) == pytest.approx(ref, rel=1e-11)


def test_z95_is_first_reach_and_z_settle_stays_within():
    # a shrinking cone: H first passes 0.95 H_inf in the transition, settles much later
    p = ConeParameters(geometry="3d", e_t0_m=0.01, theta_deg=45.0, A=0.6, delta_m=0.05,
                       V0_m3=0.0005)
    s = cone_state(p)
    assert s.outcome == "shrinks" and s.z95_m < s.z1_m < s.z_settle_m
    c = cone_curve(p, np.array([s.z95_m, s.z_settle_m]))
    assert c.H_m[0] == pytest.approx(0.95 * s.H_inf_m, rel=1e-10)
    assert c.H_m[1] == pytest.approx(1.05 * s.H_inf_m, rel=1e-10)
    dense = cone_curve(p, zmax_m=20 * s.z_settle_m, n_points=20001)
    after = dense.z_ice_m > s.z_settle_m
    assert np.all(np.abs(dense.H_m[after] / s.H_inf_m - 1) <= 0.05 + 1e-12)
    first = dense.z_ice_m[np.argmax(dense.H_m >= 0.95 * s.H_inf_m)]
    assert first == pytest.approx(s.z95_m, abs=dense.z_ice_m[1])
    # a growing cone: the two agree (the paper's "within 5 % at z_ice ~ ...")
    g = cone_state(ConeParameters(**FIELD_CONE2))
    assert g.z95_m == pytest.approx(g.z_settle_m, rel=1e-12)


def test_no_cone_has_no_steady_state_values():
    p = ConeParameters(**{**FIELD_CONE2, "e_t0_m": 0.002, "alpha_dirt": 0.0,
                          "alpha_ice": 0.6, "phi_tilde": 5.0})
    s = cone_state(p)
    assert s.outcome == "no-cone"
    assert s.e_t_inf_m is None and s.H_inf_m is None and s.z95_m is None
    assert s.z_settle_m is None


def test_vanishing_cone_holds_the_flat_layer():
    p = ConeParameters(geometry="2d", e_t0_m=0.005, theta_deg=45.0, A=0.6, delta_m=0.05,
                       V0_m3=0.0003)
    s = cone_state(p)
    assert s.outcome == "shrinks" and s.z_vanish_m is not None and s.H_inf_m is None
    c = cone_curve(p)
    assert c.z_ice_m[-1] == pytest.approx(1.2 * s.z_vanish_m)      # default range
    assert np.all(c.h_m >= 0) and np.all(np.isfinite(c.H_m))
    gone = c.z_ice_m >= s.z_vanish_m
    assert np.all(c.regime[gone] == "no-cone") and np.all(c.regime[~gone] != "no-cone")
    np.testing.assert_allclose(c.H_m[gone], s.e_t_vanish_m)
    # continuous at the vanishing point
    just = cone_curve(p, np.array([s.z_vanish_m * (1 - 1e-9)]))
    assert just.H_m[0] == pytest.approx(s.e_t_vanish_m, rel=1e-6)


def test_z_within_steady_at_2_percent_for_a_growing_2d_cone():
    """The z_ice beyond which H stays within 2 % of H_inf, on a growing 2D cone like the
    paper-scale DEM runs' (e_t0 = delta, theta 25 deg): H crosses 0.98 H_inf there, stays
    inside the band after it, and is outside just before; 5 % gives z_settle_m; no
    steady state gives None."""
    from dirtcone.model.cone import z_within_steady_m

    p = ConeParameters(geometry="2d", R0_m=0.04, e_t0_m=0.02, theta0_deg=33.0,
                       theta_deg=25.0, A=0.64, delta_m=0.02)
    s = cone_state(p)
    assert s.outcome == "grows"
    z2 = z_within_steady_m(p, 0.02)
    assert z_within_steady_m(p, 0.05, s) == pytest.approx(s.z_settle_m, rel=1e-12)
    assert z2 > s.z_settle_m > s.z1_m
    c = cone_curve(p, np.array([0.99 * z2, z2]))
    assert c.H_m[1] == pytest.approx(0.98 * s.H_inf_m, rel=1e-9)
    assert c.H_m[0] < 0.98 * s.H_inf_m
    dense = cone_curve(p, np.linspace(z2, 5 * z2, 2001))
    assert np.all(np.abs(dense.H_m / s.H_inf_m - 1) <= 0.02 + 1e-12)
    flat = ConeParameters(**{**FIELD_CONE2, "e_t0_m": 0.002, "alpha_dirt": 0.05})
    assert z_within_steady_m(flat, 0.02) is None            # no cone: no steady state
    with pytest.raises(ModelDomainError, match="fraction"):
        z_within_steady_m(p, 1.5)
