"""The two theories of dirt cones: the transport model against its published runs, its
convergence, and the power of the tests that tell the theories apart.

    python benchmarks/bench_theories.py --published [--classes time_dependent,volume,ell]
    python benchmarks/bench_theories.py --convergence
    python benchmarks/bench_theories.py --power [--n-series 200]
    python benchmarks/bench_theories.py --cross

``--published`` prints, per run of /work/shared/reference/strickland_covington_2024.toml,
ours (the axisymmetric model at the published dx = 0.025 m, dt = 0.01 day), theirs and the
relative errors of H_max and of the duration, and exits 1 when any run misses H_max by
more than 3 % or the duration by more than 5 %.
"""

from __future__ import annotations

import argparse
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

from dirtcone.model.transport import TransportParameters, run_axisymmetric, run_raster

REFERENCE = Path(__file__).resolve().parents[2] / "shared" / "reference" / \
    "strickland_covington_2024.toml"
H_TOL, DAYS_TOL = 0.03, 0.05
CLASSES = {"time_dependent": ["time_dependent_runs"], "volume": ["volume_runs"],
           "ell": ["ell_runs_Sc_09", "ell_runs_Sc_115", "ell_runs_Sc_14"]}
SERIES = ("series_pit_depth_025m", "series_pit_depth_05m", "series_pit_depth_10m")


def load_reference(path: Path = REFERENCE) -> dict:
    with open(path, "rb") as fh:
        return tomllib.load(fh)


def published_runs(ref: dict, tables) -> list[tuple[str, TransportParameters, dict]]:
    """(label, parameters, published row) for each row of the named tables."""
    out = []
    for table in tables:
        cols = ref[table]["columns"]
        for row in ref[table]["rows"]:
            d = dict(zip(cols, row, strict=True))
            p = TransportParameters(d["D"], d["h_c"], d["S_c"], d["b_0"], d["debris_radius"],
                                    d["debris_depth"])
            out.append((f"{table}#{d['simulation_number']}", p, d))
    return out


def series_params(ref: dict, name: str) -> TransportParameters:
    depth = {"series_pit_depth_025m": 0.25, "series_pit_depth_05m": 0.5,
             "series_pit_depth_10m": 1.0}[name]
    return TransportParameters(0.005, 0.08, 1.15, 0.04, 0.25, depth)


def cmd_published(args) -> int:
    ref = load_reference()
    tables = [t for c in args.classes.split(",") for t in CLASSES[c]]
    fails = 0
    print(f"{'run':24s} {'H ours':>7s} {'theirs':>7s} {'err':>7s}  {'days ours':>9s} "
          f"{'theirs':>7s} {'err':>7s}  {'W ours':>6s} {'theirs':>6s} {'r_max':>5s} {'s':>5s}")
    per_class = {}
    for label, p, d in published_runs(ref, tables):
        t0 = time.perf_counter()
        r = run_axisymmetric(p)
        el = time.perf_counter() - t0
        eH = r.H_max_m / d["cone_height"] - 1
        eD = r.duration_day / d["days"] - 1
        bad = abs(eH) > H_TOL or abs(eD) > DAYS_TOL or not r.stopped
        fails += bad
        per_class.setdefault(label.split("#")[0], []).append((eH, eD))
        print(f"{label:24s} {r.H_max_m:7.3f} {d['cone_height']:7.3f} {eH:+7.2%}  "
              f"{r.duration_day:9.2f} {d['days']:7.2f} {eD:+7.2%}  {r.width_m[-1]:6.3f} "
              f"{d['cone_width']:6.3f} {r.max_slope_ratio:5.2f} {el:5.2f}{'  MISS' if bad else ''}")
    for name in SERIES:
        s = ref[name]
        p = series_params(ref, name)
        r = run_axisymmetric(p, record_dt_day=0.01)
        t_ref = np.asarray(s["time_days"])
        H_ours = np.interp(t_ref, r.t_day, r.H_m)
        ice_ours = np.interp(t_ref, r.t_day, r.ice_height_m)
        H_ref = np.asarray(s["cone_height_m"])
        eH = r.H_max_m / H_ref.max() - 1
        eD = r.duration_day / t_ref[-1] - 1
        bad = abs(eH) > H_TOL or abs(eD) > DAYS_TOL
        fails += bad
        rms = float(np.sqrt(np.mean((H_ours - H_ref) ** 2)))
        rms_ice = float(np.sqrt(np.mean((ice_ours - np.asarray(s["ice_height_m"])) ** 2)))
        print(f"{name:24s} {r.H_max_m:7.3f} {H_ref.max():7.3f} {eH:+7.2%}  "
              f"{r.duration_day:9.2f} {t_ref[-1]:7.2f} {eD:+7.2%}  rms H(t) {rms * 1000:.1f} mm,"
              f" rms ice(t) {rms_ice * 1000:.1f} mm{'  MISS' if bad else ''}")
    print()
    for k, v in per_class.items():
        a = np.array(v)
        print(f"{k:20s} n={len(v):3d}  H err mean {a[:, 0].mean():+.2%} [{a[:, 0].min():+.2%}, "
              f"{a[:, 0].max():+.2%}]  days err mean {a[:, 1].mean():+.2%} "
              f"[{a[:, 1].min():+.2%}, {a[:, 1].max():+.2%}]")
    print(f"\n{fails} run(s) outside H_max {H_TOL:.0%} / duration {DAYS_TOL:.0%}")
    return 1 if fails else 0


def cmd_convergence(args) -> int:
    ref = load_reference()
    cases = [published_runs(ref, ["time_dependent_runs"])[1],
             published_runs(ref, ["ell_runs_Sc_09"])[0]]
    for label, p, d in cases:
        print(f"\n{label}: published H {d['cone_height']} m, {d['days']} days")
        print(f"{'dx m':>8s} {'dt day':>8s} {'H_max m':>9s} {'days':>8s} {'width m':>8s} "
              f"{'substeps':>9s} {'s':>6s}")
        for dx, dt in [(0.05, 0.01), (0.025, 0.01), (0.0125, 0.01), (0.00625, 0.01),
                       (0.025, 0.04), (0.025, 0.02), (0.025, 0.005), (0.025, 0.0025)]:
            t0 = time.perf_counter()
            r = run_axisymmetric(p, dx_m=dx, dt_day=dt,
                                 record_dt_day=dt * max(1, round(0.04 / dt)))
            el = time.perf_counter() - t0
            print(f"{dx:8.5f} {dt:8.4f} {r.H_max_m:9.4f} {r.duration_day:8.2f} "
                  f"{r.width_m[-1]:8.3f} {r.n_substeps:9d} {el:6.2f}")
        if args.raster:
            t0 = time.perf_counter()
            r = run_raster(p)
            el = time.perf_counter() - t0
            print(f"raster dx 0.025 dt 0.01: H_max {r.H_max_m:.4f} days {r.duration_day:.2f} "
                  f"width {r.width_m[-1]:.3f} ({el:.1f} s)")
    return 0


SIG_H, SIG_E, SIG_TH = 0.005, 0.002, 2.0
MELT_RATES = (0.02, 0.04, 0.06)


def _sample(z, arrays, n=60):
    """n points evenly in z_ice over the series, each array interpolated there."""
    zz = np.linspace(z[0], z[-1], n)
    return zz, [np.interp(zz, z, a) for a in arrays]


def synthetic_site(theory: str, rng) -> dict | None:
    """One site (one pile) under the three melt rates, noise-free; None: no answer."""
    from dirtcone.errors import DirtconeError
    from dirtcone.model.cone import ConeParameters, default_zmax_m
    from dirtcone.model.theories import paper_result, transport_result

    R, d = rng.uniform(0.2, 0.5), rng.uniform(0.25, 0.5)
    out = {}
    try:
        if theory == "paper":
            p = ConeParameters(geometry="3d", e_t0_m=d, V0_m3=np.pi * R * R * d,
                               theta_deg=rng.uniform(20, 45), A=0.6,
                               delta_m=rng.uniform(0.04, 0.1))
            # the paper's cone ends steady: observe it well into the steady state
            zmax = 1.5 * default_zmax_m(p)
            for v in MELT_RATES:
                res = paper_result(p, np.linspace(0, zmax, 400), v_ice_m_per_day=v)
                out[v] = (res.z_ice_m, res.H_m, res.h_m, res.e_t_m, p.theta_deg)
        else:
            D = float(np.exp(rng.uniform(np.log(0.001), np.log(0.01))))
            Sc, hc = rng.uniform(0.9, 1.4), rng.uniform(0.04, 0.1)
            for v in MELT_RATES:
                q = TransportParameters(D, hc, Sc, v, R, d)
                res = transport_result(q, record_dt_day=0.1)
                th = res.theta_deg[np.isfinite(res.theta_deg)]
                out[v] = (res.z_ice_m, res.H_m, res.h_m, res.e_t_m,
                          float(th[-1]) if th.size else np.nan)
    except DirtconeError:
        return None
    return out


def site_tests(site: dict, rng) -> dict:
    from dirtcone.model import theory_tests as tt

    noisy = {}
    for v, (z, H, h, e, th) in site.items():
        zz, (HH, hh, ee) = _sample(z, (H, h, e))
        noisy[v] = (zz, HH + rng.normal(0, SIG_H, zz.size), hh + rng.normal(0, SIG_H, zz.size),
                    ee + rng.normal(0, SIG_E, zz.size), th + rng.normal(0, SIG_TH))
    a, b, c = (noisy[v] for v in MELT_RATES)
    res = {"T1": tt.t1_melt_rate_collapse(a[0], a[1], c[0], c[1], sigma_H_m=SIG_H),
           "T2": tt.t2_angle_vs_melt_rate(MELT_RATES, [a[4], b[4], c[4]],
                                          sigma_theta_deg=SIG_TH),
           "T3": tt.t3_end_state(b[0], b[3], sigma_e_m=SIG_E),
           "T4": tt.t4_apex_melt_law(b[0], b[2], b[3], sigma_h_m=SIG_H)}
    return res


def cmd_power(args) -> int:
    rng = np.random.default_rng(args.seed)
    counts = {th: {k: [0, 0, 0] for k in ("T1", "T2", "T3", "T4")} for th in ("paper",
                                                                             "transport")}
    t0 = time.perf_counter()
    for theory in ("paper", "transport"):
        done = 0
        while done < args.n_series:
            site = synthetic_site(theory, rng)
            if site is None:
                continue
            done += 1
            for k, r in site_tests(site, rng).items():
                c = counts[theory][k]
                c[0] += r.favours == "transport"
                c[1] += 1
    el = time.perf_counter() - t0
    print(f"{args.n_series} synthetic sites per theory (3 melt rates {MELT_RATES} m/day each; "
          f"noise sigma_H = sigma_h = {SIG_H * 1000:.0f} mm, sigma_e = {SIG_E * 1000:.0f} mm, "
          f"sigma_theta = {SIG_TH} deg; 60 points per series); alpha = 0.05; {el:.0f} s")
    print("wrong: share of series of the null's theory that reject it (the false-positive "
          "rate); power: share of the other theory's series that reject it")
    print(f"{'test':22s} {'null':10s} {'false-positive':>15s} {'power':>8s}")
    from dirtcone.model import theory_tests as tt
    nulls = {"T1": "paper", "T2": "paper", "T3": "paper", "T4": "transport"}
    names = {"T1": "T1 melt-rate collapse", "T2": "T2 angle vs melt rate",
             "T3": "T3 end state", "T4": "T4 apex melt law"}
    for k in ("T1", "T2", "T3", "T4"):
        says_t_paper = counts["paper"][k][0] / counts["paper"][k][1]
        says_t_transport = counts["transport"][k][0] / counts["transport"][k][1]
        if nulls[k] == "paper":
            fp, pw = says_t_paper, says_t_transport
        else:
            fp, pw = 1 - says_t_transport, 1 - says_t_paper
        print(f"{names[k]:22s} {nulls[k]:10s} {fp:15.1%} {pw:8.1%}")
    del tt
    return 0


def cmd_cross(args) -> int:
    """The paper's model fitted (theta) to the transport model's 0.5 m series, and back."""
    from dirtcone.model.cone import ConeParameters
    from dirtcone.model.fitting import fit_theta
    from dirtcone.model.theories import fit_transport, paper_result

    ref = load_reference()
    s = ref["series_pit_depth_05m"]
    t_obs = np.asarray(s["time_days"])
    H_obs = np.asarray(s["cone_height_m"])
    z_obs = 0.04 * t_obs
    R, d = 0.25, 0.5
    p = ConeParameters(geometry="3d", e_t0_m=d, V0_m3=np.pi * R * R * d, theta_deg=30.0,
                       A=0.6, delta_m=0.08)
    # the pit's H starts at 0, a pile's at e_t0: compare the height gained, H - e_t0
    t0 = time.perf_counter()
    fit = fit_theta(p, z_obs, H_obs + d)
    el = time.perf_counter() - t0
    print(f"paper model (3D, e_t0 = {d} m, V0 = pi R^2 d, delta = 0.08 m, A = 0.6), fitted "
          f"to the published 0.5 m series (H - e_t0 against H_pit; {z_obs.size} points):")
    print(f"  theta = {fit.value:.2f} +- {fit.stderr:.2f} deg, rmse {fit.rmse_m * 1000:.1f} mm "
          f"(H_max {H_obs.max():.3f} m), {el:.1f} s; warnings: {list(fit.warnings)}")
    pr = paper_result(fit.params, z_obs, height_gained=True)
    r = pr.H_m - H_obs
    print(f"  residual at the end {r[-1] * 1000:+.1f} mm, max |residual| "
          f"{np.abs(r).max() * 1000:.1f} mm")
    # the reverse: the transport model (D, S_c free) fitted to the paper model's curve
    z_grid = np.linspace(0, z_obs[-1], 60)
    H_paper = paper_result(fit.params, z_grid, height_gained=True).H_m
    q = TransportParameters(0.005, 0.08, 1.15, 0.04, R, d)
    t0 = time.perf_counter()
    tf = fit_transport(q, z_grid, H_paper)
    el = time.perf_counter() - t0
    print(f"transport model (h_c 0.08, b_0 0.04, R {R}, d {d}) fitted to that paper curve "
          f"(theta {fit.value:.2f} deg, {z_grid.size} points):")
    print(f"  D = {tf.values[0]:.4g} +- {tf.stderr[0]:.2g} m2/day, S_c = {tf.values[1]:.3g} +- "
          f"{tf.stderr[1]:.2g}, rmse {tf.rmse_m * 1000:.1f} mm, {tf.n_evaluations} runs, "
          f"{el:.1f} s; warnings: {list(tf.warnings)}")
    # and the transport fit to its own published series (the check that the fit recovers)
    t0 = time.perf_counter()
    own = fit_transport(TransportParameters(0.002, 0.08, 1.4, 0.04, R, d), z_obs, H_obs)
    el = time.perf_counter() - t0
    print(f"transport model fitted to its own published 0.5 m series (published D 0.005, "
          f"S_c 1.15): D = {own.values[0]:.4g} +- {own.stderr[0]:.2g}, S_c = "
          f"{own.values[1]:.3g} +- {own.stderr[1]:.2g}, rmse {own.rmse_m * 1000:.1f} mm, "
          f"{el:.1f} s")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--published", action="store_true")
    ap.add_argument("--classes", default="time_dependent,volume,ell")
    ap.add_argument("--convergence", action="store_true")
    ap.add_argument("--raster", action="store_true", help="with --convergence: the raster too")
    ap.add_argument("--power", action="store_true")
    ap.add_argument("--n-series", type=int, default=200)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--cross", action="store_true")
    args = ap.parse_args(argv)
    rc = 0
    if args.power:
        rc |= cmd_power(args)
    if args.cross:
        rc |= cmd_cross(args)
    if args.published:
        rc |= cmd_published(args)
    if args.convergence:
        rc |= cmd_convergence(args)
    return rc


if __name__ == "__main__":
    sys.exit(main())
