"""Speed against accuracy of the demo scalings: grain resolution, v_ice speed-up and the
heat-update interval, each varied alone around the demo preset.

For each setting it prints and charts (docs/figures/dem_speed_accuracy.png) the cone angle
theta, the ratio A and H/delta at the final z_ice, their differences from the finest
setting of that family, and the CPU time. The melt stops at ``--z-ice`` (default 25 mm,
i.e. 5 delta; the resolution family keeps z_ice/delta, e_t0/delta = 1 and R0/delta = 2).

    python benchmarks/bench_speed_accuracy.py [--z-ice 0.025] [--mu 0.6]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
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
    ap.add_argument("--z-ice", type=float, default=0.025)
    ap.add_argument("--mu", type=float, default=0.6)
    ap.add_argument("--only", help="run one family: res, speedup or update")
    ap.add_argument("--out", default=str(REPO / "docs" / "figures" / "dem_speed_accuracy.png"))
    args = ap.parse_args(argv)
    base = demo_preset(args.mu)
    families = {
        "e_t0 / <r>": ("res", [12, 20, 28]),
        "v_ice speed-up": ("speedup", [20, 10, 5]),
        "heat update every N steps": ("update", [4000, 1500, 1000, 250]),
    }
    if args.only:
        families = {f: kv for f, kv in families.items() if kv[0] == args.only}
    rows = []
    for fam, (key, values) in families.items():
        for v in values:
            cfg = variant(base, z_ice=args.z_ice, **{key: v})
            t0 = time.process_time()
            res = run_cone(cfg)
            cpu = time.process_time() - t0
            s = summarize(res)
            delta = cfg.thermal.lambda_W_mK / cfg.thermal.h_eff_W_m2K
            row = {"family": fam, "value": v, "wall_s": cpu, "theta_deg": s["theta_cone_deg"],
                   "A": s["A"], "H_m": s["H_final_m"] / delta, "theta0_deg": s["theta0_deg"],
                   "max_I": s["max_inertial_number"],
                   # the creep's level: the median over the melt's outputs
                   "median_I": float(np.nanmedian(res.series["inertial_number"][1:])),
                   "n_grains": s["n_grains"],
                   "n_steps": s["n_steps"]}
            rows.append(row)
            print(json.dumps(row), flush=True)
    print(f"\n{'family':>26} {'value':>6} {'CPU s':>7} {'theta':>6} {'dtheta':>7} {'A':>5} "
          f"{'dA':>6} {'H/delta':>7} {'dH %':>6} {'max I':>8} {'med I':>8}")
    for fam in families:
        fr = [r for r in rows if r["family"] == fam]
        ref = fr[-1]                                     # the finest of the family
        for r in fr:
            dth = (r["theta_deg"] or np.nan) - (ref["theta_deg"] or np.nan)
            dA = (r["A"] or np.nan) - (ref["A"] or np.nan)
            dH = ((r["H_m"] or np.nan) - (ref["H_m"] or np.nan)) / (ref["H_m"] or np.nan) * 100
            print(f"{fam:>26} {r['value']:>6} {r['wall_s']:7.1f} {r['theta_deg'] or np.nan:6.1f}"
                  f" {dth:+7.1f} {r['A'] or np.nan:5.2f} {dA:+6.2f} "
                  f"{(r['H_m'] or np.nan):7.3f} {dH:+6.1f} {r['max_I'] or np.nan:8.1e} "
                  f"{r['median_I']:8.1e}")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(1, 3, figsize=(14, 4))
    for ax, fam in zip(axs, families, strict=True):
        fr = [r for r in rows if r["family"] == fam]
        ref = fr[-1]
        cost = [r["wall_s"] for r in fr]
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
