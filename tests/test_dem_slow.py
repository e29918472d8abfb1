"""Long DEM runs: the pile's repose angle against mu, and a cone grown by the demo preset.

The paper's numbers (suppl., friction study): theta0 = 31 +- 2 deg at mu = 0.3 and
36 +- 2 deg at mu = 0.6; cone angle 19 +- 2 and 26 +- 2 deg; A = 0.6 +- 0.1. Measured here
(see docs/simulator.md for the discussion): the repose angle of our dimer piles, built by
cutting a dense bed at 60 deg and letting it avalanche, is 21.4 and 26.6 deg at
e_t0 = 40 <r> for seed 1 (seeds 1-3: 21.2-24.3 and 25.1-26.7 deg; lower than the paper's
by ~10 deg; the paper does not give its protocol or the dimers' exact geometry), and it
grows with mu as it should. The demo cone at mu = 0.6 (seeds 1-3): theta = 28.7, 32.9,
29.9 deg, A = 0.67, 0.64, 0.66, H / delta = 2.78, 2.82, 2.71 at z_ice = 40 mm. The tests
assert these measured values within their seed scatter (so that a regression shows), the
ordering, the cone-regime behaviour, and print the numbers.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from dirtcone.model.dem.profiles import grid_for, layer_profiles, pile_side_angle_deg
from dirtcone.model.dem.simulation import _settle, build_cone_system, demo_preset, run_cone
from dirtcone.pipeline.simulate_job import summarize

pytestmark = pytest.mark.slow


def _repose(mu: float, size_r: float = 40.0) -> float:
    cfg = demo_preset(mu)
    cfg = dataclasses.replace(cfg, pile=dataclasses.replace(
        cfg.pile, e_t0_over_r=size_r, R0_over_r=2 * size_r, domain_width_over_R0=3.0))
    system, width, _ = build_cone_system(cfg)
    _settle(system, cfg, 200000)
    r = cfg.grains.mean_radius_m
    xg = grid_for(width, r / 2)
    yi, yt = layer_profiles(xg, system.x, system.y, system.r, system.mobile, width_m=width,
                            mean_radius_m=r)
    return pile_side_angle_deg(xg, yi, yt)


def test_repose_angle_grows_with_friction():
    low, high = _repose(0.3), _repose(0.6)
    print(f"\nrepose angle: mu 0.3 -> {low:.1f} deg (paper 31 +- 2), "
          f"mu 0.6 -> {high:.1f} deg (paper 36 +- 2)")
    assert low == pytest.approx(21.4, abs=3.0)       # seed scatter 21.2-24.3 deg
    assert high == pytest.approx(26.6, abs=2.0)      # seed scatter 25.1-26.7 deg
    assert high > low + 2


def test_demo_preset_grows_a_cone():
    cfg = demo_preset(0.6)
    res = run_cone(cfg)
    s = summarize(res)
    z = np.asarray(res.series["z_ice_m"])
    H = np.asarray(res.series["H_m"])
    et = np.asarray(res.series["e_t_m"])
    print(f"\ndemo mu 0.6: theta0 {s['theta0_deg']:.1f} deg, cone {s['theta_cone_deg']:.1f} "
          f"deg (paper 26 +- 2), A {s['A']:.2f} (paper 0.6 +- 0.1), H {H[-1] * 1e3:.1f} mm, "
          f"e_t {et[1] * 1e3:.2f} -> {et[-1] * 1e3:.2f} mm, max I "
          f"{s['max_inertial_number']:.1e}, {s['wall_s']:.0f} s")
    # the ice under the pile is protected: the structure rises above the bare ice
    assert H[-1] > 2 * H[1]
    # growth slows down once the cone forms (dH/dz_ice falls)
    n = z.size
    early = np.polyfit(z[1:n // 4], H[1:n // 4], 1)[0]
    late = np.polyfit(z[3 * n // 4:], H[3 * n // 4:], 1)[0]
    assert late < early
    # the cover thins at the top, and the flank angle is a cone's
    assert et[-1] < 0.9 * et[1]
    # seed 1 within the scatter of seeds 1-3 (theta 28.7-32.9 deg, A 0.64-0.67,
    # H / delta 2.71-2.82)
    assert math.isfinite(s["theta_cone_deg"])
    assert s["theta_cone_deg"] == pytest.approx(30.5, abs=2.5)
    assert s["A"] == pytest.approx(0.66, abs=0.05)
    delta = cfg.thermal.lambda_W_mK / cfg.thermal.h_eff_W_m2K
    assert H[-1] / delta == pytest.approx(2.77, rel=0.05)
    # the run stayed numerically sane
    assert s["kinetic_energy_J"] < 1e-6
