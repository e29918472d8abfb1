"""Volume conservation of the debris cover (the paper's appendix, Eqs. 9-19).

Geometry of the model (Fig. 8 of the paper): an initial flat pile (a trapezoid in 2D, a
frustum of a cone in 3D) of base half-width/radius R0, thickness e_t0 and side angle
theta0; in the cone regime an ice cone of height h and slope theta under a dirt layer of
thickness e_t on top and e_s = A e_t on the sides. In 2D volumes are per unit depth
(m^2 = m^3 per metre); in 3D they are m^3.

Angles are in radians here; the user-facing layers take degrees.
"""

from __future__ import annotations

import numpy as np

from dirtcone.errors import ModelDomainError

GEOMETRIES = ("2d", "3d")


def _check_geometry(geometry: str) -> str:
    g = str(geometry).lower()
    if g not in GEOMETRIES:
        raise ModelDomainError(f"geometry must be '2d' or '3d', got {geometry!r}")
    return g


def pile_top_half_width_m(R0_m, e_t0_m, theta0_rad):
    """Half-width (2D) or radius (3D) of the flat top of the initial pile: R0 - e_t0/tan(theta0). [m]

    Raises :class:`ModelDomainError` when it is not positive: the pile is then too thin
    and too narrow for a trapezoid (R0 < e_t0 / tan theta0).
    """
    top = R0_m - e_t0_m / np.tan(theta0_rad)
    if np.any(np.asarray(top) <= 0):
        raise ModelDomainError(
            f"R0 = {R0_m} m is too small for a trapezoidal pile of thickness e_t0 = {e_t0_m} m "
            f"at theta0 = {np.degrees(theta0_rad):.3g} deg: it needs R0 > e_t0/tan(theta0) = "
            f"{e_t0_m / np.tan(theta0_rad):.4g} m (give V0 directly for a pointed pile)")
    return top


def initial_volume_2d(R0_m, e_t0_m, theta0_rad):
    """Area of the initial trapezoidal pile per unit depth, Eq. (16) corrected. [m^2]

    V_2D,0 = (2 R0 - e_t0 / tan theta0) e_t0

    The paper prints (R0 - e_t0/tan theta0) e_t0 for Eq. (16); the whole trapezoid (base
    2 R0, top 2 R0 - 2 e_t0/tan theta0) has the area above, and it is the one that gives the
    paper's own h1 of Eq. (18) when put into Eq. (9) -- see docs/reproduction.md.
    """
    top = pile_top_half_width_m(R0_m, e_t0_m, theta0_rad)
    return (R0_m + top) * e_t0_m


def initial_volume_3d(R0_m, e_t0_m, theta0_rad):
    """Volume of the initial pile (a frustum of a cone), Eq. (17) [eq_suppl_vcone]. [m^3]

    V_3D,0 = pi/3 tan(theta0) [R0^3 - (R0 - e_t0/tan theta0)^3]
    """
    top = pile_top_half_width_m(R0_m, e_t0_m, theta0_rad)
    return np.pi / 3.0 * np.tan(theta0_rad) * (R0_m**3 - top**3)


def initial_volume(geometry: str, R0_m, e_t0_m, theta0_rad):
    """Initial pile volume in the given geometry (Eq. 16 corrected, or Eq. 17)."""
    g = _check_geometry(geometry)
    fn = initial_volume_2d if g == "2d" else initial_volume_3d
    return fn(R0_m, e_t0_m, theta0_rad)


def cone_volume_2d(h_m, e_t_m, theta_rad, A):
    """Dirt volume on a 2D cone (per unit depth), Eq. (9). [m^2]

    V_2D = A / sin(theta) (2 h + e_t) e_t
    """
    return A / np.sin(theta_rad) * (2.0 * h_m + e_t_m) * e_t_m


def cone_volume_3d(h_m, e_t_m, theta_rad, A):
    """Dirt volume on a 3D cone, Eq. (13) [eq_suppl_v03d]. [m^3]

    V_3D = pi A / (sin(theta) tan(theta)) e_t (h + e_t/2)^2
    """
    return np.pi * A / (np.sin(theta_rad) * np.tan(theta_rad)) * e_t_m * (h_m + e_t_m / 2.0)**2


def cone_volume(geometry: str, h_m, e_t_m, theta_rad, A):
    """Dirt volume on a cone in the given geometry (Eq. 9 or Eq. 13)."""
    g = _check_geometry(geometry)
    fn = cone_volume_2d if g == "2d" else cone_volume_3d
    return fn(h_m, e_t_m, theta_rad, A)


def volume_constant(geometry: str, V_m3, theta_rad, A):
    """The conserved quantity of the cone regime, C (2D) or D (3D).

    2D: e_t (h + e_t/2) = C with C = V sin(theta) / (2 A)                 (Eq. 9)
    3D: sqrt(e_t) (h + e_t/2) = D with D = sqrt(V sin(theta) tan(theta) / (pi A))  (Eq. 13)
    """
    g = _check_geometry(geometry)
    if g == "2d":
        return V_m3 * np.sin(theta_rad) / (2.0 * A)
    return np.sqrt(V_m3 * np.sin(theta_rad) * np.tan(theta_rad) / (np.pi * A))


def h1_m(geometry: str, V_m3, e_t0_m, theta_rad, A):
    """Ice-cone height at the start of the cone regime, Eqs. (18)-(19). [m]

    h1 is the height at which a cone of slope theta, covered by e_t0 on top and A e_t0 on
    its sides, holds the whole dirt volume V (V = f V0 in the field):

    2D: h1 = V sin(theta) / (2 A e_t0) - e_t0/2
        (= (R0 - e_t0/(2 tan theta0)) sin(theta)/A - e_t0/2 for V = V_2D,0, Eq. 18)
    3D: h1 = sqrt(V sin(theta) tan(theta) / (A pi e_t0)) - e_t0/2   (Eq. 19)
    """
    g = _check_geometry(geometry)
    k = volume_constant(g, V_m3, theta_rad, A)
    if g == "2d":
        return k / e_t0_m - e_t0_m / 2.0
    return k / np.sqrt(e_t0_m) - e_t0_m / 2.0


def h_of_e_t(geometry: str, e_t_m, k, *, xp=np):
    """Ice-cone height for a top thickness e_t on the volume-conservation curve, Eqs. (11), (15). [m]

    2D: h = C / e_t - e_t / 2;   3D: h = D / sqrt(e_t) - e_t / 2   (k = C or D, see
    :func:`volume_constant`).
    """
    g = _check_geometry(geometry)
    if g == "2d":
        return k / e_t_m - e_t_m / 2.0
    return k / xp.sqrt(e_t_m) - e_t_m / 2.0


def e_t_of_h(geometry: str, h_m, k):
    """Top thickness for an ice-cone height h on the volume-conservation curve. [m]

    2D, Eq. (12): e_t = sqrt(h^2 + 2C) - h, evaluated as 2C / (sqrt(h^2 + 2C) + h) for
    h > 0 so that tall cones lose no digits to cancellation.

    3D: x = sqrt(e_t) is the one positive root of x^3 + 2 h x - 2 D = 0 (the cubic of the
    appendix; Descartes' rule gives exactly one positive root for every real h). For
    h > 0 the hyperbolic form x = 2 sqrt(2h/3) sinh(asinh(3 sqrt(3) D / (2 (2h)^1.5))/3)
    is free of cancellation; for h <= 0 Cardano's (in its stable form) or the trigonometric
    form is used. Two Newton steps polish the root to machine precision.
    """
    g = _check_geometry(geometry)
    h = np.asarray(h_m, dtype=float)
    k = float(k)
    if k <= 0:
        raise ModelDomainError(f"the volume constant must be positive, got {k}")
    if g == "2d":
        root = np.sqrt(h * h + 2.0 * k)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(h > 0, 2.0 * k / (root + np.abs(h)), root - h)
    x = _positive_cubic_root(h, k)
    return x * x


def _positive_cubic_root(h, D):
    """The positive root x of x^3 + 2 h x - 2 D = 0 (D > 0), vectorised over h."""
    h = np.asarray(h, dtype=float)
    p = 2.0 * h                       # x^3 + p x + q = 0 with q = -2 D
    x = np.empty_like(h)
    pos = h > 0
    zero = h == 0
    neg = h < 0
    if np.any(pos):
        pp = p[pos]
        s = np.sqrt(pp / 3.0)
        # x = 2 s sinh(asinh(D / s^3) / 3): from the depressed cubic with p > 0.
        x[pos] = 2.0 * s * np.sinh(np.arcsinh(D / s**3) / 3.0)
    if np.any(zero):
        x[zero] = np.cbrt(2.0 * D)
    if np.any(neg):
        pn = p[neg]
        disc = D * D + (pn / 3.0) ** 3      # (q/2)^2 + (p/3)^3
        xn = np.empty_like(pn)
        one = disc >= 0
        if np.any(one):
            # Cardano, with the second cube root written as -(p/3)/u to avoid the
            # cancellation in cbrt(D - sqrt(disc)) when h is slightly negative
            u = np.cbrt(D + np.sqrt(disc[one]))
            xn[one] = u - (pn[one] / 3.0) / u
        three = ~one
        if np.any(three):
            m = np.sqrt(-pn[three] / 3.0)
            # three real roots; the largest is the positive one
            phi = np.arccos(np.clip(D / m**3, -1.0, 1.0))
            xn[three] = 2.0 * m * np.cos(phi / 3.0)
        x[neg] = xn
    # Newton polish: f = x^3 + p x - 2D, f' = 3x^2 + p (> 0 at the positive root).
    for _ in range(2):
        f = x**3 + p * x - 2.0 * D
        fp = 3.0 * x * x + p
        with np.errstate(divide="ignore", invalid="ignore"):
            x = x - np.where(fp > 0, f / fp, 0.0)
    return x
