"""The coupled DEM-thermal run of a dirt cone (paper Sec. II, Fig. 4, Table S-I).

A trapezoidal pile of dimers rests on a row of fixed grains (the ice). After it settles
(its side angle is the repose angle ``theta0``), the run alternates two steps:

1. the steady heat solve in the layer (:mod:`.heat`) gives ``j_c(x)`` and the local melt
   speed ``v_c = v_ice j_c / (h_eff (T_air - T_ice))``; bare ice melts at ``v_ice``;
2. ``update_every_steps`` DEM steps (:mod:`.kernels`) during which every fixed grain
   moves down at the melt speed under it and the pile creeps and flows.

Diagnostics (:mod:`.profiles`) are taken every ``output_every_updates`` heat updates.
Everything here is in-memory computation; :mod:`dirtcone.pipeline.simulate_job` reads the
configuration and writes the files.
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from dirtcone.errors import DirtconeWarning, ModelDomainError
from dirtcone.model.dem.engine import ContactLaw, GrainSystem, disk_mass_kg
from dirtcone.model.dem.heat import (
    HeatParams,
    energy_closure_mismatch,
    ice_flux_from_gradient_W_m,
    melt_speed_m_s,
    solve_layer_heat,
)
from dirtcone.model.dem.piles import (
    Assembly,
    combine,
    dimer_pile,
    ice_layer,
    lammps_pile_lattice,
)
from dirtcone.model.dem.profiles import (
    cone_diagnostics,
    grid_for,
    layer_profiles,
    pile_side_angle_deg,
)

# --------------------------------------------------------------------------- parameters


@dataclass(frozen=True)
class GrainsConfig:
    """Grains (Table S-I). Radii [m], area density [kg m-2]."""

    mean_radius_m: float = 2.5e-4
    polydispersity: float = 0.20
    area_density_kg_m2: float = 2.0
    fixed_grain_radius_over_mean: float = 0.6
    #: centre spacing of the fixed grains over their diameter (< 1: they overlap, so no
    #: mobile grain slips between them even on a 45 degree slope)
    fixed_grain_spacing_over_diameter: float = 0.9

    def __post_init__(self):
        _req(self.mean_radius_m > 0, "grains.mean_radius_m", "must be > 0")
        _req(0 <= self.polydispersity < 1, "grains.polydispersity", "must be in [0, 1)")
        _req(self.area_density_kg_m2 > 0, "grains.area_density_kg_m2", "must be > 0")
        _req(self.fixed_grain_radius_over_mean > 0, "grains.fixed_grain_radius_over_mean",
             "must be > 0")
        _req(0.3 <= self.fixed_grain_spacing_over_diameter <= 1.0,
             "grains.fixed_grain_spacing_over_diameter", "must be in [0.3, 1]")


@dataclass(frozen=True)
class ContactConfig:
    """Contact law and dimers (Table S-I). gamma_t is not in the table: LAMMPS' default
    gamma_t = gamma_n / 2 is used."""

    k_n_N_m: float = 1e3
    k_t_over_k_n: float = 0.285
    gamma_n_N_s_m: float = 0.01
    gamma_t_N_s_m: float = 0.005
    mu: float = 0.6
    clamp_normal: bool = True
    dimer_cohesion_N: float = 7e-2
    dimer_rotational_spring_N_m_rad: float = 6.25e-4
    #: damping ratio of the rotational spring's dashpot (not in Table S-I; 0.36 is the
    #: damping ratio of the normal contact with Table S-I's k_n and gamma)
    dimer_damping_ratio: float = 0.36
    #: whether the two disks of a dimer also exert the tangential (friction) contact force
    #: on each other (see docs/simulator.md: it changes the repose angle)
    dimer_partner_friction: bool = False
    #: what the rotational spring acts on: "bond" (each disk's rotation relative to the
    #: line of centres) or "relative" (phi_a - phi_b only); see docs/simulator.md
    dimer_spring: str = "bond"

    def __post_init__(self):
        _req(self.k_n_N_m > 0, "contact.k_n_N_m", "must be > 0")
        _req(self.k_t_over_k_n > 0, "contact.k_t_over_k_n", "must be > 0")
        _req(self.gamma_n_N_s_m >= 0 and self.gamma_t_N_s_m >= 0, "contact.gamma_*",
             "must be >= 0")
        _req(math.isfinite(self.mu) and self.mu >= 0, "contact.mu", "must be a finite "
             "number >= 0 (above 1.5 a DirtconeWarning says it is implausible)")
        _req(self.dimer_cohesion_N >= 0, "contact.dimer_cohesion_N", "must be >= 0")
        _req(self.dimer_damping_ratio >= 0, "contact.dimer_damping_ratio", "must be >= 0")
        _req(self.dimer_spring in ("bond", "relative"), "contact.dimer_spring",
             f"must be 'bond' or 'relative', got {self.dimer_spring!r}")
        _req(self.dimer_rotational_spring_N_m_rad >= 0,
             "contact.dimer_rotational_spring_N_m_rad", "must be >= 0")
        self.law()                  # the contact law's own checks (and its mu warning)

    def law(self) -> ContactLaw:
        return ContactLaw(k_n_N_m=self.k_n_N_m, k_t_N_m=self.k_t_over_k_n * self.k_n_N_m,
                          mu=self.mu, gamma_n_N_s_m=self.gamma_n_N_s_m,
                          gamma_t_N_s_m=self.gamma_t_N_s_m, clamp_normal=self.clamp_normal)


@dataclass(frozen=True)
class ThermalConfig:
    """Heat problem (Table S-I) and how often it is solved."""

    lambda_W_mK: float = 0.18
    h_eff_W_m2K: float = 9.0
    T_air_C: float = 21.5
    T_ice_C: float = 0.0
    update_every_steps: int = 50000
    n_layers: int = 8
    column_spacing_over_r: float = 0.5
    #: radius of the probe disk rolled on the grains to define their top surface, over
    #: <r>; the surface is then averaged over +- one probe radius. A probe of ~2 <r>
    #: bridges the gaps between surface grains, which would otherwise open air-filled
    #: slots down to the ice whose walls collect heat (a grain-scale artefact that feeds
    #: back: the ice under a slot melts up to 5x faster).
    probe_radius_over_r: float = 2.0

    def __post_init__(self):
        _req(self.lambda_W_mK > 0, "thermal.lambda_W_mK", "must be > 0")
        _req(self.h_eff_W_m2K > 0, "thermal.h_eff_W_m2K", "must be > 0")
        _req(self.T_air_C > self.T_ice_C, "thermal.T_air_C", "must exceed T_ice_C")
        _req(self.update_every_steps >= 1, "thermal.update_every_steps", "must be >= 1")
        _req(self.n_layers >= 1, "thermal.n_layers", "must be >= 1")
        _req(self.column_spacing_over_r > 0, "thermal.column_spacing_over_r", "must be > 0")
        _req(self.probe_radius_over_r > 0, "thermal.probe_radius_over_r", "must be > 0")

    def heat(self) -> HeatParams:
        return HeatParams(self.lambda_W_mK, self.h_eff_W_m2K, self.T_air_C, self.T_ice_C)


@dataclass(frozen=True)
class PileConfig:
    """Initial pile, in units of the mean radius ``<r>`` (paper: e_t0/r in [40, 120],
    R0/r in [80, 240])."""

    e_t0_over_r: float = 80.0
    R0_over_r: float = 160.0
    #: side angle of the cut that makes the trapezoid from the settled bed. The paper's
    #: initial pile has its foot at R0 and sides "close to the angle of repose": a cut at
    #: 35 deg is held at mu = 0.6 (the sides relax to ~32 deg, the foot stays within 8 %
    #: of R0), at mu = 0.3 the feet spread 5-19 % from 35 deg and stay within 2.5 % from
    #: 30 deg (the presets cut at 30 deg for mu <= 0.3); a steeper cut avalanches, spreads
    #: the foot ~50 % beyond R0 and ends at a run-out angle 8-10 deg lower that depends on
    #: the pile size (docs/simulator.md, the initial pile; a run warns when the foot
    #: spreads more than 10 %)
    build_side_angle_deg: float = 35.0
    #: periodic domain width over R0 (bare ice on both sides of the pile)
    domain_width_over_R0: float = 5.0

    def __post_init__(self):
        _req(self.e_t0_over_r >= 4, "pile.e_t0_over_r", "must be >= 4")
        _req(self.R0_over_r > self.e_t0_over_r / 2, "pile.R0_over_r",
             "must exceed e_t0_over_r / 2")
        _req(10 <= self.build_side_angle_deg <= 90, "pile.build_side_angle_deg",
             "must be in [10, 90]")
        _req(self.domain_width_over_R0 >= 2.5, "pile.domain_width_over_R0", "must be >= 2.5")


@dataclass(frozen=True)
class RunConfig:
    """Time stepping and duration."""

    dt_s: float = 5e-7
    v_ice_m_s: float = 1e-3
    g_m_s2: float = 10.0
    #: the run stops when the bare ice has ablated this much [m]
    z_ice_end_m: float = 0.1
    settle_max_steps: int = 400000
    #: settling ends when the mean kinetic energy per grain falls below this fraction of
    #: m g <r> (the energy of lifting a grain by one radius)
    settle_ke_fraction: float = 1e-4
    output_every_updates: int = 10
    skin_over_r: float = 0.4
    seed: int = 1
    force_dt: bool = False
    n_snapshots: int = 0
    #: threads of the DEM kernels (0: all numba threads, i.e. the machine's cores). The
    #: trajectory does not depend on it. 1 by default: on a machine whose cores are busy
    #: with other work, two threads that must meet twice per step wait for each other
    #: (measured 10x slower under a load of 6-10 on 2 cores); the paper preset uses all
    n_threads: int = 1

    def __post_init__(self):
        _req(self.dt_s > 0, "run.dt_s", "must be > 0")
        _req(self.v_ice_m_s > 0, "run.v_ice_m_s", "must be > 0")
        _req(self.g_m_s2 > 0, "run.g_m_s2", "must be > 0")
        _req(self.z_ice_end_m >= 0, "run.z_ice_end_m", "must be >= 0")
        _req(self.settle_max_steps >= 0, "run.settle_max_steps", "must be >= 0")
        _req(self.output_every_updates >= 1, "run.output_every_updates", "must be >= 1")
        _req(self.skin_over_r > 0, "run.skin_over_r", "must be > 0")
        _req(self.n_snapshots >= 0, "run.n_snapshots", "must be >= 0")
        _req(isinstance(self.n_threads, int) and self.n_threads >= 0, "run.n_threads",
             "must be an integer >= 0 (0: all cores)")


@dataclass(frozen=True)
class SimulationConfig:
    """A whole simulation. ``scenario`` is ``"cone"`` (the coupled run) or
    ``"lammps-pile"`` (the LAMMPS benchmark pile; only ``run.z_ice_end_m`` is ignored and
    ``lammps_steps`` counts)."""

    scenario: str = "cone"
    grains: GrainsConfig = field(default_factory=GrainsConfig)
    contact: ContactConfig = field(default_factory=ContactConfig)
    thermal: ThermalConfig = field(default_factory=ThermalConfig)
    pile: PileConfig = field(default_factory=PileConfig)
    run: RunConfig = field(default_factory=RunConfig)
    lammps_steps: int = 100000

    def __post_init__(self):
        _req(self.scenario in ("cone", "lammps-pile"), "scenario",
             f"must be 'cone' or 'lammps-pile', got {self.scenario!r}")
        _req(self.lammps_steps >= 0, "lammps_steps", "must be >= 0")


def _req(cond: bool, key: str, msg: str) -> None:
    from dirtcone.config import require

    require(cond, key, msg)


# ------------------------------------------------------------------------------ presets


def paper_preset(mu: float = 0.6) -> SimulationConfig:
    """Table S-I and the friction study's pile (e_t0 = delta = 80 <r>, R0 = 2 delta).

    At v_ice = 1e-3 m/s and dt = 5e-7 s, z_ice = 0.1 m needs 2e8 steps of ~4900
    grains: measured 2e7 particle-steps/s on a shared core, i.e. ~14 h for the whole run
    on one thread (``summary.json`` gives ``projected_full_run_wall_s`` of a run stopped
    early). It runs the kernels on all cores (``run.n_threads = 0``; the same trajectory
    as on one).

    The pile is cut at 35 deg, except at mu <= 0.3, where the piles' feet spread beyond
    R0 from a 35 deg cut (80 <r>: 18 %, seed 1; 20 <r> demo piles: 4-19 %) and a 30 deg
    cut is held (demo piles: feet within 2.5 %; docs/simulator.md, the initial pile).
    """
    cut = 30.0 if mu <= 0.3 else 35.0
    return SimulationConfig(contact=ContactConfig(mu=mu),
                            pile=PileConfig(build_side_angle_deg=cut),
                            run=RunConfig(n_threads=0))


#: The demo's scalings relative to the paper (see :func:`demo_preset`).
DEMO_SCALING = {
    "length_scale": 0.25,   # e_t0, R0 and delta in grains: 20 <r> and 40 <r> (paper 80, 160)
    "stiffness_scale": 0.1,  # k_n, k_t, F_coh, k_rot x 0.1; gamma x sqrt(0.1); dt x sqrt(10)
    "v_ice_speedup": 10.0,   # v_ice = 0.01 m/s (paper 1e-3)
}


def demo_preset(mu: float = 0.6) -> SimulationConfig:
    """A cone in minutes on two cores: the paper's problem at a quarter of its size in
    grains, with softer (but still rigid-limit) contacts and a faster melt.

    - length: e_t0 = 20 <r>, R0 = 40 <r> and delta = lambda/h_eff = 20 <r> (lambda scaled
      by 1/4), so e_t0/delta = 1 and R0/delta = 2 as in the friction study. Cost: the layer
      is 10 grains thick (40 in the paper) and e_t,inf ~ 4 <r>, so e_t, e_s and A carry
      grain-scale noise of order <r>/e_t, and the steady state is barely resolved.
    - stiffness: k_n, k_t, F_coh and k_rot x 0.1 (overlaps stay < 1e-3 <r> under the
      pile's weight; dimer overlap F_coh/k_n unchanged), gamma x sqrt(0.1) (same
      restitution), so the contact period and dt grow by sqrt(10). Cost: none measurable in
      the quasi-static limit (the rigid-grain number k_n <r>/(m g) is still 6e3).
    - melt: v_ice x 10 (z_ice per step 10 x larger), heat updated every 1500 steps (the
      bare ice moves 0.095 <r> between updates, the paper's 50000 steps move it 0.1 <r>).
      Cost: the grains' inertial number relative to the sinking ice has a median of
      4e-4 (mu = 0.6) to 3e-3 (mu = 0.3) over a run but reaches 1.5-3e-2 in flank
      avalanches (max_inertial_number; the run warns above 1e-2); the 1500-step heat
      interval biases the cone angle by +2.5 deg (mu = 0.6) and -0.8 deg (mu = 0.3)
      against 250 steps (paired seeds; docs/simulator.md, speed against accuracy).
    - also: domain_width_over_R0 = 7, thermal.n_layers = 6, settle_max_steps = 200000
      (docs/simulator.md lists why and what each costs).
    """
    s = DEMO_SCALING["stiffness_scale"]
    ls = DEMO_SCALING["length_scale"]
    base = paper_preset(mu)
    contact = dataclasses.replace(
        base.contact, k_n_N_m=base.contact.k_n_N_m * s,
        gamma_n_N_s_m=base.contact.gamma_n_N_s_m * math.sqrt(s),
        gamma_t_N_s_m=base.contact.gamma_t_N_s_m * math.sqrt(s),
        dimer_cohesion_N=base.contact.dimer_cohesion_N * s,
        dimer_rotational_spring_N_m_rad=base.contact.dimer_rotational_spring_N_m_rad * s)
    thermal = dataclasses.replace(base.thermal, lambda_W_mK=base.thermal.lambda_W_mK * ls,
                                  update_every_steps=1500, n_layers=6)
    # the cut as the paper preset's: at mu = 0.3 the 20 <r> piles' feet spread 4-19 % from
    # a 35 deg cut (seeds 1-3) and -2.5 to +2.5 % from a 30 deg one
    pile = dataclasses.replace(base.pile, e_t0_over_r=base.pile.e_t0_over_r * ls,
                               R0_over_r=base.pile.R0_over_r * ls, domain_width_over_R0=7.0)
    v_ice = base.run.v_ice_m_s * DEMO_SCALING["v_ice_speedup"]
    run = dataclasses.replace(base.run, dt_s=base.run.dt_s / math.sqrt(s), v_ice_m_s=v_ice,
                              z_ice_end_m=0.04, settle_max_steps=200000,
                              output_every_updates=10, n_threads=1)
    return dataclasses.replace(base, contact=contact, thermal=thermal, pile=pile, run=run)


def lammps_pile_preset() -> SimulationConfig:
    """The settling pile of shared/bench/lammps_pile.in (see :func:`lammps_pile_system`)."""
    return SimulationConfig(scenario="lammps-pile")


PRESETS: dict[str, Callable[[], SimulationConfig]] = {
    "paper": paper_preset,
    "demo": demo_preset,
    "lammps-pile": lammps_pile_preset,
}


def preset(name: str) -> SimulationConfig:
    """The named preset (``paper``, ``demo``, ``lammps-pile``)."""
    if name not in PRESETS:
        raise ModelDomainError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    return PRESETS[name]()


# ------------------------------------------------------------------------- LAMMPS pile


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


# ---------------------------------------------------------------------------- the run

#: the settled pile's foot (:func:`foot_half_width_m`) this far beyond the configured R0
#: (relative) means its sides avalanched
AVALANCHE_SPREAD = 0.10
#: a max inertial number above this is past the quasi-static regime: a warning and
#: ``SimulationResult.inertial_number_exceeded``
MAX_QUASI_STATIC_INERTIAL = 1e-2
#: a heat update whose energy-closure mismatch (:func:`.heat.energy_closure_mismatch`)
#: exceeds this (relative) gives a warning at the end of the run
MAX_ENERGY_CLOSURE_MISMATCH = 0.01


@dataclass
class SimulationResult:
    """Everything a run produced, in memory (SI units, angles in degrees)."""

    config: SimulationConfig
    x_m: np.ndarray                          # profile abscissae
    series: dict[str, list] = field(default_factory=dict)   # scalar time series
    y_ice_m: list = field(default_factory=list)             # profiles at output times
    y_top_m: list = field(default_factory=list)
    snapshots: list = field(default_factory=list)           # (time, x, y, r, mobile)
    n_grains: int = 0
    n_steps: int = 0
    wall_s: float = 0.0
    kernel_s: float = 0.0
    #: steps of the final system timed in ``kernel_s`` (``n_steps`` also counts the
    #: untimed settling in the walled box, a different grain count)
    kernel_steps: int = 0
    heat_s: float = 0.0
    #: wall time of building and settling the pile, and of the melt phase [s]
    setup_wall_s: float = 0.0
    melt_wall_s: float = 0.0
    theta0_deg: float = math.nan
    #: the settled foot spread more than AVALANCHE_SPREAD beyond R0: the sides avalanched
    pile_avalanched: bool = False
    #: measured foot half-width of the settled pile [m] (configured: pile.R0_over_r <r>)
    R0_measured_m: float = math.nan
    e_t0_measured_m: float = math.nan
    #: max over every kernel call (every heat update) of :func:`inertial_number`
    max_inertial_number: float = math.nan
    #: max_inertial_number > MAX_QUASI_STATIC_INERTIAL (a DirtconeWarning was issued)
    inertial_number_exceeded: bool = False
    #: bare-ice ablation z_ice at which the maximum was reached [m]
    max_inertial_z_ice_m: float = math.nan
    final_com_height_m: float = math.nan
    final_kinetic_energy_J: float = math.nan
    #: max over the heat updates of |energy-closure mismatch| and where it was reached
    max_energy_closure_mismatch: float = math.nan
    max_energy_closure_z_ice_m: float = math.nan

    @property
    def particle_steps_per_s(self) -> float:
        """Grain-steps of the DEM kernel per second of its calls (the heat solves, the
        profiles and the building of the pile excluded)."""
        return self.n_grains * self.kernel_steps / self.kernel_s if self.kernel_s else math.nan


ProgressFn = Callable[[float, str], None]


def _make_system(cfg: SimulationConfig, a, width: float) -> GrainSystem:
    g, c, run = cfg.grains, cfg.contact, cfg.run
    return GrainSystem(a.x_m, a.y_m, a.radius_m,
                       disk_mass_kg(a.radius_m, g.area_density_kg_m2), c.law(),
                       box_width_m=width, gravity_m_s2=(0.0, -run.g_m_s2), mobile=a.mobile,
                       dimers=(a.dimer_a, a.dimer_b), dimer_force_N=c.dimer_cohesion_N,
                       dimer_k_rot_N_m_rad=c.dimer_rotational_spring_N_m_rad,
                       dimer_damping_ratio=c.dimer_damping_ratio,
                       dimer_partner_friction=c.dimer_partner_friction,
                       dimer_spring=c.dimer_spring,
                       skin_m=run.skin_over_r * g.mean_radius_m, n_threads=run.n_threads)


def _settle(system: GrainSystem, cfg: SimulationConfig, max_steps: int) -> int:
    """Run until the mean kinetic energy per grain is below ``settle_ke_fraction m g <r>``
    (checked every 5000 steps, at least 20000 steps) or ``max_steps``; return steps."""
    run = cfg.run
    mob = system.mobile
    target = (run.settle_ke_fraction * float(system.m[mob].mean()) * run.g_m_s2
              * cfg.grains.mean_radius_m * mob.sum())
    done = 0
    while done < max_steps:
        n = min(5000, max_steps - done)
        info = system.run(n, run.dt_s, force_dt=run.force_dt)
        done += n
        if info.kinetic_energy_J < target and done >= 20000:
            break
    return done


def build_cone_system(cfg: SimulationConfig) -> tuple[GrainSystem, float, int]:
    """The initial pile on its ice layer; returns (system, domain width [m], steps spent).

    Dimers on a loose lattice are first settled under gravity in a box of half-width R0
    (walls of fixed grains) on the ice layer, to make a dense random packing; the bed is
    then cut to a trapezoid of thickness e_t0 and sides at ``build_side_angle_deg`` (a
    dimer is kept only if both its disks are inside), the walls are removed, and the pile
    is settled again: sides the pile can hold relax by a few degrees, steeper ones
    avalanche (and spread the foot beyond R0).
    """
    g, c, p, run = cfg.grains, cfg.contact, cfg.pile, cfg.run
    r = g.mean_radius_m
    rng = np.random.default_rng(run.seed)
    R0 = p.R0_over_r * r
    e_t0 = p.e_t0_over_r * r
    width = p.domain_width_over_R0 * R0
    xc = 0.5 * width
    r_fix = g.fixed_grain_radius_over_mean * r
    spacing = 2 * r_fix * g.fixed_grain_spacing_over_diameter
    ice = ice_layer(width, 0.0, r_fix, spacing)
    fill = 1.6 * e_t0 + 4 * r
    overlap = c.dimer_cohesion_N / c.k_n_N_m
    bed = dimer_pile(centre_x_m=xc, base_y_m=r_fix, half_width_m=R0, thickness_m=fill,
                     side_angle_deg=90.0, mean_radius_m=r, polydispersity=g.polydispersity,
                     rng=rng, overlap_m=overlap)
    wall_y = np.arange(r_fix + spacing, 1.3 * fill + 8 * r, spacing)
    empty = np.zeros(0, np.int64)
    walls = [Assembly(np.full(wall_y.size, xc + side * (R0 + r_fix)), wall_y,
                      np.full(wall_y.size, r_fix), np.zeros(wall_y.size, bool), empty, empty)
             for side in (-1.0, 1.0)]
    n_ice = ice.x_m.size
    box = _make_system(cfg, combine(ice, bed, *walls), width)
    box.check_time_step(run.dt_s, force=run.force_dt)
    steps = _settle(box, cfg, run.settle_max_steps // 2)
    nb = bed.x_m.size
    bx, by = box.x[n_ice:n_ice + nb], box.y[n_ice:n_ice + nb]
    tan_side = math.tan(math.radians(p.build_side_angle_deg))
    height = by - r_fix
    keep = (height < e_t0) & (np.abs(bx - xc) < R0 - height / tan_side)
    pair_ok = keep[bed.dimer_a] & keep[bed.dimer_b]
    ka, kb = bed.dimer_a[pair_ok], bed.dimer_b[pair_ok]
    kept = np.concatenate([ka, kb])
    order = np.sort(kept)
    new_index = -np.ones(nb, np.int64)
    new_index[order] = np.arange(order.size)
    pile = Assembly(bx[order], by[order], bed.radius_m[order], np.ones(order.size, bool),
                    new_index[ka], new_index[kb])
    system = _make_system(cfg, combine(ice, pile), width)
    return system, width, steps


def inertial_number(system: GrainSystem, thickness_m: float, g_m_s2: float,
                    mean_radius_m: float, packing: float = 0.8, *,
                    ice_line: tuple[np.ndarray, np.ndarray, float] | None = None) -> float:
    """``I = gamma_dot d / sqrt(P / rho)`` estimated for the whole layer.

    ``gamma_dot = v_rms / e``, with ``v_rms`` the rms speed of the mobile grains
    *relative to the ice line under them* (the whole cover sinks with the melting ice; that
    rigid motion is not shear), ``d = 2 <r>``, ``P / rho = phi g e`` (lithostatic pressure
    at the base of a layer of packing fraction phi). ``ice_line = (x_grid [m], v_c [m s-1],
    width [m])`` gives the ice's local melt speed (the ice moves at ``-v_c``); without it
    the ice is taken as still. Quasi-static flow needs I << 1e-2 (below ~1e-3 the
    friction hardly depends on the rate).
    """
    mob = system.mobile
    if thickness_m <= 0 or not mob.any():
        return math.nan
    vy = system.vy[mob]
    if ice_line is not None:
        xg, v_c, width = ice_line
        vy = vy + np.interp(system.x[mob], xg, v_c, period=width)
    v_rms = math.sqrt(float(np.mean(system.vx[mob] ** 2 + vy ** 2)))
    return (v_rms / thickness_m) * 2 * mean_radius_m / math.sqrt(packing * g_m_s2
                                                                 * thickness_m)


def foot_half_width_m(x_m: np.ndarray, y_ice_m: np.ndarray, y_top_m: np.ndarray,
                      fraction: float = 0.05) -> float:
    """Half-width of the pile's foot: half the extent of the contiguous stretch, around
    the thickest column, where the layer is thicker than ``fraction`` of its maximum
    (grains that rolled away alone do not count) [m]; NaN without a layer."""
    thick = np.asarray(y_top_m) - np.asarray(y_ice_m)
    if not thick.size or not thick.max() > 0:
        return math.nan
    covered = thick > fraction * thick.max()
    i = int(np.argmax(thick))
    lo, hi = i, i
    while lo > 0 and covered[lo - 1]:
        lo -= 1
    while hi < covered.size - 1 and covered[hi + 1]:
        hi += 1
    return 0.5 * float(x_m[hi] - x_m[lo])


BuildFn = Callable[[SimulationConfig], tuple[GrainSystem, float, int]]


def run_cone(cfg: SimulationConfig, *, progress: ProgressFn | None = None,
             max_wall_s: float | None = None,
             build: BuildFn | None = None) -> SimulationResult:
    """Settle the pile, then melt the ice under it until ``run.z_ice_end_m``.

    ``progress(fraction, message)`` is called after each output; ``max_wall_s`` (total
    wall time, setup included, checked after every heat update; the setup itself is not
    interrupted) stops the melt phase early (the result says how far it got:
    ``series["z_ice_m"]``). ``build(cfg) -> (system, width [m], steps)`` replaces
    :func:`build_cone_system` (e.g. a flat periodic layer, to test the coupled loop).
    """
    if cfg.scenario != "cone":
        raise ModelDomainError("run_cone needs scenario = 'cone'")
    t_start = time.perf_counter()
    g, run, th = cfg.grains, cfg.run, cfg.thermal
    r = g.mean_radius_m
    system, width, steps_box = (build or build_cone_system)(cfg)
    system.check_time_step(run.dt_s, force=run.force_dt)
    heat = th.heat()
    xg = grid_for(width, th.column_spacing_over_r * r)
    fixed = ~system.mobile
    mob = system.mobile
    res = SimulationResult(config=cfg, x_m=xg, n_grains=system.n)
    def profiles():
        return layer_profiles(xg, system.x, system.y, system.r, mob, width_m=width,
                              mean_radius_m=r, probe_over_r=th.probe_radius_over_r)

    # -- settling of the cut pile: ice still
    t0 = time.perf_counter()
    settled = _settle(system, cfg, run.settle_max_steps // 2)
    kernel_s = time.perf_counter() - t0
    y_ice, y_top = profiles()
    res.theta0_deg = pile_side_angle_deg(xg, y_ice, y_top)
    res.e_t0_measured_m = float((y_top - y_ice).max())
    cut = cfg.pile.build_side_angle_deg
    R0 = cfg.pile.R0_over_r * r
    res.R0_measured_m = foot_half_width_m(xg, y_ice, y_top)
    spread = res.R0_measured_m / R0 - 1
    res.pile_avalanched = bool(math.isfinite(spread) and spread > AVALANCHE_SPREAD)
    if res.pile_avalanched:
        warnings.warn(DirtconeWarning(
            f"the pile's sides, cut at {cut:g} deg, avalanched to theta0 = "
            f"{res.theta0_deg:.1f} deg: its foot spread to {res.R0_measured_m / r:.1f} <r>, "
            f"{100 * spread:.0f} % beyond R0 = {cfg.pile.R0_over_r:g} <r>, and theta0 is "
            f"an avalanche's run-out angle, not the angle the pile can hold; cut at a lower "
            f"angle (pile.build_side_angle_deg) for the paper's initial pile"), stacklevel=2)
    if progress:
        progress(0.0, f"settled in {settled} steps: theta0 = {res.theta0_deg:.1f} deg, "
                      f"e_t0 = {res.e_t0_measured_m / r:.1f} <r>")
    steps_settle = settled + steps_box

    # -- melting
    t_melt_start = time.perf_counter()
    res.setup_wall_s = t_melt_start - t_start
    z_ice = 0.0
    base = float(np.median(y_ice))
    keys = ("time_s", "z_ice_m", "h_m", "e_t_m", "H_m", "e_s_m", "A", "theta_deg",
            "theta_top_deg", "kinetic_energy_J", "inertial_number", "heat_into_ice_W_m",
            "com_height_m", "energy_closure_mismatch")
    res.series = {k: [] for k in keys}
    heat_s = 0.0
    update = 0
    max_inertial = 0.0
    snap_every = None
    n_updates_total = max(math.ceil(run.z_ice_end_m / (run.v_ice_m_s * run.dt_s
                                                           * th.update_every_steps)), 0)
    if run.n_snapshots:
        snap_every = max(n_updates_total // run.n_snapshots, 1)

    def record(t_melt):
        y_i, y_t = profiles()
        d = cone_diagnostics(xg, y_i, y_t, base_level_m=base - z_ice,
                             min_height_m=4 * r, window_m=2 * r)
        ke = system.kinetic_energy_J()
        inert = inertial_number(system, float((y_t - y_i).max()), run.g_m_s2, r,
                                ice_line=ice_line[0])
        vals = (t_melt, z_ice, d.h_m, d.e_t_m, d.H_m, d.e_s_m, d.A, d.theta_deg,
                d.theta_top_deg, ke, inert, last_total[0], system.centre_of_mass_y_m(),
                closure[0])
        for k, v in zip(keys, vals, strict=True):
            res.series[k].append(float(v))
        res.y_ice_m.append(y_i)
        res.y_top_m.append(y_t)
        return inert

    last_total = [math.nan]
    closure = [math.nan]           # energy-closure mismatch of the latest heat update
    max_closure = 0.0
    ice_line = [None]
    record(0.0)
    while update < n_updates_total:
        y_ice, y_top = profiles()
        t0 = time.perf_counter()
        sol = solve_layer_heat(xg, y_ice, y_top, heat, n_layers=th.n_layers,
                               min_thickness_m=0.05 * r)
        heat_s += time.perf_counter() - t0
        last_total[0] = sol.total_W_m
        v_c = melt_speed_m_s(sol.j_c_W_m2, heat, run.v_ice_m_s)
        system.fixed_vy[fixed] = -np.interp(system.x[fixed], xg, v_c, period=width)
        ice_line[0] = (xg, v_c, width)
        # energy closure: heat through the ice surface (Fourier, from the gradient)
        # against the latent heat of the melt the ice grains are given
        closure[0] = energy_closure_mismatch(
            ice_flux_from_gradient_W_m(sol, heat), xg[0], xg[-1], system.x[fixed],
            -system.fixed_vy[fixed], width, heat, run.v_ice_m_s)
        if abs(closure[0]) > max_closure:
            max_closure, res.max_energy_closure_z_ice_m = abs(closure[0]), z_ice
        t0 = time.perf_counter()
        system.run(th.update_every_steps, run.dt_s, force_dt=run.force_dt)
        kernel_s += time.perf_counter() - t0
        inert = inertial_number(system, float((y_top - y_ice).max()), run.g_m_s2, r,
                                ice_line=ice_line[0])
        update += 1
        z_ice = run.v_ice_m_s * run.dt_s * th.update_every_steps * update
        if math.isfinite(inert) and inert > max_inertial:
            max_inertial, res.max_inertial_z_ice_m = inert, z_ice
        if snap_every and update % snap_every == 0:
            res.snapshots.append((update * th.update_every_steps * run.dt_s,
                                  *system.snapshot().values()))
        # checked after every update (the setup before the melt is never interrupted)
        stop = max_wall_s is not None and time.perf_counter() - t_start > max_wall_s
        if update % run.output_every_updates == 0 or update == n_updates_total or stop:
            inert = record(update * th.update_every_steps * run.dt_s)
            if math.isfinite(inert) and inert > max_inertial:   # (its thickness is newer)
                max_inertial, res.max_inertial_z_ice_m = inert, z_ice
            if progress:
                s = res.series
                progress(update / n_updates_total,
                         f"z_ice = {z_ice * 1e3:.2f} mm: H = {s['H_m'][-1] * 1e3:.2f} mm, "
                         f"e_t = {s['e_t_m'][-1] * 1e3:.2f} mm, "
                         f"theta = {s['theta_deg'][-1]:.1f} deg, I = {inert:.1e}")
        if stop:
            break
    res.n_steps = steps_settle + update * th.update_every_steps
    res.kernel_s = kernel_s
    res.kernel_steps = settled + update * th.update_every_steps
    res.heat_s = heat_s
    res.max_inertial_number = max_inertial if update else math.nan
    res.inertial_number_exceeded = bool(max_inertial > MAX_QUASI_STATIC_INERTIAL)
    if res.inertial_number_exceeded:
        warnings.warn(DirtconeWarning(
            f"the inertial number reached {max_inertial:.2g} (> "
            f"{MAX_QUASI_STATIC_INERTIAL:g}) at z_ice = {res.max_inertial_z_ice_m * 1e3:.2f} "
            f"mm: the grains flowed faster than quasi-statically for part of the run, so "
            f"the friction there depends on the rate; lower run.v_ice_m_s (the series "
            f"inertial_number in sim.nc says when)"),
            stacklevel=2)
    res.max_energy_closure_mismatch = max_closure if update else math.nan
    if max_closure > MAX_ENERGY_CLOSURE_MISMATCH:
        warnings.warn(DirtconeWarning(
            f"energy closure: the heat through the ice surface (from the temperature "
            f"gradient) and the latent heat of the melt given to the ice differ by up to "
            f"{100 * max_closure:.2g} % (> {100 * MAX_ENERGY_CLOSURE_MISMATCH:g} %, at "
            f"z_ice = {res.max_energy_closure_z_ice_m * 1e3:.2f} mm): the heat mesh is too "
            f"coarse for the layer's shape; raise thermal.n_layers or lower "
            f"thermal.column_spacing_over_r (the series energy_closure_mismatch in "
            f"sim.nc says when)"), stacklevel=2)
    res.final_com_height_m = system.centre_of_mass_y_m()
    res.final_kinetic_energy_J = system.kinetic_energy_J()
    res.wall_s = time.perf_counter() - t_start
    res.melt_wall_s = time.perf_counter() - t_melt_start
    return res


def projected_wall_s(res: SimulationResult) -> float:
    """Wall time a cone run stopped early (``max_wall_s``) would need to reach
    ``run.z_ice_end_m``: its setup plus its melt phase scaled by the depth left; NaN for a
    run that did not melt at all. [s]"""
    z = res.series.get("z_ice_m", [])
    if res.config.scenario != "cone" or len(z) < 2 or z[-1] <= 0:
        return math.nan
    return res.setup_wall_s + res.melt_wall_s * res.config.run.z_ice_end_m / z[-1]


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


def run_simulation(cfg: SimulationConfig, *, progress: ProgressFn | None = None,
                   max_wall_s: float | None = None) -> SimulationResult:
    """Run the scenario ``cfg.scenario`` names."""
    if cfg.scenario == "lammps-pile":
        return run_lammps_pile(cfg, progress=progress)
    return run_cone(cfg, progress=progress, max_wall_s=max_wall_s)
