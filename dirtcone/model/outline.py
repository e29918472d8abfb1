"""The outline of a pile seen from the side: the trapezoid that sharpens into a cone.

What a camera beside the pile sees is its outer outline, a symmetric polygon in the
vertical plane through its axis, given here by three numbers per state [m]: the height
``H`` of its highest point above the ice, its base half-width ``R`` (where the flanks
meet the ice) and the half-width ``a`` of its flat top (0 for a cone). The model's
geometry (Fig. 8 of the paper, :mod:`dirtcone.model.geometry`):

* **Start** (z_ice = 0): the initial pile, a trapezoid of base half-width R0, thickness
  e_t0 and side angle theta0, so a0 = R0 - e_t0 / tan(theta0) (Eqs. 16-17) and H = e_t0.
* **Cone regime** (z_ice >= z1): an ice cone of height h and slope theta under a dirt
  mantle of e_t on top and e_s = A e_t on its sides. Its outer flanks are the ice
  cone's, moved out by e_s, so they meet the ice at R = (h + e_s / cos theta) / tan theta;
  the highest point is the mantle's top, H = h + e_t (the model's H), and a = 0.
* **Transition** (0 < z_ice < z1): the top stays flat at e_t0 above an ice foot that
  grows to h1 (Eqs. 3, 18-19); H = h + e_t0 is the model's, and the outline's top and
  base half-widths go linearly in h / h1 from the pile's to the first cone's. That
  interpolation is this module's (the paper gives no intermediate shape); it is
  continuous in H, R and a, and H, the quantity measured, is the model's throughout.

Pure geometry on arrays: no file is read. It lives in ``model`` because it needs the
cone model's H(z_ice); the time-lapse renderer takes its arrays from the caller and
knows nothing of the model.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from dirtcone.errors import ModelDomainError
from dirtcone.model import geometry as geo
from dirtcone.model.cone import ConeParameters, cone_curve


@dataclasses.dataclass(frozen=True)
class PileOutline:
    """A pile's outline along a series of ice lowerings (arrays of one length) [m]."""

    z_ice_m: np.ndarray              #: bare-ice lowering since the pile was laid (>= 0)
    H_m: np.ndarray                  #: height of the outline's highest point
    base_half_width_m: np.ndarray    #: where the flanks meet the ice, from the axis
    top_half_width_m: np.ndarray     #: half-width of the flat top (0: a cone)
    e_t_m: np.ndarray                #: dirt thickness on top
    regime: np.ndarray               #: the model's label per point


def pile_outline(params: ConeParameters, lowering_m) -> PileOutline:
    """The outline of the pile ``params`` describes, at bare-ice lowerings ``lowering_m``
    (>= 0) [m]; see the module docstring for the shape. Needs ``R0_m`` and ``theta0_deg``
    (the initial trapezoid); raises :class:`ModelDomainError` without them."""
    if params.R0_m is None or params.theta0_deg is None:
        raise ModelDomainError("the pile's outline needs its initial shape: give R0_m and "
                               "theta0_deg")
    curve = cone_curve(params, z_ice_m=np.asarray(lowering_m, float))
    st = curve.state
    theta0 = math.radians(params.theta0_deg)
    a0 = float(geo.pile_top_half_width_m(params.R0_m, params.e_t0_m, theta0))
    tan_t, cos_t = math.tan(params.theta_rad), math.cos(params.theta_rad)
    h, e_t = curve.h_m, curve.e_t_m
    r_cone = (h + params.A * e_t / cos_t) / tan_t
    r1 = (st.h1_m + params.A * params.e_t0_m / cos_t) / tan_t
    s = np.clip(h / st.h1_m, 0.0, 1.0) if st.h1_m > 0 else np.ones_like(h)
    transition = curve.regime == "transition"
    if st.z1_m is None:  # no cone: the pile stays a trapezoid (it sinks)
        transition = np.ones(h.shape, bool)
    base = np.where(transition, params.R0_m + s * (r1 - params.R0_m), r_cone)
    top = np.where(transition, a0 * (1.0 - s), 0.0)
    return PileOutline(z_ice_m=curve.z_ice_m, H_m=curve.H_m, base_half_width_m=base,
                       top_half_width_m=top, e_t_m=e_t, regime=curve.regime)
