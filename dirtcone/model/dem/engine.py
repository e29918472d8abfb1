"""The grain system: state arrays, contact law, stability guards, and the stepping call.

:class:`GrainSystem` holds a 2D assembly of disks as float64 structure-of-arrays (the
layout the numba kernels in :mod:`.kernels` work on), periodic in x, with optional fixed
grains (prescribed vertical velocity: the ice layer), dimer bonds and a flat floor.
:meth:`GrainSystem.run` advances it; the loop over steps runs inside the kernel.

Stability guards (:meth:`GrainSystem.check_time_step`): the time step must not exceed
``SAFE_FRACTION`` of the shortest oscillation period in the system, the contact period
``2 pi sqrt(m_eff,min / k_n)`` or the dimer rotational spring's period
``2 pi sqrt(I_min / (2 k_rot))``; past it the run is refused unless forced. During a run
the kinetic energy is checked every ``check_every`` steps and the run stops with
:class:`DEMBlowUpError` when it exceeds ten times the energy the system could release.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from dataclasses import dataclass

import numba
import numpy as np

from dirtcone.errors import DirtconeWarning, ModelDomainError
from dirtcone.model.dem import kernels as K

#: Largest allowed ``dt / T_min`` (T_min: shortest contact or dimer-spring period).
SAFE_FRACTION = 1.0 / 20.0

#: what a dimer's rotational spring acts on (see :mod:`.kernels`)
DIMER_SPRINGS = {"bond": K.SPRING_BOND, "relative": K.SPRING_RELATIVE}

#: Friction coefficients above this get a :class:`DirtconeWarning` (granular materials
#: lie in 0.1-1; the paper studies 0.3 and 0.6).
MU_WARN_ABOVE = 1.5


class DEMBlowUpError(ModelDomainError):
    """The DEM integration became unstable (energy blow-up, escaped grain, overflow)."""


class TimeStepError(ModelDomainError):
    """The requested time step exceeds the safe fraction of the shortest period."""


@dataclass(frozen=True)
class ContactLaw:
    """Linear spring-dashpot normal force and Cundall-Strack friction (Table S-I).

    Damping is the sum of an absolute dashpot [N s m-1] (Table S-I's gamma) and one per
    unit reduced mass [s-1] (LAMMPS' ``gran/hooke/history`` convention).
    """

    k_n_N_m: float
    k_t_N_m: float
    mu: float
    gamma_n_N_s_m: float = 0.0
    gamma_t_N_s_m: float = 0.0
    gamma_n_per_mass_s: float = 0.0
    gamma_t_per_mass_s: float = 0.0
    clamp_normal: bool = False

    def __post_init__(self):
        for name in ("k_n_N_m", "k_t_N_m"):
            if not getattr(self, name) > 0:
                raise ModelDomainError(f"contact law: {name} must be > 0, got "
                                       f"{getattr(self, name)}")
        if not (math.isfinite(self.mu) and self.mu >= 0):
            raise ModelDomainError(f"contact law: mu must be a finite number >= 0, got "
                                   f"{self.mu}")
        if self.mu > MU_WARN_ABOVE:
            warnings.warn(
                f"contact law: mu = {self.mu:g} is above {MU_WARN_ABOVE:g}; granular friction "
                f"coefficients lie in 0.1-1 (the paper studies 0.3 and 0.6) and at such mu "
                f"every contact sticks: check the friction coefficient (contact.mu)",
                DirtconeWarning, stacklevel=3)


@dataclass
class RunInfo:
    """What one call of :meth:`GrainSystem.run` did."""

    steps: int
    rebuilds: int
    kinetic_energy_J: float
    max_kinetic_energy_J: float


def resolve_threads(n_threads: int) -> int:
    """The kernels' thread count for a requested ``n_threads`` (0: all numba threads)."""
    most = int(numba.config.NUMBA_NUM_THREADS)
    if isinstance(n_threads, bool) or not isinstance(n_threads, (int, np.integer)) \
            or n_threads < 0:
        raise ModelDomainError(f"n_threads must be an integer >= 0 (0: all {most} numba "
                               f"threads), got {n_threads!r}")
    if n_threads > most:
        raise ModelDomainError(f"n_threads = {n_threads} exceeds the {most} threads numba "
                               f"may use here (NUMBA_NUM_THREADS): ask for at most {most}")
    return int(n_threads) or most


def disk_mass_kg(radius_m, area_density_kg_m2):
    """Mass of a disk of a 2D material of given area density: ``m = rho_A pi r^2``. [kg]"""
    return area_density_kg_m2 * np.pi * np.asarray(radius_m) ** 2


class GrainSystem:
    """A periodic-in-x 2D disk assembly with its contact law and bonds.

    On one thread the contact forces go straight into the grains' sums (no per-contact
    buffers, no gather; the same sums to the bit, :func:`.kernels._pair_forces`);
    ``scatter_on_one_thread = False`` runs the buffered path there too (for the
    benchmark that compares the two, benchmarks/bench_dem_serial.py).

    Parameters
    ----------
    x_m, y_m, radius_m, mass_kg
        Positions [m], radii [m] and masses [kg] (float arrays of one length).
    law
        The contact law.
    box_width_m
        Period in x. [m]
    gravity_m_s2
        Gravity vector (gx, gy). [m s-2]
    mobile
        False for fixed grains (they move only at their prescribed ``fixed_vy``).
    floor_y_m
        Height of a flat frictional floor (same contact law), or None.
    dimers
        (a, b) index arrays of bonded pairs, or None.
    dimer_force_N, dimer_k_rot_N_m_rad
        The constant attraction within a dimer [N] and its rotational spring [N m rad-1].
    dimer_partner_friction
        True: the partners of a dimer also touch through the ordinary contact law (normal
        and Cundall-Strack tangential force); False: normal force only.
    dimer_spring
        What the rotational spring acts on: ``"bond"`` (each disk's rotation relative to
        the line of centres: neither disk rolls on nor spins against its partner) or
        ``"relative"`` (``phi_a - phi_b`` only: the two disks may turn together by the
        same angle whatever the bond does, not against each other).
    dimer_damping_ratio
        Damping ratio of the rotational spring's dashpot (``c = 2 zeta sqrt(k_rot I)``).
    skin_m
        Verlet-list skin. [m]
    n_threads
        Threads of the kernels (numba's parallel loops); 0: all numba threads
        (``numba.config.NUMBA_NUM_THREADS``, the machine's cores unless the environment
        says otherwise). The trajectory does not depend on it (every force sum has a fixed
        order); only the speed does.
    """

    scatter_on_one_thread: bool = True

    def __init__(self, x_m, y_m, radius_m, mass_kg, law: ContactLaw, *, box_width_m: float,
                 gravity_m_s2=(0.0, -10.0), mobile=None, floor_y_m: float | None = None,
                 dimers=None, dimer_force_N: float = 0.0, dimer_k_rot_N_m_rad: float = 0.0,
                 dimer_damping_ratio: float = 0.0, dimer_partner_friction: bool = False,
                 dimer_spring: str = "bond",
                 skin_m: float | None = None, vx_m_s=None, vy_m_s=None, omega_rad_s=None,
                 n_threads: int = 1):
        self.n_threads = resolve_threads(n_threads)
        self.x = np.ascontiguousarray(x_m, dtype=np.float64).copy()
        n = self.x.size
        self.y = np.ascontiguousarray(y_m, dtype=np.float64).copy()
        self.r = np.ascontiguousarray(radius_m, dtype=np.float64).copy()
        self.m = np.ascontiguousarray(mass_kg, dtype=np.float64).copy()
        if not (self.y.size == self.r.size == self.m.size == n):
            raise ModelDomainError("x, y, radius and mass must have the same length")
        if n == 0 or np.any(self.r <= 0) or np.any(self.m <= 0):
            raise ModelDomainError("radii and masses must be > 0 (and at least one grain)")
        self.inertia = 0.5 * self.m * self.r ** 2
        self.mobile = (np.ones(n, dtype=np.bool_) if mobile is None
                       else np.ascontiguousarray(mobile, dtype=np.bool_).copy())
        self.fixed_vy = np.zeros(n)
        self.vx = np.zeros(n) if vx_m_s is None else np.asarray(vx_m_s, float).copy()
        self.vy = np.zeros(n) if vy_m_s is None else np.asarray(vy_m_s, float).copy()
        self.w = np.zeros(n) if omega_rad_s is None else np.asarray(omega_rad_s, float).copy()
        self.phi = np.zeros(n)
        self.law = law
        self.box_width_m = float(box_width_m)
        self.gravity = (float(gravity_m_s2[0]), float(gravity_m_s2[1]))
        self.floor_y_m = floor_y_m
        if dimers is None:
            dimers = (np.zeros(0, np.int64), np.zeros(0, np.int64))
        self.dim_a = np.ascontiguousarray(dimers[0], dtype=np.int64)
        self.dim_b = np.ascontiguousarray(dimers[1], dtype=np.int64)
        self.partner = -np.ones(n, np.int64)
        if np.intersect1d(self.dim_a, self.dim_b).size or np.unique(
                np.concatenate([self.dim_a, self.dim_b])).size != 2 * self.dim_a.size:
            raise ModelDomainError("a grain belongs to more than one dimer")
        self.partner[self.dim_a] = self.dim_b
        self.partner[self.dim_b] = self.dim_a
        self.dimer_force_N = float(dimer_force_N)
        self.dimer_k_rot = float(dimer_k_rot_N_m_rad)
        self.dimer_partner_friction = bool(dimer_partner_friction)
        if dimer_spring not in DIMER_SPRINGS:
            raise ModelDomainError(f"dimer_spring must be one of {sorted(DIMER_SPRINGS)}, "
                                   f"got {dimer_spring!r}")
        self.dimer_spring = dimer_spring
        # dashpot of the rotational spring: c = 2 zeta sqrt(k_rot I) (I of the lighter disk)
        i_min = np.minimum(self.inertia[self.dim_a], self.inertia[self.dim_b])
        self.dim_damp = 2.0 * float(dimer_damping_ratio) * np.sqrt(self.dimer_k_rot * i_min)
        dxb = K._min_image_np(self.x[self.dim_b] - self.x[self.dim_a], self.box_width_m) \
            if self.dim_a.size else np.zeros(0)
        beta = np.arctan2(self.y[self.dim_b] - self.y[self.dim_a], dxb)
        self.dim_ca = -beta
        self.dim_cb = -beta.copy()
        self.skin_m = float(skin_m if skin_m is not None else 0.4 * np.mean(self.r))
        if self.box_width_m < 2 * (2 * self.r.max() + self.skin_m):
            raise ModelDomainError(f"box width {self.box_width_m} m is too small for grains "
                                   f"of radius up to {self.r.max()} m")
        self.x %= self.box_width_m
        cap = K.MAX_NEIGHBOURS * n
        self.nbr = np.zeros(cap, np.int32)
        self.nn = np.zeros(n + 1, np.int64)
        self.hx = np.zeros(cap)
        self.hy = np.zeros(cap)
        self._nbr_old = np.zeros(cap, np.int32)
        self._nn_old = np.zeros(n + 1, np.int64)
        self._hx_old = np.zeros(cap)
        self._hy_old = np.zeros(cap)
        # the transposed list and the per-contact force buffers of the parallel kernels
        self._tn = np.zeros(n + 1, np.int64)
        self._tk = np.zeros(cap, np.int64)
        self._cfx = np.zeros(cap)
        self._cfy = np.zeros(cap)
        self._ctor = np.zeros(cap)
        self._ctouch = np.zeros(cap, np.uint8)
        self._dim_of = -np.ones(n, np.int64)
        self._dim_of[self.dim_a] = np.arange(self.dim_a.size)
        self._dim_of[self.dim_b] = np.arange(self.dim_b.size)
        self._dbuf = np.zeros((self.dim_a.size, 8))
        self.x_ref = self.x.copy()
        self.y_ref = self.y.copy()
        self.whx = np.zeros(n)
        self.why = np.zeros(n)
        self.fx = np.zeros(n)
        self.fy = np.zeros(n)
        self.tq = np.zeros(n)
        self._info = np.zeros(4)
        self._left = None          # the state (and parameters) the last run left behind
        self.steps_done = 0
        self.time_s = 0.0

    @property
    def n(self) -> int:
        return self.x.size

    # -- stability -------------------------------------------------------------------
    def contact_period_s(self) -> float:
        """Shortest contact oscillation period ``2 pi sqrt(m_eff,min / k_n)``. [s]"""
        mm = self.m[self.mobile]
        if mm.size == 0:
            return math.inf
        smallest = np.sort(mm)[:2]
        meff = smallest[0] * smallest[1] / smallest.sum() if smallest.size == 2 else smallest[0]
        if (~self.mobile).any() or self.floor_y_m is not None:
            meff = min(meff, mm.min())
        return 2 * math.pi * math.sqrt(meff / max(self.law.k_n_N_m, self.law.k_t_N_m))

    def dimer_period_s(self) -> float:
        """Shortest rotational-spring period ``2 pi sqrt(I_min / (2 k_rot))`` of a dimer. [s]

        The factor 2 covers the coupling through the bond (the exact mode lies between
        ``k_rot/I`` and ``2 k_rot/I``).
        """
        if self.dim_a.size == 0 or self.dimer_k_rot == 0:
            return math.inf
        imin = min(self.inertia[self.dim_a].min(), self.inertia[self.dim_b].min())
        return 2 * math.pi * math.sqrt(imin / (2 * self.dimer_k_rot))

    def max_stable_dt_s(self) -> float:
        """``SAFE_FRACTION`` times the shortest period. [s]"""
        return SAFE_FRACTION * min(self.contact_period_s(), self.dimer_period_s())

    def check_time_step(self, dt_s: float, *, force: bool = False) -> None:
        """Refuse ``dt_s`` above :meth:`max_stable_dt_s` unless ``force``."""
        if not dt_s > 0:
            raise TimeStepError(f"time step must be > 0, got {dt_s}")
        limit = self.max_stable_dt_s()
        if dt_s > limit and not force:
            raise TimeStepError(
                f"time step {dt_s:.3g} s exceeds {SAFE_FRACTION:.3g} of the shortest period "
                f"(contact {self.contact_period_s():.3g} s, dimer spring "
                f"{self.dimer_period_s():.3g} s): use dt <= {limit:.3g} s, or force it "
                f"(force_dt = true in [run], or --force-dt on the command line) knowing the "
                f"integration may be inaccurate or unstable")

    # -- energy ----------------------------------------------------------------------
    def _par(self, ke_limit: float) -> np.ndarray:
        law = self.law
        par = np.zeros(K.N_PAR)
        par[K.KN] = law.k_n_N_m
        par[K.KT] = law.k_t_N_m
        par[K.GN_ABS] = law.gamma_n_N_s_m
        par[K.GN_RED] = law.gamma_n_per_mass_s
        par[K.GT_ABS] = law.gamma_t_N_s_m
        par[K.GT_RED] = law.gamma_t_per_mass_s
        par[K.MU] = law.mu
        par[K.CLAMP] = 1.0 if law.clamp_normal else 0.0
        par[K.GX], par[K.GY] = self.gravity
        par[K.LX] = self.box_width_m
        par[K.FLOOR_ON] = 0.0 if self.floor_y_m is None else 1.0
        par[K.Y_FLOOR] = 0.0 if self.floor_y_m is None else self.floor_y_m
        par[K.F_COH] = self.dimer_force_N
        par[K.K_ROT] = self.dimer_k_rot
        par[K.SKIN] = self.skin_m
        par[K.KE_LIMIT] = ke_limit
        par[K.PARTNER_FRICTION] = 1.0 if self.dimer_partner_friction else 0.0
        par[K.DIMER_SPRING] = DIMER_SPRINGS[self.dimer_spring]
        return par

    def energies_J(self) -> dict[str, float]:
        """Kinetic, gravitational, contact-elastic and dimer energies. [J]"""
        ke, pg, pc, pd = K.energies(self.x, self.y, self.vx, self.vy, self.w, self.phi,
                                    self.r, self.m, self.inertia, self.mobile,
                                    self._par(math.inf), self.nbr, self.nn, self.hx,
                                    self.hy, self.whx, self.why, self.dim_a, self.dim_b,
                                    self.dim_ca, self.dim_cb)
        return {"kinetic": ke, "gravity": pg, "contact": pc, "dimer": pd,
                "total": ke + pg + pc + pd}

    def kinetic_energy_J(self) -> float:
        return float(K.kinetic_energy(self.vx, self.vy, self.w, self.m, self.inertia,
                                      self.mobile))

    def translational_kinetic_energy_J(self) -> float:
        """Sum of m v^2 / 2 over mobile grains (what LAMMPS' ``compute ke`` reports). [J]"""
        mob = self.mobile
        return float(0.5 * (self.m[mob] * (self.vx[mob] ** 2 + self.vy[mob] ** 2)).sum())

    def energy_scale_J(self) -> float:
        """Energy the system could release: kinetic + elastic + gravity drop + dimer snaps. [J]"""
        mob = self.mobile
        g = math.hypot(*self.gravity)
        drop = (self.m[mob] * g * (self.y[mob] - self.y[mob].min())).sum() if mob.any() else 0
        snap = self.dim_a.size * self.dimer_force_N * self.r.mean()
        floor = (self.m[mob] * g * self.r.mean()).sum() if mob.any() else 0.0
        e = self.energies_J()
        return e["kinetic"] + e["contact"] + drop + snap + floor

    def centre_of_mass_y_m(self) -> float:
        mob = self.mobile
        return float((self.m[mob] * self.y[mob]).sum() / self.m[mob].sum())

    # -- stepping --------------------------------------------------------------------
    def _state_arrays(self, par: np.ndarray) -> tuple[np.ndarray, ...]:
        """What the forces depend on (``fixed_vy`` excepted, see :meth:`run`)."""
        p = par.copy()
        p[K.KE_LIMIT] = 0.0
        return (self.x, self.y, self.vx, self.vy, self.w, self.phi, self.r, self.m,
                self.mobile, self.hx, self.hy, self.whx, self.why, self.dim_ca, self.dim_cb,
                self.dim_damp, p)

    def _unchanged_since_last_run(self, par: np.ndarray) -> bool:
        if self._left is None:
            return False
        now = self._state_arrays(par)
        return len(now) == len(self._left) and all(
            a.shape == b.shape and np.array_equal(a, b) for a, b in zip(now, self._left,
                                                                        strict=True))

    def run(self, n_steps: int, dt_s: float, *, force_dt: bool = False,
            check_every: int = 1000, blowup_factor: float = 10.0) -> RunInfo:
        """Advance ``n_steps`` steps of ``dt_s``; raise on an unstable step or blow-up.

        Consecutive calls continue one trajectory exactly (the forces of the last step are
        kept) as long as nothing but ``fixed_vy`` was changed in between; a change of
        positions, velocities, histories, grains or contact law is detected (the state is
        compared with the one the last call left) and the neighbour list and forces are
        then rebuilt at entry. A new ``fixed_vy`` acts from the next force evaluation on,
        as a speed change at the step boundary would.
        """
        self.check_time_step(dt_s, force=force_dt)
        ke_limit = blowup_factor * self.energy_scale_J()
        par = self._par(ke_limit)
        recompute = not self._unchanged_since_last_run(par)
        if recompute:
            self._info[3] = 0.0            # rebuild the list (histories are carried over)
        rebuilds0 = self._info[0]
        self._info[2] = 0.0
        # one thread: the serial twin, which never touches numba's thread pool (so a
        # process forked from one whose pool runs, e.g. a sweep's worker, is safe)
        kernel = K.run_steps if self.n_threads > 1 else K.run_steps_serial
        before = numba.get_num_threads() if self.n_threads > 1 else 0
        if before:                           # thread-local in numba: restored below
            numba.set_num_threads(self.n_threads)
        try:
            status, done = kernel(
                int(n_steps), float(dt_s), self.x, self.y, self.vx, self.vy, self.w,
                self.phi, self.r, self.m, self.inertia, self.mobile, self.partner,
                self.fixed_vy, par, self.nbr, self.nn, self.hx, self.hy, self._nbr_old,
                self._nn_old, self._hx_old, self._hy_old, self.x_ref, self.y_ref, self._tn,
                self._tk, self._cfx, self._cfy, self._ctor, self._ctouch, self.whx, self.why,
                self.dim_a, self.dim_b, self.dim_ca, self.dim_cb, self.dim_damp,
                self._dim_of, self._dbuf, self.fx, self.fy, self.tq, max(1, int(check_every)),
                self._info, recompute, self.n_threads == 1 and self.scatter_on_one_thread)
        finally:
            if before:
                numba.set_num_threads(before)
        self._left = (tuple(a.copy() for a in self._state_arrays(par))
                      if status == K.STATUS_OK else None)
        self.steps_done += int(done)
        self.time_s += int(done) * dt_s
        if status == K.STATUS_BLOWUP:
            raise DEMBlowUpError(
                f"energy blow-up after {self.steps_done} steps (t = {self.time_s:.4g} s): "
                f"kinetic energy {self._info[1]:.3g} J exceeds {ke_limit:.3g} J "
                f"({blowup_factor:g} x the energy the grains could release). The time step "
                f"{dt_s:.3g} s is too large for this contact law (safe limit "
                f"{self.max_stable_dt_s():.3g} s): reduce dt")
        if status == K.STATUS_ESCAPED:
            raise DEMBlowUpError(
                f"after {self.steps_done} steps a grain left the domain (non-finite or far "
                f"away position): the integration is unstable; reduce dt (time step "
                f"{dt_s:.3g} s, safe limit {self.max_stable_dt_s():.3g} s)")
        if status == K.STATUS_OVERFLOW:
            raise DEMBlowUpError(
                f"after {self.steps_done} steps the grains have more than {K.MAX_NEIGHBOURS} "
                f"neighbours each on average, or one grain more than {K.MAX_ROW}: grains "
                f"overlap massively (unstable integration?); reduce dt (time step {dt_s:.3g} s, safe limit "
                f"{self.max_stable_dt_s():.3g} s)")
        return RunInfo(int(done), int(self._info[0] - rebuilds0), float(self._info[1]),
                       float(self._info[2]))

    # -- state (checkpoints) ------------------------------------------------------------
    def get_state(self) -> dict[str, np.ndarray]:
        """Every array the trajectory depends on (positions, velocities, rotations, the
        neighbour list and its contact histories, the last step's forces, ...), copied, as
        a flat mapping of arrays; with :meth:`set_state`, a system built from the same
        grains and configuration continues the trajectory bit for bit (a checkpoint: the
        caller stores the arrays; this module reads and writes no files)."""
        state = {k: v.copy() for k, v in vars(self).items() if isinstance(v, np.ndarray)}
        state["_scalars"] = np.array([self.steps_done, self.time_s,
                                      0.0 if self._left is None else 1.0])
        return state

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        """Restore what :meth:`get_state` returned (of a system with the same grains: the
        array shapes and dtypes are checked)."""
        mine = {k: v for k, v in vars(self).items() if isinstance(v, np.ndarray)}
        missing = sorted(set(mine) - set(state))
        if missing:
            raise ModelDomainError(f"grain-system state lacks {', '.join(missing)}")
        for k, cur in mine.items():
            new = np.asarray(state[k])
            if new.shape != cur.shape or new.dtype != cur.dtype:
                raise ModelDomainError(
                    f"grain-system state: {k} has shape {new.shape} ({new.dtype}), this "
                    f"system's has {cur.shape} ({cur.dtype}): not the same grains")
            setattr(self, k, np.array(new, dtype=cur.dtype, copy=True, order="C"))
        steps, t, continuous = (float(v) for v in state["_scalars"])
        self.steps_done, self.time_s = int(steps), t
        # the state a run left: the next run continues it without recomputing the forces
        self._left = (tuple(a.copy() for a in self._state_arrays(self._par(0.0)))
                      if continuous else None)

    def snapshot(self) -> dict[str, np.ndarray]:
        return {"x_m": self.x.copy(), "y_m": self.y.copy(), "radius_m": self.r.copy(),
                "mobile": self.mobile.copy()}


def replace_law(law: ContactLaw, **changes) -> ContactLaw:
    return dataclasses.replace(law, **changes)
