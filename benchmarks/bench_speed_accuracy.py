"""Speed against accuracy of the demo scalings: grain resolution, v_ice speed-up and the
heat-update interval, each varied alone around the demo preset.

For each setting it prints and charts (docs/figures/dem_speed_accuracy.png) the cone angle
theta, the ratio A and H/delta at the final z_ice, their differences from the finest
setting of that family, and the CPU time (all threads) and wall time. The melt stops at
``--z-ice`` (default 25 mm, i.e. 5 delta; the resolution family keeps z_ice/delta,
e_t0/delta = 1 and R0/delta = 2).

``--resolutions`` sets the grain resolutions e_t0 / <r> (80 is the paper's pile: 16x the
demo's grains and, at the demo's v_ice, 4x its steps per delta of melt; ~4900 grains),
``--threads`` the kernels' threads (0: all cores; the trajectories do not depend on it),
and ``--quick`` a cheap pass: two values per family and z_ice = 1 delta (5 mm at the
demo's delta) unless ``--z-ice`` is given, its chart in a temporary folder.

    python benchmarks/bench_speed_accuracy.py [--z-ice 0.025] [--mu 0.6]
        [--resolutions 12,20,28] [--threads 1] [--quick] [--only res|speedup|update]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from dirtcone.model.dem.simulation import DEMO_SCALING, demo_preset, run_cone
from dirtcone.pipeline.simulate_job import summarize

REPO = Path(__file__).resolve().parents[1]


def variant(base, *, res=None, speedup=None, update=None, z_ice):
    cfg = base
    if res is not None:        # e_t0 / r at fixed e_t0/delta = 1 and R0/delta = 2
        r = cfg.grains.mean_radius_m
        lam = cfg.thermal.h_eff_W_m2K * res * r
        cfg = dataclasses.replace(
            cfg, pile=dataclasses.replace(cfg.pile, e_t0_over_r=res, R0_over_r=2 * res),
            thermal=dataclasses.replace(cfg.thermal, lambda_W_mK=lam))
        z_ice = z_ice * res / base.pile.e_t0_over_r        # same z_ice / delta
    if speedup is not None:    # keep the ice displacement per heat update
        upd = cfg.thermal.update_every_steps * DEMO_SCALING["v_ice_speedup"] / speedup
        cfg = dataclasses.replace(
            cfg, run=dataclasses.replace(cfg.run, v_ice_m_s=1e-3 * speedup),
            thermal=dataclasses.replace(cfg.thermal, update_every_steps=round(upd)))
    if update is not None:
        cfg = dataclasses.replace(cfg, thermal=dataclasses.replace(
            cfg.thermal, update_every_steps=update))
    return dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, z_ice_end_m=z_ice))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--z-ice", type=float, default=None,
                    help="melt depth [m] (default 0.025, with --quick 0.005)")
    ap.add_argument("--mu", type=float, default=0.6)
    ap.add_argument("--only", help="run one family: res, speedup or update")
    ap.add_argument("--resolutions", default=None,
                    help="e_t0 / <r> values, comma-separated (default 12,20,28; --quick "
                         "12,20; the paper's pile is 80)")
    ap.add_argument("--threads", type=int, default=1,
                    help="DEM kernel threads (0: all cores)")
    ap.add_argument("--quick", action="store_true",
                    help="two values per family, z_ice = 1 delta, chart to a temporary folder")
    ap.add_argument("--out", default=None,
                    help="chart path (default docs/figures/dem_speed_accuracy.png; with "
                         "--quick a temporary folder)")
    args = ap.parse_args(argv)
    if args.z_ice is None:
        args.z_ice = 0.005 if args.quick else 0.025
    if args.out is None:
        args.out = (str(Path(tempfile.mkdtemp(prefix="bench_speed_")) / "speed_accuracy.png")
                    if args.quick else str(REPO / "docs" / "figures" / "dem_speed_accuracy.png"))
    resolutions = ([int(v) for v in args.resolutions.split(",") if v] if args.resolutions
                   else ([12, 20] if args.quick else [12, 20, 28]))
    base = demo_preset(args.mu)
    base = dataclasses.replace(base, run=dataclasses.replace(base.run, n_threads=args.threads))
    families = {
        "e_t0 / <r>": ("res", resolutions),
        "v_ice speed-up": ("speedup", [20, 10] if args.quick else [20, 10, 5]),
        "heat update every N steps": ("update", [1500, 250] if args.quick
                                      else [4000, 1500, 1000, 250]),
    }
    if args.only:
        families = {f: kv for f, kv in families.items() if kv[0] == args.only}
    rows = []
    for fam, (key, values) in families.items():
        for v in values:
            cfg = variant(base, z_ice=args.z_ice, **{key: v})
            t0, w0 = time.process_time(), time.perf_counter()
            res = run_cone(cfg)
            cpu, wall = time.process_time() - t0, time.perf_counter() - w0
            s = summarize(res)
            delta = cfg.thermal.lambda_W_mK / cfg.thermal.h_eff_W_m2K
            row = {"family": fam, "value": v, "cpu_s": cpu, "wall_s": wall,
                   "n_threads": res.config.run.n_threads, "theta_deg": s["theta_cone_deg"],
                   "A": s["A"], "H_m": s["H_final_m"] / delta, "theta0_deg": s["theta0_deg"],
                   "max_I": s["max_inertial_number"],
                   # the creep's level: the median over the melt's outputs
                   "median_I": float(np.nanmedian(res.series["inertial_number"][1:])),
                   "n_grains": s["n_grains"],
                   "n_steps": s["n_steps"]}
            rows.append(row)
            print(json.dumps(row), flush=True)
    print(f"\n{'family':>26} {'value':>6} {'CPU s':>7} {'wall s':>7} {'theta':>6} {'dtheta':>7} {'A':>5} "
          f"{'dA':>6} {'H/delta':>7} {'dH %':>6} {'max I':>8} {'med I':>8}")
    for fam in families:
        fr = [r for r in rows if r["family"] == fam]
        ref = fr[-1]                                     # the finest of the family
        for r in fr:
            dth = (r["theta_deg"] or np.nan) - (ref["theta_deg"] or np.nan)
            dA = (r["A"] or np.nan) - (ref["A"] or np.nan)
            dH = ((r["H_m"] or np.nan) - (ref["H_m"] or np.nan)) / (ref["H_m"] or np.nan) * 100
            print(f"{fam:>26} {r['value']:>6} {r['cpu_s']:7.1f} {r['wall_s']:7.1f} "
                  f"{r['theta_deg'] or np.nan:6.1f}"
                  f" {dth:+7.1f} {r['A'] or np.nan:5.2f} {dA:+6.2f} "
                  f"{(r['H_m'] or np.nan):7.3f} {dH:+6.1f} {r['max_I'] or np.nan:8.1e} "
                  f"{r['median_I']:8.1e}")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(1, len(families), figsize=(4.7 * len(families), 4),
                            squeeze=False)
    for ax, fam in zip(axs[0], families, strict=True):
        fr = [r for r in rows if r["family"] == fam]
        ref = fr[-1]
        cost = [r["cpu_s"] for r in fr]
        ax.plot(cost, [(r["theta_deg"] or np.nan) - (ref["theta_deg"] or np.nan) for r in fr],
                "o-", label="theta error [deg]")
        ax.plot(cost, [10 * ((r["A"] or np.nan) - (ref["A"] or np.nan)) for r in fr], "s-",
                label="A error x 10")
        ax.plot(cost, [100 * ((r["H_m"] or np.nan) - (ref["H_m"] or np.nan))
                       / (ref["H_m"] or np.nan) for r in fr], "^-", label="H error [%]")
        for r, c in zip(fr, cost, strict=True):
            ax.annotate(str(r["value"]), (c, 0), textcoords="offset points", xytext=(0, 8))
        ax.axhline(0, color="k", lw=0.5)
        ax.set(xlabel="CPU time [s]", title=fam)
        ax.legend(fontsize=8)
    fig.suptitle(f"demo preset, mu = {args.mu}, errors relative to the finest setting "
                 f"(z_ice = {args.z_ice * 1e3:.0f} mm)")
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=100)
    print(f"chart written to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
