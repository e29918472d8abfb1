"""The DEM's pair law beyond head-on collisions (tangential force, spin, Coulomb cap,
disk-on-disk rolling) and the continuity of a run split in chunks."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dirtcone.model.dem.engine import ContactLaw, GrainSystem, disk_mass_kg

R = 2.5e-4
RHO_A = 2.0


def _damped_heap(seed=5):
    """A frictional, damped jumble of disks (one dimer) falling on a floor and fixed grains."""
    rng = np.random.default_rng(seed)
    ii, jj = np.meshgrid(np.arange(8), np.arange(5))
    x = 1e-3 + ii.ravel() * 0.6e-3 + rng.uniform(-8e-5, 8e-5, ii.size)
    y = 0.4e-3 + jj.ravel() * 0.55e-3 + rng.uniform(-3e-5, 3e-5, ii.size)
    r = R * (1 + 0.2 * rng.uniform(-1, 1, x.size))
    r[:2] = R
    x[1] = x[0] + 1.9 * R
    y[1] = y[0]
    mobile = np.ones(x.size, bool)
    mobile[2:8] = False
    law = ContactLaw(k_n_N_m=1e3, k_t_N_m=285.0, mu=0.5, gamma_n_per_mass_s=5.1e4,
                     gamma_t_per_mass_s=2.55e4, gamma_n_N_s_m=0.003)
    s = GrainSystem(x, y, r, disk_mass_kg(r, RHO_A), law, box_width_m=8 * 0.6e-3,
                    gravity_m_s2=(1.0, -10.0), floor_y_m=0.0, mobile=mobile,
                    dimers=([0], [1]), dimer_force_N=1e-3, dimer_k_rot_N_m_rad=6.25e-5,
                    dimer_damping_ratio=0.3, vx_m_s=rng.normal(0, 0.02, x.size),
                    skin_m=5e-5)
    s.fixed_vy[~mobile] = -1e-3
    return s


def _state(s):
    return np.concatenate([s.x, s.y, s.vx, s.vy, s.w, s.phi])


def test_a_run_split_in_chunks_follows_the_one_call_trajectory():
    """1 x N steps == 2 x N/2 == 5 x N/5 for a damped frictional system (to round-off)."""
    n = 20000
    one = _damped_heap()
    one.run(n, 5e-7)
    assert one.kinetic_energy_J() > 0
    for parts in (2, 5):
        s = _damped_heap()
        for _ in range(parts):
            s.run(n // parts, 5e-7)
        np.testing.assert_allclose(_state(s), _state(one), rtol=0, atol=1e-15)


def test_an_outside_change_of_the_state_is_seen_by_the_next_call():
    """Moving a grain between calls recomputes contacts (and the list) at entry."""
    a, b = _damped_heap(), _damped_heap()
    a.run(1000, 5e-7)
    b.run(1000, 5e-7)
    b.x[0] += 0.3 * R                          # push the dimer's first disk
    a.run(1, 5e-7)
    b.run(1, 5e-7)
    assert abs(b.vx[0] - a.vx[0]) > 1e-6       # the new overlaps acted in the first step


LAW_SLIDE = ContactLaw(k_n_N_m=1e3, k_t_N_m=285.0, mu=0.1, gamma_n_N_s_m=0.01,
                       gamma_t_N_s_m=0.005, clamp_normal=True)


def _angular_momentum(s):
    m = s.m
    xc, yc = (m * s.x).sum() / m.sum(), (m * s.y).sum() / m.sum()
    return float((m * ((s.x - xc) * s.vy - (s.y - yc) * s.vx)).sum()
                 + (s.inertia * s.w).sum())


def test_oblique_two_disk_collision_gives_the_coulomb_impulse_and_spin():
    """Gross sliding all through the contact (v_t / v_n = 2 > 3 mu (1 + e) = 0.42 for equal
    disks): tangential impulse = mu x normal impulse, each disk spins at J_t r / I (both
    the same way, against the sliding), and angular momentum is conserved."""
    r = np.array([R, R])
    m = disk_mass_kg(r, RHO_A)
    vn, vt = 0.05, 0.1
    s = GrainSystem([0.01, 0.01 + 2 * R + 1e-7], [0.01, 0.01], r, m, LAW_SLIDE,
                    box_width_m=0.05, gravity_m_s2=(0.0, 0.0), vx_m_s=[vn, 0.0],
                    vy_m_s=[vt, 0.0])
    l0 = _angular_momentum(s)
    dt = 2e-8
    jn = jt = 0.0
    touched = False
    for _ in range(20000):
        s.run(1, dt, check_every=1)
        dx, dy = s.x[1] - s.x[0], s.y[1] - s.y[0]
        d = np.hypot(dx, dy)
        nx, ny = dx / d, dy / d
        f = (s.fx[1] * nx + s.fy[1] * ny, s.fy[1] * nx - s.fx[1] * ny)  # on disk 1
        jn += f[0] * dt
        jt += f[1] * dt
        touched |= d < 2 * R
        if touched and d > 2 * R + 1e-7:
            break
    assert touched and d > 2 * R
    assert jn > 0.6 * m[0] * vn                # J_n = (1 + e) m v_n / 2, e ~ 0.4
    assert jt == pytest.approx(LAW_SLIDE.mu * jn, rel=5e-3)   # disk 1 dragged along +t
    omega = jt * R / s.inertia[0]
    np.testing.assert_allclose(s.w, [-omega, -omega], rtol=5e-3)
    # to the torque arm r_i (not r_i - overlap / 2): ~1e-3 here; a flipped torque gives 4
    assert abs(_angular_momentum(s) - l0) < 1e-2 * s.inertia[0] * omega


@pytest.mark.parametrize("fixed_first", [True, False])
@pytest.mark.parametrize("spin,sliding", [(4000.0, True), (-4000.0, True), (0.5, False)])
def test_spinning_disk_on_a_fixed_grain_feels_mu_F_n_when_sliding(fixed_first, spin,
                                                                 sliding):
    """A disk pressed on a fixed grain below it, spinning: the friction at the contact is
    ``mu F_n`` against the contact point's motion (``omega r`` along x) while it slides,
    and less while the spring holds it; its torque opposes the spin."""
    law = dataclasses.replace(LAW_SLIDE, mu=0.3)
    overlap = 2e-6
    xs = [0.01, 0.01]
    ys = [0.01, 0.01 + 2 * R - overlap]
    mobile = [False, True]
    if not fixed_first:
        xs, ys, mobile = xs[::-1], ys[::-1], mobile[::-1]
    r = np.array([R, R])
    s = GrainSystem(xs, ys, r, disk_mass_kg(r, RHO_A), law, box_width_m=0.05,
                    gravity_m_s2=(0.0, 0.0), mobile=mobile,
                    omega_rad_s=[spin if mob else 0.0 for mob in mobile])
    i = int(np.flatnonzero(mobile)[0])
    j = 1 - i
    s.run(3, 1e-8)
    dx, dy = s.x[i] - s.x[j], s.y[i] - s.y[j]
    d = np.hypot(dx, dy)
    nx, ny = dx / d, dy / d
    fn = s.fx[i] * nx + s.fy[i] * ny
    ft = s.fy[i] * nx - s.fx[i] * ny          # along t = (-ny, nx), i.e. -x here
    assert fn == pytest.approx(law.k_n_N_m * (2 * R - d), rel=1e-2)
    if sliding:
        assert abs(ft) == pytest.approx(law.mu * fn, rel=1e-9)
        # the contact point (bottom of the disk) moves at +omega r along x: friction -x
        assert np.sign(-ft) == -np.sign(spin)
        assert s.tq[i] == pytest.approx(-np.sign(spin) * law.mu * fn * R, rel=1e-6)
    else:
        assert 0 < abs(ft) < 0.5 * law.mu * fn
        assert np.sign(s.tq[i]) == -np.sign(spin)


def test_disk_rolls_off_a_fixed_disk_without_slipping():
    """A disk released near the top of a fixed disk of the same size rolls down it:
    ``v^2 = 4/3 g (R_i + R_j) (1 - cos theta)`` (rolling disk, I = m r^2 / 2) and its
    contact point is at rest, ``omega r = v`` (here clockwise), until theta ~ 35 deg."""
    law = ContactLaw(k_n_N_m=1e3, k_t_N_m=285.0, mu=0.9, gamma_n_N_s_m=0.01,
                     gamma_t_N_s_m=0.005, clamp_normal=True)
    g = 10.0
    r = np.array([R, R])
    m = disk_mass_kg(r, RHO_A)
    lever = 2 * R - m[1] * g / law.k_n_N_m
    th0 = 0.03
    s = GrainSystem([0.01, 0.01 + lever * np.sin(th0)], [0.01, 0.01 + lever * np.cos(th0)],
                    r, m, law, box_width_m=0.05, gravity_m_s2=(0.0, -g),
                    mobile=[False, True])
    checked = 0
    for _ in range(400):
        s.run(500, 5e-7)
        th = np.arctan2(s.x[1] - s.x[0], s.y[1] - s.y[0])
        if th < 0.15:
            continue
        if th > 0.6:
            break
        v2 = s.vx[1] ** 2 + s.vy[1] ** 2
        lev = np.hypot(s.x[1] - s.x[0], s.y[1] - s.y[0])
        expected = 4 / 3 * g * lev * (np.cos(th0) - np.cos(th))
        assert v2 == pytest.approx(expected, rel=1e-2)
        assert -s.w[1] * R == pytest.approx(np.sqrt(v2), rel=1e-2)
        checked += 1
    assert checked >= 3


def test_mixed_state_follows_lammps_disk_for_disk():
    """400 disks from a staggered lattice with random velocities and spins (colliding
    off-centre: friction, rotation and histories at work), 10000 steps of lammps_pile.in's
    law: positions, spins and kinetic energy against LAMMPS 20220623's own
    (tests/data/lammps_mixed.json, from benchmarks/bench_dem_mixed.py --write). The two
    codes agree to 5e-16 m here; the tolerances leave room for other compilers' round-off
    (chaos amplifies it: 4e-13 m by step 20000)."""
    import json
    from pathlib import Path

    data = json.loads((Path(__file__).parent / "data" / "lammps_mixed.json").read_text())
    ini = data["initial"]
    r = np.asarray(ini["r"])
    from dirtcone.model.dem.simulation import lammps_pile_law

    s = GrainSystem(ini["x"], ini["y"], r, disk_mass_kg(r, 2.0), lammps_pile_law(),
                    box_width_m=data["width_m"], gravity_m_s2=(0.0, -10.0), floor_y_m=0.0,
                    skin_m=1e-4, vx_m_s=ini["vx"], vy_m_s=ini["vy"], omega_rad_s=ini["w"])
    done = 0
    for step in (2000, 10000):
        s.run(step - done, data["dt_s"])
        done = step
        ref = data["lammps"][str(step)]
        w = data["width_m"]
        dx = (s.x - np.asarray(ref["x"]) + w / 2) % w - w / 2
        assert np.abs(dx).max() < 1e-10 and np.abs(s.y - ref["y"]).max() < 1e-10
        np.testing.assert_allclose(s.w, ref["w"], rtol=0, atol=1e-4)
        assert s.translational_kinetic_energy_J() == pytest.approx(ref["ke"], rel=1e-8)
    assert np.abs(s.w).max() > 100.0                 # the spins are not trivial


def _free_dimer(partner_friction, spring, k_rot=6.25e-4, omega=20.0):
    """A dimer spinning as one body at ``omega`` in zero gravity (Table S-I law)."""
    ov = 0.07 / 1e3
    x = np.array([0.01, 0.01 + 2 * R - ov])
    y = np.array([0.01, 0.01])
    r = np.array([R, R])
    law = ContactLaw(k_n_N_m=1e3, k_t_N_m=285.0, mu=0.6, gamma_n_N_s_m=0.01,
                     gamma_t_N_s_m=0.005)
    return GrainSystem(x, y, r, disk_mass_kg(r, RHO_A), law, box_width_m=0.05,
                       gravity_m_s2=(0.0, 0.0), dimers=([0], [1]), dimer_force_N=0.07,
                       dimer_k_rot_N_m_rad=k_rot, dimer_damping_ratio=0.36,
                       dimer_partner_friction=partner_friction, dimer_spring=spring,
                       vy_m_s=omega * (x - x.mean()), omega_rad_s=[omega, omega])


def _angular_momentum(s):
    xc, yc = s.x.mean(), s.y.mean()
    return float((s.m * ((s.x - xc) * s.vy - (s.y - yc) * s.vx)).sum() + (s.inertia * s.w).sum())


@pytest.mark.parametrize("spring", ["bond", "relative"])
def test_free_dimer_keeps_spinning_as_one_body(spring):
    s = _free_dimer(False, spring)
    L0 = _angular_momentum(s)
    s.run(100000, 5e-7)            # 0.05 s: the bond turns by 57 deg
    assert _angular_momentum(s) == pytest.approx(L0, rel=1e-9)
    np.testing.assert_allclose(s.w, 20.0, rtol=1e-6)
    beta = np.arctan2(s.y[1] - s.y[0], s.x[1] - s.x[0])
    assert beta == pytest.approx(20.0 * 0.05, rel=1e-4)


def test_partner_friction_with_the_bond_spring_stops_a_free_dimer():
    """The documented artefact (docs/simulator.md): Cundall-Strack friction between two
    partners that overlap by 0.28 <r>, with LAMMPS's lever arms r_a + r_b > |x_b - x_a|,
    sees a rigid rotation as sliding; with the bond spring it brakes the free body to rest."""
    s = _free_dimer(True, "bond")
    L0 = _angular_momentum(s)
    s.run(100000, 5e-7)
    assert abs(_angular_momentum(s)) < 1e-3 * abs(L0)


def test_relative_spring_rings_at_its_analytic_period():
    """Spring on phi_a - phi_b: counter-rotation at omega^2 = k_rot (1/I_a + 1/I_b)."""
    s = _free_dimer(False, "relative", omega=0.0)
    s.dim_damp[:] = 0.0
    s.w[:] = [1.0, -1.0]
    inertia = s.inertia[0]
    period = 2 * np.pi / np.sqrt(6.25e-4 * 2 / inertia)
    dt = period / 400
    ws = []
    for _ in range(800):
        s.run(1, dt)
        ws.append(s.w[0])
    ws = np.array(ws)
    crossings = np.where(np.diff(np.sign(ws)) != 0)[0]
    measured = 2 * np.mean(np.diff(crossings)) * dt
    assert measured == pytest.approx(period, rel=0.01)
    # undamped: the counter-rotation keeps its amplitude, the pair does not turn
    assert np.abs(ws[-400:]).max() == pytest.approx(1.0, rel=2e-3)
    assert abs(_angular_momentum(s)) < 1e-12
