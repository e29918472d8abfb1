"""dirtcone against LAMMPS from a non-degenerate state (friction, rotation, history).

The `lammps-pile` benchmark collapses as independent vertical columns and never loads the
tangential law (docs/simulator.md). This one starts 400 disks on a staggered lattice
(rows offset by half a spacing, so that every disk lands off-centre on two below) with
random velocities and spins, lets them fall on the frictional floor for 20000 steps with
lammps_pile.in's contact law, and compares the per-atom positions, velocities, spins and
the kinetic energy of the two codes at steps 2000, 10000 and 20000. With ``--write`` it
stores the initial state and LAMMPS's positions, spins and kinetic energy at steps 2000 and
10000 in tests/data/lammps_mixed.json, which
tests/test_dem_pair_law.py compares against without LAMMPS.

    python benchmarks/bench_dem_mixed.py [--write]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from dirtcone.model.dem.engine import GrainSystem, disk_mass_kg
from dirtcone.model.dem.simulation import lammps_pile_law

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "tests" / "data" / "lammps_mixed.json"
WIDTH, DT, STEPS, FRAMES = 0.012, 5e-7, 20000, (2000, 10000, 20000)


def initial_state(seed: int = 11) -> dict[str, list[float]]:
    rng = np.random.default_rng(seed)
    sp, nx, ny = 6.2e-4, 19, 21
    ii, jj = np.meshgrid(np.arange(nx), np.arange(ny))
    x = (ii + 0.5 * (jj % 2) + 0.25) * sp
    y = 3.5e-4 + jj * sp
    x, y = x.ravel()[:400], y.ravel()[:400]
    n = x.size
    return {"x": x.tolist(), "y": y.tolist(),
            "r": (0.5 * rng.uniform(4e-4, 6e-4, n)).tolist(),
            "vx": rng.uniform(-0.05, 0.05, n).tolist(),
            "vy": rng.uniform(-0.05, 0.05, n).tolist(),
            "w": rng.uniform(-100.0, 100.0, n).tolist()}


def dirtcone_system(s: dict) -> GrainSystem:
    r = np.asarray(s["r"])
    return GrainSystem(s["x"], s["y"], r, disk_mass_kg(r, 2.0), lammps_pile_law(),
                       box_width_m=WIDTH, gravity_m_s2=(0.0, -10.0), floor_y_m=0.0,
                       skin_m=1e-4, vx_m_s=s["vx"], vy_m_s=s["vy"], omega_rad_s=s["w"])


def run_dirtcone(s: dict) -> dict[int, dict]:
    system, out, done = dirtcone_system(s), {}, 0
    for f in FRAMES:
        system.run(f - done, DT)
        done = f
        out[f] = {"x": system.x.tolist(), "y": system.y.tolist(), "vx": system.vx.tolist(),
                  "vy": system.vy.tolist(), "w": system.w.tolist(),
                  "ke": system.translational_kinetic_energy_J()}
    return out


LAMMPS_INPUT = """units si
dimension 2
atom_style sphere
boundary p f p
newton off
comm_modify vel yes
read_data init.data
set group all density/disc 2.0
pair_style gran/hooke/history 1000.0 285.0 5.1e4 NULL 0.6 1
pair_coeff * *
neighbor 0.0001 bin
neigh_modify delay 0
fix 1 all nve/sphere disc
fix 2 all gravity 10.0 vector 0 -1 0
fix 3 all wall/gran hooke/history 1000.0 285.0 5.1e4 NULL 0.6 1 yplane 0 NULL
fix 4 all enforce2d
timestep 5.0e-7
dump 1 all custom 2000 out.dump id x y vx vy omegaz
dump_modify 1 sort id format float %.17g
run {steps}
"""


def run_lammps(s: dict) -> dict[int, dict] | None:
    exe = shutil.which("lmp") or shutil.which("lmp_serial")
    if exe is None:
        print("LAMMPS (lmp) is not installed: skipping")
        return None
    n = len(s["x"])
    lines = ["dirtcone mixed-state benchmark", "", f"{n} atoms", "1 atom types", "",
             f"0 {WIDTH} xlo xhi", "0 0.05 ylo yhi", "-0.0005 0.0005 zlo zhi", "",
             "Atoms # sphere", ""]
    lines += [f"{i + 1} 1 {2 * s['r'][i]!r} 1.0 {s['x'][i]!r} {s['y'][i]!r} 0.0"
              for i in range(n)]
    lines += ["", "Velocities", ""]
    lines += [f"{i + 1} {s['vx'][i]!r} {s['vy'][i]!r} 0.0 0.0 0.0 {s['w'][i]!r}"
              for i in range(n)]
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "init.data").write_text("\n".join(lines) + "\n")
        (Path(tmp) / "in.mixed").write_text(LAMMPS_INPUT.format(steps=STEPS))
        subprocess.run([exe, "-in", "in.mixed", "-log", "log"], cwd=tmp, check=True,
                       stdout=subprocess.DEVNULL,
                       env={"OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"})
        text = (Path(tmp) / "out.dump").read_text().splitlines()
    out, k = {}, 0
    while k < len(text):
        step = int(text[k + 1])
        rows = np.array([[float(v) for v in line.split()] for line in text[k + 9:k + 9 + n]])
        k += 9 + n
        if step in FRAMES:
            m = disk_mass_kg(np.asarray(s["r"]), 2.0)
            out[step] = {"x": rows[:, 1].tolist(), "y": rows[:, 2].tolist(),
                         "vx": rows[:, 3].tolist(), "vy": rows[:, 4].tolist(),
                         "w": rows[:, 5].tolist(),
                         "ke": float(0.5 * (m * (rows[:, 3] ** 2 + rows[:, 4] ** 2)).sum())}
    return out


def compare(ours: dict, ref: dict) -> None:
    for f in FRAMES:
        a, b = ours[f], ref[f]
        dxy = np.hypot((np.asarray(a["x"]) - b["x"] + WIDTH / 2) % WIDTH - WIDTH / 2,
                       np.asarray(a["y"]) - b["y"])
        dw = np.abs(np.asarray(a["w"]) - b["w"])
        print(f"step {f:6d}: max |dx| {dxy.max():.2e} m (<r> 2.5e-4), max |d omega| "
              f"{dw.max():.2e} rad/s (max |omega| {np.abs(b['w']).max():.1f}), KE dirtcone "
              f"{a['ke']:.6e} J, LAMMPS {b['ke']:.6e} J, relative {a['ke'] / b['ke'] - 1:+.2e}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--write", action="store_true", help="store LAMMPS's results in " + str(DATA))
    args = p.parse_args(argv)
    s = initial_state()
    ref = run_lammps(s)
    ours = run_dirtcone(s)
    if ref is None:
        return 0
    compare(ours, ref)
    if args.write:
        DATA.parent.mkdir(parents=True, exist_ok=True)
        keep = {str(f): {k: ref[f][k] for k in ("x", "y", "w", "ke")} for f in FRAMES[:2]}
        DATA.write_text(json.dumps({"about": __doc__.splitlines()[0], "dt_s": DT,
                                    "width_m": WIDTH, "initial": s, "lammps": keep}))
        print(f"written {DATA}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
