"""Long DEM runs: the pile's repose angle against mu, and a cone grown by the demo preset.

The paper's numbers (suppl., friction study): theta0 = 31 +- 2 deg at mu = 0.3 and
36 +- 2 deg at mu = 0.6; cone angle 19 +- 2 and 26 +- 2 deg; A = 0.6 +- 0.1. Measured here
(docs/simulator.md, benchmarks/bench_dem_repose.py): a 40 <r> pile of our dimers cut at
35 deg (the default) holds its sides near the angle it was cut at, 30.1 deg at mu = 0.3
(seeds 1-3: 27.5-30.1) and 32.9 deg at 0.6 (seeds 1-3: 30.2-32.9); cut at 60 deg it
avalanches down to a run-out angle 8-10 deg lower, 21.4 and 26.6 deg (seed 1). The demo
cone at mu = 0.6 (seeds 1-3, 35 deg cut): theta = 29.7, 27.8, 25.0 deg, A = 0.64, 0.72,
0.53, H / delta = 2.46, 2.27, 2.45 at z_ice = 40 mm, below its theta0 (33.5, 36.1, 32.1
deg); at mu = 0.3 (30 deg cut, seeds 1-3): theta = 22.9, 24.2, 22.1 deg, A = 0.57,
0.51, 0.54. The tests assert these measured values within their seed scatter (so that a
regression shows), the ordering, the cone-regime behaviour, and print the numbers.

The repose angles of 40 <r> piles at mu = 0.3 and 0.6, cut at 35 and 60 deg (four settles
of 200,000 steps: 18 min of the suite on a loaded 2-core machine) are a benchmark, not a
test: ``python benchmarks/bench_dem_repose.py --mu 0.3 0.6 --build-angle 35 60`` prints
them. The behaviour they showed stays tested at 20 <r> in ``test_dem_protocols.py`` (a cut
held, a steep cut avalanching, the held side angle growing with friction).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from dirtcone.errors import DirtconeWarning
from dirtcone.model.dem.simulation import demo_preset, run_cone
from dirtcone.pipeline.simulate_job import fit_cone_model_to_simulation, summarize

pytestmark = pytest.mark.slow


def test_demo_preset_grows_a_cone():
    cfg = demo_preset(0.6)
    # flank avalanches pass I = 1e-2 (seed 1: 2.4e-2 at z_ice = 8.75 mm with the serial
    # kernel before the parallel one, 2.1e-2 at 31.4 mm after it: its round-off makes the
    # chaotic pile another realisation, issue #15): the run says so
    with pytest.warns(DirtconeWarning, match="inertial number reached"):
        res = run_cone(cfg)
    s = summarize(res)
    assert s["inertial_number_exceeded"]
    assert 1.5e-2 < s["max_inertial_number"] < 3.5e-2
    # the creep between avalanches is quasi-static (seed 1: median 4.4e-4)
    assert np.median(res.series["inertial_number"][1:]) < 2e-3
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
    # seed 1 within the scatter of seeds 1-3 (theta 25.0-29.7 deg, A 0.53-0.72,
    # H / delta 2.27-2.46), and the cone angle below the pile's side angle (paper: 5-10
    # deg below; seeds 1-3: 3.8, 8.3, 7.1 deg)
    assert math.isfinite(s["theta_cone_deg"])
    assert s["theta_cone_deg"] == pytest.approx(27.5, abs=3.5)
    assert s["A"] == pytest.approx(0.63, abs=0.1)
    delta = cfg.thermal.lambda_W_mK / cfg.thermal.h_eff_W_m2K
    assert H[-1] / delta == pytest.approx(2.39, rel=0.06)
    assert s["theta_cone_deg"] < s["theta0_deg"] - 2
    # the cone model fitted to H(z_ice) and e_t(h) with the measured V0 recovers the
    # measured cone angle within the fit's own error bar (2 sigma, at least 3 deg): the
    # pile is chaotic, and round-off (another numpy or numba release) makes it another
    # realisation (seed 1: 29.2 against 29.7 deg when this was written; 26.7 +- 5.6
    # against 30.6 deg with numpy 2.4.6 and numba 0.68.1, also on the code of a4c1f7d)
    fit = fit_cone_model_to_simulation(res, s)
    print(f"cone model fit: theta {fit['theta_deg']:.1f} +- {fit['theta_stderr_deg']:.1f} deg")
    assert math.isfinite(fit["theta_stderr_deg"]) and fit["theta_stderr_deg"] < 8.0
    assert fit["theta_deg"] == pytest.approx(
        s["theta_cone_deg"], abs=max(3.0, 2 * fit["theta_stderr_deg"]))
    # the run stayed numerically sane; the 35 deg cut held (foot within 10 % of R0)
    assert s["kinetic_energy_J"] < 1e-6
    assert not s["pile_avalanched"]
    assert s["R0_measured_m"] == pytest.approx(cfg.pile.R0_over_r * cfg.grains.mean_radius_m,
                                               rel=0.05)   # seed 1: 40.5 <r> of 40


def test_demo_preset_at_low_friction_grows_a_lower_cone():
    """mu = 0.3, cut at 30 deg, seed 1 (measured: theta0 24.8 deg, foot 39.5 <r> of R0 =
    40 <r>, cone 22.9 deg, A 0.57, H / delta 2.15, max I 3.1e-2; seeds 1-3: theta0 24.8,
    26.6, 28.0, cone 22.9, 24.2, 22.1, A 0.57, 0.51, 0.54, H / delta 2.15, 2.30, 2.27;
    paper: cone 19 +- 2, A 0.6 +- 0.1)."""
    cfg = demo_preset(0.3)
    assert cfg.pile.build_side_angle_deg == 30.0
    with pytest.warns(DirtconeWarning, match="inertial number reached"):   # seed 1: 3.1e-2
        res = run_cone(cfg)
    s = summarize(res)
    assert np.median(res.series["inertial_number"][1:]) < 1e-2    # seed 1: 2.1e-3
    delta = cfg.thermal.lambda_W_mK / cfg.thermal.h_eff_W_m2K
    r = cfg.grains.mean_radius_m
    print(f"\ndemo mu 0.3: theta0 {s['theta0_deg']:.1f} deg, foot {res.R0_measured_m / r:.1f} "
          f"<r>, cone {s['theta_cone_deg']:.1f} deg (paper 19 +- 2), A {s['A']:.2f} (paper "
          f"0.6 +- 0.1), H / delta {s['H_final_m'] / delta:.2f}, max I "
          f"{s['max_inertial_number']:.1e}, {s['wall_s']:.0f} s")
    assert not s["pile_avalanched"]
    assert s["R0_measured_m"] == pytest.approx(40 * r, rel=0.05)
    assert s["theta0_deg"] == pytest.approx(26.5, abs=2.5)       # seeds 24.8-28.0
    assert s["theta_cone_deg"] == pytest.approx(23.0, abs=1.5)   # seeds 22.1-24.2
    assert s["A"] == pytest.approx(0.54, abs=0.08)   # seeds 0.51-0.57; new seed 1: 0.61
    # seeds 1-3 2.15-2.30 with the serial kernel before issue #15; seed 1 with the
    # parallel kernel (another realisation: its forces differ from the old kernel's by
    # round-off, 1e-32 N after one step) 2.09
    assert s["H_final_m"] / delta == pytest.approx(2.2, rel=0.07)
    assert s["theta_cone_deg"] < s["theta0_deg"]
    # lower friction, lower cone than the mu = 0.6 demo's seeds (25.0-29.7 deg)
    assert s["theta_cone_deg"] < 25.0
