"""The coupled DEM-thermal run of a dirt cone (paper Sec. II, Fig. 4, Table S-I).

A trapezoidal pile of dimers rests on a row of fixed grains (the ice). After it settles
(its side angle is the repose angle ``theta0``), the run alternates two steps:

1. the steady heat solve in the layer (:mod:`.heat`) gives ``j_c(x)`` and the local melt
   speed ``v_c = v_ice j_c / (h_eff (T_air - T_ice))``; bare ice melts at ``v_ice``;
2. ``update_every_steps`` DEM steps (:mod:`.kernels`) during which every fixed grain
   moves down at the melt speed under it and the pile creeps and flows.

Diagnostics (:mod:`.profiles`) are taken every ``output_every_updates`` heat updates.
The melt phase is a :class:`MeltLoop`, whose whole state (the grains' and its own) is a
flat mapping of arrays (:meth:`MeltLoop.state`): a run may stop at a heat update, hand
that state to its caller (a checkpoint) and continue from it later to the same final
state, bit for bit. Everything here is in-memory computation;
:mod:`dirtcone.pipeline.simulate_job` reads the configuration and writes the files (the
checkpoints included).

The configuration and presets live in :mod:`.config`, the result in :mod:`.result`, the
LAMMPS scenario in :mod:`.lammps` (all re-exported here).
"""

from __future__ import annotations

import json
import math
import time
import warnings
from collections.abc import Callable, Mapping

import numpy as np

from dirtcone.errors import DirtconeWarning, ModelDomainError
from dirtcone.model.dem.config import (  # noqa: F401  (re-exported)
    DEMO_SCALING,
    PRESETS,
    ContactConfig,
    GrainsConfig,
    PileConfig,
    RunConfig,
    SimulationConfig,
    ThermalConfig,
    demo_preset,
    lammps_pile_preset,
    paper_preset,
    preset,
)
from dirtcone.model.dem.engine import GrainSystem, disk_mass_kg
from dirtcone.model.dem.heat import (
    energy_closure_mismatch,
    ice_flux_from_gradient_W_m,
    melt_speed_m_s,
    solve_layer_heat,
)
from dirtcone.model.dem.lammps import (  # noqa: F401  (re-exported)
    lammps_pile_law,
    lammps_pile_system,
    run_lammps_pile,
)
from dirtcone.model.dem.piles import Assembly, combine, dimer_pile, ice_layer
from dirtcone.model.dem.profiles import (
    cone_diagnostics,
    foot_half_width_m,
    grid_for,
    layer_profiles,
    pile_side_angle_deg,
)
from dirtcone.model.dem.result import (  # noqa: F401  (re-exported)
    ProgressFn,
    SimulationResult,
    projected_wall_s,
)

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


def _settle(system: GrainSystem, cfg: SimulationConfig, max_steps: int, *,
            should_stop: Callable[[], bool] | None = None) -> int:
    """Run until the mean kinetic energy per grain is below ``settle_ke_fraction m g <r>``
    (checked every 5000 steps, at least 20000 steps) or ``max_steps``; return steps (-1
    when ``should_stop()`` became true, checked every 5000 steps)."""
    run = cfg.run
    mob = system.mobile
    target = (run.settle_ke_fraction * float(system.m[mob].mean()) * run.g_m_s2
              * cfg.grains.mean_radius_m * mob.sum())
    done = 0
    while done < max_steps:
        n = min(5000, max_steps - done)
        info = system.run(n, run.dt_s, force_dt=run.force_dt)
        done += n
        if should_stop is not None and should_stop():
            return -1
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


BuildFn = Callable[[SimulationConfig], tuple[GrainSystem, float, int]]
StateFn = Callable[[dict[str, np.ndarray]], None]

#: the melt loop's scalar state, in the order of ``state["loop.scalars"]``
_LOOP_SCALARS = ("update", "z_ice_m", "base_m", "heat_s", "kernel_s", "max_inertial",
                 "max_closure", "last_total_W_m", "closure", "settled", "steps_settle",
                 "setup_wall_s", "melt_wall_s", "wall_s")
#: the result's scalars that the setup measured, kept in the state
_RESULT_SCALARS = ("theta0_deg", "e_t0_measured_m", "R0_measured_m", "pile_avalanched",
                   "max_inertial_z_ice_m", "max_energy_closure_z_ice_m")
_SERIES_KEYS = ("time_s", "z_ice_m", "h_m", "e_t_m", "H_m", "e_s_m", "A", "theta_deg",
                "theta_top_deg", "kinetic_energy_J", "inertial_number", "heat_into_ice_W_m",
                "com_height_m", "energy_closure_mismatch")


class MeltLoop:
    """The melt phase of a cone run: heat solve, ``update_every_steps`` DEM steps, and the
    diagnostics, one heat update per :meth:`step`.

    Its whole state (the grains', the counters, the series and profiles so far) is
    :meth:`state`, a flat mapping of arrays; :meth:`from_state` rebuilds the loop from it,
    and the resumed run then follows the uninterrupted one bit for bit.
    """

    def __init__(self, cfg: SimulationConfig, system: GrainSystem, width_m: float,
                 res: SimulationResult):
        self.cfg, self.system, self.width_m, self.res = cfg, system, float(width_m), res
        th, run = cfg.thermal, cfg.run
        self.r = cfg.grains.mean_radius_m
        self.heat = th.heat()
        self.xg = res.x_m
        self.fixed = ~system.mobile
        self.s = dict.fromkeys(_LOOP_SCALARS, 0.0)
        self.s.update(last_total_W_m=math.nan, closure=math.nan)
        self.v_c: np.ndarray | None = None          # the latest melt speeds under the layer
        self.n_updates_total = max(math.ceil(run.z_ice_end_m / (
            run.v_ice_m_s * run.dt_s * th.update_every_steps)), 0)
        self.snap_every = (max(self.n_updates_total // run.n_snapshots, 1)
                           if run.n_snapshots else None)

    @property
    def update(self) -> int:
        return int(self.s["update"])

    @property
    def done(self) -> bool:
        return self.update >= self.n_updates_total

    def profiles(self) -> tuple[np.ndarray, np.ndarray]:
        sy = self.system
        return layer_profiles(self.xg, sy.x, sy.y, sy.r, sy.mobile, width_m=self.width_m,
                              mean_radius_m=self.r,
                              probe_over_r=self.cfg.thermal.probe_radius_over_r)

    def _ice_line(self):
        return None if self.v_c is None else (self.xg, self.v_c, self.width_m)

    def start(self, y_ice: np.ndarray) -> None:
        """The first output, of the settled pile (``y_ice``: its ice line)."""
        self.s["base_m"] = float(np.median(y_ice))
        self.res.series = {k: [] for k in _SERIES_KEYS}
        self.record(0.0)

    def record(self, t_melt_s: float) -> float:
        """One output: the diagnostics into the series, the profiles; returns the inertial
        number of its layer."""
        s, sy, r = self.s, self.system, self.r
        y_i, y_t = self.profiles()
        d = cone_diagnostics(self.xg, y_i, y_t, base_level_m=s["base_m"] - s["z_ice_m"],
                             min_height_m=4 * r, window_m=2 * r)
        inert = inertial_number(sy, float((y_t - y_i).max()), self.cfg.run.g_m_s2, r,
                                ice_line=self._ice_line())
        vals = (t_melt_s, s["z_ice_m"], d.h_m, d.e_t_m, d.H_m, d.e_s_m, d.A, d.theta_deg,
                d.theta_top_deg, sy.kinetic_energy_J(), inert, s["last_total_W_m"],
                sy.centre_of_mass_y_m(), s["closure"])
        for k, v in zip(_SERIES_KEYS, vals, strict=True):
            self.res.series[k].append(float(v))
        self.res.y_ice_m.append(y_i)
        self.res.y_top_m.append(y_t)
        return inert

    def _track_inertial(self, inert: float) -> None:
        if math.isfinite(inert) and inert > self.s["max_inertial"]:
            self.s["max_inertial"] = inert
            self.res.max_inertial_z_ice_m = self.s["z_ice_m"]

    def step(self, *, force_output: bool = False, progress: ProgressFn | None = None
             ) -> None:
        """One heat update: solve, set the ice's melt speeds, run the DEM steps, and record
        an output when one is due (or ``force_output``)."""
        cfg, s, sy = self.cfg, self.s, self.system
        th, run = cfg.thermal, cfg.run
        xg, width = self.xg, self.width_m
        y_ice, y_top = self.profiles()
        t0 = time.perf_counter()
        sol = solve_layer_heat(xg, y_ice, y_top, self.heat, n_layers=th.n_layers,
                               min_thickness_m=0.05 * self.r)
        s["heat_s"] += time.perf_counter() - t0
        s["last_total_W_m"] = sol.total_W_m
        self.v_c = melt_speed_m_s(sol.j_c_W_m2, self.heat, run.v_ice_m_s)
        fixed = self.fixed
        sy.fixed_vy[fixed] = -np.interp(sy.x[fixed], xg, self.v_c, period=width)
        # energy closure: heat through the ice surface (Fourier, from the gradient)
        # against the latent heat of the melt the ice grains are given
        s["closure"] = energy_closure_mismatch(
            ice_flux_from_gradient_W_m(sol, self.heat), xg[0], xg[-1], sy.x[fixed],
            -sy.fixed_vy[fixed], width, self.heat, run.v_ice_m_s)
        if abs(s["closure"]) > s["max_closure"]:
            s["max_closure"] = abs(s["closure"])
            self.res.max_energy_closure_z_ice_m = s["z_ice_m"]
        t0 = time.perf_counter()
        sy.run(th.update_every_steps, run.dt_s, force_dt=run.force_dt)
        s["kernel_s"] += time.perf_counter() - t0
        inert = inertial_number(sy, float((y_top - y_ice).max()), run.g_m_s2, self.r,
                                ice_line=self._ice_line())
        s["update"] += 1
        update = self.update
        s["z_ice_m"] = run.v_ice_m_s * run.dt_s * th.update_every_steps * update
        self._track_inertial(inert)
        if self.snap_every and update % self.snap_every == 0:
            self.res.snapshots.append((update * th.update_every_steps * run.dt_s,
                                       *sy.snapshot().values()))
        if (update % run.output_every_updates == 0 or update == self.n_updates_total
                or force_output):
            self._track_inertial(self.record(update * th.update_every_steps * run.dt_s))
            if progress:
                ser = self.res.series
                progress(update / self.n_updates_total,
                         f"z_ice = {s['z_ice_m'] * 1e3:.2f} mm: H = {ser['H_m'][-1] * 1e3:.2f}"
                         f" mm, e_t = {ser['e_t_m'][-1] * 1e3:.2f} mm, theta = "
                         f"{ser['theta_deg'][-1]:.1f} deg, I = {ser['inertial_number'][-1]:.1e}")

    # -- state ------------------------------------------------------------------------
    def state(self) -> dict[str, np.ndarray]:
        """The loop's whole state as a flat mapping of arrays (see :meth:`from_state`)."""
        res = self.res
        st = {f"sys.{k}": v for k, v in self.system.get_state().items()}
        st["loop.scalars"] = np.array([self.s[k] for k in _LOOP_SCALARS], float)
        st["loop.result"] = np.array([float(getattr(res, k)) for k in _RESULT_SCALARS])
        st["loop.names"] = np.array(json.dumps([_LOOP_SCALARS, _RESULT_SCALARS]))
        st["loop.width_m"] = np.array(self.width_m)
        st["loop.x_m"] = self.xg.copy()
        st["loop.v_c"] = np.zeros(0) if self.v_c is None else self.v_c.copy()
        st["loop.v_c_set"] = np.array(self.v_c is not None)
        for k, v in res.series.items():
            st[f"series.{k}"] = np.asarray(v, float)
        st["profiles.y_ice_m"] = np.asarray(res.y_ice_m, float)
        st["profiles.y_top_m"] = np.asarray(res.y_top_m, float)
        snaps = res.snapshots
        st["snap.t"] = np.array([sn[0] for sn in snaps], float)
        for i, k in enumerate(("x_m", "y_m", "radius_m", "mobile"), start=1):
            st[f"snap.{k}"] = (np.stack([sn[i] for sn in snaps]) if snaps
                               else np.zeros((0, self.system.n)))
        return st

    @classmethod
    def from_state(cls, cfg: SimulationConfig, state: Mapping[str, np.ndarray]
                   ) -> MeltLoop:
        """The loop :meth:`state` described, for the same configuration ``cfg``."""
        names = json.loads(str(np.asarray(state["loop.names"])))
        if names != [list(_LOOP_SCALARS), list(_RESULT_SCALARS)]:
            raise ModelDomainError("melt-loop state of another version of dirtcone: its "
                                   "scalars differ; start the run again")
        width = float(state["loop.width_m"])
        sys_state = {k[4:]: np.asarray(v) for k, v in state.items() if k.startswith("sys.")}
        a = Assembly(sys_state["x"], sys_state["y"], sys_state["r"], sys_state["mobile"],
                     sys_state["dim_a"], sys_state["dim_b"])
        system = _make_system(cfg, a, width)
        system.set_state(sys_state)
        res = SimulationResult(config=cfg, x_m=np.asarray(state["loop.x_m"], float).copy(),
                               n_grains=system.n)
        for k, v in zip(_RESULT_SCALARS, np.asarray(state["loop.result"]), strict=True):
            setattr(res, k, bool(v) if k == "pile_avalanched" else float(v))
        res.series = {k: [float(v) for v in np.asarray(state[f"series.{k}"])]
                      for k in _SERIES_KEYS}
        res.y_ice_m = [row.copy() for row in np.asarray(state["profiles.y_ice_m"])]
        res.y_top_m = [row.copy() for row in np.asarray(state["profiles.y_top_m"])]
        res.snapshots = [(float(t), *(np.asarray(state[f"snap.{k}"])[i].copy() for k in
                                      ("x_m", "y_m", "radius_m")),
                          np.asarray(state["snap.mobile"])[i].astype(bool))
                         for i, t in enumerate(np.asarray(state["snap.t"]))]
        loop = cls(cfg, system, width, res)
        loop.s = {k: float(v) for k, v in zip(_LOOP_SCALARS, np.asarray(
            state["loop.scalars"]), strict=True)}
        if bool(state["loop.v_c_set"]):
            loop.v_c = np.asarray(state["loop.v_c"], float).copy()
        return loop


def _setup(cfg: SimulationConfig, build: BuildFn | None, progress: ProgressFn | None,
           should_stop: Callable[[], bool] | None) -> tuple[MeltLoop | None, np.ndarray]:
    """Build and settle the pile, measure it (warn if its sides avalanched); the melt
    loop, or None when ``should_stop`` stopped the settling."""
    run, r = cfg.run, cfg.grains.mean_radius_m
    system, width, steps_box = (build or build_cone_system)(cfg)
    system.check_time_step(run.dt_s, force=run.force_dt)
    xg = grid_for(width, cfg.thermal.column_spacing_over_r * r)
    # -- settling of the cut pile: ice still
    t0 = time.perf_counter()
    settled = _settle(system, cfg, run.settle_max_steps // 2, should_stop=should_stop)
    kernel_s = time.perf_counter() - t0
    if settled < 0:
        return None, xg
    loop = settled_loop(cfg, system, width, settled=settled, steps_box=steps_box,
                        kernel_s=kernel_s, progress=progress)
    return loop, xg


#: the configuration keys that do not enter the building and settling of the pile (the
#: heat mesh and interval are first used by the melt; the threads do not change the
#: trajectory): a settled pile may be carried over between configurations that differ
#: only in these (:func:`reseat_settled`)
SETTLE_FREE_KEYS = frozenset({"thermal.column_spacing_over_r", "thermal.n_layers",
                              "thermal.update_every_steps", "run.n_threads"})


def settled_loop(cfg: SimulationConfig, system: GrainSystem, width_m: float, *,
                 settled: int, steps_box: int, kernel_s: float,
                 progress: ProgressFn | None = None) -> MeltLoop:
    """The melt loop of a settled pile: the pile measured on ``cfg``'s heat mesh (a
    warning if its sides avalanched) and its first output recorded."""
    r = cfg.grains.mean_radius_m
    xg = grid_for(width_m, cfg.thermal.column_spacing_over_r * r)
    res = SimulationResult(config=cfg, x_m=xg, n_grains=system.n)
    loop = MeltLoop(cfg, system, width_m, res)
    loop.s["kernel_s"] = kernel_s
    y_ice, y_top = loop.profiles()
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
            f"angle (pile.build_side_angle_deg) for the paper's initial pile"), stacklevel=3)
    if progress:
        progress(0.0, f"settled in {settled} steps: theta0 = {res.theta0_deg:.1f} deg, "
                      f"e_t0 = {res.e_t0_measured_m / r:.1f} <r>")
    loop.s["settled"] = settled
    loop.s["steps_settle"] = settled + steps_box
    loop.start(y_ice)
    return loop


def reseat_settled(state: Mapping[str, np.ndarray], cfg_from: SimulationConfig,
                   cfg_to: SimulationConfig) -> MeltLoop:
    """The melt loop of ``cfg_to`` at the start of its melt, from the state of a loop of
    ``cfg_from`` at the start of its melt (:meth:`MeltLoop.state` right after the setup).

    The two configurations may differ only in :data:`SETTLE_FREE_KEYS` (otherwise a
    :class:`ModelDomainError` names the keys): the settled grains are then those that
    ``cfg_to``'s own setup makes, and only the measurements on the heat mesh (theta0,
    e_t0, R0, the first output) are made again, on ``cfg_to``'s mesh.
    """
    from dirtcone.config import to_mapping

    def flat(m, prefix=""):
        out = {}
        for k, v in m.items():
            out.update(flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {prefix + k: v})
        return out

    a, b = flat(to_mapping(cfg_from)), flat(to_mapping(cfg_to))
    differ = sorted(k for k in set(a) | set(b)
                    if k not in SETTLE_FREE_KEYS and a.get(k) != b.get(k))
    if differ:
        raise ModelDomainError(f"a settled pile cannot be carried over: the configurations "
                               f"differ in {', '.join(differ[:4])} (only "
                               f"{', '.join(sorted(SETTLE_FREE_KEYS))} may)")
    old = MeltLoop.from_state(cfg_from, state)
    if old.update != 0:
        raise ModelDomainError("a settled pile cannot be carried over from a loop that has "
                               f"already melted ({old.update} heat updates)")
    sys_state = old.system.get_state()
    asm = Assembly(sys_state["x"], sys_state["y"], sys_state["r"], sys_state["mobile"],
                   sys_state["dim_a"], sys_state["dim_b"])
    system = _make_system(cfg_to, asm, old.width_m)
    system.set_state(sys_state)
    s = old.s
    loop = settled_loop(cfg_to, system, old.width_m, settled=int(s["settled"]),
                        steps_box=int(s["steps_settle"] - s["settled"]),
                        kernel_s=s["kernel_s"])
    loop.s["setup_wall_s"] = s["setup_wall_s"]
    return loop


def run_cone(cfg: SimulationConfig, *, progress: ProgressFn | None = None,
             max_wall_s: float | None = None, build: BuildFn | None = None,
             resume: Mapping[str, np.ndarray] | None = None,
             checkpoint: StateFn | None = None, checkpoint_every_s: float | None = None,
             should_stop: Callable[[], bool] | None = None) -> SimulationResult:
    """Settle the pile, then melt the ice under it until ``run.z_ice_end_m``.

    ``progress(fraction, message)`` is called after each output; ``max_wall_s`` (this
    call's wall time, setup included, checked after every heat update; the setup itself is
    not interrupted) stops the melt phase early (the result says how far it got:
    ``series["z_ice_m"]``). ``build(cfg) -> (system, width [m], steps)`` replaces
    :func:`build_cone_system` (e.g. a flat periodic layer, to test the coupled loop).

    Checkpoints: ``checkpoint(state)`` is given the loop's whole state
    (:meth:`MeltLoop.state`) after the setup, then every ``checkpoint_every_s`` of wall
    time, and when the run stops early (``max_wall_s``, or ``should_stop()`` true: checked
    after every heat update and between the settling's chunks; the result then has
    ``interrupted = True``; stopped while settling, it has no state to give). ``resume``
    is such a state: the run continues from it (no setup) to the same final state as an
    uninterrupted run, bit for bit.
    """
    if cfg.scenario != "cone":
        raise ModelDomainError("run_cone needs scenario = 'cone'")
    t_start = time.perf_counter()
    if resume is not None:
        loop = MeltLoop.from_state(cfg, resume)
        t_before = loop.s["wall_s"]
    else:
        loop, xg = _setup(cfg, build, progress, should_stop)
        t_before = 0.0
        if loop is None:                      # stopped while settling
            res = SimulationResult(config=cfg, x_m=xg, interrupted=True)
            res.wall_s = time.perf_counter() - t_start
            return res
        loop.s["setup_wall_s"] = time.perf_counter() - t_start
    res = loop.res
    t_melt_start = time.perf_counter()
    melt_before = loop.s["melt_wall_s"]

    def save_state():
        now = time.perf_counter()
        loop.s["melt_wall_s"] = melt_before + now - t_melt_start
        loop.s["wall_s"] = t_before + now - t_start
        if checkpoint is not None:
            checkpoint(loop.state())
        return now

    last_save = save_state() if resume is None and checkpoint is not None else t_start
    while not loop.done:
        loop.step(progress=progress)
        now = time.perf_counter()
        wall_stop = max_wall_s is not None and now - t_start > max_wall_s
        res.interrupted = bool(should_stop is not None and should_stop())
        if (wall_stop or res.interrupted) and not loop.done:
            # stopped by max_wall_s: the last state is an output (as at the run's end); on
            # request not (a resumed run then has the uninterrupted run's outputs)
            if wall_stop and not res.interrupted and loop.update % cfg.run.output_every_updates:
                loop._track_inertial(loop.record(
                    loop.update * cfg.thermal.update_every_steps * cfg.run.dt_s))
            save_state()
            break
        if (checkpoint_every_s is not None and not loop.done
                and now - last_save > checkpoint_every_s):
            last_save = save_state()
    return _finish(loop, t_start, t_before, t_melt_start, melt_before)


def _finish(loop: MeltLoop, t_start: float, t_before: float, t_melt_start: float,
            melt_before: float) -> SimulationResult:
    """The result's totals and the end-of-run warnings."""
    res, s, sy, th = loop.res, loop.s, loop.system, loop.cfg.thermal
    update = loop.update
    res.n_steps = int(s["steps_settle"]) + update * th.update_every_steps
    res.kernel_s = s["kernel_s"]
    res.kernel_steps = int(s["settled"]) + update * th.update_every_steps
    res.heat_s = s["heat_s"]
    res.setup_wall_s = s["setup_wall_s"]
    max_inertial, max_closure = s["max_inertial"], s["max_closure"]
    res.max_inertial_number = max_inertial if update else math.nan
    res.inertial_number_exceeded = bool(max_inertial > MAX_QUASI_STATIC_INERTIAL)
    if res.inertial_number_exceeded:
        warnings.warn(DirtconeWarning(
            f"the inertial number reached {max_inertial:.2g} (> "
            f"{MAX_QUASI_STATIC_INERTIAL:g}) at z_ice = {res.max_inertial_z_ice_m * 1e3:.2f} "
            f"mm: the grains flowed faster than quasi-statically for part of the run, so "
            f"the friction there depends on the rate; lower run.v_ice_m_s (the series "
            f"inertial_number in sim.nc says when)"),
            stacklevel=3)
    res.max_energy_closure_mismatch = max_closure if update else math.nan
    if max_closure > MAX_ENERGY_CLOSURE_MISMATCH:
        warnings.warn(DirtconeWarning(
            f"energy closure: the heat through the ice surface (from the temperature "
            f"gradient) and the latent heat of the melt given to the ice differ by up to "
            f"{100 * max_closure:.2g} % (> {100 * MAX_ENERGY_CLOSURE_MISMATCH:g} %, at "
            f"z_ice = {res.max_energy_closure_z_ice_m * 1e3:.2f} mm): the heat mesh is too "
            f"coarse for the layer's shape; raise thermal.n_layers or lower "
            f"thermal.column_spacing_over_r (the series energy_closure_mismatch in "
            f"sim.nc says when)"), stacklevel=3)
    res.final_com_height_m = sy.centre_of_mass_y_m()
    res.final_kinetic_energy_J = sy.kinetic_energy_J()
    now = time.perf_counter()
    res.wall_s = t_before + now - t_start
    res.melt_wall_s = melt_before + now - t_melt_start
    return res


def run_simulation(cfg: SimulationConfig, *, progress: ProgressFn | None = None,
                   max_wall_s: float | None = None, **checkpointing) -> SimulationResult:
    """Run the scenario ``cfg.scenario`` names (``checkpointing``: :func:`run_cone`'s
    ``resume``, ``checkpoint``, ``checkpoint_every_s``, ``should_stop``; a cone run only)."""
    if cfg.scenario == "lammps-pile":
        return run_lammps_pile(cfg, progress=progress)
    return run_cone(cfg, progress=progress, max_wall_s=max_wall_s, **checkpointing)
