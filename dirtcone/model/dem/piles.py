"""Initial grain assemblies: dimer piles, the fixed ice layer, the LAMMPS benchmark lattice."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dirtcone.errors import ModelDomainError


@dataclass(frozen=True)
class Assembly:
    """Grains before they become a :class:`~.engine.GrainSystem` (SI units)."""

    x_m: np.ndarray
    y_m: np.ndarray
    radius_m: np.ndarray
    mobile: np.ndarray
    dimer_a: np.ndarray
    dimer_b: np.ndarray


def ranmars_uniform(seed: int, n: int) -> np.ndarray:
    """``n`` draws of LAMMPS' Marsaglia generator ``RanMars(seed)`` (uniform in [0, 1)).

    This is the generator behind ``random(x, y, seed)`` in LAMMPS atom-style variables
    (``RanMars(seed + rank)``; rank 0 in a serial run), so a LAMMPS input's random
    diameters can be reproduced bit for bit.
    """
    if not 0 < seed <= 900_000_000:
        raise ModelDomainError(f"RanMars seed must be in 1..900000000, got {seed}")
    ij = (seed - 1) // 30082
    kl = (seed - 1) - 30082 * ij
    i = (ij // 177) % 177 + 2
    j = ij % 177 + 2
    k = (kl // 169) % 178 + 1
    ll = kl % 169
    u = [0.0] * 98
    for ii in range(1, 98):
        s, t = 0.0, 0.5
        for _ in range(24):
            m = ((i * j) % 179) * k % 179
            i, j, k = j, k, m
            ll = (53 * ll + 1) % 169
            if (ll * m) % 64 >= 32:
                s += t
            t *= 0.5
        u[ii] = s
    c, cd, cm = 362436.0 / 16777216.0, 7654321.0 / 16777216.0, 16777213.0 / 16777216.0
    i97, j97 = 97, 33
    out = np.empty(n + 1)
    for q in range(n + 1):  # the constructor draws once
        uni = u[i97] - u[j97]
        if uni < 0.0:
            uni += 1.0
        u[i97] = uni
        i97 = 97 if i97 == 1 else i97 - 1
        j97 = 97 if j97 == 1 else j97 - 1
        c -= cd
        if c < 0.0:
            c += cm
        uni -= c
        if uni < 0.0:
            uni += 1.0
        out[q] = uni
    return out[1:]


def lammps_pile_lattice(*, spacing_m=6e-4, nx=100, ny=40, d_min_m=4e-4, d_span_m=2e-4,
                        seed=777) -> Assembly:
    """The 4000-disk square lattice of shared/bench/lammps_pile.in, in LAMMPS' atom order.

    ``create_atoms`` on ``lattice sq 0.0006`` in the region y in [0.0003, 0.0243] fills
    rows y = 0.0006 ... 0.024 (x fastest, x = 0 ... 0.0594); diameters are
    ``4e-4 + 2e-4 * random(0, 1, 777)`` drawn in atom order.
    """
    jj, ii = np.meshgrid(np.arange(1, ny + 1), np.arange(nx), indexing="ij")
    x = ii.ravel() * spacing_m
    y = jj.ravel() * spacing_m
    d = d_min_m + d_span_m * ranmars_uniform(seed, x.size)
    empty = np.zeros(0, np.int64)
    return Assembly(x, y, 0.5 * d, np.ones(x.size, bool), empty, empty)


def ice_layer(width_m: float, y_m: float, radius_m: float, spacing_m: float) -> Assembly:
    """A row of fixed grains (the ice surface) across the periodic width."""
    n = max(round(width_m / spacing_m), 3)
    x = (np.arange(n) + 0.5) * (width_m / n)
    empty = np.zeros(0, np.int64)
    return Assembly(x, np.full(n, y_m), np.full(n, radius_m), np.zeros(n, bool), empty,
                    empty)


def dimer_pile(*, centre_x_m: float, base_y_m: float, half_width_m: float,
               thickness_m: float, side_angle_deg: float, mean_radius_m: float,
               polydispersity: float, rng: np.random.Generator,
               overlap_m: float = 0.0) -> Assembly:
    """A trapezoidal pile of dimers on a loose hexagonal lattice.

    Sites of a hexagonal lattice of spacing ``2 r_max`` inside the trapezoid (base
    ``2 half_width``, height ``thickness``, sides at ``side_angle_deg``) get radii uniform in
    ``<r> (1 +- polydispersity)``; neighbouring sites are paired at random into dimers
    (unpaired sites are dropped), and each partner is moved towards the other so that the
    pair sits at its equilibrium overlap ``overlap_m`` (F_coh / k_n). Let it settle under
    gravity before use: the lattice is looser than a packed bed.
    """
    rmax = mean_radius_m * (1 + polydispersity)
    a = 2.0 * rmax * 1.02
    dy = a * math.sqrt(3) / 2
    tan_side = math.tan(math.radians(side_angle_deg))
    rows = int(thickness_m / dy)
    sites = []
    for row in range(rows):
        yc = base_y_m + rmax + row * dy
        h_above = yc - base_y_m
        half = half_width_m - h_above / tan_side - rmax
        if half <= 0:
            break
        off = 0.5 * a if row % 2 else 0.0
        ncol = int(2 * half / a) + 2
        for col in range(ncol):
            xc = centre_x_m + (col - (ncol - 1) / 2) * a + off
            if abs(xc - centre_x_m) <= half:
                sites.append((xc, yc))
    if not sites:
        raise ModelDomainError("pile too small for its grains: increase thickness/width")
    xy = np.array(sites)
    n = len(xy)
    # neighbours: sites closer than 1.5 a
    from scipy.spatial import cKDTree

    tree = cKDTree(xy)
    pairs = tree.query_pairs(1.5 * a, output_type="ndarray")
    nbrs: list[list[int]] = [[] for _ in range(n)]
    for p, q in pairs:
        nbrs[p].append(q)
        nbrs[q].append(p)
    partner = -np.ones(n, np.int64)
    for p in rng.permutation(n):
        if partner[p] >= 0:
            continue
        free = [q for q in nbrs[p] if partner[q] < 0 and q != p]
        if free:
            q = free[rng.integers(len(free))]
            partner[p], partner[q] = q, p
    a_idx = [p for p in range(n) if partner[p] > p]
    radius = mean_radius_m * (1 + polydispersity * rng.uniform(-1, 1, size=n))
    xs, ys, rs, da, db = [], [], [], [], []
    for p in a_idx:
        q = partner[p]
        mid = 0.5 * (xy[p] + xy[q])
        u = (xy[q] - xy[p]) / np.linalg.norm(xy[q] - xy[p])
        d = radius[p] + radius[q] - overlap_m
        pa = mid - u * d * radius[p] / (radius[p] + radius[q])
        pb = pa + u * d
        da.append(len(xs))
        xs.append(pa[0]), ys.append(pa[1]), rs.append(radius[p])
        db.append(len(xs))
        xs.append(pb[0]), ys.append(pb[1]), rs.append(radius[q])
    return Assembly(np.array(xs), np.array(ys), np.array(rs), np.ones(len(xs), bool),
                    np.array(da, np.int64), np.array(db, np.int64))


def combine(*parts: Assembly) -> Assembly:
    """Concatenate assemblies (dimer indices are shifted)."""
    xs, ys, rs, mob, da, db = [], [], [], [], [], []
    offset = 0
    for p in parts:
        xs.append(p.x_m), ys.append(p.y_m), rs.append(p.radius_m), mob.append(p.mobile)
        da.append(p.dimer_a + offset), db.append(p.dimer_b + offset)
        offset += p.x_m.size
    return Assembly(np.concatenate(xs), np.concatenate(ys), np.concatenate(rs),
                    np.concatenate(mob), np.concatenate(da), np.concatenate(db))
