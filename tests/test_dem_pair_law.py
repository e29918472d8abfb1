"""The DEM's pair law beyond head-on collisions (tangential force, spin, Coulomb cap,
disk-on-disk rolling) and the continuity of a run split in chunks."""

from __future__ import annotations

import numpy as np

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
