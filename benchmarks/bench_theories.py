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
            r = run_axisymmetric(p, dx_m=dx, dt_day=dt, record_dt_day=max(dt, 0.04) * 1
                                 if dt > 0.04 else 0.04 if dt <= 0.04 and abs(0.04 / dt -
                                 round(0.04 / dt)) < 1e-9 else dt)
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--published", action="store_true")
    ap.add_argument("--classes", default="time_dependent,volume,ell")
    ap.add_argument("--convergence", action="store_true")
    ap.add_argument("--raster", action="store_true", help="with --convergence: the raster too")
    args = ap.parse_args(argv)
    rc = 0
    if args.published:
        rc |= cmd_published(args)
    if args.convergence:
        rc |= cmd_convergence(args)
    return rc


if __name__ == "__main__":
    sys.exit(main())
