"""Numba kernels of the 2D granular DEM (float64 structure-of-arrays, step loop inside).

Everything here is unit-free SI: positions [m], velocities [m s-1], masses [kg], forces [N].
The public entry points are :func:`run_steps` (advance N steps) and :func:`energies`
(the energy budget of a state, for tests and diagnostics); :mod:`.engine` wraps them.

Contact law (per pair, ``del = x_i - x_j``, overlap ``d = r_i + r_j - |del|``), the same
algebra as LAMMPS' ``gran/hooke/history`` so that the two codes can be compared term by
term:

- normal: ``F_n = k_n d - g_n v_n`` with ``g_n = gamma_n_abs + m_eff gamma_n_red``
  (absolute dashpot [N s m-1], as Table S-I, or per unit reduced mass [s-1], as LAMMPS);
  optionally clamped at zero (no attraction at the end of a damped contact);
- tangential (Cundall-Strack): an elastic displacement ``s`` accumulates the relative
  tangential velocity of the contact points (rotation included), is projected back on the
  tangent plane each step, and gives ``F_t = -(k_t s + g_t v_t)``; when
  ``|F_t| > mu |F_n|`` it is rescaled to the Coulomb cap and ``s`` is shortened
  consistently. ``s`` is the contact's history: carried across neighbour-list rebuilds
  and reset when the contact opens.

Dimers: the two disks of a pair attract each other with a constant force ``F_coh``
along their line of centres (whatever their distance), balanced by their normal contact
force (spring-dashpot, as above; by default the partners have no tangential contact
force, which with overlaps of ~0.3 r breaks angular-momentum conservation; the
``PARTNER_FRICTION`` flag gives them the full contact law instead), and a rotational
spring. By default (``DIMER_SPRING = SPRING_BOND``) it acts on each disk's rotation angle
relative to the bond direction ``beta`` (the angle of the line of centres):
``U = k_rot/2 [(phi_a - beta - c_a)^2 + (phi_b - beta - c_b)^2]`` with ``c`` the angles
at creation; ``SPRING_RELATIVE`` puts it on the relative rotation only,
``U = k_rot/2 (phi_a - phi_b - c_a + c_b)^2`` (the two disks may turn together by the
same angle whatever the bond does, e.g. both spin the same way while the bond stays
still, but not against each other; no force on the centres). The bond spring stops
either disk from rolling on (or spinning against) its partner while leaving the dimer
free to rotate as a whole; a dashpot ``c_rot`` acts on the rates of the same angles (``phi_dot - beta_dot``),
so the dimer's internal counter-rotation mode is damped like a contact (without it that
mode rings for ever and keeps the pile agitated). The reaction on ``beta`` is applied as
a force couple on the two centres, so linear and angular momentum are conserved exactly.

Status codes returned by :func:`run_steps`: 0 done, 2 energy blow-up (kinetic energy
above the limit or not finite), 3 a grain left the domain (cell grid too large),
4 neighbour-list overflow.
"""

from __future__ import annotations

import math
import os
import types

import numpy as np
from numba import njit, prange

#: The OpenMP wait policy this module sets, process-wide, at its import, unless the
#: environment already has ``OMP_WAIT_POLICY``: ``DIRTCONE_OMP_WAIT_POLICY`` (``passive``,
#: the default; ``active``; or ``none``: leave the OpenMP runtime's own default, which
#: spins). Why passive: the kernels' threads meet twice per step, and waiting threads that
#: spin take a shared core from the very thread they wait for: measured on 2 busy cores
#: (load 9-11), 0.7-0.9 ms per parallel region spinning against 0.05-0.1 ms sleeping, and
#: the 4000-disk pile at 2 threads 5.5e4 particle-steps/s spinning, 2.9e6 sleeping (1
#: thread: 1.1e6). On a dedicated machine ``active`` may be faster. The OpenMP runtime
#: reads it when numba first starts its threads (after this import); it also applies to
#: any other OpenMP code the process starts later. docs/simulator.md, threads.
WAIT_POLICY_ENV = "DIRTCONE_OMP_WAIT_POLICY"


def apply_wait_policy(environ=os.environ) -> str | None:
    """Set ``OMP_WAIT_POLICY`` from ``DIRTCONE_OMP_WAIT_POLICY`` (default ``passive``)
    unless it is set already; return the policy in force (None: the runtime's default).
    """
    if "OMP_WAIT_POLICY" in environ:
        return environ["OMP_WAIT_POLICY"]
    want = environ.get(WAIT_POLICY_ENV, "passive").strip().lower()
    if want not in ("passive", "active", "none"):
        raise ValueError(f"{WAIT_POLICY_ENV} = {environ[WAIT_POLICY_ENV]!r}: use passive, "
                         f"active or none")
    if want == "none":
        return None
    environ["OMP_WAIT_POLICY"] = want.upper()
    return environ["OMP_WAIT_POLICY"]


#: the wait policy in force for this process's kernels (None: the OpenMP default)
WAIT_POLICY = apply_wait_policy()

MAX_NEIGHBOURS = 32
#: most neighbours (j > i) one grain's row of the half list may hold
MAX_ROW = 64

# indices of the packed parameter vector ``par``
KN, KT, GN_ABS, GN_RED, GT_ABS, GT_RED, MU, CLAMP, GX, GY, LX, FLOOR_ON, Y_FLOOR, \
    F_COH, K_ROT, SKIN, KE_LIMIT, PARTNER_FRICTION, DIMER_SPRING, N_PAR = range(20)

#: values of ``par[DIMER_SPRING]``: what the dimers' rotational spring acts on
SPRING_BOND, SPRING_RELATIVE = 0.0, 1.0

STATUS_OK, STATUS_BLOWUP, STATUS_ESCAPED, STATUS_OVERFLOW = 0, 2, 3, 4

#: what :func:`_assemble` does after the forces (see there)
FORCES_ONLY, KICK, KICK_DRIFT = 0, 1, 2


@njit(cache=True, error_model="numpy", fastmath=True)
def _min_image(dx, lx):
    if dx > 0.5 * lx:
        return dx - lx
    if dx < -0.5 * lx:
        return dx + lx
    return dx


@njit(cache=True, error_model="numpy", fastmath=True, parallel=True)
def build_neighbours(x, y, r, mobile, partner, par, nbr, nn, hx, hy, nbr_old, nn_old, hx_old,
                     hy_old, x_ref, y_ref, tn, tk):
    """Half Verlet list (j > i, not both fixed) from a periodic-x cell list, in CSR form.

    Row ``i`` is ``nbr[nn[i]:nn[i + 1]]`` with histories ``hx, hy`` alongside; the
    transposed list ``tk[tn[j]:tn[j + 1]]`` holds, in increasing order, the indices ``k``
    of the entries with ``nbr[k] == j`` (what the force assembly gathers).

    Rows are scanned, then copied into the list, in parallel (each row by one thread, in
    the cell-list order of a serial scan, so the list does not depend on the thread
    count).
    Tangential histories of pairs present in the old list are carried over. Returns a
    status code.
    """
    n = x.shape[0]
    lx = par[LX]
    skin = par[SKIN]
    # keep the old list (CSR: row i is nbr[nn[i]:nn[i+1]]) and its histories
    for i in prange(n + 1):
        nn_old[i] = nn[i]
    for p in prange(nn[n]):
        nbr_old[p] = nbr[p]
        hx_old[p] = hx[p]
        hy_old[p] = hy[p]
    rmax = 0.0
    ymin = 1e300
    ymax = -1e300
    for i in range(n):
        if r[i] > rmax:
            rmax = r[i]
        if y[i] < ymin:
            ymin = y[i]
        if y[i] > ymax:
            ymax = y[i]
    cs = 2.0 * rmax + skin
    ncx = max(int(lx / cs), 1)
    csx = lx / ncx
    ncy = int((ymax - ymin) / cs) + 1
    if ncy * ncx > 64 * n + 4096 or not math.isfinite(ymax - ymin):
        return STATUS_ESCAPED
    head = -np.ones(ncx * ncy, dtype=np.int64)
    nxt = -np.ones(n, dtype=np.int64)
    cellx = np.empty(n, dtype=np.int64)
    celly = np.empty(n, dtype=np.int64)
    for i in range(n):
        cx = int((x[i] - lx * math.floor(x[i] / lx)) / csx)
        if cx >= ncx:
            cx = ncx - 1
        cy = int((y[i] - ymin) / cs)
        if cy >= ncy:
            cy = ncy - 1
        cellx[i] = cx
        celly[i] = cy
        c = cy * ncx + cx
        nxt[i] = head[c]
        head[c] = i
    if ncx >= 3:
        offs = np.array([-1, 0, 1])
    elif ncx == 2:
        offs = np.array([0, 1])
    else:
        offs = np.array([0])
    cap = nbr.shape[0]
    friction_partners = par[PARTNER_FRICTION] != 0.0
    # each row is scanned once into its slot of a scratch list, then copied into the CSR
    # list with its histories; a row longer than its slot is an overflow
    counts = np.empty(n, dtype=np.int64)
    scratch = np.empty(n * MAX_ROW, dtype=np.int32)
    for i in prange(n):
        c = 0
        base = i * MAX_ROW
        for oy in range(-1, 2):
            cy = celly[i] + oy
            if cy < 0 or cy >= ncy:
                continue
            for ox in offs:
                cx = (cellx[i] + ox) % ncx
                j = head[cy * ncx + cx]
                while j >= 0:
                    if j > i and (mobile[i] or mobile[j]) and (partner[i] != j
                                                                or friction_partners):
                        dx = _min_image(x[i] - x[j], lx)
                        dy = y[i] - y[j]
                        cut = r[i] + r[j] + skin
                        if dx * dx + dy * dy < cut * cut:
                            if c < MAX_ROW:
                                scratch[base + c] = j
                            c += 1
                    j = nxt[j]
        counts[i] = c
    total = 0
    longest = 0
    for i in range(n):
        nn[i] = total
        total += counts[i]
        longest = max(longest, counts[i])
    if total > cap or longest > MAX_ROW:
        nn[n] = nn[n - 1]   # (the list is unusable: the run stops)
        return STATUS_OVERFLOW
    nn[n] = total
    for i in prange(n):
        base = i * MAX_ROW
        for c in range(counts[i]):
            q = nn[i] + c
            j = scratch[base + c]
            nbr[q] = j
            hx[q] = 0.0
            hy[q] = 0.0
            for o in range(nn_old[i], nn_old[i + 1]):
                if nbr_old[o] == j:
                    hx[q] = hx_old[o]
                    hy[q] = hy_old[o]
                    break
    # the transposed list, by a counting sort on j (k increasing within each j)
    for j in range(n + 1):
        tn[j] = 0
    for k in range(total):
        tn[nbr[k] + 1] += 1
    for j in range(n):
        tn[j + 1] += tn[j]
    fillp = tn[:n].copy()
    for k in range(total):
        j = nbr[k]
        tk[fillp[j]] = k
        fillp[j] += 1
    for i in prange(n):
        x_ref[i] = x[i]
        y_ref[i] = y[i]
    return STATUS_OK


@njit(cache=True, error_model="numpy", fastmath=True)
def _wrap_angle(a):
    return a - 2.0 * math.pi * math.floor(a / (2.0 * math.pi) + 0.5)


@njit(cache=True, error_model="numpy", fastmath=True)
def _tangential_force(sx, sy, vtrx, vtry, kt, gt, fnmax, shrsq):
    """Cundall-Strack tangential force of one contact, capped by Coulomb friction.

    ``sx, sy``: the tangential displacement (history); ``vtrx, vtry``: the relative
    tangential velocity; ``kt``, ``gt``: tangential spring and dashpot; ``fnmax``: mu |F_n|.
    Above the cap the force is scaled onto it and the history rescaled to match (the
    LAMMPS ``granular`` convention, dashpot included). Returns (sx, sy, fsx, fsy)."""
    fsx = -(kt * sx + gt * vtrx)
    fsy = -(kt * sy + gt * vtry)
    fs = math.sqrt(fsx * fsx + fsy * fsy)
    if fs > fnmax:
        if shrsq != 0.0:
            scale = fnmax / fs
            sx = scale * (sx + gt * vtrx / kt) - gt * vtrx / kt
            sy = scale * (sy + gt * vtry / kt) - gt * vtry / kt
            fsx *= scale
            fsy *= scale
        else:
            fsx = 0.0
            fsy = 0.0
    return sx, sy, fsx, fsy


@njit(cache=True, error_model="numpy", fastmath=True, parallel=True)
def _pair_forces(x, y, vx, vy, w, phi, r, m, mobile, par, nbr, nn, hx, hy, cfx, cfy, ctor,
                 ctouch, dim_a, dim_b, dim_ca, dim_cb, dim_damp, dim_of, dbuf, dt,
                 update_history, scatter, fx, fy, tq):
    """Every listed pair's contact force into the per-contact buffers, and every dimer's
    forces into ``dbuf`` (row ``q``: :func:`_dimer_terms`, computed in the iteration of
    its disk ``a``); parallel over rows.

    Contact ``k`` (row ``i``, ``j = nbr[k]``) gets the force on ``i`` (``cfx, cfy``; on
    ``j`` its opposite), the torque factor ``ctor`` (``tq -= r tor`` on both grains) and
    ``ctouch = 1``; a pair apart gets ``ctouch = 0`` and its history reset. Each contact
    is written by the one thread that owns its row: no race.

    ``scatter`` (one thread only: it races on more): instead of the buffers, gravity and
    then every contact's force go straight into ``fx, fy, tq`` (``+`` on ``i``, ``-`` on
    ``j``), as the serial kernel did before the buffers. Row by row, in increasing
    contact index, this adds to each grain the same terms in the same order as the
    gather of :func:`_assemble` (its contacts as ``j``, all in rows before its own, then
    its own row), so the sums are the same to the bit; it saves the buffers' stores and
    the gather's scattered reads (benchmarks/bench_dem_serial.py).
    """
    n = x.shape[0]
    kn = par[KN]
    kt = par[KT]
    mu = par[MU]
    clamp = par[CLAMP] != 0.0
    lx = par[LX]
    if scatter:
        for i in range(n):
            if mobile[i]:
                fx[i] = m[i] * par[GX]
                fy[i] = m[i] * par[GY]
            else:
                fx[i] = 0.0
                fy[i] = 0.0
            tq[i] = 0.0
    for i in prange(n):
        for k in range(nn[i], nn[i + 1]):
            j = nbr[k]
            dx = _min_image(x[i] - x[j], lx)
            dy = y[i] - y[j]
            rsq = dx * dx + dy * dy
            radsum = r[i] + r[j]
            if rsq >= radsum * radsum:
                if not scatter:
                    ctouch[k] = 0
                if hx[k] != 0.0 or hy[k] != 0.0:
                    hx[k] = 0.0
                    hy[k] = 0.0
                continue
            rr = math.sqrt(rsq)
            rinv = 1.0 / rr
            rsqinv = rinv * rinv
            if mobile[i] and mobile[j]:
                meff = m[i] * m[j] / (m[i] + m[j])
            elif mobile[i]:
                meff = m[i]
            else:
                meff = m[j]
            vrx = vx[i] - vx[j]
            vry = vy[i] - vy[j]
            vnnr = vrx * dx + vry * dy
            vtx = vrx - dx * vnnr * rsqinv
            vty = vry - dy * vnnr * rsqinv
            wr = (r[i] * w[i] + r[j] * w[j]) * rinv
            vtrx = vtx + dy * wr
            vtry = vty - dx * wr
            gn = par[GN_ABS] + meff * par[GN_RED]
            ccel = kn * (radsum - rr) * rinv - gn * vnnr * rsqinv
            if clamp and ccel < 0.0:
                ccel = 0.0
            sx = hx[k]
            sy = hy[k]
            if update_history:
                sx += vtrx * dt
                sy += vtry * dt
            shrsq = sx * sx + sy * sy
            rsht = (sx * dx + sy * dy) * rsqinv
            if update_history:
                sx -= rsht * dx
                sy -= rsht * dy
            gt = par[GT_ABS] + meff * par[GT_RED]
            sx, sy, fsx, fsy = _tangential_force(sx, sy, vtrx, vtry, kt, gt,
                                                 mu * abs(ccel * rr), shrsq)
            if update_history:
                hx[k] = sx
                hy[k] = sy
            fpx = dx * ccel + fsx
            fpy = dy * ccel + fsy
            tor = rinv * (dx * fsy - dy * fsx)
            if scatter:
                fx[i] += fpx
                fy[i] += fpy
                fx[j] -= fpx
                fy[j] -= fpy
                tq[i] -= r[i] * tor
                tq[j] -= r[j] * tor
            else:
                cfx[k] = fpx
                cfy[k] = fpy
                ctor[k] = tor
                ctouch[k] = 1
        q = dim_of[i]
        if q >= 0 and dim_a[q] == i:
            b = dim_b[q]
            fn, ux, uy, ta, tb, s, ddx, ddy = _dimer_terms(
                x[i], y[i], x[b], y[b], vx[i], vy[i], vx[b], vy[b], w[i], w[b], phi[i], phi[b],
                r[i], r[b], m[i], m[b], dim_ca[q], dim_cb[q], dim_damp[q], par)
            dbuf[q, 0] = fn
            dbuf[q, 1] = ux
            dbuf[q, 2] = uy
            dbuf[q, 3] = ta
            dbuf[q, 4] = tb
            dbuf[q, 5] = s
            dbuf[q, 6] = ddx
            dbuf[q, 7] = ddy


@njit(cache=True, error_model="numpy", fastmath=True)
def _dimer_terms(xa, ya, xb, yb, vxa, vya, vxb, vyb, wa, wb, phia, phib, ra, rb, ma, mb, ca, cb,
                 damp, par):
    """The forces of a dimer ``(a, b)`` on its disks: ``(fn, ux, uy, ta, tb, s, dx, dy)``.

    On ``a``: ``+fn u`` then ``+s (dy, -dx)``, torque ``-ta``; on ``b`` the opposites of
    the forces and torque ``-tb``. (Scalar arguments: a call with arrays would cost more
    in reference counting than the work.)
    """
    dx = _min_image(xb - xa, par[LX])
    dy = yb - ya
    d2 = dx * dx + dy * dy
    d = math.sqrt(d2)
    ux = dx / d
    uy = dy / d
    # normal contact of the partners (their only contact force: no friction, the
    # rotational spring below carries the tangential coupling)
    fn = par[F_COH]
    radsum = ra + rb
    if d < radsum and par[PARTNER_FRICTION] == 0.0:
        meff = ma * mb / (ma + mb)
        vnn = ((vxb - vxa) * dx + (vyb - vya) * dy) / d
        gn = par[GN_ABS] + meff * par[GN_RED]
        frep = par[KN] * (radsum - d) - gn * vnn
        if par[CLAMP] != 0.0 and frep < 0.0:
            frep = 0.0
        fn -= frep
    krot = par[K_ROT]
    ta = 0.0
    tb = 0.0
    s = 0.0
    if krot != 0.0 and par[DIMER_SPRING] == SPRING_RELATIVE:
        # on the relative rotation phi_a - phi_b only: the partners may roll on each
        # other (with the bond turning) but not spin against each other
        e = _wrap_angle(phia - phib - ca + cb)
        ta = krot * e + damp * (wa - wb)
        tb = -ta
    elif krot != 0.0:
        beta = math.atan2(dy, dx)
        ea = _wrap_angle(phia - beta - ca)
        eb = _wrap_angle(phib - beta - cb)
        # the spring's dashpot acts on the same angles' rates
        beta_dot = (dx * (vyb - vya) - dy * (vxb - vxa)) / d2
        ta = krot * ea + damp * (wa - beta_dot)
        tb = krot * eb + damp * (wb - beta_dot)
        s = (ta + tb) / d2
    return fn, ux, uy, ta, tb, s, dx, dy


@njit(cache=True, error_model="numpy", fastmath=True, parallel=True)
def _assemble(x, y, vx, vy, w, phi, r, m, mobile, par, nbr, nn, tn, tk, cfx, cfy, ctor,
              ctouch, whx, why, dim_a, dim_of, dbuf, fx, fy, tq, dt, update_history, stage,
              kick_v, kick_w, fixed_vy, x_ref, y_ref, half_skin_sq, scattered):
    """Each grain's force and torque (parallel over grains), then what ``stage`` asks:
    ``KICK``: the step's closing half-kick; ``KICK_DRIFT``: also the next step's opening
    half-kick and drift (:func:`_kick_drift`, fused here to save the threads a
    synchronisation per step). Returns how many grains moved more than half the skin
    since the last list build (0 unless ``KICK_DRIFT``).

    A grain sums gravity, then its pair contacts in increasing contact index (those where
    it is ``j``, from the transposed list, all before its own row, then its own row: the
    order of a serial loop over the half list), then the floor, then its dimer bond. The
    order does not depend on the thread count, so neither does the trajectory. A grain's
    iteration reads only its own state and the buffers, so it may move the grain.
    ``scattered``: gravity and the pair contacts are already in ``fx, fy, tq``
    (:func:`_pair_forces` with ``scatter``), in the same order.
    """
    n = x.shape[0]
    kn = par[KN]
    kt = par[KT]
    mu = par[MU]
    clamp = par[CLAMP] != 0.0
    gx = par[GX]
    gy = par[GY]
    floor_on = par[FLOOR_ON] != 0.0
    yf = par[Y_FLOOR]
    lx = par[LX]
    moved = 0
    for i in prange(n):
        if scattered:
            fxi = fx[i]
            fyi = fy[i]
            tqi = tq[i]
        else:
            if mobile[i]:
                fxi = m[i] * gx
                fyi = m[i] * gy
            else:
                fxi = 0.0
                fyi = 0.0
            tqi = 0.0
            for t in range(tn[i], tn[i + 1]):
                k = tk[t]
                if ctouch[k]:
                    fxi -= cfx[k]
                    fyi -= cfy[k]
                    tqi -= r[i] * ctor[k]
            for k in range(nn[i], nn[i + 1]):
                if ctouch[k]:
                    fxi += cfx[k]
                    fyi += cfy[k]
                    tqi -= r[i] * ctor[k]
        if floor_on:
            dy = y[i] - yf
            if not mobile[i] or dy >= r[i] or dy <= 0.0:
                whx[i] = 0.0
                why[i] = 0.0
            else:
                rr = dy
                rinv = 1.0 / rr
                rsqinv = rinv * rinv
                meff = m[i]
                vrx = vx[i]
                vry = vy[i]
                vnnr = vry * dy
                vtx = vrx
                vty = 0.0
                wr = r[i] * w[i] * rinv
                vtrx = vtx + dy * wr
                vtry = vty
                gn = par[GN_ABS] + meff * par[GN_RED]
                ccel = kn * (r[i] - rr) * rinv - gn * vnnr * rsqinv
                if clamp and ccel < 0.0:
                    ccel = 0.0
                sx = whx[i]
                sy = why[i]
                if update_history:
                    sx += vtrx * dt
                    sy += vtry * dt
                shrsq = sx * sx + sy * sy
                rsht = sy * dy * rsqinv
                if update_history:
                    sy -= rsht * dy
                gt = par[GT_ABS] + meff * par[GT_RED]
                sx, sy, fsx, fsy = _tangential_force(sx, sy, vtrx, vtry, kt, gt,
                                                     mu * abs(ccel * rr), shrsq)
                if update_history:
                    whx[i] = sx
                    why[i] = sy
                fxi += fsx
                fyi += dy * ccel + fsy
                tqi -= r[i] * rinv * (dy * (-fsx))
        q = dim_of[i]
        if q >= 0:
            fn = dbuf[q, 0]
            ux = dbuf[q, 1]
            uy = dbuf[q, 2]
            ta = dbuf[q, 3]
            tb = dbuf[q, 4]
            s = dbuf[q, 5]
            ddx = dbuf[q, 6]
            ddy = dbuf[q, 7]
            if dim_a[q] == i:
                fxi += fn * ux
                fyi += fn * uy
                tqi -= ta
                fxi += s * ddy
                fyi -= s * ddx
            else:
                fxi -= fn * ux
                fyi -= fn * uy
                tqi -= tb
                fxi -= s * ddy
                fyi += s * ddx
        fx[i] = fxi
        fy[i] = fyi
        tq[i] = tqi
        if stage != FORCES_ONLY and mobile[i]:
            vx[i] += kick_v[i] * fxi
            vy[i] += kick_v[i] * fyi
            w[i] += kick_w[i] * tqi
        if stage == KICK_DRIFT:
            # the next step's opening kick and drift: as in _kick_drift (written out
            # here: a call with this many arrays costs more than the work, in reference
            # counting)
            if mobile[i]:
                vx[i] += kick_v[i] * fxi
                vy[i] += kick_v[i] * fyi
                w[i] += kick_w[i] * tqi
                x[i] += dt * vx[i]
                y[i] += dt * vy[i]
                phi[i] += dt * w[i]
            else:
                y[i] += dt * fixed_vy[i]
            if x[i] < 0.0:
                x[i] += lx
            elif x[i] >= lx:
                x[i] -= lx
            ddx = _min_image(x[i] - x_ref[i], lx)
            ddy = y[i] - y_ref[i]
            if ddx * ddx + ddy * ddy > half_skin_sq:
                moved += 1
    return moved


@njit(cache=True, error_model="numpy", fastmath=True)
def compute_forces(x, y, vx, vy, w, phi, r, m, mobile, par, nbr, nn, tn, tk, hx, hy, cfx, cfy,
                   ctor, ctouch, whx, why, dim_a, dim_b, dim_ca, dim_cb, dim_damp, dim_of, dbuf,
                   fx, fy, tq, dt, update_history, scatter):
    """Gravity, pair contacts, floor contacts and dimer bonds into ``fx, fy, tq``."""
    _pair_forces(x, y, vx, vy, w, phi, r, m, mobile, par, nbr, nn, hx, hy, cfx, cfy, ctor,
                 ctouch, dim_a, dim_b, dim_ca, dim_cb, dim_damp, dim_of, dbuf, dt,
                 update_history, scatter, fx, fy, tq)
    _assemble(x, y, vx, vy, w, phi, r, m, mobile, par, nbr, nn, tn, tk, cfx, cfy, ctor,
              ctouch, whx, why, dim_a, dim_of, dbuf, fx, fy, tq, dt, update_history,
              FORCES_ONLY, fx, fx, fx, fx, fx, 0.0, scatter)


@njit(cache=True, error_model="numpy", fastmath=True, parallel=True)
def _kick_drift(dt, x, y, vx, vy, w, phi, mobile, fixed_vy, fx, fy, tq, kick_v, kick_w,
                x_ref, y_ref, lx, half_skin_sq):
    """Opening half-kick and drift of every grain (parallel); returns how many moved
    more than half the skin since the last list build."""
    moved = 0
    for i in prange(x.shape[0]):
        if mobile[i]:
            vx[i] += kick_v[i] * fx[i]
            vy[i] += kick_v[i] * fy[i]
            w[i] += kick_w[i] * tq[i]
            x[i] += dt * vx[i]
            y[i] += dt * vy[i]
            phi[i] += dt * w[i]
        else:
            y[i] += dt * fixed_vy[i]
        if x[i] < 0.0:
            x[i] += lx
        elif x[i] >= lx:
            x[i] -= lx
        ddx = _min_image(x[i] - x_ref[i], lx)
        ddy = y[i] - y_ref[i]
        if ddx * ddx + ddy * ddy > half_skin_sq:
            moved += 1
    return moved


@njit(cache=True, error_model="numpy", fastmath=True)
def kinetic_energy(vx, vy, w, m, inertia, mobile):
    ke = 0.0
    for i in range(vx.shape[0]):
        if mobile[i]:
            ke += 0.5 * m[i] * (vx[i] * vx[i] + vy[i] * vy[i]) + 0.5 * inertia[i] * w[i] * w[i]
    return ke


@njit(cache=True, error_model="numpy", fastmath=True)
def run_steps(n_steps, dt, x, y, vx, vy, w, phi, r, m, inertia, mobile, partner, fixed_vy, par,
              nbr, nn, hx, hy, nbr_old, nn_old, hx_old, hy_old, x_ref, y_ref, tn, tk, cfx, cfy,
              ctor, ctouch, whx, why, dim_a, dim_b, dim_ca, dim_cb, dim_damp, dim_of, dbuf,
              fx, fy, tq, check_every, info, recompute, scatter):
    """Advance ``n_steps`` velocity-Verlet steps; return ``(status, steps_done)``.

    ``scatter`` (one thread only): the pair forces go straight into ``fx, fy, tq`` (see
    :func:`_pair_forces`), the same sums to the bit, without the per-contact buffers.

    ``info`` (float64[4]) receives: neighbour rebuilds, last kinetic energy, max kinetic
    energy seen, and 1 once the neighbour list is built (set it to 0 to force a rebuild).

    ``recompute``: recompute ``fx, fy, tq`` at entry (without updating histories, as
    LAMMPS' setup) from the full-step velocities. Pass False when the state is exactly
    the one the previous call left: its forces (computed, as every step's, from the
    half-step velocities in the dashpots) are then reused, and a run split in chunks
    follows the one-call trajectory bit for bit. Recomputing them instead gives every call
    boundary a different damping kick (with dashpots, a visibly different trajectory).

    The loops over grains and contacts run on numba's threads (as many as
    ``numba.set_num_threads`` gives the calling thread); every sum is taken in an order
    fixed by the neighbour list, so the result does not depend on their number.
    """
    n = x.shape[0]
    lx = par[LX]
    half_skin_sq = 0.25 * par[SKIN] * par[SKIN]
    ke_limit = par[KE_LIMIT]
    for i in range(n):
        if not mobile[i]:
            vx[i] = 0.0
            vy[i] = fixed_vy[i]
            w[i] = 0.0
    if info[3] == 0.0:
        st = build_neighbours(x, y, r, mobile, partner, par, nbr, nn, hx, hy, nbr_old,
                              nn_old, hx_old, hy_old, x_ref, y_ref, tn, tk)
        if st != STATUS_OK:
            return st, 0
        info[0] += 1.0
        info[3] = 1.0
    if recompute:
        compute_forces(x, y, vx, vy, w, phi, r, m, mobile, par, nbr, nn, tn, tk, hx, hy, cfx,
                       cfy, ctor, ctouch, whx, why, dim_a, dim_b, dim_ca, dim_cb, dim_damp,
                       dim_of, dbuf, fx, fy, tq, dt, False, scatter)
    hdt = 0.5 * dt
    kick_v = np.empty(n)
    kick_w = np.empty(n)
    for i in range(n):
        kick_v[i] = hdt / m[i]
        kick_w[i] = hdt / inertia[i]
    moved = -1          # -1: the opening kick and drift of the step are still to do
    for step in range(n_steps):
        if moved < 0:
            moved = _kick_drift(dt, x, y, vx, vy, w, phi, mobile, fixed_vy, fx, fy, tq,
                                kick_v, kick_w, x_ref, y_ref, lx, half_skin_sq)
        if moved > 0:
            st = build_neighbours(x, y, r, mobile, partner, par, nbr, nn, hx, hy, nbr_old,
                                  nn_old, hx_old, hy_old, x_ref, y_ref, tn, tk)
            if st != STATUS_OK:
                return st, step + 1
            info[0] += 1.0
        _pair_forces(x, y, vx, vy, w, phi, r, m, mobile, par, nbr, nn, hx, hy, cfx, cfy,
                     ctor, ctouch, dim_a, dim_b, dim_ca, dim_cb, dim_damp, dim_of, dbuf, dt,
                     True, scatter, fx, fy, tq)
        check = (step + 1) % check_every == 0 or step == n_steps - 1
        # the next step's opening kick and drift go with this one's closing kick, unless
        # the kinetic energy is checked in between or this is the last step
        stage = KICK
        if not check:
            stage = KICK_DRIFT
        moved = _assemble(x, y, vx, vy, w, phi, r, m, mobile, par, nbr, nn, tn, tk, cfx, cfy,
                          ctor, ctouch, whx, why, dim_a, dim_of, dbuf, fx, fy, tq, dt, True,
                          stage, kick_v, kick_w, fixed_vy, x_ref, y_ref, half_skin_sq,
                          scatter)
        if check:
            moved = -1
            ke = kinetic_energy(vx, vy, w, m, inertia, mobile)
            info[1] = ke
            if ke > info[2]:
                info[2] = ke
            if not (ke <= ke_limit):
                return STATUS_BLOWUP, step + 1
    return STATUS_OK, n_steps


@njit(cache=True, error_model="numpy", fastmath=True)
def energies(x, y, vx, vy, w, phi, r, m, inertia, mobile, par, nbr, nn, hx, hy, whx, why,
             dim_a, dim_b, dim_ca, dim_cb):
    """(kinetic, gravity potential, contact elastic, dimer) energies [J].

    Gravity potential is ``-m g . x``; contact elastic energy is ``k_n d^2/2 + k_t s^2/2``
    over touching pairs and floor contacts; dimer energy is ``F_coh |x_b - x_a|`` plus the
    rotational springs' ``k_rot e^2/2``.
    """
    n = x.shape[0]
    lx = par[LX]
    ke = kinetic_energy(vx, vy, w, m, inertia, mobile)
    pg = 0.0
    for i in range(n):
        if mobile[i]:
            pg -= m[i] * (par[GX] * x[i] + par[GY] * y[i])
    pc = 0.0
    for i in range(n):
        for k in range(nn[i], nn[i + 1]):
            j = nbr[k]
            dx = _min_image(x[i] - x[j], lx)
            dy = y[i] - y[j]
            d = r[i] + r[j] - math.sqrt(dx * dx + dy * dy)
            if d > 0.0:
                pc += 0.5 * par[KN] * d * d + 0.5 * par[KT] * (hx[k] ** 2 + hy[k] ** 2)
    if par[FLOOR_ON] != 0.0:
        for i in range(n):
            d = r[i] - (y[i] - par[Y_FLOOR])
            if mobile[i] and d > 0.0:
                pc += 0.5 * par[KN] * d * d + 0.5 * par[KT] * (whx[i] ** 2 + why[i] ** 2)
    pd = 0.0
    for q in range(dim_a.shape[0]):
        a = dim_a[q]
        b = dim_b[q]
        dx = _min_image(x[b] - x[a], lx)
        dy = y[b] - y[a]
        dd = math.sqrt(dx * dx + dy * dy)
        pd += par[F_COH] * dd
        ov = r[a] + r[b] - dd
        if ov > 0.0:
            pd += 0.5 * par[KN] * ov * ov
        if par[DIMER_SPRING] == SPRING_RELATIVE:
            e = _wrap_angle(phi[a] - phi[b] - dim_ca[q] + dim_cb[q])
            pd += 0.5 * par[K_ROT] * e * e
        else:
            beta = math.atan2(dy, dx)
            ea = _wrap_angle(phi[a] - beta - dim_ca[q])
            eb = _wrap_angle(phi[b] - beta - dim_cb[q])
            pd += 0.5 * par[K_ROT] * (ea * ea + eb * eb)
    return ke, pg, pc, pd


def _min_image_np(dx, lx):
    """Minimum-image x separation for numpy arrays (non-kernel helper)."""
    return dx - lx * np.floor(dx / lx + 0.5)


def _serial_variants(names):
    """Serial twins of the parallel kernels ``names``: the same Python code compiled
    without ``parallel`` (``prange`` is then ``range``), calling each other.

    One thread gets these, so that it pays no thread-pool launch at each of the two
    parallel regions per step (on a loaded machine a woken pool thread can take
    milliseconds to run). Their ``__qualname__`` differs from the parallel kernels', so
    numba's on-disk cache keeps the two apart.
    """
    namespace = dict(globals())
    twins = {}
    for name in names:
        py = globals()[name].py_func
        twin = types.FunctionType(py.__code__, namespace, name, py.__defaults__,
                                  py.__closure__)
        twin.__qualname__ = py.__qualname__ + "_serial"
        twin.__doc__ = py.__doc__
        twin.__module__ = py.__module__
        twins[name] = njit(cache=True, error_model="numpy", fastmath=True)(twin)
    namespace.update(twins)          # compiled lazily: the twins call each other
    return twins


_SERIAL = _serial_variants(("build_neighbours", "_pair_forces", "_assemble", "_kick_drift",
                            "compute_forces", "run_steps"))
#: :func:`run_steps` compiled without threads (bit-identical results)
run_steps_serial = _SERIAL["run_steps"]
