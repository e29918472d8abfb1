"""DEM throughput side by side with LAMMPS on the `lammps-pile` preset, on 1 and 2 cores.

Runs dirtcone's kernel on the 4000-disk pile of shared/bench/lammps_pile.in (same lattice,
same RanMars diameters, same contact law, floor, gravity and time step) with 1 and 2
threads, and the input itself with LAMMPS (``apt-get install -y lammps``; binary ``lmp``)
on one process, on two MPI processes (``mpirun -np 2 lmp``) and on one process with two
OpenMP threads (``lmp -sf omp -pk omp 2``), in a temporary folder. The runs alternate,
round after round (``--rounds``), so that a machine whose load changes affects all of
them alike; each line prints the load average at its start. It prints each run's
particle-steps per second, the ratios dirtcone/LAMMPS on the same number of cores (from
the medians over the rounds), and the final centre-of-mass height and (translational)
kinetic energy of every run.

Each dirtcone run is a child process of its own, so that its OpenMP threads are gone
when LAMMPS runs: with ``OMP_WAIT_POLICY=active`` an idle OpenMP thread spins on, and
in-process it took a core from the LAMMPS run that followed (``mpirun -np 2`` ran at half
its rate beside it). ``--policies passive,active`` runs dirtcone under each wait policy
(``DIRTCONE_OMP_WAIT_POLICY``) in the same rounds.

    python benchmarks/bench_dem.py [--steps 100000] [--threads 1,2] [--rounds 1]
                                   [--lammps serial,mpi2,omp2] [--skip-lammps]
                                   [--policies passive]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from dirtcone.model.dem.simulation import lammps_pile_system

REPO = Path(__file__).resolve().parents[1]
LAMMPS_INPUT = REPO.parent / "shared" / "bench" / "lammps_pile.in"


#: how each LAMMPS mode is launched: (command prefix, extra arguments, cores, OMP threads)
LAMMPS_MODES = {
    "serial": ([], [], 1, "1"),
    "mpi2": (["mpirun", "--oversubscribe", "-np", "2"], [], 2, "1"),
    "omp2": ([], ["-sf", "omp", "-pk", "omp", "2"], 2, "2"),
}


def run_lammps(steps: int, mode: str = "serial") -> dict | None:
    exe = shutil.which("lmp") or shutil.which("lmp_serial")
    if exe is None or not LAMMPS_INPUT.is_file():
        print("LAMMPS or the input file is missing: skipping the LAMMPS side")
        return None
    prefix, extra, cores, omp = LAMMPS_MODES[mode]
    if prefix and shutil.which(prefix[0]) is None:
        print(f"{prefix[0]} is missing: skipping LAMMPS {mode}")
        return None
    env = {"OMP_NUM_THREADS": omp, "PATH": "/usr/bin:/bin",
           # mpirun refuses root unless told (the benchmark machines run as root)
           "OMPI_ALLOW_RUN_AS_ROOT": "1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1"}
    with tempfile.TemporaryDirectory() as tmp:
        text = LAMMPS_INPUT.read_text()
        if steps != 100000:
            text = re.sub(r"^run\s+\d+", f"run {steps}", text, flags=re.M)
            text = re.sub(r"^thermo\s+\d+", f"thermo {max(steps // 5, 1)}", text, flags=re.M)
        (Path(tmp) / "pile.in").write_text(text)
        t0 = time.perf_counter()
        done = subprocess.run([*prefix, exe, *extra, "-in", "pile.in", "-log", "pile.log"],
                              cwd=tmp, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              env=env, text=True)
        wall = time.perf_counter() - t0
        if done.returncode != 0:
            tail = " | ".join(done.stdout.strip().splitlines()[-2:])
            print(f"LAMMPS {mode} failed (exit {done.returncode}): {tail}")
            return None
        log = (Path(tmp) / "pile.log").read_text()
    loop = re.search(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps with (\d+) atoms",
                     log)
    rows = re.findall(r"^\s*(\d+)\s+(\d+)\s+([-0-9.eE+]+)\s+([-0-9.eE+]+)\s*$", log, flags=re.M)
    last = rows[-1]
    loop_s = float(loop.group(1))
    atoms, nsteps = int(loop.group(4)), int(loop.group(3))
    return {"loop_s": loop_s, "wall_s": wall, "particle_steps_per_s": atoms * nsteps / loop_s,
            "ke_J": float(last[2]), "com_y_m": float(last[3]), "procs": int(loop.group(2)),
            "cores": cores, "mode": mode,
            "thermo": [(int(r[0]), float(r[2]), float(r[3])) for r in rows]}


def run_dirtcone(steps: int, n_threads: int = 1) -> dict:
    warm = lammps_pile_system(n_threads)
    warm.run(10, 5e-7)  # numba compilation (cached after the first run)
    system, dt = lammps_pile_system(n_threads), 5e-7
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
            "ke_J": thermo[-1][1], "com_y_m": thermo[-1][2], "thermo": thermo,
            "cores": n_threads}


def run_dirtcone_child(steps: int, n_threads: int, policy: str) -> dict:
    """:func:`run_dirtcone` in a child process under OpenMP wait policy ``policy``."""
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    env["DIRTCONE_OMP_WAIT_POLICY"] = policy
    done = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--child",
                           str(steps), str(n_threads)], env=env, capture_output=True,
                          text=True, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"the dirtcone child failed (exit {done.returncode}): "
                           f"{done.stderr.strip()[-500:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def _load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"load {one:.2f} {five:.2f} {fifteen:.2f}"


def main(argv=None) -> int:
    if argv is None:
        argv = sys.argv[1:]
    if argv[:1] == ["--child"]:          # one dirtcone run, its result as a JSON line
        print(json.dumps(run_dirtcone(int(argv[1]), int(argv[2]))))
        return 0
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100000)
    parser.add_argument("--threads", default="1,2",
                        help="dirtcone thread counts, comma-separated (default 1,2)")
    parser.add_argument("--lammps", default="serial,mpi2,omp2",
                        help=f"LAMMPS modes, comma-separated, of {sorted(LAMMPS_MODES)}")
    parser.add_argument("--rounds", type=int, default=1,
                        help="alternate all runs this many times (medians are compared)")
    parser.add_argument("--skip-lammps", action="store_true")
    parser.add_argument("--policies", default="passive",
                        help="dirtcone's OpenMP wait policies, comma-separated, of passive, "
                             "active (default passive, dirtcone's own default)")
    parser.add_argument("--out", help="write the chart here (default: a temporary folder; "
                                      "docs/figures/dem_lammps_pile.png is the docs' copy)")
    parser.add_argument("--sensitivity", action="store_true",
                        help="also rerun dirtcone with one disk moved by +-1e-12 m, to show "
                             "how much of the final state is chaotic")
    args = parser.parse_args(argv)
    threads = [int(t) for t in args.threads.split(",") if t]
    modes = [] if args.skip_lammps else [m for m in args.lammps.split(",") if m]
    for m in modes:
        if m not in LAMMPS_MODES:
            parser.error(f"unknown LAMMPS mode {m!r}; choose from {sorted(LAMMPS_MODES)}")
    policies = [p.strip().lower() for p in args.policies.split(",") if p.strip()]
    for p in policies:
        if p not in ("passive", "active"):
            parser.error(f"unknown wait policy {p!r}; choose passive or active")
    print(f"{os.cpu_count()} CPUs; {_load()} at the start; dirtcone's OpenMP wait "
          f"policies {', '.join(policies)} (each run a child process)")
    ours: dict[tuple[int, str], list] = {(t, p): [] for t in threads for p in policies}
    refs: dict[str, list] = {m: [] for m in modes}
    for rnd in range(args.rounds):
        for t, p in ours:
            load = _load()
            r = run_dirtcone_child(args.steps, t, p)
            ours[(t, p)].append(r)
            print(f"round {rnd + 1}  dirtcone {t} thread{'s' if t > 1 else ' '} {p:7s}: "
                  f"{r['particle_steps_per_s']:.3e} particle-steps/s ({r['loop_s']:.2f} s; "
                  f"{load}); final KE_trans {r['ke_J']:.5e} J, com_y {r['com_y_m']:.6e} m")
        for m in modes:
            load = _load()
            r = run_lammps(args.steps, m)
            if r is None:
                continue
            refs[m].append(r)
            print(f"round {rnd + 1}  LAMMPS {m:6s}    : {r['particle_steps_per_s']:.3e} "
                  f"particle-steps/s (Loop time {r['loop_s']:.2f} s on {r['procs']} procs; "
                  f"{load}); final KE_trans {r['ke_J']:.5e} J, com_y {r['com_y_m']:.6e} m")
    med = {k: float(np.median([r["particle_steps_per_s"] for r in v])) for k, v in ours.items()}
    paired_table(ours, refs)
    key0 = next(iter(ours))
    first = ours[key0][0]
    for step, ke, com in first["thermo"]:
        print(f"  dirtcone step {step:7d}  KE_trans {ke:.5e} J  com_y {com:.6e} m")
    for (t, p), v in list(ours.items())[1:]:
        same = all(np.array_equal(np.asarray(r["thermo"]), np.asarray(first["thermo"]))
                   for r in v)
        print(f"dirtcone {t} threads {p}: thermo output "
              f"{'identical' if same else 'DIFFERENT'} to {key0[0]} thread(s) {key0[1]} at "
              f"every step")
    for m, v in refs.items():
        if not v:
            continue
        ref = v[0]
        for step, ke, com in ref["thermo"]:
            print(f"  LAMMPS {m:6s} step {step:7d}  KE_trans {ke:.5e} J  com_y {com:.6e} m")
        rate = float(np.median([r["particle_steps_per_s"] for r in v]))
        cores = ref["cores"]
        for (t, p), ours_rate in med.items():
            if t != cores:
                continue
            target = "; target >= 2" if cores == 2 else ""
            print(f"throughput ratio dirtcone {cores} thread(s) {p} / LAMMPS {m} ({cores} "
                  f"core(s)): {ours_rate / rate:.2f} (medians over {len(v)} round(s)"
                  f"{target})")
        dcom = (first["com_y_m"] - ref["com_y_m"]) / ref["com_y_m"]
        dke = (first["ke_J"] - ref["ke_J"]) / ref["ke_J"] if ref["ke_J"] else np.nan
        print(f"final centre-of-mass height: dirtcone {first['com_y_m']:.6e} m, LAMMPS {m} "
              f"{ref['com_y_m']:.6e} m, relative difference {dcom:+.3%}")
        print(f"final kinetic energy:        dirtcone {first['ke_J']:.4e} J, LAMMPS {m} "
              f"{ref['ke_J']:.4e} J, relative difference {dke:+.1%}")
    if refs.get("serial"):
        chart(first, refs["serial"][0], args.steps, args.out)
    print(f"{_load()} at the end")
    if args.sensitivity:
        for eps in (1e-12, -1e-12):
            system = lammps_pile_system()
            system.x[0] = (system.x[0] + eps) % 0.06
            system.run(args.steps, 5e-7)
            print(f"dirtcone with x[0] moved by {eps:+.0e} m: KE_trans "
                  f"{system.translational_kinetic_energy_J():.4e} J, com_y "
                  f"{system.centre_of_mass_y_m():.6e} m")
    return 0


def paired_table(ours: dict[tuple[int, str], list], refs: dict[str, list]) -> None:
    """dirtcone against LAMMPS on the same cores, round by round: each round ran every
    side one after the other, so a ratio within a round compares runs made under nearly
    the same load; then the median of the per-round ratios. ``ours`` is keyed by
    (threads, wait policy); each is paired with every LAMMPS mode on as many cores."""
    pairs = [(k, m) for k in ours for m in refs
             if ours[k] and refs[m] and LAMMPS_MODES[m][2] == k[0]]
    if not pairs:
        return
    print("side by side, particle-steps/s (ratio = dirtcone / LAMMPS, same round):")
    print("round " + "".join(f"| dirtcone {t}T {p[:3]}  LAMMPS {m:6s}  ratio "
                             for (t, p), m in pairs))
    ratios: dict = {pm: [] for pm in pairs}
    for i in range(max(len(v) for v in ours.values())):
        cells = []
        for k, m in pairs:
            if i < len(ours[k]) and i < len(refs[m]):
                a = ours[k][i]["particle_steps_per_s"]
                b = refs[m][i]["particle_steps_per_s"]
                ratios[(k, m)].append(a / b)
                cells.append(f"|  {a:9.3e}      {b:9.3e}    {a / b:5.2f} ")
            else:
                cells.append("|" + " " * 40)
        print(f"{i + 1:5d} " + "".join(cells))
    print("median" + "".join(f"|  ratio {t}T {p[:3]} / {m}: {np.median(r):5.2f}           "
                             for ((t, p), m), r in ratios.items()))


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
    axs[2].set(ylabel="particle-steps per second (1 core each)")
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
