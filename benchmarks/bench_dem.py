"""DEM throughput side by side with LAMMPS on the `lammps-pile` preset.

Runs shared/bench/lammps_pile.in with LAMMPS (``apt-get install -y lammps``; binary
``lmp`` or ``lmp_serial``) in a temporary folder, then dirtcone's kernel on the same
4000-disk pile (same lattice, same RanMars diameters, same contact law, floor, gravity and
time step), and prints both codes' particle-steps per second, their ratio, and the final
centre-of-mass height and (translational) kinetic energy.

    python benchmarks/bench_dem.py [--steps 100000] [--skip-lammps]
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from dirtcone.model.dem.simulation import lammps_pile_system

REPO = Path(__file__).resolve().parents[1]
LAMMPS_INPUT = REPO.parent / "shared" / "bench" / "lammps_pile.in"


def run_lammps(steps: int) -> dict | None:
    exe = shutil.which("lmp") or shutil.which("lmp_serial")
    if exe is None or not LAMMPS_INPUT.is_file():
        print("LAMMPS or the input file is missing: skipping the LAMMPS side")
        return None
    with tempfile.TemporaryDirectory() as tmp:
        text = LAMMPS_INPUT.read_text()
        if steps != 100000:
            text = re.sub(r"^run\s+\d+", f"run {steps}", text, flags=re.M)
            text = re.sub(r"^thermo\s+\d+", f"thermo {max(steps // 5, 1)}", text, flags=re.M)
        (Path(tmp) / "pile.in").write_text(text)
        t0 = time.perf_counter()
        subprocess.run([exe, "-in", "pile.in", "-log", "pile.log"], cwd=tmp, check=True,
                       stdout=subprocess.DEVNULL, env={"OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"})
        wall = time.perf_counter() - t0
        log = (Path(tmp) / "pile.log").read_text()
    loop = re.search(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps with (\d+) atoms",
                     log)
    rows = re.findall(r"^\s*(\d+)\s+(\d+)\s+([-0-9.eE+]+)\s+([-0-9.eE+]+)\s*$", log, flags=re.M)
    last = rows[-1]
    loop_s = float(loop.group(1))
    atoms, nsteps = int(loop.group(4)), int(loop.group(3))
    return {"loop_s": loop_s, "wall_s": wall, "particle_steps_per_s": atoms * nsteps / loop_s,
            "ke_J": float(last[2]), "com_y_m": float(last[3]), "procs": int(loop.group(2)),
            "thermo": [(int(r[0]), float(r[2]), float(r[3])) for r in rows]}


def run_dirtcone(steps: int) -> dict:
    warm = lammps_pile_system()
    warm.run(10, 5e-7)  # numba compilation (cached after the first run)
    system, dt = lammps_pile_system(), 5e-7
    thermo = [(0, system.translational_kinetic_energy_J(), system.centre_of_mass_y_m())]
    chunk = max(steps // 5, 1)
    elapsed = 0.0
    done = 0
    while done < steps:
        n = min(chunk, steps - done)
        t0 = time.perf_counter()
        system.run(n, dt)
        elapsed += time.perf_counter() - t0
        done += n
        thermo.append((done, system.translational_kinetic_energy_J(),
                       system.centre_of_mass_y_m()))
    return {"loop_s": elapsed, "particle_steps_per_s": system.n * steps / elapsed,
            "ke_J": thermo[-1][1], "com_y_m": thermo[-1][2], "thermo": thermo}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100000)
    parser.add_argument("--skip-lammps", action="store_true")
    parser.add_argument("--out", help="write the chart here (default: a temporary folder; "
                                      "docs/figures/dem_lammps_pile.png is the docs' copy)")
    parser.add_argument("--sensitivity", action="store_true",
                        help="also rerun dirtcone with one disk moved by +-1e-12 m, to show "
                             "how much of the final state is chaotic")
    args = parser.parse_args(argv)
    ours = run_dirtcone(args.steps)
    print(f"dirtcone: {args.steps} steps of 4000 disks in {ours['loop_s']:.2f} s: "
          f"{ours['particle_steps_per_s']:.3e} particle-steps/s (1 thread)")
    for step, ke, com in ours["thermo"]:
        print(f"  dirtcone step {step:7d}  KE_trans {ke:.5e} J  com_y {com:.6e} m")
    ref = None if args.skip_lammps else run_lammps(args.steps)
    if ref is not None:
        print(f"LAMMPS:   Loop time {ref['loop_s']:.2f} s on {ref['procs']} proc: "
              f"{ref['particle_steps_per_s']:.3e} particle-steps/s")
        for step, ke, com in ref["thermo"]:
            print(f"  LAMMPS   step {step:7d}  KE_trans {ke:.5e} J  com_y {com:.6e} m")
        ratio = ours["particle_steps_per_s"] / ref["particle_steps_per_s"]
        print(f"throughput ratio dirtcone/LAMMPS: {ratio:.2f} (target >= 1.5)")
        dcom = (ours["com_y_m"] - ref["com_y_m"]) / ref["com_y_m"]
        dke = (ours["ke_J"] - ref["ke_J"]) / ref["ke_J"] if ref["ke_J"] else np.nan
        print(f"final centre-of-mass height: dirtcone {ours['com_y_m']:.6e} m, LAMMPS "
              f"{ref['com_y_m']:.6e} m, relative difference {dcom:+.3%}")
        print(f"final kinetic energy:        dirtcone {ours['ke_J']:.4e} J, LAMMPS "
              f"{ref['ke_J']:.4e} J, relative difference {dke:+.1%}")
        chart(ours, ref, args.steps, args.out)
    if args.sensitivity:
        for eps in (1e-12, -1e-12):
            system = lammps_pile_system()
            system.x[0] = (system.x[0] + eps) % 0.06
            system.run(args.steps, 5e-7)
            print(f"dirtcone with x[0] moved by {eps:+.0e} m: KE_trans "
                  f"{system.translational_kinetic_energy_J():.4e} J, com_y "
                  f"{system.centre_of_mass_y_m():.6e} m")
    return 0


def chart(ours: dict, ref: dict, steps: int, out: str | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(1, 3, figsize=(14, 4))
    for data, name, style in ((ours, "dirtcone", "o-"), (ref, "LAMMPS", "x--")):
        st = [t[0] for t in data["thermo"]]
        axs[0].plot(st, [t[2] * 1e3 for t in data["thermo"]], style, label=name)
        axs[1].semilogy(st[1:], [t[1] for t in data["thermo"]][1:], style, label=name)
    axs[0].set(xlabel="step", ylabel="centre-of-mass height [mm]")
    axs[1].set(xlabel="step", ylabel="translational kinetic energy [J/m]")
    axs[2].bar(["dirtcone", "LAMMPS"], [ours["particle_steps_per_s"],
                                        ref["particle_steps_per_s"]])
    axs[2].set(ylabel="particle-steps per second (1 core)")
    axs[0].legend()
    fig.suptitle(f"lammps_pile.in, 4000 disks, {steps} steps, same machine")
    fig.tight_layout()
    if out is None:                 # never rewrite the tracked docs figure unasked
        out = Path(tempfile.mkdtemp(prefix="bench_dem_")) / "dem_lammps_pile.png"
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    print(f"chart written to {out}")


if __name__ == "__main__":
    raise SystemExit(main())
