"""The paper-scale runs of issue #15: the ``paper`` preset at mu = 0.3 and 0.6, with
checkpoints, resumable, their small outputs into docs/simulations/.

NOT for a shared machine: it needs hours of an idle one (the projection below). Each run
is ``dirtcone simulate --preset paper --mu MU --out WORK/paper_muMU --resume``: it
writes WORK/paper_muMU/checkpoint.npz after its setup and every ``--checkpoint-every-s``,
and on SIGTERM or Ctrl-C (exit 143 / 130); running this script again continues every
unfinished run from its checkpoint to the same final state (a finished one is skipped).
The two runs go side by side, one thread each (on 2 cores two single-thread runs lose
nothing to the threads' meetings; ``--sequential`` runs them one after the other on all
cores instead). When a run has finished, its summary.json, profiles.png and a reduced
sim.nc (every k-th profile, under 5 MB) are copied to docs/simulations/paper_muMU/, with
the command that made them (command.txt).

    nice python benchmarks/run_paper_scale.py [--work runs] [--mu 0.3,0.6]
        [--checkpoint-every-s 600] [--sequential] [--project-only]

``--project-only`` prints the projected wall time of each run and exits: the particle
steps of the preset (grains x steps, the setup's included) at a throughput
(``--particle-steps-per-s``; the default is the paper pile's measured one-thread rate,
see docs/simulator.md, paper-scale runs). With ``--settled DIR --measure-updates N`` the
throughput is measured instead, on the settled piles themselves: N heat updates of each
(after one to warm up), on 1 and on 2 threads, the heat solves included, each printed;
the projection then uses the measured one-thread rate.

    python benchmarks/run_paper_scale.py --project-only --settled runs/heat_mesh \
        --measure-updates 5
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from dirtcone.pipeline.simulate_job import PAPER_PILE_PARTICLE_STEPS_PER_S

REPO = Path(__file__).resolve().parents[1]
#: the throughput the projection uses by default: the paper pile's (mu = 0.6, 4895 grains)
#: melt on one thread of an idle machine, heat solves included, measured with
#: ``--measure-updates`` (docs/simulator.md, paper-scale runs; the simulate command's size
#: refusal estimates with it too). The 1.94e7 used here before (an earlier version's rate
#: on this pile, and the 4000-disk LAMMPS pile's) projected 0.5 h of melt where today's
#: measured rate gives 1.3-1.5 h.
DEFAULT_PARTICLE_STEPS_PER_S = PAPER_PILE_PARTICLE_STEPS_PER_S
MAX_SIM_NC_BYTES = 5 * 2**20


def projected_wall_s(mu: float, particle_steps_per_s: float) -> dict[str, float]:
    """Grains, steps and the wall time of the ``paper`` preset at ``mu`` at a throughput."""
    from dirtcone.model.dem.simulation import paper_preset
    from dirtcone.pipeline.simulate_job import simulation_size

    cfg = paper_preset(mu)
    run, th = cfg.run, cfg.thermal
    n = simulation_size(cfg)["n_grains"]
    per_update = run.v_ice_m_s * run.dt_s * th.update_every_steps
    melt_steps = math.ceil(run.z_ice_end_m / per_update) * th.update_every_steps
    steps = melt_steps + run.settle_max_steps          # the setup at most
    return {"n_grains": n, "melt_steps": melt_steps, "steps": steps,
            "wall_s": n * steps / particle_steps_per_s}


def reduce_sim_nc(src: Path, dst: Path, limit: int = MAX_SIM_NC_BYTES) -> int:
    """Copy ``src`` keeping every k-th output (the first and last always), the smallest k
    that brings the file under ``limit`` bytes; return k."""
    import numpy as np
    import xarray as xr

    with xr.open_dataset(src) as ds:
        ds = ds.load()
    n = ds.sizes["time"]
    for k in range(1, n + 1):
        idx = sorted(set(range(0, n, k)) | {n - 1})
        sub = ds.isel(time=np.asarray(idx))
        sub.attrs["reduced"] = f"every {k}-th output of the run's sim.nc (and its last)"
        dst.parent.mkdir(parents=True, exist_ok=True)
        enc = {v: {"zlib": True, "complevel": 4} for v in sub.data_vars}
        sub.to_netcdf(dst, encoding=enc)
        if dst.stat().st_size < limit:
            return k
    raise RuntimeError(f"{dst}: not under {limit} bytes even with one output")


def measure_throughput(mu: float, settled_dir: Path, n_updates: int,
                       threads: int) -> dict[str, float]:
    """Particle-steps/s of the paper preset's melt on the settled pile SETTLED_DIR/
    settled_muMU.npz over ``n_updates`` heat updates (after one to warm up), ``threads``
    threads: the whole update (DEM steps and heat solve) and the kernel alone."""
    import dataclasses

    import numpy as np

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_heat_mesh_paper import bench_config

    from dirtcone.model.dem.simulation import reseat_settled

    cfg = bench_config(mu)
    to = dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, n_threads=threads))
    with np.load(settled_dir / f"settled_mu{mu:g}.npz") as z:
        loop = reseat_settled(dict(z), cfg, to)
    loop.step()
    k0, t0 = loop.s["kernel_s"], time.perf_counter()
    for _ in range(n_updates):
        loop.step()
    wall = time.perf_counter() - t0
    work = loop.system.n * n_updates * to.thermal.update_every_steps
    return {"n_grains": loop.system.n, "threads": threads, "wall_s": wall,
            "particle_steps_per_s": work / wall,
            "kernel_particle_steps_per_s": work / (loop.s["kernel_s"] - k0)}


def _command(mu: float, work: Path, every_s: float, threads: int | None) -> list[str]:
    cmd = [sys.executable, "-m", "dirtcone.cli", "-v", "simulate", "--preset", "paper",
           "--mu", str(mu), "--out", str(work / f"paper_mu{mu:g}"), "--resume",
           "--checkpoint-every-s", str(every_s), "--quiet"]
    if threads is not None:
        # the thread count does not change the trajectory (and a checkpoint may be
        # resumed on another): a config file sets it, the preset otherwise uses all
        cfg = work / f"paper_mu{mu:g}.toml"
        cfg.write_text(f'preset = "paper"\n[contact]\nmu = {mu}\n[pile]\n'
                       f"build_side_angle_deg = {30.0 if mu <= 0.3 else 35.0}\n"
                       f"[run]\nn_threads = {threads}\n")
        cmd = [sys.executable, "-m", "dirtcone.cli", "-v", "simulate", str(cfg), "--out",
               str(work / f"paper_mu{mu:g}"), "--resume", "--checkpoint-every-s",
               str(every_s), "--quiet"]
    return cmd


def seed_from_settled(mu: float, work: Path, settled_dir: Path, cmd: list[str],
                      setup_wall_s: float | None = None) -> bool:
    """Start WORK/paper_muMU from the settled pile that bench_heat_mesh_paper.py cached
    (SETTLED_DIR/settled_muMU.npz): its checkpoint at the start of the melt, as the run's
    own setup would make it (the settling does not use the heat mesh or the threads:
    :func:`dirtcone.model.dem.simulation.reseat_settled`, tested bit for bit in
    tests/test_dem_resume.py). Nothing is done when the run has a checkpoint or a summary
    already, or there is no cached pile; True when seeded."""
    import numpy as np

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_heat_mesh_paper import bench_config

    from dirtcone.model.dem.simulation import reseat_settled
    from dirtcone.pipeline.sim_checkpoint import CHECKPOINT_NAME, write_checkpoint
    from dirtcone.pipeline.simulate_job import load_simulation_config, resolve_config

    out = work / f"paper_mu{mu:g}"
    src = settled_dir / f"settled_mu{mu:g}.npz"
    if (out / CHECKPOINT_NAME).exists() or (out / "summary.json").exists() or not src.exists():
        return False
    toml = work / f"paper_mu{mu:g}.toml"
    # the configuration the run's command resolves (a config file, or --preset --mu)
    cfg = (load_simulation_config(toml) if str(toml) in cmd
           else resolve_config(preset_name="paper", mu=mu))
    with np.load(src) as z:
        state = dict(z)
    loop = reseat_settled(state, bench_config(mu), cfg)
    if setup_wall_s is not None:
        loop.s["setup_wall_s"] = loop.s["wall_s"] = setup_wall_s
    out.mkdir(parents=True, exist_ok=True)
    write_checkpoint(out / CHECKPOINT_NAME, loop.state(), cfg)
    (out / "seeded_from.txt").write_text(
        f"the settled pile of {src} (benchmarks/bench_heat_mesh_paper.py --mu {mu:g}), "
        f"measured again on this run's heat mesh; the run's own setup makes the same "
        f"grains (reseat_settled)\n")
    print(f"mu = {mu:g}: seeded from {src}", flush=True)
    return True


def store(mu: float, work: Path, cmd: list[str]) -> Path:
    """The finished run's small files into docs/simulations/paper_muMU/."""
    src, dst = work / f"paper_mu{mu:g}", REPO / "docs" / "simulations" / f"paper_mu{mu:g}"
    dst.mkdir(parents=True, exist_ok=True)
    for name in ("summary.json", "profiles.png"):
        shutil.copy2(src / name, dst / name)
    k = reduce_sim_nc(src / "sim.nc", dst / "sim.nc")
    seeded = src / "seeded_from.txt"
    note = f"(setup: {seeded.read_text().strip()})\n" if seeded.exists() else ""
    (dst / "command.txt").write_text(" ".join(cmd) + f"\n(sim.nc: every {k}-th output)\n"
                                     + note)
    return dst


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", default=str(REPO / "runs"), help="where the runs write")
    ap.add_argument("--mu", default="0.3,0.6")
    ap.add_argument("--checkpoint-every-s", type=float, default=600.0)
    ap.add_argument("--sequential", action="store_true",
                    help="one run after the other, each on all cores")
    ap.add_argument("--project-only", action="store_true")
    ap.add_argument("--particle-steps-per-s", type=float,
                    default=DEFAULT_PARTICLE_STEPS_PER_S)
    ap.add_argument("--settled", default=None,
                    help="a folder of settled piles cached by bench_heat_mesh_paper.py "
                         "(settled_muMU.npz): a run without a checkpoint starts from it "
                         "(the same grains as its own setup) instead of settling again")
    ap.add_argument("--settled-setup-wall-s", type=float, default=None,
                    help="--settled: the wall time its setup took (for summary.json)")
    ap.add_argument("--measure-updates", type=int, default=0,
                    help="with --project-only and --settled: measure the throughput on "
                         "the settled piles over this many heat updates (1 and 2 threads)")
    args = ap.parse_args(argv)
    mus = [float(v) for v in args.mu.split(",") if v]
    if args.measure_updates and not (args.project_only and args.settled):
        ap.error("--measure-updates needs --project-only and --settled")
    for mu in mus:
        if args.measure_updates:
            print(f"mu = {mu:g}: load {os.getloadavg()[0]:.2f}", flush=True)
            for threads in (1, 2, 1, 2):
                m = measure_throughput(mu, Path(args.settled), args.measure_updates, threads)
                print(f"  {threads} thread(s): {m['particle_steps_per_s']:.3g} particle-steps/s"
                      f" ({m['kernel_particle_steps_per_s']:.3g} in the kernel alone; "
                      f"{m['wall_s']:.1f} s for {args.measure_updates} updates of "
                      f"{m['n_grains']} grains)", flush=True)
                if threads == 1:
                    args.particle_steps_per_s = m["particle_steps_per_s"]
        p = projected_wall_s(mu, args.particle_steps_per_s)
        print(f"mu = {mu:g}: ~{p['n_grains']:.0f} grains, {p['melt_steps']:.3g} melt steps "
              f"(+ <= {p['steps'] - p['melt_steps']:.3g} settling): projected "
              f"{p['wall_s'] / 3600:.2f} h at {args.particle_steps_per_s:.3g} "
              f"particle-steps/s per run", flush=True)
    if args.project_only:
        return 0
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    cmds = {mu: _command(mu, work, args.checkpoint_every_s,
                         None if args.sequential else 1) for mu in mus}
    if args.settled:
        for mu in mus:
            seed_from_settled(mu, work, Path(args.settled), cmds[mu],
                              args.settled_setup_wall_s)
    t0 = time.perf_counter()
    if args.sequential:
        codes = {mu: subprocess.call(cmds[mu], cwd=REPO) for mu in mus}
    else:
        procs = {mu: subprocess.Popen(cmds[mu], cwd=REPO) for mu in mus}
        try:
            codes = {mu: p.wait() for mu, p in procs.items()}
        except KeyboardInterrupt:          # Ctrl-C reaches the runs too: they checkpoint
            codes = {mu: p.wait() for mu, p in procs.items()}
    print(f"wall {time.perf_counter() - t0:.0f} s; exit codes {codes}")
    for mu, code in codes.items():
        if code == 0:
            print(f"mu = {mu:g}: stored in {store(mu, work, cmds[mu])}")
        else:
            print(f"mu = {mu:g}: not finished (exit {code}); run this again to resume it")
    return 0 if all(c == 0 for c in codes.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
