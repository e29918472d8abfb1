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
import math
import time

import numpy as np

from dirtcone.model.dem.piles import Assembly, combine, dimer_pile, ice_layer
from dirtcone.model.dem.simulation import _make_system, _settle, demo_preset


def layer_system(mu: float, thickness_r: float, width_r: float = 60.0, seed: int = 1,
                 variant: str = "bond"):
    """A settled layer ``thickness_r`` <r> thick on the ice row, gravity still vertical."""
    cfg = demo_preset(mu)
    if variant == "bond+friction":
        cfg = dataclasses.replace(cfg, contact=dataclasses.replace(
            cfg.contact, dimer_partner_friction=True))
    cfg = dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, seed=seed))
    g, c = cfg.grains, cfg.contact
    r = g.mean_radius_m
    width = width_r * r
    r_fix = g.fixed_grain_radius_over_mean * r
    spacing = 2 * r_fix * g.fixed_grain_spacing_over_diameter
    ice = ice_layer(width, 0.0, r_fix, spacing)
    rng = np.random.default_rng(seed)
    bed = dimer_pile(centre_x_m=0.5 * width, base_y_m=r_fix, half_width_m=0.5 * width,
                     thickness_m=1.6 * thickness_r * r + 4 * r, side_angle_deg=90.0,
                     mean_radius_m=r, polydispersity=g.polydispersity, rng=rng,
                     overlap_m=c.dimer_cohesion_N / c.k_n_N_m)
    box = _make_system(cfg, combine(ice, bed), width)
    _settle(box, cfg, 100000)
    n_ice = ice.x_m.size
    by = box.y[n_ice:]
    keep = by - r_fix < thickness_r * r
    ok = keep[bed.dimer_a] & keep[bed.dimer_b]
    ka, kb = bed.dimer_a[ok], bed.dimer_b[ok]
    order = np.sort(np.concatenate([ka, kb]))
    new = -np.ones(by.size, np.int64)
    new[order] = np.arange(order.size)
    layer = Assembly(box.x[n_ice:][order], by[order], bed.radius_m[order],
                     np.ones(order.size, bool), new[ka], new[kb])
    system = _make_system(cfg, combine(ice, layer), width)
    _settle(system, cfg, 60000)
    return system, cfg


def creep(system, cfg, theta_deg: float, steps: int = 100000) -> float:
    """Mean downslope displacement [<r>] over the second half of ``steps`` at theta."""
    g = cfg.run.g_m_s2
    th = math.radians(theta_deg)
    system.gravity = (g * math.sin(th), -g * math.cos(th))
    mob = system.mobile
    system.run(steps // 2, cfg.run.dt_s)
    moved = np.zeros(mob.sum())
    chunk = steps // 20
    for _ in range(10):          # unwrap the periodic x
        before = system.x[mob].copy()
        system.run(chunk, cfg.run.dt_s)
        d = system.x[mob] - before
        d -= system.box_width_m * np.round(d / system.box_width_m)
        moved += d
    return float(moved.mean() / cfg.grains.mean_radius_m)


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
                d = creep(system, cfg, a, args.steps)
                cells.append(f"{d:7.2f}{'*' if d > 0.05 else ' '}")
            print(f"{mu:4.2f} {e:5.0f} {n:6d} " + " ".join(cells)
                  + f"   {time.process_time() - t0:.0f} CPU s", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
