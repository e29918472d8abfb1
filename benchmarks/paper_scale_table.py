"""The paper-scale comparison of docs/simulator.md, from the stored runs.

Reads docs/simulations/paper_muMU/summary.json and sim.nc (the reduced series) of each
finished run and prints, per mu, the values the issue asks for next to the paper's:
the repose angle of the settled pile, the cone angle and A over the last quarter of the
melt, the steady e_t, the theta of the cone model fitted to H(z_ice), and the steady-state
test (H within 2 % of its plateau over the last 20 % of the melt).

    python benchmarks/paper_scale_table.py [--runs docs/simulations] [--json OUT]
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
    return row


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", default=str(REPO / "docs" / "simulations"))
    ap.add_argument("--json", default=None)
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
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
