"""The paper-scale comparison of docs/simulator.md, from the stored runs.

Reads docs/simulations/paper_muMU/summary.json and sim.nc (the reduced series) of each
finished run and prints, per mu, the values the issue asks for next to the paper's:
the repose angle of the settled pile, the cone angle and A over the last quarter of the
melt, the steady e_t, the theta of the cone model fitted to H(z_ice), and the steady-state
test (H within 2 % of its plateau over the last 20 % of the melt).

Then, for each run, **how far the melt would have to go** to pass that test: the paper's
cone model with the run's own fitted theta (and theta +- its standard error), A, V0, e_t0
and delta (``cone_model_fit`` of summary.json) gives the steady H_inf and the z_ice beyond
which H stays within 2 % of it (:func:`dirtcone.model.cone.z_within_steady_m`); the
melt must end at 1.25 times that for its last 20 % to be inside. The model is first
checked against the run itself (its H at the run's end and its drift over the run's last
20 %, against the measured ones). Printed with it: the steady cone's footprint (2 h_inf /
tan theta) against the periodic domain's width, and the wall time of such a melt at the
run's own throughput and at ``--particle-steps-per-s``.

    python benchmarks/paper_scale_table.py [--runs docs/simulations] [--json OUT]
        [--particle-steps-per-s 6.3e6]
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]

#: the paper's values (suppl. S-2, Table II, Fig. 7), with their scatter
PAPER = {0.3: {"theta0_deg": (31.0, 2.0), "theta_cone_deg": (19.0, 2.0), "A": (0.6, 0.1),
               "theta_fit_deg": (19.0, None)},
         0.6: {"theta0_deg": (36.0, 2.0), "theta_cone_deg": (26.0, 2.0), "A": (0.6, 0.1),
               "theta_fit_deg": (27.0, None)}}


def steady_state(z_ice_m: np.ndarray, H_m: np.ndarray, window: float = 0.2) -> dict:
    """H over the last ``window`` of the melt: its plateau (the mean), the largest
    relative deviation from it, and its drift (the least-squares slope times the window's
    z_ice span, relative to the plateau)."""
    ok = np.isfinite(z_ice_m) & np.isfinite(H_m)
    z, h = z_ice_m[ok], H_m[ok]
    z_end = z.max()
    sel = z >= z.min() + (1 - window) * (z_end - z.min())
    plateau = float(np.mean(h[sel]))
    dev = float(np.max(np.abs(h[sel] - plateau)) / plateau)
    slope = float(np.polyfit(z[sel], h[sel], 1)[0]) if sel.sum() >= 2 else math.nan
    drift = slope * float(z[sel].max() - z[sel].min()) / plateau
    return {"plateau_H_m": plateau, "max_dev": dev, "drift": drift,
            "steady": dev <= 0.02, "n": int(sel.sum())}


def run_row(folder: Path) -> dict | None:
    import xarray as xr

    summary_path = folder / "summary.json"
    if not summary_path.exists():
        return None
    s = json.loads(summary_path.read_text())
    row = {k: s.get(k) for k in ("theta0_deg", "theta_cone_deg", "A", "e_t_final_m",
                                 "H_final_m", "z_ice_final_m", "n_grains", "wall_s",
                                 "max_energy_closure_mismatch")}
    fit = s.get("cone_model_fit") or {}
    row["theta_fit_deg"] = fit.get("theta_deg")
    row["theta_fit_stderr_deg"] = fit.get("theta_stderr_deg")
    nc = folder / "sim.nc"
    if nc.exists():
        with xr.open_dataset(nc) as ds:
            row["steady"] = steady_state(ds["z_ice_m"].values, ds["H_m"].values)
            row["_z_H"] = (ds["z_ice_m"].values, ds["H_m"].values)
    row["_summary"] = s
    return row


def steady_projection(summary: dict, z_m: np.ndarray, H_m: np.ndarray,
                      particle_steps_per_s: float, fraction: float = 0.02) -> dict | None:
    """The cone model fitted to a run, carried on to its steady state (see the module doc)."""
    from dirtcone.model.cone import ConeParameters, cone_curve, cone_state, z_within_steady_m

    fit = summary.get("cone_model_fit") or {}
    cfg = summary["provenance"]["config"]
    if not fit.get("theta_deg"):
        return None
    r = cfg["grains"]["mean_radius_m"]
    delta = cfg["thermal"]["lambda_W_mK"] / cfg["thermal"]["h_eff_W_m2K"]
    width = cfg["pile"]["domain_width_over_R0"] * cfg["pile"]["R0_over_r"] * r
    melt_per_step = cfg["run"]["v_ice_m_s"] * cfg["run"]["dt_s"]
    own_rate = summary["n_grains"] * summary["n_steps"] / summary["kernel_s"]
    out = {"delta_m": delta, "domain_width_m": width, "own_particle_steps_per_s": own_rate,
           "by_theta": []}
    ok = np.isfinite(z_m) & np.isfinite(H_m)
    z, H = z_m[ok] - z_m[ok][0], H_m[ok]
    th, se = fit["theta_deg"], fit.get("theta_stderr_deg") or 0.0
    for theta in (th - se, th, th + se):
        p = ConeParameters(geometry="2d", R0_m=summary["R0_measured_m"],
                           e_t0_m=summary["e_t0_measured_m"],
                           theta0_deg=summary["theta0_deg"], V0_m3=fit["V0_m2"],
                           theta_deg=float(theta), A=fit["A"], delta_m=delta)
        st = cone_state(p)
        z2 = z_within_steady_m(p, fraction, st)
        row = {"theta_deg": float(theta), "H_inf_m": st.H_inf_m, "e_t_inf_m": st.e_t_inf_m,
               "h_inf_m": st.h_inf_m, "z_within_m": z2}
        # the model against the run: H at the run's end, drift over its last 20 %
        sel = z >= 0.8 * z[-1]
        Hm = cone_curve(p, z).H_m
        row["model_H_end_m"] = float(Hm[-1])
        row["model_drift"] = float(np.polyfit(z[sel], Hm[sel], 1)[0] * (z[sel][-1] - z[sel][0])
                                   / np.mean(Hm[sel]))
        row["model_rmse_m"] = float(np.sqrt(np.mean((Hm - H) ** 2)))
        if z2 is not None:
            z_end = z2 / 0.8
            steps = z_end / melt_per_step
            row.update({"z_end_m": z_end, "melt_steps": steps,
                        "footprint_m": 2.0 * st.h_inf_m / math.tan(math.radians(theta)),
                        "wall_h_own_rate": summary["n_grains"] * steps / own_rate / 3600,
                        "wall_h_given_rate": summary["n_grains"] * steps
                        / particle_steps_per_s / 3600})
        out["by_theta"].append(row)
    return out


def _print_projection(pr: dict, row: dict, rate: float) -> None:
    st = row.get("steady") or {}
    print(f"  to steady state (the cone model with the run's fitted theta +- its error, A, "
          f"V0, e_t0; delta {1e3 * pr['delta_m']:.0f} mm):")
    if st:
        print(f"    run's own drift over its last 20 %: {100 * st['drift']:+.2f} %")
    for b in pr["by_theta"]:
        head = (f"    theta {b['theta_deg']:5.2f}: model H at the run's end "
                f"{1e3 * b['model_H_end_m']:.1f} mm (run {1e3 * row['H_final_m']:.1f}), drift "
                f"{100 * b['model_drift']:+.2f} %, RMSE {1e3 * b['model_rmse_m']:.2f} mm; ")
        if b.get("z_within_m") is None:
            print(head + "no steady state")
            continue
        print(head + f"H_inf {1e3 * b['H_inf_m']:.1f} mm, e_t,inf {1e3 * b['e_t_inf_m']:.2f} "
              f"mm; within 2 % beyond z_ice {b['z_within_m']:.2f} m, so the melt must reach "
              f"{b['z_end_m']:.2f} m ({b['z_end_m'] / pr['delta_m']:.0f} delta, "
              f"{b['melt_steps']:.2e} steps): {b['wall_h_own_rate']:.0f} h at the run's own "
              f"{pr['own_particle_steps_per_s']:.2e} particle-steps/s, "
              f"{b['wall_h_given_rate']:.0f} h at {rate:.2e}; steady footprint "
              f"{1e3 * b['footprint_m']:.0f} mm against the domain's "
              f"{1e3 * pr['domain_width_m']:.0f} mm")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", default=str(REPO / "docs" / "simulations"))
    ap.add_argument("--json", default=None)
    ap.add_argument("--particle-steps-per-s", type=float, default=6.3e6,
                    help="a throughput for the projected wall time (default: the paper "
                         "pile's one-thread kernel on an idle machine, docs/simulator.md)")
    args = ap.parse_args(argv)
    out = {}
    for mu in (0.3, 0.6):
        row = run_row(Path(args.runs) / f"paper_mu{mu}")
        out[str(mu)] = row
        if row is None:
            print(f"mu = {mu}: not finished (no summary.json)")
            continue
        print(f"mu = {mu}: {row['n_grains']} grains, z_ice {1e3 * row['z_ice_final_m']:.1f} mm, "
              f"wall {row['wall_s'] / 3600:.2f} h")
        for key in ("theta0_deg", "theta_cone_deg", "A", "theta_fit_deg"):
            paper, scatter = PAPER[mu][key]
            val = row.get(key)
            diff = "" if val is None else f"{val - paper:+.2f}"
            beyond = ("" if val is None or scatter is None
                      else ("  BEYOND the scatter" if abs(val - paper) > scatter else ""))
            print(f"  {key:15s} run {val if val is None else round(val, 3)!s:>8}  paper "
                  f"{paper}{'' if scatter is None else f' +- {scatter}'}  diff {diff}{beyond}")
        print(f"  e_t_final       {1e3 * row['e_t_final_m']:.2f} mm; H_final "
              f"{1e3 * row['H_final_m']:.2f} mm")
        st = row.get("steady")
        if st:
            print(f"  steady state    H plateau {1e3 * st['plateau_H_m']:.2f} mm over the last "
                  f"20 % ({st['n']} outputs): max deviation {100 * st['max_dev']:.2f} %, "
                  f"drift {100 * st['drift']:+.2f} %: "
                  f"{'steady' if st['steady'] else 'NOT steady'} (2 % test)")
        if row.get("max_energy_closure_mismatch") is not None:
            print(f"  energy closure  max |mismatch| "
                  f"{100 * row['max_energy_closure_mismatch']:.3f} %")
        summary, z_H = row.pop("_summary"), row.pop("_z_H", None)
        if z_H is not None:
            pr = steady_projection(summary, *z_H, args.particle_steps_per_s)
            if pr is not None:
                row["steady_projection"] = pr
                _print_projection(pr, row, args.particle_steps_per_s)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
