"""The DEM kernels on several threads: the same trajectory, bit for bit, as on one.

Every force sum is taken in an order fixed by the neighbour list (contacts into
per-contact buffers, then each grain gathers its own in increasing contact index), so
the thread count changes nothing but the speed; one thread runs the same code compiled
without threads. Checked on the two kinds of systems the code runs: a dimer pile on the
sinking ice row (bond spring, Coulomb friction, list rebuilds), and a damped jumble on a
floor with the relative spring and partner friction.
"""

from __future__ import annotations

import dataclasses

import numba
import numpy as np
import pytest

from dirtcone.errors import ModelDomainError
from dirtcone.model.dem.engine import ContactLaw, GrainSystem, disk_mass_kg
from dirtcone.model.dem.simulation import build_cone_system, demo_preset

needs_two = pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2,
                               reason="numba may use only one thread here")

R = 2.5e-4


def _pile(n_threads):
    cfg = demo_preset(0.6)
    cfg = dataclasses.replace(
        cfg, pile=dataclasses.replace(cfg.pile, e_t0_over_r=8, R0_over_r=16),
        run=dataclasses.replace(cfg.run, settle_max_steps=2000, n_threads=n_threads,
                                skin_over_r=0.05))
    system, _, _ = build_cone_system(cfg)
    system.fixed_vy[~system.mobile] = -0.05       # the ice sinks fast: the pile moves
    return system, cfg.run.dt_s


def _jumble(n_threads):
    rng = np.random.default_rng(3)
    ii, jj = np.meshgrid(np.arange(10), np.arange(6))
    x = 1e-3 + ii.ravel() * 0.6e-3 + rng.uniform(-8e-5, 8e-5, ii.size)
    y = 0.4e-3 + jj.ravel() * 0.55e-3 + rng.uniform(-3e-5, 3e-5, ii.size)
    r = R * (1 + 0.2 * rng.uniform(-1, 1, x.size))
    r[:4] = R
    x[1], y[1] = x[0] + 1.9 * R, y[0]
    x[3], y[3] = x[2] + 1.9 * R, y[2]
    law = ContactLaw(k_n_N_m=1e3, k_t_N_m=285.0, mu=0.5, gamma_n_per_mass_s=5.1e4,
                     gamma_t_per_mass_s=2.55e4, gamma_n_N_s_m=0.003, clamp_normal=True)
    return GrainSystem(x, y, r, disk_mass_kg(r, 2.0), law, box_width_m=10 * 0.6e-3,
                       gravity_m_s2=(1.0, -10.0), floor_y_m=0.0, dimers=([0, 2], [1, 3]),
                       dimer_force_N=1e-3, dimer_k_rot_N_m_rad=6.25e-5,
                       dimer_damping_ratio=0.3, dimer_spring="relative",
                       dimer_partner_friction=True, vx_m_s=rng.normal(0, 0.05, x.size),
                       omega_rad_s=rng.normal(0, 50, x.size), skin_m=2e-5,
                       n_threads=n_threads), 5e-7


def _state(s):
    return np.concatenate([s.x, s.y, s.vx, s.vy, s.w, s.phi, s.fx, s.fy, s.tq,
                           s.hx[:s.nn[-1]], s.hy[:s.nn[-1]], s.whx, s.why])


@needs_two
@pytest.mark.parametrize("make", [_pile, _jumble], ids=["dimer-pile-on-ice", "floor-jumble"])
def test_one_and_two_threads_give_the_same_trajectory_bit_for_bit(make):
    """Also one thread's two paths: forces scattered straight into the grains' sums (its
    default) and through the per-contact buffers (as on two threads)."""
    runs = {}
    for n_threads, scatter in ((1, True), (1, False), (2, False)):
        s, dt = make(n_threads)
        s.scatter_on_one_thread = scatter
        assert s.n_threads == n_threads
        rebuilds = sum(s.run(1500, dt).rebuilds for _ in range(2))
        runs[n_threads, scatter] = (_state(s), rebuilds, s.kinetic_energy_J())
    one, reb1, ke1 = runs[1, True]
    assert reb1 > 2                        # the neighbour lists were rebuilt on the way
    assert ke1 > 0
    for key in ((1, False), (2, False)):
        other, reb, _ = runs[key]
        assert reb == reb1 and one.shape == other.shape
        np.testing.assert_array_equal(one, other, err_msg=str(key))


def test_thread_count_is_checked():
    with pytest.raises(ModelDomainError, match="n_threads"):
        _jumble(-1)
    with pytest.raises(ModelDomainError, match="NUMBA_NUM_THREADS"):
        _jumble(numba.config.NUMBA_NUM_THREADS + 1)
    s, _ = _jumble(0)
    assert s.n_threads == numba.config.NUMBA_NUM_THREADS


def test_a_run_leaves_the_callers_thread_count_alone():
    before = numba.get_num_threads()
    for n_threads in (1, numba.config.NUMBA_NUM_THREADS):
        s, dt = _jumble(n_threads)
        s.run(10, dt)
        assert numba.get_num_threads() == before


@pytest.mark.parametrize("n_threads", [1, 0])
def test_a_neighbour_list_overflow_stops_the_run_with_a_clear_error(n_threads):
    """Grains piled on one spot overflow the list (a row of more than MAX_ROW): the run
    stops with DEMBlowUpError on any thread count, and says what it means."""
    from dirtcone.model.dem.engine import DEMBlowUpError

    rng = np.random.default_rng(1)
    n = 100
    x = 2e-3 + rng.uniform(0, 1e-5, n)
    y = 2e-3 + rng.uniform(0, 1e-5, n)
    r = np.full(n, R)
    law = ContactLaw(k_n_N_m=1e3, k_t_N_m=285.0, mu=0.5)
    s = GrainSystem(x, y, r, disk_mass_kg(r, 2.0), law, box_width_m=1e-2,
                    n_threads=n_threads)
    with pytest.raises(DEMBlowUpError, match="neighbours"):
        s.run(10, 5e-7)


def test_the_openmp_wait_policy_is_overridable():
    from dirtcone.model.dem.kernels import apply_wait_policy

    assert apply_wait_policy(env := {}) == "PASSIVE" and env["OMP_WAIT_POLICY"] == "PASSIVE"
    env = {"DIRTCONE_OMP_WAIT_POLICY": "active"}
    assert apply_wait_policy(env) == "ACTIVE" and env["OMP_WAIT_POLICY"] == "ACTIVE"
    env = {"DIRTCONE_OMP_WAIT_POLICY": "none"}
    assert apply_wait_policy(env) is None and "OMP_WAIT_POLICY" not in env
    env = {"OMP_WAIT_POLICY": "active", "DIRTCONE_OMP_WAIT_POLICY": "passive"}
    assert apply_wait_policy(env) == "active"           # the environment's own wins
    with pytest.raises(ValueError, match="passive, active or none"):
        apply_wait_policy({"DIRTCONE_OMP_WAIT_POLICY": "sleepy"})
