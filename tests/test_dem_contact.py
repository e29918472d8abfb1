"""DEM contact mechanics against analytic results (two-disk collision, rolling, incline),
energy conservation, the stability guards, dimers, and neighbour-list history."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dirtcone.model.dem.engine import (
    ContactLaw,
    DEMBlowUpError,
    GrainSystem,
    TimeStepError,
    disk_mass_kg,
)
from dirtcone.model.dem.piles import lammps_pile_lattice, ranmars_uniform

R = 2.5e-4
RHO_A = 2.0


def _pair(law, v=0.05, dt_gap=1e-5):
    r = np.array([R, R])
    m = disk_mass_kg(r, RHO_A)
    gap = 2 * R + 2 * v * dt_gap
    return GrainSystem([0.01, 0.01 + gap], [0.01, 0.01], r, m, law, box_width_m=0.05,
                       gravity_m_s2=(0.0, 0.0), vx_m_s=[v, -v])


def _collide(law, dt):
    """Step one at a time; return (restitution, contact duration)."""
    s = _pair(law)
    v0 = s.vx[1] - s.vx[0]
    t_in = t_out = None
    prev = s.vx.copy()
    for k in range(20000):
        s.run(1, dt, check_every=1)
        changed = abs(s.vx[0] - prev[0]) > 1e-12
        if changed and t_in is None:
            t_in = k
        if t_in is not None and not changed and t_out is None and k > t_in + 5:
            t_out = k
            break
        prev = s.vx.copy()
    e = -(s.vx[1] - s.vx[0]) / v0
    return e, (t_out - t_in) * dt, s


def _analytic(law, m_eff):
    beta = law.gamma_n_N_s_m / (2 * m_eff)
    w0 = math.sqrt(law.k_n_N_m / m_eff)
    w = math.sqrt(w0 ** 2 - beta ** 2)
    t_geo = math.pi / w
    t_force = (math.pi - math.atan(2 * beta * w / (w ** 2 - beta ** 2))) / w
    return beta, t_geo, t_force


@pytest.mark.parametrize("clamp", [False, True])
def test_two_disk_collision_matches_spring_dashpot_solution(clamp):
    law = ContactLaw(k_n_N_m=1e3, k_t_N_m=285.0, mu=0.6, gamma_n_N_s_m=0.01,
                     clamp_normal=clamp)
    m_eff = disk_mass_kg(R, RHO_A) / 2
    beta, t_geo, t_force = _analytic(law, m_eff)
    t_c = t_force if clamp else t_geo
    e_expected = math.exp(-beta * t_c)
    dt = t_geo / 2000
    e, duration, _ = _collide(law, dt)
    assert e == pytest.approx(e_expected, rel=5e-3)
    assert duration == pytest.approx(t_c, rel=5e-3)
    # the two laws really differ: the clamp shortens the contact and raises e
    assert abs(t_force - t_geo) / t_geo > 0.05


def test_sliding_disk_ends_rolling_at_two_thirds_of_its_speed():
    law = ContactLaw(k_n_N_m=1e3, k_t_N_m=285.0, mu=0.3, gamma_n_N_s_m=0.01,
                     gamma_t_N_s_m=0.005, clamp_normal=True)
    m = disk_mass_kg(R, RHO_A)
    overlap = m * 10.0 / 1e3
    s = GrainSystem([0.01], [R - overlap], [R], [m], law, box_width_m=0.05,
                    gravity_m_s2=(0.0, -10.0), floor_y_m=0.0, vx_m_s=[0.05])
    # sliding lasts v0 / (3 mu g) = 5.6 ms
    s.run(40000, 5e-7)
    assert s.vx[0] == pytest.approx(0.05 * 2 / 3, rel=5e-3)
    assert -s.w[0] * R == pytest.approx(s.vx[0], rel=5e-3)   # rolling: v = -omega r


@pytest.mark.parametrize("tan_slope,rolls", [(0.45, True), (0.57, True), (0.63, False),
                                             (0.75, False)])
def test_disk_on_incline_rolls_without_slipping_only_below_3_mu(tan_slope, rolls):
    mu = 0.2                                                 # 3 mu = 0.6
    law = ContactLaw(k_n_N_m=1e3, k_t_N_m=285.0, mu=mu, gamma_n_N_s_m=0.01,
                     gamma_t_N_s_m=0.005, clamp_normal=True)
    m = disk_mass_kg(R, RHO_A)
    a = math.atan(tan_slope)
    g = 10.0
    gx, gy = g * math.sin(a), -g * math.cos(a)
    s = GrainSystem([0.01], [R - m * g * math.cos(a) / 1e3], [R], [m], law,
                    box_width_m=0.05, gravity_m_s2=(gx, gy), floor_y_m=0.0)
    dt, n = 5e-7, 20000
    s.run(2000, dt)
    v1 = s.vx[0]
    s.run(n, dt)
    accel = (s.vx[0] - v1) / (n * dt)
    slip = s.vx[0] + s.w[0] * R
    if rolls:
        assert accel == pytest.approx(2 / 3 * g * math.sin(a), rel=1e-2)
        assert abs(slip) < 1e-3 * s.vx[0]
    else:
        assert accel == pytest.approx(g * (math.sin(a) - mu * math.cos(a)), rel=1e-2)
        # sliding from rest: slip / v = (tan - 3 mu) / (tan - mu) (a uniform disk)
        assert slip / s.vx[0] == pytest.approx((tan_slope - 3 * mu) / (tan_slope - mu),
                                               rel=0.05)


def _box_of_disks(law, n_side=6, seed=3):
    rng = np.random.default_rng(seed)
    ii, jj = np.meshgrid(np.arange(n_side), np.arange(n_side))
    x = 1e-3 + ii.ravel() * 0.7e-3 + rng.uniform(-5e-5, 5e-5, ii.size)
    y = 0.5e-3 + jj.ravel() * 0.7e-3
    r = R * (1 + 0.2 * rng.uniform(-1, 1, x.size))
    return GrainSystem(x, y, r, disk_mass_kg(r, RHO_A), law, box_width_m=n_side * 0.7e-3,
                       gravity_m_s2=(0.0, -10.0), floor_y_m=0.0)


def test_energy_is_conserved_without_damping_and_blowup_guard_fires():
    law = ContactLaw(k_n_N_m=1e3, k_t_N_m=285.0, mu=0.0)
    s = _box_of_disks(law)
    e0 = s.energies_J()
    drop = e0["gravity"] - (disk_mass_kg(s.r, RHO_A) * 10 * s.r).sum()
    dt = s.max_stable_dt_s()
    totals = []
    for _ in range(20):
        s.run(2500, dt)
        totals.append(s.energies_J()["total"])
    assert s.energies_J()["kinetic"] > 0.1 * drop       # it really bounces around
    spread = (max(totals) - min(totals)) / drop
    assert spread < 5e-3
    assert abs(totals[-1] - e0["total"]) / drop < 5e-3

    # past the stable step: refused, and when forced the blow-up is detected
    s2 = _box_of_disks(law)
    big = 10 * s2.max_stable_dt_s()                     # omega dt ~ 3 > 2: unstable
    with pytest.raises(TimeStepError, match="exceeds"):
        s2.run(100, big)
    with pytest.raises(DEMBlowUpError, match=r"blow-up|left the domain|overlap"):
        s2.run(200000, big, force_dt=True, check_every=100)


def _box_of_dimers(law, seed=3):
    """36 disks of radius 0.8 <r> paired into 18 dimers (overlap F_coh / k_n), tossed
    sideways in a periodic box on a frictional floor; no dimer dashpot."""
    rng = np.random.default_rng(seed)
    ii, jj = np.meshgrid(np.arange(6), np.arange(6))
    x = 1e-3 + ii.ravel() * 0.7e-3
    y = 0.5e-3 + jj.ravel() * 0.7e-3 + rng.uniform(0, 1e-5, ii.size)
    a = np.arange(0, x.size, 2)
    x[a + 1] = x[a] + 1.6 * R - 7e-5
    r = np.full(x.size, 0.8 * R)
    return GrainSystem(x, y, r, disk_mass_kg(r, RHO_A), law, box_width_m=6 * 0.7e-3,
                       gravity_m_s2=(0.0, -10.0), floor_y_m=0.0,
                       vx_m_s=rng.uniform(-0.05, 0.05, x.size), dimers=(a, a + 1),
                       dimer_force_N=7e-2, dimer_k_rot_N_m_rad=6.25e-4,
                       dimer_damping_ratio=0.0)


def _energy_trace(s, n_chunks=20, steps=2500):
    dt = s.max_stable_dt_s()
    e0 = s.energies_J()["total"]
    return e0, np.array([(s.run(steps, dt), s.energies_J()["total"])[1]
                         for _ in range(n_chunks)])


def test_dimers_without_damping_conserve_energy_and_friction_only_dissipates():
    # mu = 0, no dashpots: contacts, the dimer bond and its rotational spring are
    # conservative (the dimer spring sets dt here)
    s = _box_of_dimers(ContactLaw(k_n_N_m=1e3, k_t_N_m=285.0, mu=0.0))
    # the energy the grains can exchange: their kinetic energy and the drop to the floor
    scale = s.energies_J()["kinetic"] + s.energies_J()["gravity"] - float(
        (s.m * 10.0 * s.r).sum())
    e0, tot = _energy_trace(s)
    assert s.energies_J()["kinetic"] > 0.1 * scale       # still moving
    assert np.abs(tot - e0).max() < 5e-4 * scale          # measured 1.3e-4
    # mu = 0.6, tangential spring and friction on, no dashpots: the energy never rises
    # above E0 (beyond the integration's own error) and friction takes some of it
    s = _box_of_dimers(ContactLaw(k_n_N_m=1e3, k_t_N_m=285.0, mu=0.6))
    e0, tot = _energy_trace(s)
    assert tot.max() - e0 < 1e-4 * scale                 # measured 1e-5
    assert tot[-1] < e0 - 0.05 * scale                   # measured -0.55


def test_paper_time_step_passes_the_guard_with_dimers():
    law = ContactLaw(k_n_N_m=1e3, k_t_N_m=285.0, mu=0.6, gamma_n_N_s_m=0.01)
    r = np.array([0.8 * R, 0.8 * R])
    s = GrainSystem([0.01, 0.01 + 1.6 * R - 7e-5], [0.01, 0.01], r, disk_mass_kg(r, RHO_A),
                    law, box_width_m=0.05, gravity_m_s2=(0, 0), dimers=([0], [1]),
                    dimer_force_N=7e-2, dimer_k_rot_N_m_rad=6.25e-4)
    s.check_time_step(5e-7)                              # Table S-I's dt is safe
    assert s.dimer_period_s() < s.contact_period_s()     # the dimer spring is the limit
    with pytest.raises(TimeStepError, match="dimer spring"):
        s.check_time_step(2e-6)


def test_dimer_conserves_momentum_and_does_not_roll_on_itself():
    law = ContactLaw(k_n_N_m=1e3, k_t_N_m=285.0, mu=0.6, gamma_n_N_s_m=0.01)
    r = np.array([R, 0.9 * R])
    m = disk_mass_kg(r, RHO_A)
    d = r.sum() - 7e-2 / 1e3
    s = GrainSystem([0.01, 0.01 + d], [0.01, 0.01], r, m, law, box_width_m=0.05,
                    gravity_m_s2=(0, 0), dimers=([0], [1]), dimer_force_N=7e-2,
                    dimer_k_rot_N_m_rad=6.25e-4, vx_m_s=[0.0, 0.01], vy_m_s=[0.02, -0.01],
                    omega_rad_s=[50.0, -20.0])

    def momenta():
        px = (m * s.vx).sum()
        py = (m * s.vy).sum()
        lz = (m * (s.x * s.vy - s.y * s.vx)).sum() + (s.inertia * s.w).sum()
        return px, py, lz

    p0 = momenta()
    s.run(20000, 2e-7)
    p1 = momenta()
    assert p1[0] == pytest.approx(p0[0], abs=1e-12)
    assert p1[1] == pytest.approx(p0[1], abs=1e-12)
    assert p1[2] == pytest.approx(p0[2], rel=1e-6)
    dist = math.hypot(s.x[1] - s.x[0], s.y[1] - s.y[0])
    assert dist == pytest.approx(d, rel=0.05)            # the pair holds together
    beta = math.atan2(s.y[1] - s.y[0], s.x[1] - s.x[0])
    # each disk turned with the bond: the dimer rotates as one body
    for i, c in ((0, s.dim_ca[0]), (1, s.dim_cb[0])):
        err = (s.phi[i] - beta - c + math.pi) % (2 * math.pi) - math.pi
        assert abs(err) < 0.05


def test_tangential_history_survives_neighbour_list_rebuilds():
    """Same trajectory with a tiny skin (rebuilds every few steps) and a large one."""
    law = ContactLaw(k_n_N_m=1e3, k_t_N_m=285.0, mu=0.5, gamma_n_N_s_m=0.01,
                     gamma_t_N_s_m=0.005)
    runs = []
    for skin in (2e-6, 2e-4):
        s = _box_of_disks(law)
        s.skin_m = skin
        info = s.run(20000, 5e-7)
        runs.append((s.x.copy(), s.y.copy(), info.rebuilds))
    assert runs[0][2] > 20 * max(runs[1][2], 1)
    np.testing.assert_allclose(runs[0][0], runs[1][0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(runs[0][1], runs[1][1], rtol=0, atol=1e-12)


def test_settled_bed_stays_still():
    a = lammps_pile_lattice(nx=20, ny=10)
    law = ContactLaw(k_n_N_m=1e3, k_t_N_m=285.0, mu=0.6, gamma_n_per_mass_s=5.1e4,
                     gamma_t_per_mass_s=2.55e4)
    s = GrainSystem(a.x_m, a.y_m, a.radius_m, disk_mass_kg(a.radius_m, RHO_A), law,
                    box_width_m=20 * 6e-4, floor_y_m=0.0, skin_m=1e-4)
    s.run(100000, 5e-7)
    x0, y0 = s.x.copy(), s.y.copy()
    info = s.run(40000, 5e-7)
    disp = np.hypot((s.x - x0 + 0.006) % 0.012 - 0.006, s.y - y0)
    assert disp.max() < 1e-3 * R
    assert info.kinetic_energy_J < 1e-12


def test_settled_random_dimer_layer_on_the_ice_row_stays_still():
    """A frictional random packing (8 <r> of demo dimers at mu = 0.6 on the fixed ice row,
    with tangential history and spins) must not drift once settled."""
    from dirtcone.model.dem.protocols import layer_on_ice
    from dirtcone.model.dem.simulation import demo_preset

    cfg = demo_preset(0.6)
    s = layer_on_ice(cfg, 8.0, width_r=40.0)
    s.run(40000, cfg.run.dt_s)
    mob = s.mobile
    x0, y0 = s.x.copy(), s.y.copy()
    info = s.run(40000, cfg.run.dt_s)
    w = s.box_width_m
    disp = np.hypot((s.x - x0 + w / 2) % w - w / 2, s.y - y0)[mob]
    r = cfg.grains.mean_radius_m
    # measured: median 8e-6 <r>, max 1.8e-3 <r>, KE 1.2e-7 m g <r> per grain
    assert np.median(disp) < 1e-4 * r
    assert disp.max() < 1e-2 * r
    assert info.kinetic_energy_J < 1e-5 * float(s.m[mob].mean()) * cfg.run.g_m_s2 * r \
        * mob.sum()


def test_lammps_random_diameters_reproduced():
    # the first radii LAMMPS writes for shared/bench/lammps_pile.in (write_dump, id order)
    lammps = [0.000236393, 0.000298728, 0.000264711, 0.000267847, 0.000287245, 0.000237012]
    r = 0.5 * (4e-4 + 2e-4 * ranmars_uniform(777, 6))
    np.testing.assert_allclose(r, lammps, rtol=2e-6)
    a = lammps_pile_lattice()
    assert a.x_m.size == 4000
    assert a.y_m.min() == pytest.approx(6e-4) and a.y_m.max() == pytest.approx(0.024)
    assert a.x_m.max() == pytest.approx(0.0594)


def test_dimer_dashpot_damps_the_internal_counter_rotation():
    law = ContactLaw(k_n_N_m=1e2, k_t_N_m=28.5, mu=0.6, gamma_n_N_s_m=0.0032)
    r = np.array([R, 0.9 * R])
    d = r.sum() - 7e-3 / 1e2
    spins = []
    for zeta in (0.0, 0.36):
        s = GrainSystem([0.01, 0.01 + d], [0.01, 0.01], r, disk_mass_kg(r, RHO_A), law,
                        box_width_m=0.05, gravity_m_s2=(0, 0), dimers=([0], [1]),
                        dimer_force_N=7e-3, dimer_k_rot_N_m_rad=6.25e-5,
                        dimer_damping_ratio=zeta, omega_rad_s=[100.0, 0.0])
        s.run(20000, 1.5e-6)
        spins.append(abs(s.w[0] - s.w[1]))
    assert spins[0] > 10.0                 # undamped: the disks counter-rotate for ever
    assert spins[1] < 1e-6                 # damped: the dimer turns as one body
