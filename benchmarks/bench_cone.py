"""Speed against accuracy for H(z_ice): the exact solution vs ODE solvers at several tolerances.

Prints a table (method, tolerance, time per curve, max relative error in H) for a lab 2D,
a lab 3D and the field cone 2, and draws the Pareto chart docs/figures/bench_cone.png.
The reference is the exact closed form (checked here against mpmath quadrature at 30
digits on a subset of points, when mpmath is installed).

    python benchmarks/bench_cone.py [--repeat N]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from dirtcone.model.cone import ConeParameters, cone_curve, cone_state

CASES = {
    "lab 2D": ConeParameters(geometry="2d", R0_m=0.055, e_t0_m=0.010, theta0_deg=36.0,
                             theta_deg=23.5, A=0.6, delta_m=0.0108),
    "lab 3D": ConeParameters(geometry="3d", R0_m=0.064, e_t0_m=0.012, theta0_deg=36.0,
                             theta_deg=23.5, A=0.6, delta_m=0.0108),
    "field cone 2": ConeParameters(geometry="3d", R0_m=0.26, e_t0_m=0.10, theta0_deg=55.0,
                                   theta_deg=49.0, A=0.6, delta_m=0.73 / 14.8, V0_m3=0.019,
                                   alpha_ice=0.32, alpha_dirt=0.2, phi_tilde=2.4, f=1.4),
}
METHODS = [("exact", None)] + [(f"ode-{s}", r) for s in ("RK45", "DOP853", "LSODA")
                               for r in (1e-3, 1e-5, 1e-7, 1e-9, 1e-11)]


def time_curve(p, z, method, rtol, repeat):
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        c = cone_curve(p, z, method=method, rtol=rtol or 1e-10)
        best = min(best, time.perf_counter() - t0)
    return best, c.H_m


def mpmath_check(p, z):
    """Max relative error of the exact H against 30-digit quadrature of dz/de_t."""
    try:
        import mpmath as mp
    except ImportError:
        return None
    mp.mp.dps = 30
    s = cone_state(p)
    a, K, k = mp.mpf(p.A) / p.delta_m, mp.mpf(s.K), mp.mpf(s.k_volume)

    def dz_de(e):
        dh = -k / e**2 - mp.mpf(1) / 2 if p.geometry == "2d" else \
            -k / (2 * e * mp.sqrt(e)) - mp.mpf(1) / 2
        return dh * (1 + a * e) / (a * e + 1 - K)

    c = cone_curve(p, z)
    errs = []
    for zi, ei in zip(c.z_ice_m, c.e_t_m, strict=True):
        if zi <= s.z1_m:
            continue
        z_ref = s.z1_m + mp.quad(dz_de, [p.e_t0_m, ei])    # z at the exact e_t
        errs.append(abs(float(z_ref) - zi) / zi)
    return max(errs) if errs else None


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "docs" /
                                         "figures" / "bench_cone.png"))
    args = ap.parse_args(argv)
    results = {}
    print(f"{'case':14s} {'method':13s} {'rtol':>7s} {'ms/curve':>9s} {'max rel err H':>14s}")
    for name, p in CASES.items():
        s = cone_state(p)
        z = np.linspace(0.0, 8 * s.z1_m, 401)
        cone_curve(p, z)                                    # warm caches / imports
        _, ref = time_curve(p, z, "exact", None, 1)
        for method, rtol in METHODS:
            t, H = time_curve(p, z, method, rtol, args.repeat)
            err = float(np.max(np.abs(H / ref - 1)))
            results.setdefault(name, []).append((method, rtol, t, err))
            print(f"{name:14s} {method:13s} {rtol or 0:7.0e} {t * 1e3:9.3f} {err:14.2e}")
        zz = np.linspace(s.z1_m * 1.01, 8 * s.z1_m, 12)
        chk = mpmath_check(p, zz)
        if chk is not None:
            print(f"{name:14s} exact vs 30-digit quadrature: max rel err in z_ice {chk:.1e}")
    # default choice: the fastest within 1e-6
    print("\nfastest method within 1e-6 relative error (per case):")
    for name, rows in results.items():
        ok = [(t, m, r) for m, r, t, e in rows if e <= 1e-6 or m == "exact"]
        t, m, r = min(ok)
        print(f"  {name:14s} {m} (rtol {r}) {t * 1e3:.3f} ms per 401-point curve")
    _plot(results, args.out)
    print(f"\nwrote {args.out}")


def _plot(results, out):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(results), figsize=(4.2 * len(results), 3.8),
                             constrained_layout=True, sharey=True)
    for ax, (name, rows) in zip(axes, results.items(), strict=True):
        for solver, marker in (("RK45", "o"), ("DOP853", "s"), ("LSODA", "^")):
            pts = [(t, max(e, 1e-17)) for m, r, t, e in rows if m == f"ode-{solver}"]
            ax.loglog(*zip(*pts, strict=True), marker + "-", label=f"solve_ivp {solver}")
        t_ex = next(t for m, r, t, e in rows if m == "exact")
        ax.loglog([t_ex], [1e-16], "r*", ms=14, label="exact (closed form + Newton)")
        ax.axhline(1e-6, color="k", ls=":", lw=1)
        ax.set(title=name, xlabel="time per 401-point curve (s)")
        ax.grid(alpha=0.3, which="both")
    axes[0].set_ylabel("max relative error in H (exact plotted at 1e-16)")
    axes[0].legend(fontsize=7)
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)


if __name__ == "__main__":
    main()
