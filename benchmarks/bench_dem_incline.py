"""Stopping angle of a layer of dimers on the ice row: theta_stop(e) (Pouliquen's h_stop).

A flat layer of the simulator's dimers (demo contact law) is settled on the row of fixed
grains that stands for the ice (periodic in x), cut to a thickness ``e`` and tilted by
turning gravity to ``theta``. The layer is *stable* at (e, theta) when its mean
downslope displacement over the last half of the run stays below 0.05 <r>. The stopping
angle of a thin layer on a rough base lies above the bulk repose angle, and rises as the
layer thins; a cone flank covered by a few grains can therefore stand steeper than the
pile's free side.

    python benchmarks/bench_dem_incline.py --mu 0.6 --thickness 4 8 16 --angle 24 28 32
"""

from __future__ import annotations

import argparse
import dataclasses
import time

from dirtcone.model.dem.protocols import downslope_creep_over_r, layer_on_ice, with_seed
from dirtcone.model.dem.simulation import demo_preset


def layer_system(mu: float, thickness_r: float, seed: int = 1, variant: str = "bond"):
    """A settled layer ``thickness_r`` <r> thick on the ice row (demo contact law)."""
    cfg = with_seed(demo_preset(mu), seed)
    if variant == "bond+friction":
        cfg = dataclasses.replace(cfg, contact=dataclasses.replace(
            cfg.contact, dimer_partner_friction=True))
    return layer_on_ice(cfg, thickness_r), cfg


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mu", type=float, nargs="+", default=[0.6])
    ap.add_argument("--thickness", type=float, nargs="+", default=[4.0, 8.0, 16.0])
    ap.add_argument("--angle", type=float, nargs="+", default=[24.0, 28.0, 32.0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--variant", default="bond", choices=("bond", "bond+friction"))
    ap.add_argument("--steps", type=int, default=100000)
    args = ap.parse_args(argv)
    print(f"{'mu':>4} {'e/<r>':>5} {'grains':>6} " + " ".join(
        f"{a:>8.0f}" for a in args.angle) + "   (downslope creep in <r> over the last "
        f"{args.steps // 2} steps per angle; '*' = flows)")
    for mu in args.mu:
        for e in args.thickness:
            t0 = time.process_time()
            cells = []
            n = 0
            for a in args.angle:      # a fresh layer per angle (no history of the last)
                system, cfg = layer_system(mu, e, seed=args.seed, variant=args.variant)
                n = int(system.mobile.sum())
                d = downslope_creep_over_r(system, cfg, a, args.steps)
                cells.append(f"{d:7.2f}{'*' if d > 0.05 else ' '}")
            print(f"{mu:4.2f} {e:5.0f} {n:6d} " + " ".join(cells)
                  + f"   {time.process_time() - t0:.0f} CPU s", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
