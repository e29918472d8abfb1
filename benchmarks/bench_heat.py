"""Time and error of the layer heat solve, side by side with FreeFem++.

The trapezoidal pile of shared/bench/thermal_pile.edp (R0 = 0.06 m, e0 = 0.03 m, 36 deg,
lambda = 0.18, h = 9, T_air = 21.5): dirtcone's P1 mapped-mesh solve at several
resolutions (the largest ~15,000 nodes), its time per solve (assembly + sparse LU +
fluxes) and its error against the converged reference (14.2104 W/m total, 84.850 W/m2 at
the centre); FreeFem++ (``apt-get install -y freefem++``) is run too when installed.

    python benchmarks/bench_heat.py
"""

from __future__ import annotations

import math
import re
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from dirtcone.model.dem.heat import HeatParams, solve_layer_heat

REPO = Path(__file__).resolve().parents[1]
EDP = REPO.parent / "shared" / "bench" / "thermal_pile.edp"
REF_TOTAL, REF_CENTRE = 14.2104, 84.850


def trapezoid(n, n_layers, R0=0.06, e0=0.03, th0=36.0):
    a = R0 - e0 / math.tan(math.radians(th0))
    x = np.union1d(np.linspace(-R0, R0, n + 1), [-a, a])
    top = np.clip(np.minimum(e0, (R0 - np.abs(x)) * math.tan(math.radians(th0))), 0, None)
    return x, np.zeros_like(x), top


def main() -> int:
    p = HeatParams(0.18, 9.0, 21.5)
    print(f"{'columns':>8} {'layers':>6} {'nodes':>7} {'ms/solve':>9} {'total W/m':>12} "
          f"{'err total':>10} {'centre W/m2':>12} {'err centre':>10}")
    for n, nl in ((40, 6), (80, 12), (160, 24), (320, 48)):
        x, yi, yt = trapezoid(n, nl)
        solve_layer_heat(x, yi, yt, p, n_layers=nl)           # warm-up
        reps = 5
        t0 = time.perf_counter()
        for _ in range(reps):
            sol = solve_layer_heat(x, yi, yt, p, n_layers=nl)
        ms = (time.perf_counter() - t0) / reps * 1e3
        centre = float(np.interp(0.0, sol.x_m, sol.j_c_W_m2))
        print(f"{n:8d} {nl:6d} {sol.n_nodes:7d} {ms:9.1f} {sol.total_W_m:12.5f} "
              f"{(sol.total_W_m - REF_TOTAL) / REF_TOTAL:+10.2e} {centre:12.4f} "
              f"{(centre - REF_CENTRE) / REF_CENTRE:+10.2e}")
    exe = shutil.which("FreeFem++")
    if exe and EDP.is_file():
        for n in (20, 40, 80):
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.perf_counter()
                run = subprocess.run([exe, "-nw", str(EDP), "-R0", "0.06", "-e0", "0.03",
                                      "-th0", "36", "-n", str(n)], cwd=tmp,
                                     capture_output=True, text=True, check=True)
                wall = time.perf_counter() - t0
            nodes = re.search(r"# nodes (\d+)", run.stdout).group(1)
            total = float(re.search(r"total flux into the ice \[W/m\] ([-0-9.eE+]+)",
                                    run.stdout).group(1))
            print(f"FreeFem++ P2 -n {n}: {nodes} dofs, {wall * 1e3:.0f} ms wall (process, "
                  f"mesh, solve), total {total:.5f} W/m")
    else:
        print("FreeFem++ not installed: reference numbers only")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
