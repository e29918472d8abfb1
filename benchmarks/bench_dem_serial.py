"""One thread: the contact forces scattered straight into the grains' sums (the default)
against the per-contact buffers and gather of the parallel kernels, paired.

Both paths give the same trajectory to the bit (tests/test_dem_threads.py); this prints
what the buffers cost. The two run alternately, ``--rounds`` times, each on its own copy
of the 4000-disk LAMMPS pile (``lammps-pile``) advanced by ``--steps`` steps from the
same state, so that a changing load affects both alike; each line gives the load at its
start, the summary the ratio of the medians.

    nice python benchmarks/bench_dem_serial.py [--steps 3000] [--rounds 3]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from dirtcone.model.dem.simulation import lammps_pile_system


def _load() -> str:
    return "load " + " ".join(f"{v:.2f}" for v in os.getloadavg())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--warm-steps", type=int, default=2000,
                    help="steps run first (the pile starts to fall: contacts form)")
    args = ap.parse_args()
    base = lammps_pile_system(1)
    base.run(args.warm_steps, 5e-7)                 # compiles the kernels, forms contacts
    state = base.get_state()
    rates: dict[bool, list[float]] = {True: [], False: []}
    finals: dict[bool, tuple[float, float]] = {}
    for rnd in range(1, args.rounds + 1):
        for scatter in (True, False):
            s = lammps_pile_system(1)
            s.set_state(state)
            s.scatter_on_one_thread = scatter
            load = _load()
            t0 = time.perf_counter()
            s.run(args.steps, 5e-7)
            dt = time.perf_counter() - t0
            rate = s.n * args.steps / dt
            rates[scatter].append(rate)
            finals[scatter] = (s.translational_kinetic_energy_J(), s.centre_of_mass_y_m())
            print(f"round {rnd}  {'scatter' if scatter else 'buffers'}: {rate:.3e} "
                  f"particle-steps/s ({dt:.2f} s; {load})", flush=True)
    med = {k: float(np.median(v)) for k, v in rates.items()}
    print(f"scatter / buffers, one thread: {med[True] / med[False]:.3f} (medians over "
          f"{args.rounds} rounds of {args.steps} steps, {base.n} grains)")
    same = finals[True] == finals[False]
    print(f"final KE {finals[True][0]:.6e} J, com_y {finals[True][1]:.7e} m; the two paths "
          f"{'bit-identical' if same else 'DIFFER'}")


if __name__ == "__main__":
    main()
