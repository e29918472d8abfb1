"""Configuration of a DEM-thermal run (Table S-I) and its presets.

Six frozen dataclasses, validated on construction (a message names the key), and the
presets ``paper``, ``demo`` and ``lammps-pile``. Split from :mod:`.simulation`
(architecture review R8); :mod:`.simulation` re-exports every name.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field

from dirtcone.errors import ModelDomainError
from dirtcone.model.dem.engine import ContactLaw
from dirtcone.model.dem.heat import HeatParams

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


def with_speedups(cfg: SimulationConfig, *, v_ice_speedup: float = 1.0,
                  heat_interval_factor: float = 1.0, skin_over_r: float | None = None,
                  stiffness_scale: float = 1.0, column_spacing_over_r: float | None = None,
                  n_layers: int | None = None) -> SimulationConfig:
    """``cfg`` with the speed-ups of docs/simulator.md (settings chosen on the
    speed/accuracy chart):

    - ``v_ice_speedup``: ``v_ice`` x s and the heat interval / s (the bare ice moves as
      far between heat updates);
    - ``heat_interval_factor``: the heat interval x f;
    - ``skin_over_r``: the Verlet skin (the list is rebuilt when a grain moved half of it:
      exact for any skin, so only the speed and the round-off change);
    - ``stiffness_scale``: ``k_n``, ``k_t``, ``F_coh``, ``k_rot`` x s, ``gamma`` x sqrt(s)
      (the same restitution and dimer overlap), ``dt`` / sqrt(s) (the same steps per
      contact period);
    - ``column_spacing_over_r``, ``n_layers``: the heat mesh.
    """
    c, th, run = cfg.contact, cfg.thermal, cfg.run
    s = float(stiffness_scale)
    contact = dataclasses.replace(
        c, k_n_N_m=c.k_n_N_m * s, gamma_n_N_s_m=c.gamma_n_N_s_m * math.sqrt(s),
        gamma_t_N_s_m=c.gamma_t_N_s_m * math.sqrt(s), dimer_cohesion_N=c.dimer_cohesion_N * s,
        dimer_rotational_spring_N_m_rad=c.dimer_rotational_spring_N_m_rad * s)
    dt = run.dt_s / math.sqrt(s)
    steps = round(th.update_every_steps * run.dt_s / dt / v_ice_speedup * heat_interval_factor)
    thermal = dataclasses.replace(
        th, update_every_steps=max(steps, 1),
        column_spacing_over_r=(th.column_spacing_over_r if column_spacing_over_r is None
                               else column_spacing_over_r),
        n_layers=th.n_layers if n_layers is None else int(n_layers))
    run = dataclasses.replace(run, dt_s=dt, v_ice_m_s=run.v_ice_m_s * v_ice_speedup,
                              skin_over_r=run.skin_over_r if skin_over_r is None
                              else skin_over_r)
    return dataclasses.replace(cfg, contact=contact, thermal=thermal, run=run)


#: The speed-ups the ``paper`` preset applies to Table S-I (:func:`with_speedups`), chosen
#: on the speed/accuracy chart (benchmarks/bench_speed_accuracy.py --paper; their measured
#: costs: docs/simulator.md, settings chosen on the speed/accuracy chart).
#: Measured (pile e_t0 = 10 <r>, z_ice = 1 delta, mu = 0.6, against Table S-I at v_ice x 3):
#: combined, theta -0.57 deg, A -0.006, H +1.6 %, e_t +1.6 % (the realisation scatter,
#: seed 2 against 1: theta -0.04 deg, H -1.6 %, e_t -2.2 %). The contact stiffness stays
#: Table S-I's: x 0.1 moved theta by -0.8 deg and A by -0.10 alone, and took the
#: combination past 3 % of H.
#: The heat interval and mesh were re-chosen at paper scale (80 <r>, mu = 0.6, the same
#: settled pile, benchmarks/bench_heat_mesh_paper.py; docs/simulator.md, the heat at paper
#: scale): with the heat every 16667 steps (1 <r> of bare-ice melt per update) the energy
#: closure left 0.1 % at z_ice = 1.25-1.5 mm and reached 13-41 % on every mesh from 0.5
#: <r> x 8 to 2 <r> x 4 (a grain-scale zigzag of the ice line that each update's melt
#: overshoots); every 5000 steps it did so from 0.8 mm; every 1667 steps (0.1 <r> per
#: update, Table S-I's melt per update) it stayed within 0.06 % on Table S-I's 0.5 <r> x 8
#: mesh (to 1.75 mm, flat), and within 0.30 % on 2 <r> x 4 (to 3.5 mm, wandering between
#: -0.06 and -0.30 %). The mesh is Table S-I's: 2 x 4 is cheaper (its solve 0.6 % of an
#: update's wall time against 2.8 %, under load 5-9), but the flat closure was preferred
#: for a 100 mm run that could not be redone in the session.
PAPER_SPEEDUPS: dict[str, float] = {
    "v_ice_speedup": 30.0,          # v_ice = 0.03 m/s; heat interval 50000 / 30 steps
    "heat_interval_factor": 1.0,    # ... 1667 steps, 0.1 <r> of bare-ice melt (x 10 on
                                    # the 10 <r> pile: unstable at 80 <r>, see above)
    "skin_over_r": 1.2,             # Verlet skin (Table S-I has none: 0.4 before)
    "column_spacing_over_r": 0.5,   # heat mesh: Table S-I's, a column every 0.5 <r> ...
    "n_layers": 8,                  # ... and 8 layers (2 <r> x 4 on the 10 <r> pile)
}


def paper_preset(mu: float = 0.6, *, table_s1: bool = False) -> SimulationConfig:
    """The friction study's pile (e_t0 = delta = 80 <r>, R0 = 2 delta) with Table S-I's
    values and the speed-ups :data:`PAPER_SPEEDUPS` (``table_s1``: without them).

    With the speed-ups: 6.7e6 melt steps of ~4900 grains, projected 0.5 h of DEM work on
    one idle thread at 1.94e7 particle-steps/s (benchmarks/run_paper_scale.py
    --project-only), plus 4000 heat updates (every 1667 steps, 0.5 <r> x 8 mesh).
    Table S-I alone: at v_ice = 1e-3 m/s and dt = 5e-7 s, z_ice = 0.1 m needs 2e8 steps
    of ~4900 grains: measured 2e7 particle-steps/s on a shared core, i.e. ~14 h for the
    whole run on one thread (``summary.json`` gives ``projected_full_run_wall_s`` of a
    run stopped early). It runs the kernels on all cores (``run.n_threads = 0``; the same
    trajectory as on one).

    The pile is cut at 35 deg, except at mu <= 0.3, where the piles' feet spread beyond
    R0 from a 35 deg cut (80 <r>: 18 %, seed 1; 20 <r> demo piles: 4-19 %) and a 30 deg
    cut is held (demo piles: feet within 2.5 %; docs/simulator.md, the initial pile).
    """
    cut = 30.0 if mu <= 0.3 else 35.0
    cfg = SimulationConfig(contact=ContactConfig(mu=mu),
                           pile=PileConfig(build_side_angle_deg=cut),
                           run=RunConfig(n_threads=0))
    return cfg if table_s1 else with_speedups(cfg, **PAPER_SPEEDUPS)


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
    base = paper_preset(mu, table_s1=True)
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
