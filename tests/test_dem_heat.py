"""The layer heat solve against analytic slabs, the FreeFem++ reference, its convergence
and global heat balance, and the 1/(1 + e/delta) ablation of a flat covered ice."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dirtcone.errors import ModelDomainError
from dirtcone.model.dem.engine import ContactLaw, GrainSystem, disk_mass_kg
from dirtcone.model.dem.heat import (
    HeatParams,
    energy_closure_mismatch,
    ice_flux_from_gradient_W_m,
    layer_mesh,
    melt_speed_m_s,
    solve_layer_heat,
)
from dirtcone.model.dem.profiles import grid_for, layer_profiles
from dirtcone.model.insulation import vt0_over_vice_lab

P = HeatParams(lambda_W_mK=0.18, h_eff_W_m2K=9.0, T_air_C=21.5)
DELTA = P.thermal_length_m


@pytest.mark.parametrize("e_m", [0.005, 0.02, 0.06])
def test_flat_slab_flux_is_exact(e_m):
    x = np.linspace(0, 0.3, 61)
    sol = solve_layer_heat(x, np.zeros_like(x), np.full_like(x, e_m), P, n_layers=4)
    expected = P.bare_flux_W_m2 / (1 + e_m / DELTA)
    np.testing.assert_allclose(sol.j_c_W_m2, expected, rtol=1e-10)
    # and the melt speed is the paper's 1D insulation law (Eq. 2)
    v = melt_speed_m_s(sol.j_c_W_m2, P, 1e-3)
    np.testing.assert_allclose(v / 1e-3, vt0_over_vice_lab(e_m, DELTA), rtol=1e-10)


@pytest.mark.parametrize("e_m", [0.003, 0.02, 0.08])
def test_slab_conduction_is_fouriers_exact_solution(e_m):
    """Steady conduction through a slab with T_ice below and air above (Robin): the exact
    solution is linear, T(y) = T_ice + q y / lambda with q = h dT / (1 + e/delta)
    (Fourier's law through the slab in series with the exchange at the top). Every node
    has it, every element's gradient gives it, and the heat through the ice from the
    gradient equals it."""
    x = np.linspace(0, 0.2, 41)
    sol = solve_layer_heat(x, np.zeros_like(x), np.full_like(x, e_m), P, n_layers=5)
    q = P.bare_flux_W_m2 / (1 + e_m / DELTA)
    y = sol.mesh.nodes[:, 1]
    np.testing.assert_allclose(sol.temperature_C, P.T_ice_C + q * y / P.lambda_W_mK,
                               rtol=1e-10, atol=1e-10)
    length = x[-1] - x[0]
    assert ice_flux_from_gradient_W_m(sol, P) == pytest.approx(q * length, rel=1e-10)
    assert sol.total_W_m == pytest.approx(q * length, rel=1e-10)


def test_energy_closure_of_a_flat_layer_is_exact_and_a_wrong_melt_is_seen():
    """A flat layer over the whole width: the heat through the ice surface from the
    gradient equals the latent heat of the melt v_c = v_ice j_c / (h dT) sampled at
    grain-like points (spacing unrelated to the columns) to round-off. A flat layer
    with 30 deg sides on bare ice: within 1e-3 (the flanks' discretisation and the
    sampling of v_c at the grains); a melt 2 % too fast reads as a -2 % mismatch."""
    width, e_m, v_ice = 0.3, 0.01, 1e-3
    x = (np.arange(600) + 0.5) * width / 600
    top = np.clip(np.minimum(e_m, (0.1 - np.abs(x - width / 2)) * math.tan(math.pi / 6)),
                  0, None)
    sol = solve_layer_heat(x, np.zeros_like(x), top, P, n_layers=6)
    q_grad = ice_flux_from_gradient_W_m(sol, P)
    assert q_grad == pytest.approx(sol.total_W_m, rel=1e-3)
    v_c = melt_speed_m_s(sol.j_c_W_m2, P, v_ice)
    x_grains = (np.arange(277) + 0.5) * width / 277
    v_grains = np.interp(x_grains, x, v_c, period=width)
    # the heat the ice takes on the solve's own melt: the reaction flux
    mis_reaction = energy_closure_mismatch(sol.total_W_m, x[0], x[-1], x, v_c, width, P,
                                           v_ice)
    assert abs(mis_reaction) < 1e-12
    mis = energy_closure_mismatch(q_grad, x[0], x[-1], x_grains, v_grains, width, P, v_ice)
    assert abs(mis) < 2e-3
    fast = energy_closure_mismatch(q_grad, x[0], x[-1], x_grains, 1.02 * v_grains, width, P,
                                   v_ice)
    assert fast == pytest.approx((1 + mis) / 1.02 - 1, rel=1e-12)
    assert fast < -0.015
    # a layer over the whole width: exact
    full = solve_layer_heat(x, np.zeros_like(x), np.full_like(x, e_m), P, n_layers=6)
    v_full = np.interp(x_grains, x, melt_speed_m_s(full.j_c_W_m2, P, v_ice), period=width)
    assert abs(energy_closure_mismatch(ice_flux_from_gradient_W_m(full, P), x[0], x[-1],
                                       x_grains, v_full, width, P, v_ice)) < 1e-10
    # bare ice only: h dT over the length
    bare = solve_layer_heat(x, np.zeros_like(x), np.zeros_like(x), P)
    assert ice_flux_from_gradient_W_m(bare, P) == pytest.approx(
        P.bare_flux_W_m2 * (x[-1] - x[0]), rel=1e-12)


def test_gradient_flux_of_a_pile_converges_to_the_reaction_flux():
    """On a trapezoid the two estimates of the heat into the ice differ by the gradient's
    discretisation error, which falls as the mesh is refined."""
    gaps = []
    for k in range(3):
        sol = _trapezoid(n=40 * 2 ** k, n_layers=6 * 2 ** k)
        gaps.append(abs(ice_flux_from_gradient_W_m(sol, P) / sol.total_W_m - 1))
    assert gaps[0] < 0.02
    assert gaps[2] < gaps[1] < gaps[0]


@pytest.mark.parametrize("slope_deg", [15.0, 30.0, 45.0])
def test_tilted_slab_flux_per_horizontal_length(slope_deg):
    a = math.radians(slope_deg)
    e_n = 0.01                                           # thickness normal to the slab
    x = np.linspace(0, 0.6, 601)
    y_ice = math.tan(a) * x
    y_top = y_ice + e_n / math.cos(a)
    sol = solve_layer_heat(x, y_ice, y_top, P, n_layers=8)
    q_normal = P.bare_flux_W_m2 / (1 + e_n / DELTA)
    mid = (x > 0.2) & (x < 0.4)                          # far from the insulated ends
    np.testing.assert_allclose(sol.j_c_W_m2[mid], q_normal / math.cos(a), rtol=1e-6)


def _trapezoid(R0=0.06, e0=0.03, th0=36.0, n=80, n_layers=24):
    a = R0 - e0 / math.tan(math.radians(th0))
    x = np.union1d(np.linspace(-R0, R0, n + 1), [-a, a])
    top = np.clip(np.minimum(e0, (R0 - np.abs(x)) * math.tan(math.radians(th0))), 0, None)
    return solve_layer_heat(x, np.zeros_like(x), top, P, n_layers=n_layers)


def test_trapezoid_matches_freefem_reference_with_second_order_convergence():
    # FreeFem++ thermal_pile.edp -R0 0.06 -e0 0.03 -th0 36 (P2, converged): 14.2104 W/m
    # into the ice, 84.850 W/m2 at the centre (the published reference numbers)
    totals, centres = [], []
    for k in range(4):
        sol = _trapezoid(n=40 * 2 ** k, n_layers=6 * 2 ** k)
        totals.append(sol.total_W_m)
        centres.append(float(np.interp(0.0, sol.x_m, sol.j_c_W_m2)))
        # global heat balance: what enters through the top leaves through the ice
        assert sol.total_W_m == pytest.approx(sol.top_input_W_m, rel=1e-10)
        assert np.all(sol.temperature_C >= P.T_ice_C - 1e-9)
        assert np.all(sol.temperature_C <= P.T_air_C + 1e-9)
    d = np.abs(np.diff(totals))
    orders = np.log2(d[:-1] / d[1:])
    assert np.all(orders > 1.7), orders                 # P1 on a mapped mesh: order 2
    assert totals[-1] == pytest.approx(14.2104, abs=5e-4)
    assert centres[-1] == pytest.approx(84.850, abs=5e-3)
    assert sol.n_nodes > 15000


def test_mesh_follows_the_layer_and_collapses_at_zero_thickness():
    x = np.linspace(0, 1, 5)
    mesh = layer_mesh(x, np.zeros(5), np.array([0, 0.1, 0.2, 0.1, 0]), n_layers=3)
    assert mesh.nodes.shape[0] == 2 + 3 * 4              # two wedge tips of one node
    assert np.allclose(mesh.nodes[mesh.top, 1], [0, 0.1, 0.2, 0.1, 0])
    with pytest.raises(ModelDomainError, match="increase"):
        layer_mesh(x[::-1], np.zeros(5), np.ones(5))


def test_flat_grain_layer_ablates_at_one_over_one_plus_e_over_delta():
    """Grains -> profiles -> heat solve -> the fixed grains sink at v_ice / (1 + e/delta)."""
    r = 2.5e-4
    width = 0.02
    rng = np.random.default_rng(0)
    r_fix = 0.6 * r
    nx_fix = int(width / (1.8 * r_fix))
    xf = (np.arange(nx_fix) + 0.5) * width / nx_fix
    # a flat bed of grains over the whole periodic width: 8 rows
    nx = int(width / (2.3 * r))
    xs, ys = np.meshgrid((np.arange(nx) + 0.5) * width / nx, r_fix + 1.2 * r + np.arange(8) * 2.3 * r)
    x = np.concatenate([xf, xs.ravel()])
    y = np.concatenate([np.zeros(nx_fix), ys.ravel()])
    rad = np.concatenate([np.full(nx_fix, r_fix), r * (1 + 0.1 * rng.uniform(-1, 1, xs.size))])
    mobile = np.concatenate([np.zeros(nx_fix, bool), np.ones(xs.size, bool)])
    law = ContactLaw(k_n_N_m=1e3, k_t_N_m=285.0, mu=0.6, gamma_n_N_s_m=0.01,
                     gamma_t_N_s_m=0.005, clamp_normal=True)
    s = GrainSystem(x, y, rad, disk_mass_kg(rad, 2.0), law, box_width_m=width,
                    mobile=mobile)
    s.run(20000, 5e-7)                                   # let it settle
    xg = grid_for(width, r / 2)
    yi, yt = layer_profiles(xg, s.x, s.y, s.r, mobile, width_m=width, mean_radius_m=r)
    sol = solve_layer_heat(xg, yi, yt, P, n_layers=6)
    v_ice = 1e-3
    v_c = melt_speed_m_s(sol.j_c_W_m2, P, v_ice)
    e_mean = float(np.mean(yt - yi))
    # the layer is not perfectly flat (grain bumps): 1D law within 1 %
    assert np.mean(v_c) == pytest.approx(v_ice / (1 + e_mean / DELTA), rel=1e-2)


def _flat_layer_run(thickness_r: float):
    """A flat periodic layer of demo dimers (mu = 0.6) through run_cone's update loop
    (heat solve, ice moved, DEM steps, repeated) for 1 mm of bare-ice melt."""
    import dataclasses

    from dirtcone.model.dem.protocols import layer_on_ice
    from dirtcone.model.dem.simulation import demo_preset, run_cone

    cfg = demo_preset(0.6)
    width_r = 40.0
    cfg = dataclasses.replace(
        cfg, pile=dataclasses.replace(cfg.pile, e_t0_over_r=thickness_r,
                                      R0_over_r=width_r / 2),
        run=dataclasses.replace(cfg.run, z_ice_end_m=1e-3, settle_max_steps=40000,
                                output_every_updates=7))
    r = cfg.grains.mean_radius_m
    built = []

    def build(c):
        built.append(layer_on_ice(c, thickness_r, width_r=width_r))
        return built[0], width_r * r, 0

    return cfg, run_cone(cfg, build=build), built[0]


@pytest.mark.parametrize("thickness_r", [6.0, 12.0])
def test_flat_layer_in_the_coupled_loop_ablates_at_one_over_one_plus_e_over_delta(
        thickness_r):
    """The ice line under a flat layer, followed through repeated heat updates, descends
    at v_ice / (1 + e/delta), with e measured independently of the surface the heat solve
    uses: a layer of uniform density from the ice line up has its centre of mass at e/2."""
    cfg, res, system = _flat_layer_run(thickness_r)
    r = cfg.grains.mean_radius_m
    delta = cfg.thermal.lambda_W_mK / cfg.thermal.h_eff_W_m2K
    mob = system.mobile
    y_ice_end = float(np.mean(res.y_ice_m[-1]))
    e_ind = 2 * (float(np.average(system.y[mob], weights=system.m[mob])) - y_ice_end)
    z = res.series["z_ice_m"][-1]
    descent = float(np.mean(res.y_ice_m[0])) - y_ice_end
    law = 1 / (1 + e_ind / delta)
    print(f"\n{thickness_r} <r>: e = {e_ind / r:.2f} <r> (probe surface "
          f"{np.mean(res.y_top_m[-1] - res.y_ice_m[-1]) / r:.2f} <r>), descent / z_ice = "
          f"{descent / z:.4f}, 1/(1+e/delta) = {law:.4f}")
    assert z == pytest.approx(1e-3, rel=0.03)
    # the layer's top is defined to within ~1 <r> (of 20 <r> = delta): 3-4 % in the law
    assert descent / z == pytest.approx(law, rel=0.04)
    # energy closure at every heat update: the heat through the ice surface (from the
    # gradient) is the latent heat of the melt the ice grains were given
    mis = np.asarray(res.series["energy_closure_mismatch"][1:])
    assert mis.size and np.all(np.isfinite(mis))
    assert res.max_energy_closure_mismatch < 0.01
    assert not res.pile_avalanched
