"""The heat mesh at paper scale: energy closure and cost of each mesh on the same layer.

The ``paper`` preset's pile (80 <r>, ~4900 grains) is built and settled once (cached in
``--work``), then melted for ``--updates`` heat updates (1 <r> of bare-ice melt each with
the preset's speed-ups) driven by the finest mesh, Table S-I's 0.5 <r> x 8 layers. At
every update, on the same grains, each mesh of ``--meshes`` (columns every ``c`` <r>,
``n`` layers: ``c/n``) makes its own profiles, heat solve and ice melt speeds, and its
energy closure (:func:`dirtcone.model.dem.heat.energy_closure_mismatch`, as
:meth:`MeltLoop.step` computes it) is recorded with the wall time of its profiles + solve
+ closure. The contact work of the same update (the DEM steps) is timed for comparison.

It prints, per mesh, the largest |closure| over the updates, the median and max heat time
per update, and the heat time over the update's DEM time, and writes them to
``--json``. The paired design (every mesh on the same layer) removes the realisation
scatter; the melt's geometry is the finest mesh's.

    nice python benchmarks/bench_heat_mesh_paper.py [--mu 0.6] [--updates 14]
        [--meshes 0.5/8,1/8,1/6,2/8,2/4] [--work runs/heat_mesh]

``--drive C/N`` melts the cached pile with that mesh driving instead (each mesh then
meshes the ice its own melt shaped), printing its closure at every update.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from pathlib import Path

import numpy as np


def _mesh_cfg(cfg, col: float, layers: int):
    th = dataclasses.replace(cfg.thermal, column_spacing_over_r=col, n_layers=layers)
    return dataclasses.replace(cfg, thermal=th)


def bench_config(mu: float):
    """The configuration of the melt that drives the comparison (and of the cached settled
    pile): the ``paper`` preset at ``mu`` on Table S-I's mesh, one thread."""
    from dirtcone.model.dem.simulation import paper_preset

    cfg = paper_preset(mu)
    return dataclasses.replace(_mesh_cfg(cfg, 0.5, 8),
                               run=dataclasses.replace(cfg.run, n_threads=1))


def closure_on(loop, col: float, layers: int) -> tuple[float, float]:
    """The closure mismatch of a mesh (``col`` <r>, ``layers``) on the loop's current
    grains, and its wall time [s] (profiles + solve + closure)."""
    from dirtcone.model.dem.heat import (
        energy_closure_mismatch,
        ice_flux_from_gradient_W_m,
        melt_speed_m_s,
        solve_layer_heat,
    )
    from dirtcone.model.dem.profiles import grid_for, layer_profiles

    sy, r, cfg = loop.system, loop.r, loop.cfg
    t0 = time.perf_counter()
    xg = grid_for(loop.width_m, col * r)
    y_i, y_t = layer_profiles(xg, sy.x, sy.y, sy.r, sy.mobile, width_m=loop.width_m,
                              mean_radius_m=r,
                              probe_over_r=cfg.thermal.probe_radius_over_r)
    sol = solve_layer_heat(xg, y_i, y_t, loop.heat, n_layers=layers,
                           min_thickness_m=0.05 * r)
    v_c = melt_speed_m_s(sol.j_c_W_m2, loop.heat, cfg.run.v_ice_m_s)
    fixed = loop.fixed
    v_fixed = np.interp(sy.x[fixed], xg, v_c, period=loop.width_m)
    mis = energy_closure_mismatch(ice_flux_from_gradient_W_m(sol, loop.heat), xg[0],
                                  xg[-1], sy.x[fixed], v_fixed, loop.width_m, loop.heat,
                                  cfg.run.v_ice_m_s)
    return float(mis), time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mu", type=float, default=0.6)
    ap.add_argument("--updates", type=int, default=14)
    ap.add_argument("--meshes", default="0.5/8,1/8,1/6,2/8,2/4")
    ap.add_argument("--work", default=str(Path(__file__).resolve().parents[1] / "runs" /
                                          "heat_mesh"),
                    help="where the settled pile and the rows go (default: REPO/runs/"
                         "heat_mesh, ignored by git)")
    ap.add_argument("--json", default=None, help="where the rows go (default: --work)")
    ap.add_argument("--drive", default=None,
                    help="C/N: instead, melt the cached settled pile with this mesh driving "
                         "(its own closure at every update: a coarse mesh's melt shapes "
                         "the ice it then meshes)")
    ap.add_argument("--interval-steps", type=int, default=None,
                    help="--drive: DEM steps per heat update (default: the preset's)")
    args = ap.parse_args(argv)
    if args.drive:
        return drive(args)
    from dirtcone.model.dem.simulation import MeltLoop, _setup

    meshes = [(float(c), int(n)) for c, n in (m.split("/") for m in args.meshes.split(","))]
    cfg = bench_config(args.mu)
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    cache = work / f"settled_mu{args.mu:g}.npz"
    t0 = time.perf_counter()
    if cache.exists():
        with np.load(cache) as z:
            loop = MeltLoop.from_state(cfg, dict(z))
        print(f"settled pile from {cache}", flush=True)
    else:
        loop, _ = _setup(cfg, None, None, None)
        loop.s["setup_wall_s"] = time.perf_counter() - t0
        tmp = cache.with_suffix(".tmp.npz")
        np.savez(tmp, **loop.state())
        os.replace(tmp, cache)
        print(f"built and settled in {time.perf_counter() - t0:.0f} s "
              f"({loop.system.n} grains); cached in {cache}", flush=True)
    print(f"load {os.getloadavg()}", flush=True)
    rows = {f"{c:g}/{n}": {"closure": [], "heat_s": []} for c, n in meshes}
    dem_s = []
    for u in range(args.updates):
        for c, n in meshes:
            mis, dt = closure_on(loop, c, n)
            rows[f"{c:g}/{n}"]["closure"].append(mis)
            rows[f"{c:g}/{n}"]["heat_s"].append(dt)
        t1 = time.perf_counter()
        loop.step()
        dem_s.append(time.perf_counter() - t1)
        z = loop.s["z_ice_m"]
        print(f"update {u + 1}: z_ice = {z * 1e3:.2f} mm, step {dem_s[-1]:.1f} s; closure "
              + ", ".join(f"{k} {100 * v['closure'][-1]:+.2f} %" for k, v in rows.items()),
              flush=True)
    med_dem = float(np.median(dem_s))
    print(f"\nload {os.getloadavg()}; {loop.system.n} grains, "
          f"{cfg.thermal.update_every_steps} DEM steps per update, median {med_dem:.2f} s "
          f"per update (finest mesh's heat solve included)")
    print(f"{'mesh c/<r> / layers':>20} {'max |closure| %':>16} {'median heat s':>14} "
          f"{'max heat s':>11} {'heat / DEM':>11}")
    out = {"mu": args.mu, "updates": args.updates, "n_grains": int(loop.system.n),
           "steps_per_update": cfg.thermal.update_every_steps, "median_update_s": med_dem,
           "load": os.getloadavg(), "meshes": {}}
    for k, v in rows.items():
        cl = np.abs(np.asarray(v["closure"]))
        hs = np.asarray(v["heat_s"])
        out["meshes"][k] = {"max_abs_closure": float(np.nanmax(cl)),
                            "closure": v["closure"], "median_heat_s": float(np.median(hs)),
                            "max_heat_s": float(hs.max()),
                            "heat_over_dem": float(np.median(hs) / med_dem)}
        print(f"{k:>20} {100 * np.nanmax(cl):16.2f} {np.median(hs):14.3f} {hs.max():11.3f} "
              f"{np.median(hs) / med_dem:11.4f}")
    dst = Path(args.json) if args.json else work / f"heat_mesh_mu{args.mu:g}.json"
    dst.write_text(json.dumps(out, indent=1))
    print(f"rows: {dst}")
    return 0


def drive(args) -> int:
    """``--drive C/N``: the melt driven by that mesh from the cached settled pile, its own
    energy closure and heat time at every update."""
    from dirtcone.model.dem.simulation import reseat_settled

    c, n = args.drive.split("/")
    cfg = _mesh_cfg(bench_config(args.mu), float(c), int(n))
    if args.interval_steps:
        cfg = dataclasses.replace(cfg, thermal=dataclasses.replace(
            cfg.thermal, update_every_steps=args.interval_steps))
    cache = Path(args.work) / f"settled_mu{args.mu:g}.npz"
    with np.load(cache) as z:
        loop = reseat_settled(dict(z), bench_config(args.mu), cfg)
    print(f"mesh {args.drive} driving, heat every {cfg.thermal.update_every_steps} steps, "
          f"from {cache}; load {os.getloadavg()}", flush=True)
    rows = []
    for u in range(args.updates):
        h0, t0 = loop.s["heat_s"], time.perf_counter()
        loop.step()
        rows.append({"z_ice_m": loop.s["z_ice_m"], "closure": loop.s["closure"],
                     "heat_s": loop.s["heat_s"] - h0, "update_s": time.perf_counter() - t0})
        print(f"update {u + 1}: z_ice = {loop.s['z_ice_m'] * 1e3:.2f} mm, closure "
              f"{100 * loop.s['closure']:+.2f} %, heat solve {rows[-1]['heat_s']:.3f} s of "
              f"{rows[-1]['update_s']:.1f} s", flush=True)
    worst = max(abs(r["closure"]) for r in rows)
    print(f"mesh {args.drive} driving: max |closure| {100 * worst:.2f} % over {len(rows)} "
          f"updates; load {os.getloadavg()}")
    dst = (Path(args.json) if args.json else Path(args.work)
           / f"drive_{c}x{n}_every{cfg.thermal.update_every_steps}_mu{args.mu:g}.json")
    dst.write_text(json.dumps({"mu": args.mu, "mesh": args.drive, "rows": rows,
                               "max_abs_closure": worst}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
