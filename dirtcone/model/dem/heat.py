"""Steady heat conduction in the granular layer: P1 finite elements on a mapped mesh.

The layer lies between the ice line ``y_ice(x)`` and the grains' top surface
``y_top(x)``. It is meshed by columns at given abscissae: each column of thickness
``e = y_top - y_ice > 0`` carries ``n_layers + 1`` nodes evenly spaced between the two
lines, and neighbouring columns are joined by two triangles per layer (diagonals
alternating like a chessboard, so a symmetric layer gets a symmetric mesh). The mesh
therefore follows both interfaces, slopes included (a staircase grid would overestimate
the surface of a slope and get its fluxes wrong). A column of zero thickness collapses to
one node on the ice, so a pile thinning to nothing at its edge is a wedge, and bare ice
is a line of Dirichlet nodes exposed to the air.

Problem (the paper's FreeFem++ step, Sec. II):
``-div(lambda grad T) = 0`` in the layer; ``T = T_ice`` on the ice; on the top surface
``lambda dT/dn + h_eff (T - T_air) = 0`` (Robin); the two ends of the column range, if
the layer does not vanish there, are insulated (zero flux).

The heat delivered to the ice is taken from the discrete residual at the Dirichlet nodes
(the consistent "reaction" flux): it conserves heat exactly (what enters through the top
leaves through the ice) and reproduces linear solutions exactly. Dividing a node's heat
[W m-1] by its share of horizontal length gives ``j_c(x)`` [W m-2] per unit horizontal
length, so that ``v_c = v_ice j_c / (h_eff (T_air - T_ice))`` is the vertical speed of the
ice surface (a bare flat ice surface gets ``j_c = h_eff (T_air - T_ice)`` and ``v_ice``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from dirtcone.errors import ModelDomainError


@dataclass(frozen=True)
class HeatParams:
    """Thermal parameters of the layer (Table S-I).

    lambda_W_mK: effective conductivity of the grains [W m-1 K-1]; h_eff_W_m2K: exchange
    coefficient with air [W m-2 K-1]; T_air_C, T_ice_C: temperatures [°C].
    """

    lambda_W_mK: float
    h_eff_W_m2K: float
    T_air_C: float
    T_ice_C: float = 0.0

    def __post_init__(self):
        if not (self.lambda_W_mK > 0 and self.h_eff_W_m2K > 0):
            raise ModelDomainError("heat: lambda and h_eff must be > 0")
        if not self.T_air_C > self.T_ice_C:
            raise ModelDomainError("heat: T_air must exceed T_ice for the ice to melt")

    @property
    def thermal_length_m(self) -> float:
        """``delta = lambda / h_eff``. [m]"""
        return self.lambda_W_mK / self.h_eff_W_m2K

    @property
    def bare_flux_W_m2(self) -> float:
        """Flux into bare flat ice ``h_eff (T_air - T_ice)``. [W m-2]"""
        return self.h_eff_W_m2K * (self.T_air_C - self.T_ice_C)


@dataclass
class LayerMesh:
    nodes: np.ndarray        # (n, 2) [m]
    triangles: np.ndarray    # (t, 3) node indices
    bottom: np.ndarray       # node index of each column's ice node
    top: np.ndarray          # node index of each column's top node
    x_m: np.ndarray          # column abscissae [m]


@dataclass
class HeatSolution:
    """Result of :func:`solve_layer_heat` (SI units)."""

    x_m: np.ndarray           # column abscissae [m]
    j_c_W_m2: np.ndarray      # heat into the ice per unit horizontal length [W m-2]
    total_W_m: float          # total heat into the ice over the columns [W m-1]
    top_input_W_m: float      # heat entering through the top surface [W m-1]
    temperature_C: np.ndarray  # nodal temperatures [°C]
    mesh: LayerMesh

    @property
    def n_nodes(self) -> int:
        return self.mesh.nodes.shape[0]


def layer_mesh(x_m, y_ice_m, y_top_m, *, n_layers: int = 8,
               min_thickness_m: float = 0.0) -> LayerMesh:
    """The mapped triangulation of the layer between ``y_ice`` and ``y_top`` (see module)."""
    x = np.asarray(x_m, float)
    yb = np.asarray(y_ice_m, float)
    yt = np.asarray(y_top_m, float)
    if x.ndim != 1 or x.size < 2 or yb.shape != x.shape or yt.shape != x.shape:
        raise ModelDomainError("layer mesh: x, y_ice and y_top must be 1D arrays of one "
                               "length (at least 2)")
    if np.any(np.diff(x) <= 0):
        raise ModelDomainError("layer mesh: column abscissae must increase strictly")
    if not (np.all(np.isfinite(yb)) and np.all(np.isfinite(yt))):
        raise ModelDomainError("layer mesh: non-finite ice or top height")
    if n_layers < 1:
        raise ModelDomainError("layer mesh: n_layers must be >= 1")
    e = np.clip(yt - yb, 0.0, None)
    thick = e > max(min_thickness_m, 1e-12)
    counts = np.where(thick, n_layers + 1, 1)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    nodes = np.empty((counts.sum(), 2))
    for c in np.flatnonzero(thick):
        s = start[c]
        nodes[s:s + n_layers + 1, 0] = x[c]
        nodes[s:s + n_layers + 1, 1] = yb[c] + e[c] * np.arange(n_layers + 1) / n_layers
    thin = ~thick
    nodes[start[thin], 0] = x[thin]
    nodes[start[thin], 1] = yb[thin]

    pair = thick[:-1] | thick[1:]
    c = np.flatnonzero(pair)[:, None]                   # (pairs, 1)
    k = np.arange(n_layers)[None, :]                    # (1, layers)

    def nid(col, lay):
        return np.where(thick[col], start[col] + lay, start[col])

    a0, a1 = nid(c, k), nid(c, k + 1)
    b0, b1 = nid(c + 1, k), nid(c + 1, k + 1)
    flip = ((c + k) % 2 == 0)[..., None]
    t1 = np.where(flip, np.stack([a0, b0, b1], -1), np.stack([a0, b0, a1], -1))
    t2 = np.where(flip, np.stack([a0, b1, a1], -1), np.stack([b0, b1, a1], -1))
    tri = np.concatenate([t1.reshape(-1, 3), t2.reshape(-1, 3)])
    ok = (tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])
    tri = tri[ok]
    bottom = start.copy()
    top = np.where(thick, start + n_layers, start)
    return LayerMesh(nodes, tri, bottom, top, x)


def solve_layer_heat(x_m, y_ice_m, y_top_m, params: HeatParams, *, n_layers: int = 8,
                     min_thickness_m: float = 0.0) -> HeatSolution:
    """Solve the steady layer heat problem and return ``j_c(x)`` (see module docstring).

    Parameters
    ----------
    x_m
        Column abscissae, strictly increasing. [m]
    y_ice_m, y_top_m
        Ice line and grain-top height at the columns (top below ice counts as bare). [m]
    params
        Conductivity, exchange coefficient and temperatures.
    n_layers
        Elements across the layer's thickness.
    min_thickness_m
        Columns thinner than this count as bare ice. [m]
    """
    mesh = layer_mesh(x_m, y_ice_m, y_top_m, n_layers=n_layers,
                      min_thickness_m=min_thickness_m)
    p = mesh.nodes
    t = mesh.triangles
    n = p.shape[0]
    lam, h = params.lambda_W_mK, params.h_eff_W_m2K
    rows, cols, vals = [], [], []
    if t.size:
        x0, y0 = p[t[:, 0]].T
        x1, y1 = p[t[:, 1]].T
        x2, y2 = p[t[:, 2]].T
        area2 = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        area = 0.5 * np.abs(area2)
        b = np.stack([y1 - y2, y2 - y0, y0 - y1], 1) / area2[:, None]
        c = np.stack([x2 - x1, x0 - x2, x1 - x0], 1) / area2[:, None]
        ke = lam * area[:, None, None] * (b[:, :, None] * b[:, None, :]
                                          + c[:, :, None] * c[:, None, :])
        rows.append(np.repeat(t, 3, axis=1).ravel())
        cols.append(np.tile(t, (1, 3)).ravel())
        vals.append(ke.ravel())
    # Robin edges along the top line
    ta, tb = mesh.top[:-1], mesh.top[1:]
    edge = ta != tb
    ta, tb = ta[edge], tb[edge]
    length = np.hypot(*(p[tb] - p[ta]).T)
    rows += [ta, tb, ta, tb]
    cols += [ta, tb, tb, ta]
    vals += [h * length / 3, h * length / 3, h * length / 6, h * length / 6]
    kmat = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows),
                                                  np.concatenate(cols))), shape=(n, n))
    load = np.zeros(n)
    np.add.at(load, ta, 0.5 * h * params.T_air_C * length)
    np.add.at(load, tb, 0.5 * h * params.T_air_C * length)
    fixed = np.zeros(n, bool)
    fixed[mesh.bottom] = True
    temp = np.full(n, params.T_ice_C)
    free = ~fixed
    if free.any():
        kff = kmat[free][:, free].tocsc()
        rhs = load[free] - kmat[free][:, fixed] @ temp[fixed]
        # minimum-degree ordering on A^T + A suits this symmetric matrix (1.5x COLAMD)
        temp[free] = spla.spsolve(kff, rhs, permc_spec="MMD_AT_PLUS_A")
    reaction = load - kmat @ temp      # heat into the ice at each Dirichlet node [W m-1]
    q = reaction[mesh.bottom]
    xc = mesh.x_m
    share = np.empty_like(xc)
    share[1:-1] = 0.5 * (xc[2:] - xc[:-2])
    share[0] = 0.5 * (xc[1] - xc[0])
    share[-1] = 0.5 * (xc[-1] - xc[-2])
    return HeatSolution(x_m=xc, j_c_W_m2=q / share, total_W_m=float(q.sum()),
                        top_input_W_m=float((0.5 * h * (2 * params.T_air_C - temp[ta]
                                                          - temp[tb]) * length).sum()),
                        temperature_C=temp, mesh=mesh)


def melt_speed_m_s(j_c_W_m2, params: HeatParams, v_ice_m_s: float):
    """``v_c = v_ice j_c / (h_eff (T_air - T_ice))`` (Sec. II). [m s-1]"""
    return v_ice_m_s * np.asarray(j_c_W_m2) / params.bare_flux_W_m2


def ice_flux_from_gradient_W_m(sol: HeatSolution, params: HeatParams) -> float:
    """Heat into the ice from the temperature gradient, integrated along the ice line. [W m-1]

    ``Q = sum over ice edges of lambda (grad T . n) |edge|`` (Fourier's law,
    ``q = -lambda grad T``, with ``n`` the edge's unit normal pointing into the layer):
    each edge between the ice nodes of neighbouring columns lies in one triangle, whose
    P1 gradient is constant. Where both columns are bare the edge is exposed to the air
    and takes ``h_eff (T_air - T_ice) |edge|``. This is independent of the reaction flux
    ``sol.total_W_m`` (the residual at the Dirichlet nodes): both are exact for a slab
    (a linear temperature); on a pile they differ by the discretisation error of the
    gradient, which falls with the mesh size.
    """
    mesh = sol.mesh
    p, t, temp = mesh.nodes, mesh.triangles, sol.temperature_C
    n = p.shape[0]
    column = -np.ones(n, np.int64)
    column[mesh.bottom] = np.arange(mesh.bottom.size)
    lam = params.lambda_W_mK
    total = 0.0
    covered = np.zeros(mesh.bottom.size - 1, bool)      # ice edge c..c+1 lies in a triangle
    if t.size:
        x0, y0 = p[t[:, 0]].T
        x1, y1 = p[t[:, 1]].T
        x2, y2 = p[t[:, 2]].T
        area2 = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        b = np.stack([y1 - y2, y2 - y0, y0 - y1], 1) / area2[:, None]
        c = np.stack([x2 - x1, x0 - x2, x1 - x0], 1) / area2[:, None]
        gx = (b * temp[t]).sum(1)
        gy = (c * temp[t]).sum(1)
        for u, v in ((0, 1), (1, 2), (2, 0)):
            cu, cv = column[t[:, u]], column[t[:, v]]
            ice_edge = (cu >= 0) & (cv >= 0) & (np.abs(cu - cv) == 1)
            if not ice_edge.any():
                continue
            pu, pv = p[t[ice_edge, u]], p[t[ice_edge, v]]
            left = np.where((cu < cv)[ice_edge, None], pu, pv)
            right = np.where((cu < cv)[ice_edge, None], pv, pu)
            ex, ey = (right - left).T
            # (-ey, ex) is the edge's normal times its length, pointing up into the layer
            total += float((lam * (gx[ice_edge] * -ey + gy[ice_edge] * ex)).sum())
            covered[np.minimum(cu, cv)[ice_edge]] = True
    bare = ~covered
    if bare.any():
        ice = p[mesh.bottom]
        length = np.hypot(*(ice[1:] - ice[:-1]).T)
        total += float((params.bare_flux_W_m2 * length[bare]).sum())
    return total


def energy_closure_mismatch(q_ice_W_m: float, x_from_m: float, x_to_m: float, x_ice_m,
                            melt_speed_m_s, period_m: float, params: HeatParams,
                            v_ice_m_s: float) -> float:
    """``Q_ice / (rho L integral v dx) - 1``: the heat through the ice surface over
    ``[x_from, x_to]`` against the heat the ice's melting there takes (dimensionless).

    ``melt_speed_m_s`` is the melt speed applied at the points ``x_ice_m`` (the ice
    grains; linear in between, periodic with ``period_m``), integrated over the same
    stretch; the latent heat per volume is the one that makes bare ice melt at
    ``v_ice``: ``rho L = h_eff (T_air - T_ice) / v_ice`` (Sec. II's melt-speed closure).
    NaN when nothing melts.
    """
    xs = np.asarray(x_ice_m, float)
    inside = xs[(xs > x_from_m) & (xs < x_to_m)]
    xq = np.concatenate([[x_from_m], np.sort(inside), [x_to_m]])
    order = np.argsort(xs)
    vq = np.interp(xq, xs[order], np.asarray(melt_speed_m_s, float)[order], period=period_m)
    melt_W_m = params.bare_flux_W_m2 / v_ice_m_s * float(np.trapezoid(vq, xq))
    return q_ice_W_m / melt_W_m - 1.0 if melt_W_m > 0 else math.nan
