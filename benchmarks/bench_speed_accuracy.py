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

``--paper``: the paper preset's speed-up families (v_ice speed-up, heat interval,
Verlet skin, contact stiffness through the time step, heat mesh), each varied alone
around a reference (the paper's settings but v_ice x 3, on a pile of ``--pile-r`` <r>
with the paper's e_t0/delta = 1, R0/delta = 2, to ``--z-delta`` delta), plus the
reference at seed 2 (the realisation scatter); for each, the cost in theta, A, H and e_t
and the speed gain; the cheapest setting of each family within 1 deg and 3 % of H, their
combination run and checked; docs/figures/dem_paper_speedups_pareto.png and .json.

    nice python benchmarks/bench_speed_accuracy.py --paper [--pile-r 12] [--z-delta 1]
        [--jobs 2] [--mu 0.6]

The chart's choice for the heat (interval x 10, mesh 2 <r> x 4) was made on a 10 <r> pile
and did not hold at the paper's 80 <r>: there the energy closure diverged (13-50 %) on
every mesh with the heat every 16667 or 5000 steps, so the ``paper`` preset now updates
the heat every 1667 steps on Table S-I's 0.5 <r> x 8 mesh, re-chosen on the paper's own
pile by benchmarks/bench_heat_mesh_paper.py (docs/simulator.md, the heat at paper scale).
The chart (docs/figures/dem_paper_speedups_pareto.png) says so in its footnote.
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


# ------------------------------------------------------------------ --paper: the presets'
# speed-ups around the paper's settings, and the cheapest set within the tolerance

#: the tolerance of the combined set against the reference (issue #15)
TOL_THETA_DEG, TOL_H = 1.0, 0.03

#: family -> (key, the values tried; the reference's value first)
PAPER_FAMILIES = {
    "v_ice speed-up": ("speedup", [3, 10, 30]),
    "heat interval x": ("interval", [1, 3, 10]),
    "Verlet skin / <r>": ("skin", [0.4, 0.8, 1.2]),
    "stiffness x (dt / sqrt)": ("stiffness", [1.0, 0.1, 0.01]),
    "heat mesh (col/<r>, layers)": ("mesh", ["0.5/8", "1/6", "2/4"]),
}


def paper_variant(base, *, pile_r: float, z_over_delta: float, speedup=3, interval=1,
                  skin=0.4, stiffness=1.0, mesh="0.5/8", seed=None):
    """The paper preset at a pile of e_t0 = ``pile_r`` <r> (R0 = 2 e_t0, delta = e_t0 by
    lambda, as the paper's friction study), with one setting of each speed-up family:
    ``speedup`` (v_ice x, heat interval / the same: 0.1 <r> of ice per update),
    ``interval`` (the heat interval x), ``skin`` (over <r>), ``stiffness`` (k_n, k_t,
    F_coh, k_rot x s; gamma x sqrt(s): the same restitution; dt / sqrt(s)), ``mesh``
    ("column spacing over <r>/layers")."""
    r = base.grains.mean_radius_m
    col, layers = (float(v) for v in str(mesh).split("/"))
    c = base.contact
    contact = dataclasses.replace(
        c, k_n_N_m=c.k_n_N_m * stiffness, gamma_n_N_s_m=c.gamma_n_N_s_m * stiffness ** 0.5,
        gamma_t_N_s_m=c.gamma_t_N_s_m * stiffness ** 0.5,
        dimer_cohesion_N=c.dimer_cohesion_N * stiffness,
        dimer_rotational_spring_N_m_rad=c.dimer_rotational_spring_N_m_rad * stiffness)
    dt = base.run.dt_s / stiffness ** 0.5
    # the paper's interval moves the ice 0.1 <r> (50000 steps at 1e-3 m/s, 5e-7 s)
    steps = round(base.thermal.update_every_steps * base.run.dt_s / dt / speedup * interval)
    thermal = dataclasses.replace(base.thermal, lambda_W_mK=base.thermal.h_eff_W_m2K
                                  * pile_r * r, update_every_steps=max(steps, 1),
                                  column_spacing_over_r=col, n_layers=int(layers))
    pile = dataclasses.replace(base.pile, e_t0_over_r=pile_r, R0_over_r=2 * pile_r)
    run = dataclasses.replace(base.run, dt_s=dt, v_ice_m_s=base.run.v_ice_m_s * speedup,
                              skin_over_r=skin, z_ice_end_m=z_over_delta * pile_r * r,
                              n_threads=1, output_every_updates=1,
                              seed=base.run.seed if seed is None else seed)
    return dataclasses.replace(base, contact=contact, thermal=thermal, pile=pile, run=run)


def _overlaps_over_r(state, r_mean: float) -> tuple[float, float]:
    """(max, mean) overlap of the touching non-partner pairs of a settled state, / <r>."""
    x, y, rad = state["sys.x"], state["sys.y"], state["sys.r"]
    nbr, nn, partner = state["sys.nbr"], state["sys.nn"], state["sys.partner"]
    lx = float(state["loop.width_m"])
    i = np.repeat(np.arange(x.size), np.diff(nn))
    j = nbr[:nn[-1]]
    keep = partner[i] != j
    i, j = i[keep], j[keep]
    dx = x[i] - x[j]
    dx -= lx * np.round(dx / lx)
    ov = rad[i] + rad[j] - np.hypot(dx, y[i] - y[j])
    ov = ov[ov > 0]
    return (float(ov.max()) / r_mean, float(ov.mean()) / r_mean) if ov.size else (0.0, 0.0)


def _paper_run(label, kw, mu, pile_r, z_over_delta):
    import warnings

    from dirtcone.model.dem.simulation import paper_preset

    cfg = paper_variant(paper_preset(mu), pile_r=pile_r, z_over_delta=z_over_delta, **kw)
    states = []
    t0, w0 = time.process_time(), time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = run_cone(cfg, checkpoint=lambda st: states.append(st) if not states else None)
    cpu, wall = time.process_time() - t0, time.perf_counter() - w0
    s = summarize(res)
    delta = cfg.thermal.lambda_W_mK / cfg.thermal.h_eff_W_m2K
    ov_max, ov_mean = _overlaps_over_r(states[0], cfg.grains.mean_radius_m)
    return {"label": label, **{k: str(v) for k, v in kw.items()}, "cpu_s": cpu,
            "wall_s": wall, "kernel_s": res.kernel_s, "heat_s": res.heat_s,
            "melt_cpu_proxy_s": res.kernel_s + res.heat_s,
            "theta_deg": s["theta_cone_deg"], "A": s["A"],
            "H_over_delta": s["H_final_m"] / delta, "e_t_over_delta": s["e_t_final_m"] / delta,
            "theta0_deg": s["theta0_deg"], "max_I": s["max_inertial_number"],
            "overlap_max_over_r": ov_max, "overlap_mean_over_r": ov_mean,
            "n_grains": s["n_grains"], "n_steps": s["n_steps"],
            "particle_steps_per_s": s["particle_steps_per_s"],
            "update_every_steps": cfg.thermal.update_every_steps, "dt_s": cfg.run.dt_s}


def _cost_s(row, ref) -> float:
    """The run's kernel and heat time, the kernel's at the reference's throughput (the
    load on a shared machine changes the throughput from run to run by more than most
    speed-ups: the steps x grains are what a setting changes), except for the skin,
    whose effect is the throughput itself (its own measured kernel time)."""
    if row.get("skin") not in (None, ref.get("skin")):
        return row["kernel_s"] + row["heat_s"]
    psteps = row["particle_steps_per_s"] * row["kernel_s"]
    return psteps / ref["particle_steps_per_s"] + row["heat_s"]


def _errors(row, ref):
    def d(k):
        a, b = row[k], ref[k]
        return np.nan if a is None or b is None else a - b
    return {"dtheta_deg": d("theta_deg"), "dA": d("A"),
            "dH_pct": 100 * d("H_over_delta") / ref["H_over_delta"],
            "de_t_pct": 100 * d("e_t_over_delta") / ref["e_t_over_delta"],
            "gain": _cost_s(ref, ref) / _cost_s(row, ref)}


def _same_kw(row, kw) -> bool:
    return all(str(row.get(k)) == str(v) for k, v in kw.items())


def _within(e) -> bool:
    return abs(e["dtheta_deg"]) <= TOL_THETA_DEG and abs(e["dH_pct"]) <= 100 * TOL_H


def paper_main(args) -> int:
    """The --paper study: every family around the reference, the cheapest setting of each
    within the tolerance, their combination measured, the Pareto chart."""
    from concurrent.futures import ProcessPoolExecutor

    ref_kw = {key: vals[0] for key, vals in PAPER_FAMILIES.values()}
    jobs = [("reference", dict(ref_kw)), ("reference, seed 2", {**ref_kw, "seed": 2})]
    for fam, (key, vals) in PAPER_FAMILIES.items():
        jobs += [(f"{fam} = {v}", {**ref_kw, key: v}) for v in vals[1:]]
    if args.only:
        jobs = [j for j in jobs if j[0].startswith("reference") or args.only in j[0]]
    print(f"pile e_t0 = {args.pile_r:g} <r>, z_ice = {args.z_delta:g} delta, mu = {args.mu}; "
          f"{len(jobs)} runs on {args.jobs} processes; load "
          f"{' '.join(f'{v:.2f}' for v in __import__('os').getloadavg())}", flush=True)
    rows = {}
    if args.from_json:                   # the families' rows of an earlier run
        rows = json.loads(Path(args.from_json).read_text())["rows"]
        jobs = [j for j in jobs if j[0] not in rows]
    with ProcessPoolExecutor(args.jobs) as ex:
        futs = {ex.submit(_paper_run, lab, kw, args.mu, args.pile_r, args.z_delta): lab
                for lab, kw in jobs}
        for fut in futs:
            row = fut.result()
            rows[row["label"]] = row
            print(json.dumps(row), flush=True)
    ref = rows["reference"]
    noise = _errors(rows["reference, seed 2"], ref)
    print(f"\nrealisation scatter (seed 2 against seed 1): dtheta {noise['dtheta_deg']:+.2f} "
          f"deg, dA {noise['dA']:+.3f}, dH {noise['dH_pct']:+.1f} %, de_t "
          f"{noise['de_t_pct']:+.1f} %")
    print(f"{'setting':>38} {'gain':>6} {'dtheta':>7} {'dA':>6} {'dH %':>6} {'de_t %':>7} "
          f"{'ov max/<r>':>10} {'max I':>8} ok")
    chosen = dict(ref_kw)
    for fam, (key, vals) in PAPER_FAMILIES.items():
        best = None
        for v in vals[1:]:
            lab = f"{fam} = {v}"
            if lab not in rows:
                continue
            e = _errors(rows[lab], ref)
            ok = _within(e)
            print(f"{lab:>38} {e['gain']:6.2f} {e['dtheta_deg']:+7.2f} {e['dA']:+6.3f} "
                  f"{e['dH_pct']:+6.1f} {e['de_t_pct']:+7.1f} "
                  f"{rows[lab]['overlap_max_over_r']:10.2e} {rows[lab]['max_I'] or np.nan:8.1e}"
                  f" {'yes' if ok else 'no'}")
            if ok and (best is None or e["gain"] > best[1]):
                best = (v, e["gain"])
        if best is not None:
            chosen[key] = best[0]
    print(f"chosen, each alone within {TOL_THETA_DEG:g} deg and {100 * TOL_H:g} % of H: "
          f"{chosen}", flush=True)
    # the combination; when it is not within the tolerance, every combination with one
    # family backed off by one step (its next less aggressive passing value, or the
    # reference's), side by side, and the cheapest of those that pass
    combos = [("combined", chosen)]
    passing = []
    for round_ in range(2):
        with ProcessPoolExecutor(args.jobs) as ex:
            futs = [(lab, kw, None if lab in rows and _same_kw(rows[lab], kw) else
                     ex.submit(_paper_run, lab, kw, args.mu, args.pile_r, args.z_delta))
                    for lab, kw in combos]
            for lab, kw, fut in futs:
                combo = rows[lab] if fut is None else fut.result()
                rows[lab] = combo
                e = _errors(combo, ref)
                print(json.dumps(combo))
                print(f"{lab} {kw}: gain {e['gain']:.2f}, dtheta {e['dtheta_deg']:+.2f} deg, "
                      f"dA {e['dA']:+.3f}, dH {e['dH_pct']:+.1f} %, de_t "
                      f"{e['de_t_pct']:+.1f} %: "
                      f"{'within' if _within(e) else 'NOT within'} the tolerance", flush=True)
                if _within(e):
                    passing.append((e["gain"], lab, kw))
        if passing or round_:
            break
        combos = []
        for fam, (key, vals) in PAPER_FAMILIES.items():
            if chosen[key] == vals[0]:
                continue
            ok = [v for v in vals[1:] if f"{fam} = {v}" in rows
                  and _within(_errors(rows[f"{fam} = {v}"], ref))]
            gains = {v: _errors(rows[f"{fam} = {v}"], ref)["gain"] for v in ok}
            softer = [v for v in ok if gains[v] < gains[chosen[key]]]
            back = max(softer, key=gains.get) if softer else vals[0]
            combos.append((f"combined, {key} {back}", {**chosen, key: back}))
    if passing:
        gain, lab, kw = max(passing, key=lambda p: p[0])
        chosen = kw
        print(f"CHOSEN ({lab}, gain {gain:.2f} against the reference): {chosen}")
    else:
        print("no combination tried is within the tolerance")
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps({"rows": rows, "chosen": chosen,
                                           "pile_r": args.pile_r, "z_delta": args.z_delta,
                                           "mu": args.mu}, indent=1, default=str))
    _paper_chart(rows, ref, args)
    return 0


def _paper_chart(rows, ref, args) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(1, 2, figsize=(11, 4.5))
    marks = dict(zip(PAPER_FAMILIES, "osD^v", strict=True))
    for lab, row in rows.items():
        if lab == "reference":
            continue
        e = _errors(row, ref)
        fam = next((f for f in PAPER_FAMILIES if lab.startswith(f)), None)
        m = marks.get(fam, "*" if lab == "combined" else "x")
        for ax, k in zip(axs, ("dtheta_deg", "dH_pct"), strict=True):
            v = max(abs(e[k]), 1e-3) if np.isfinite(e[k]) else np.nan
            ax.plot(e["gain"], v, m, ms=8, label=lab)
            ax.annotate(lab.split(" = ")[-1], (e["gain"], v), fontsize=7,
                        textcoords="offset points", xytext=(4, 4))
    axs[0].axhline(TOL_THETA_DEG, color="r", lw=0.8)
    axs[1].axhline(100 * TOL_H, color="r", lw=0.8)
    axs[0].set(xscale="log", xlabel="speed gain (kernel + heat time of the reference / this)",
               ylabel="|theta - theta_ref| [deg]")
    axs[1].set(xscale="log", xlabel="speed gain", ylabel="|H - H_ref| / H_ref [%]")
    axs[1].legend(fontsize=6, loc="upper left")
    fig.suptitle(f"paper preset's speed-ups, pile e_t0 = {args.pile_r:g} <r>, z_ice = "
                 f"{args.z_delta:g} delta, mu = {args.mu} (red: the tolerance; seed 2 = "
                 f"the realisation scatter)")
    fig.text(0.01, 0.01, "the heat interval and mesh chosen here (x 10, 2 <r> x 4) were "
             "re-chosen at the paper's 80 <r> (closure diverged): every 1667 steps, "
             "0.5 <r> x 8 (bench_heat_mesh_paper.py)", fontsize=7, color="0.3")
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=100)
    print(f"chart written to {args.out}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--paper", action="store_true",
                    help="the paper preset's speed-up families (see paper_main)")
    ap.add_argument("--pile-r", type=float, default=12.0,
                    help="--paper: e_t0 / <r> of the pile (the paper's: 80)")
    ap.add_argument("--z-delta", type=float, default=1.0,
                    help="--paper: melt depth over delta")
    ap.add_argument("--jobs", type=int, default=2, help="--paper: processes")
    ap.add_argument("--from-json", default=None,
                    help="--paper: reuse the families' rows of this earlier .json")
    ap.add_argument("--json", default=str(REPO / "docs" / "figures"
                                          / "dem_paper_speedups.json"),
                    help="--paper: where the rows go")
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
    if args.paper:
        if args.out is None:
            args.out = str(REPO / "docs" / "figures" / "dem_paper_speedups_pareto.png")
        return paper_main(args)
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
    fig.text(0.01, 0.01, "the heat interval and mesh chosen here (x 10, 2 <r> x 4) were "
             "re-chosen at the paper's 80 <r> (closure diverged): every 1667 steps, "
             "0.5 <r> x 8 (bench_heat_mesh_paper.py)", fontsize=7, color="0.3")
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=100)
    print(f"chart written to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
