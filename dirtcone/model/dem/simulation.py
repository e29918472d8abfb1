"""The coupled DEM-thermal run of a dirt cone, and the LAMMPS benchmark system."""

from __future__ import annotations

from dirtcone.model.dem.engine import ContactLaw, GrainSystem, disk_mass_kg
from dirtcone.model.dem.piles import lammps_pile_lattice


def lammps_pile_law() -> ContactLaw:
    """The contact law of shared/bench/lammps_pile.in (``gran/hooke/history``).

    ``1000.0 285.0 5.1e4 NULL 0.6 1``: k_n, k_t [N m-1], gamma_n = 5.1e4 s-1 per unit
    reduced mass, gamma_t = NULL -> gamma_n / 2, mu = 0.6, tangential damping on; no clamp
    of the normal force (LAMMPS' default ``limit_damping`` off).
    """
    return ContactLaw(k_n_N_m=1000.0, k_t_N_m=285.0, mu=0.6, gamma_n_per_mass_s=5.1e4,
                      gamma_t_per_mass_s=0.5 * 5.1e4, clamp_normal=False)


def lammps_pile_system() -> GrainSystem:
    """The 4000-disk settling pile of lammps_pile.in, ready to run at dt = 5e-7 s.

    Box x in [0, 0.06) periodic, frictional floor y = 0 (``wall/gran`` with the pair's
    law), gravity 10 m s-2 down, area density 2 kg m-2 (``density/disc``), skin 1e-4 m
    (``neighbor 0.0001 bin``, rebuilt when a grain moved more than half the skin).
    """
    a = lammps_pile_lattice()
    return GrainSystem(a.x_m, a.y_m, a.radius_m, disk_mass_kg(a.radius_m, 2.0),
                       lammps_pile_law(), box_width_m=0.06, gravity_m_s2=(0.0, -10.0),
                       floor_y_m=0.0, skin_m=1e-4)
