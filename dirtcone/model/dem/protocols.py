"""Measurement protocols on the simulator's grains: a pile's side angle after a cut, and
the stopping angle of a flat layer on the ice row (docs/simulator.md, repose angle).

Pure computation: configurations in, numbers out (benchmarks/bench_dem_repose.py and
bench_dem_incline.py print them).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from dirtcone.model.dem.engine import GrainSystem
from dirtcone.model.dem.piles import Assembly, combine, dimer_pile, ice_layer
from dirtcone.model.dem.profiles import grid_for, layer_profiles, pile_side_angles_deg
from dirtcone.model.dem.simulation import (
    SimulationConfig,
    _make_system,
    _settle,
    build_cone_system,
)


def settled_pile_side_angles_deg(cfg: SimulationConfig, settle_steps: int = 200000,
                                 bands=((0.2, 0.8),)) -> dict:
    """Build the simulator's initial pile (cut at ``cfg.pile.build_side_angle_deg``), let
    it settle for up to ``settle_steps`` and fit its grain top's side angles.

    Returns ``{"n_grains", "settle_steps", "height_over_r", (lo, hi): (left, right)}``
    with the side angles [deg] fitted where the layer is between ``lo`` and ``hi`` of its
    maximum thickness.
    """
    system, width, _ = build_cone_system(cfg)
    steps = _settle(system, cfg, settle_steps)
    r = cfg.grains.mean_radius_m
    xg = grid_for(width, r / 2)
    yi, yt = layer_profiles(xg, system.x, system.y, system.r, system.mobile, width_m=width,
                            mean_radius_m=r)
    out = {"n_grains": int(system.mobile.sum()), "settle_steps": steps,
           "height_over_r": float((yt - yi).max() / r)}
    for band in bands:
        out[tuple(band)] = pile_side_angles_deg(xg, yi, yt, band)
    return out


def layer_on_ice(cfg: SimulationConfig, thickness_r: float, width_r: float = 60.0
                 ) -> GrainSystem:
    """A flat layer of ``cfg``'s dimers, ``thickness_r`` <r> thick, settled on the ice
    row of fixed grains across a periodic width of ``width_r`` <r> (gravity vertical).

    A bed 1.6 times thicker is settled first and cut at ``thickness_r`` (a dimer is kept
    if both its disks are below), then settled again.
    """
    g, c = cfg.grains, cfg.contact
    r = g.mean_radius_m
    width = width_r * r
    r_fix = g.fixed_grain_radius_over_mean * r
    spacing = 2 * r_fix * g.fixed_grain_spacing_over_diameter
    ice = ice_layer(width, 0.0, r_fix, spacing)
    rng = np.random.default_rng(cfg.run.seed)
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
    return system


def downslope_creep_over_r(system: GrainSystem, cfg: SimulationConfig, theta_deg: float,
                           steps: int = 100000) -> float:
    """Tilt gravity by ``theta_deg`` and return the mean downslope displacement of the
    mobile grains over the second half of ``steps``, in units of <r> (the first half lets
    the layer respond to the tilt). A layer that holds creeps < 0.05 <r>."""
    g = cfg.run.g_m_s2
    th = math.radians(theta_deg)
    system.gravity = (g * math.sin(th), -g * math.cos(th))
    mob = system.mobile
    system.run(steps // 2, cfg.run.dt_s)
    moved = np.zeros(int(mob.sum()))
    chunk = max(steps // 20, 1)
    for _ in range(10):              # unwrap the periodic x
        before = system.x[mob].copy()
        system.run(chunk, cfg.run.dt_s)
        d = system.x[mob] - before
        d -= system.box_width_m * np.round(d / system.box_width_m)
        moved += d
    return float(moved.mean() / cfg.grains.mean_radius_m)


def with_seed(cfg: SimulationConfig, seed: int) -> SimulationConfig:
    """``cfg`` with another ``run.seed``."""
    return dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, seed=seed))
