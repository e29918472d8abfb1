"""The LAMMPS benchmark scenario: the 4000-disk settling pile of shared/bench/lammps_pile.in.

Split from :mod:`.simulation` (architecture review R8).
"""

from __future__ import annotations

import time

import numpy as np

from dirtcone.model.dem.config import SimulationConfig
from dirtcone.model.dem.engine import ContactLaw, GrainSystem, disk_mass_kg
from dirtcone.model.dem.piles import lammps_pile_lattice
from dirtcone.model.dem.result import ProgressFn, SimulationResult


def lammps_pile_law() -> ContactLaw:
    """The contact law of shared/bench/lammps_pile.in (``gran/hooke/history``).

    ``1000.0 285.0 5.1e4 NULL 0.6 1``: k_n, k_t [N m-1], gamma_n = 5.1e4 s-1 per unit
    reduced mass, gamma_t = NULL -> gamma_n / 2, mu = 0.6, tangential damping on; no clamp
    of the normal force (LAMMPS' default ``limit_damping`` off).
    """
    return ContactLaw(k_n_N_m=1000.0, k_t_N_m=285.0, mu=0.6, gamma_n_per_mass_s=5.1e4,
                      gamma_t_per_mass_s=0.5 * 5.1e4, clamp_normal=False)


def lammps_pile_system(n_threads: int = 1) -> GrainSystem:
    """The 4000-disk settling pile of lammps_pile.in, ready to run at dt = 5e-7 s.

    Box x in [0, 0.06) periodic, frictional floor y = 0 (``wall/gran`` with the pair's
    law), gravity 10 m s-2 down, area density 2 kg m-2 (``density/disc``), skin 1e-4 m
    (``neighbor 0.0001 bin``, rebuilt when a grain moved more than half the skin).
    """
    a = lammps_pile_lattice()
    return GrainSystem(a.x_m, a.y_m, a.radius_m, disk_mass_kg(a.radius_m, 2.0),
                       lammps_pile_law(), box_width_m=0.06, gravity_m_s2=(0.0, -10.0),
                       floor_y_m=0.0, skin_m=1e-4, n_threads=n_threads)


def run_lammps_pile(cfg: SimulationConfig, *, progress: ProgressFn | None = None
                    ) -> SimulationResult:
    """The LAMMPS benchmark pile for ``cfg.lammps_steps`` steps at dt = 5e-7 s."""
    t_start = time.perf_counter()
    system = lammps_pile_system(cfg.run.n_threads)
    res = SimulationResult(config=cfg, x_m=np.zeros(0), n_grains=system.n)
    keys = ("time_s", "kinetic_energy_J", "com_height_m")
    res.series = {k: [] for k in keys}
    steps, chunk, done, kernel_s = cfg.lammps_steps, 20000, 0, 0.0

    def record():
        res.series["time_s"].append(done * 5e-7)
        res.series["kinetic_energy_J"].append(system.translational_kinetic_energy_J())
        res.series["com_height_m"].append(system.centre_of_mass_y_m())

    record()
    while done < steps:
        n = min(chunk, steps - done)
        t0 = time.perf_counter()
        system.run(n, 5e-7)
        kernel_s += time.perf_counter() - t0
        done += n
        record()
        if progress:
            progress(done / steps, f"step {done}: KE = {res.series['kinetic_energy_J'][-1]:.3e}"
                                   f" J, com_y = {res.series['com_height_m'][-1]:.5e} m")
    res.n_steps = res.kernel_steps = steps
    res.kernel_s = kernel_s
    res.final_com_height_m = system.centre_of_mass_y_m()
    res.final_kinetic_energy_J = system.translational_kinetic_energy_J()
    res.wall_s = time.perf_counter() - t_start
    return res
