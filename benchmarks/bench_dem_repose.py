"""The repose angle of the dimer piles: dimer law, protocol, fit window, pile size, seeds.

Each run builds the simulator's initial pile (``build_cone_system``: a dense bed settled in
a walled box, cut to a trapezoid with sides at ``--build-angle``, walls removed) and lets it
settle; the settled grain top's side angle is fitted on several bands of the layer
thickness. A cut at an angle the pile can hold stays near that angle (static
stability); a steeper cut avalanches down to the repose angle (the angle the flow stops
at). Dimer variants (``--variant``, docs/simulator.md):

- ``bond``: the default. Normal force and constant cohesion between the partners, and the
  rotational spring on each disk's rotation relative to the line of centres.
- ``relative``: the spring on phi_a - phi_b only (partners may roll on each other).
- ``free``: no spring (k_rot = 0): the partners roll and spin freely on each other.
- ``bond+friction``, ``relative+friction``, ``free+friction``: the same, plus the
  ordinary Cundall-Strack friction between the partners (LAMMPS lever arms r_a, r_b).
- ``disks``: no dimers at all (cohesion and spring 0, partners are ordinary neighbours).

    python benchmarks/bench_dem_repose.py --mu 0.3 0.6 --variant bond --seed 1 2 3
    python benchmarks/bench_dem_repose.py --size 20 40 80 --build-angle 35 45 60
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import time

from dirtcone.model.dem.protocols import settled_pile_side_angles_deg
from dirtcone.model.dem.simulation import demo_preset

VARIANTS = ("bond", "relative", "free", "bond+friction", "relative+friction",
            "free+friction", "disks")
BANDS = ((0.2, 0.8), (0.1, 0.9), (0.3, 0.7))


def variant_config(mu: float, variant: str, size_r: float, seed: int, build_deg: float,
                   stiffness: str = "demo"):
    """The demo preset's grains and contact law with one dimer variant and pile size."""
    cfg = demo_preset(mu)
    c = cfg.contact
    spring = variant.split("+")[0]
    changes = {"dimer_partner_friction": variant.endswith("+friction")}
    if spring == "relative":
        changes["dimer_spring"] = "relative"
    elif spring in ("free", "disks"):
        changes["dimer_rotational_spring_N_m_rad"] = 0.0
    if spring == "disks":
        changes["dimer_cohesion_N"] = 0.0
        changes["dimer_partner_friction"] = True
    contact = dataclasses.replace(c, **changes)
    run = cfg.run
    if stiffness == "paper":
        base = dataclasses.replace(cfg.contact.__class__(mu=mu), **changes)
        contact, run = base, dataclasses.replace(run, dt_s=5e-7)
    pile = dataclasses.replace(cfg.pile, e_t0_over_r=size_r, R0_over_r=2 * size_r,
                               domain_width_over_R0=3.0, build_side_angle_deg=build_deg)
    return dataclasses.replace(cfg, contact=contact, pile=pile,
                               run=dataclasses.replace(run, seed=seed))


def measure(cfg, settle_steps: int = 200000) -> dict:
    """Build, settle and measure one pile (side angles per band, both sides)."""
    t0 = time.process_time()
    res = settled_pile_side_angles_deg(cfg, settle_steps, BANDS)
    out = {k: v for k, v in res.items() if isinstance(k, str)}
    for lo, hi in BANDS:
        out[f"{lo:.1f}-{hi:.1f}"] = res[(lo, hi)]
    out["cpu_s"] = time.process_time() - t0
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mu", type=float, nargs="+", default=[0.3, 0.6])
    ap.add_argument("--variant", nargs="+", default=["bond"], choices=VARIANTS)
    ap.add_argument("--size", type=float, nargs="+", default=[40.0], help="e_t0 / <r>")
    ap.add_argument("--seed", type=int, nargs="+", default=[1])
    ap.add_argument("--build-angle", type=float, nargs="+", default=[35.0],
                    help="cut angle(s) [deg]; 35 is the simulator's default")
    ap.add_argument("--stiffness", choices=("demo", "paper"), default="demo")
    ap.add_argument("--settle-steps", type=int, default=200000)
    ap.add_argument("--json", help="append each result as a JSON line to this file")
    args = ap.parse_args(argv)
    print(f"{'variant':>18} {'mu':>4} {'size':>4} {'cut':>4} {'seed':>4} {'grains':>6} "
          f"{'e/r':>5} " + " ".join(f"{'band ' + b:>15}" for b in
                                   (f'{lo:.1f}-{hi:.1f}' for lo, hi in BANDS))
          + "  (left/right deg)   CPU s")
    for var, mu, size, build, seed in itertools.product(args.variant, args.mu, args.size,
                                                        args.build_angle, args.seed):
        cfg = variant_config(mu, var, size, seed, build, args.stiffness)
        res = measure(cfg, args.settle_steps)
        cells = " ".join(f"{res[k][0]:7.1f}/{res[k][1]:<7.1f}" for k in
                         (f'{lo:.1f}-{hi:.1f}' for lo, hi in BANDS))
        print(f"{var:>18} {mu:4.2f} {size:4.0f} {build:4.0f} {seed:4d} {res['n_grains']:6d} "
              f"{res['height_over_r']:5.1f} {cells}  {res['cpu_s']:6.1f}", flush=True)
        if args.json:
            with open(args.json, "a") as fh:
                fh.write(json.dumps({"variant": var, "mu": mu, "size": size,
                                     "build_deg": build, "seed": seed,
                                     "stiffness": args.stiffness, **res},
                                    default=float) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
