"""Cone growth H(z_ice) and the pile's shape, an own implementation of the paper's model.

Equations used (dirt_cones_paper.tex):

* insulation regime (eq. ``eq_vt_vice_0_sun``)::

      <v_t0/v_ice> = 1/(1+Bi) * (1+(1-alpha_dirt) Phi~) / (1+(1-alpha_ice) Phi~),  Bi = e_t0/delta

  and (eq. ``eq_h_vt_vice_0``) dh/dz_ice = 1 - v_t/v_ice with e_t = e_t0, so
  H = e_t0 + (1 - <v_t0/v_ice>) z_ice  (eq. ``eq_H_lin`` plus the pile's own thickness);
* end of the transition: z_1 = h_1/(1 - v_t0/v_ice), h_1 from the 3D volume conservation
  (eq. ``eq_Ap_h1_3D``) with V = f V_0 and V_0 from eq. ``eq_suppl_vcone``;
* cone regime (eq. ``eq_dHdzice_sun``)::

      dh/dz_ice = 1 - 1/cos(theta) * 1/(1 + A e_t(h)/delta)
                    * (1+(1-alpha_dirt) Phi~ cos(theta)) / (1+(1-alpha_ice) Phi~)

  clipped at >= 0 (steady state), e_t(h) from the appendix's 3D volume conservation
  h(e_t) = (h_1 sqrt(e_t0) + e_t0^1.5/2)/sqrt(e_t) - e_t/2, inverted numerically; H = h + e_t.

The kink at z_1 is smoothed by a Gaussian in z_ice (the paper says the real transition is
smoother than the model's).  The rendered shape (my own choice, not from the paper): a
flat-topped truncated cone whose plateau radius a shrinks from a_0 = R_0 - e_t0/tan(theta_0)
to 0 at z_1 and whose flank angle goes from theta_0 to theta; base radius R_b = a + H/tan(phi).
truth.csv reports exactly this rendered H.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.ndimage import gaussian_filter1d


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def pile_volume(R0, et0, theta0):
    """Eq. eq_suppl_vcone: V_3D0 = pi/3 tan(theta0) [R0^3 - (R0 - e_t0/tan theta0)^3]."""
    t0 = math.tan(theta0)
    return math.pi / 3 * t0 * (R0 ** 3 - (R0 - et0 / t0) ** 3)


class ConeHistory:
    """H(z_ice), plateau radius a(z_ice), flank angle phi(z_ice) on a fine grid.

    ``c`` is a dict with R0_m, et0_m, theta0_deg, theta_deg, delta_m, A, f, phi_tilde,
    alpha_dirt, alpha_ice.
    """

    def __init__(self, c: dict, z_max: float, dz: float = 1e-3):
        R0, et0 = c["R0_m"], c["et0_m"]
        th0, th = math.radians(c["theta0_deg"]), math.radians(c["theta_deg"])
        delta, A, f = c["delta_m"], c["A"], c["f"]
        Phi, ad, ai = c["phi_tilde"], c["alpha_dirt"], c["alpha_ice"]
        Bi = et0 / delta
        ratio0 = (1 + (1 - ad) * Phi) / (1 + (1 - ai) * Phi) / (1 + Bi)
        s1 = 1 - ratio0
        V = f * pile_volume(R0, et0, th0)
        h1 = math.sqrt(V * math.sin(th) * math.tan(th) / (A * math.pi * et0)) - et0 / 2
        h1 = max(h1, 0.02)
        z1 = h1 / s1
        C = h1 * math.sqrt(et0) + et0 ** 1.5 / 2
        sunfac = (1 + (1 - ad) * Phi * math.cos(th)) / (1 + (1 - ai) * Phi)

        # tabulate the inverse of h(e_t) (monotone): e_t from e_t0 down to 1e-4 e_t0
        e_tab = np.geomspace(et0, et0 * 1e-4, 4000)
        h_tab = C / np.sqrt(e_tab) - e_tab / 2

        def et_of_h(h):
            return float(np.interp(h, h_tab, e_tab))

        pad = 0.3
        z = np.arange(-pad, z_max + pad + dz, dz)
        H = np.empty_like(z)
        et = np.empty_like(z)
        lin = z < z1
        H[lin] = et0 + s1 * z[lin]
        et[lin] = et0
        h = h1
        for i in np.nonzero(~lin)[0]:
            e = et_of_h(h)
            et[i] = e
            H[i] = h + e
            dh = 1 - 1 / math.cos(th) / (1 + A * e / delta) * sunfac
            h += max(dh, 0.0) * dz
        sig = min(max(0.15 * z1, 0.02), 0.06) / dz
        Hs = gaussian_filter1d(H, sig, mode="nearest")
        keep = z >= -1e-12
        self.z = z[keep]
        self.H = Hs[keep]
        self.H[0] = et0
        self.et = et[keep]
        self.z1, self.h1, self.s1, self.V = z1, h1, s1, V
        self.a0 = R0 - et0 / math.tan(th0)
        self.th0, self.th = th0, th
        self.et_inf = delta * (1 / math.cos(th) * sunfac - 1) / A if sunfac / math.cos(th) > 1 else 0.0

    def state(self, zi: float):
        """(H, a, phi) at bare-ice lowering zi (m)."""
        H = float(np.interp(zi, self.z, self.H))
        w = float(_smoothstep(zi / self.z1))
        a = self.a0 * max(0.0, 1 - zi / self.z1) ** 1.3
        phi = self.th0 + (self.th - self.th0) * w
        return H, a, phi
