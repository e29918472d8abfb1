"""`dirtcone run` with the optional ``[simulation]`` table: the 2D simulator beside a site."""

from __future__ import annotations

import html
import json

import numpy as np
import pytest

from dirtcone.errors import ConfigError
from dirtcone.pipeline.run import run_sites
from dirtcone.pipeline.site import load_site_file

# the tiny pile passes the simulator's inertial-number limit (a DirtconeWarning since the
# DEM review's finding 1; tests/test_dem_pipeline.py checks that warning)
pytestmark = pytest.mark.filterwarnings(
    "ignore:the inertial number reached:dirtcone.errors.DirtconeWarning")

LAB = """
[site]
name = "lab-sim"
[lab]
observations = "lab.csv"
[model]
geometry = "2d"
theta0_deg = 36.0
A = 0.6
delta_m = 0.0108
fit = "theta"
[[cones]]
name = "pile"
[cones.model]
R0_m = 0.064
e_t0_m = 0.012
"""

TINY_SIMULATION = """
[simulation]
preset = "demo"
[simulation.pile]
e_t0_over_r = 8.0
R0_over_r = 16.0
build_side_angle_deg = 25.0   # an 8 <r> pile cut at 35 deg avalanches
[simulation.run]
z_ice_end_m = 0.0015
settle_max_steps = 40000
output_every_updates = 2
[simulation.thermal]
update_every_steps = 500
"""


def _lab_site(folder, simulation: str):
    from dirtcone.model.cone import ConeParameters, cone_curve

    p = ConeParameters(geometry="2d", R0_m=0.064, e_t0_m=0.012, theta0_deg=36.0,
                       theta_deg=23.5, A=0.6, delta_m=0.0108)
    c = cone_curve(p, np.linspace(0, 0.08, 25))
    lines = ["z_ice_m,H_m,h_m,e_t_m"] + [f"{z},{H},{h},{e}" for z, H, h, e in
                                          zip(c.z_ice_m, c.H_m, c.h_m, c.e_t_m, strict=True)]
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "lab.csv").write_text("\n".join(lines) + "\n")
    (folder / "site.toml").write_text(LAB + simulation)
    return folder / "site.toml"


def test_a_site_with_a_simulation_runs_it_and_reports_it(tmp_path):
    site = _lab_site(tmp_path / "s", TINY_SIMULATION)
    result = run_sites([site], tmp_path / "out", quiet=True)
    assert result.ok, result.failed
    sim = tmp_path / "out" / "simulation"
    summary = json.loads((sim / "summary.json").read_text())
    assert summary["n_grains"] > 0 and summary["z_ice_final_m"] >= 0.0015 * 0.99
    assert (sim / "sim.nc").is_file() and (sim / "profiles.png").is_file()
    report = html.unescape((tmp_path / "out" / "report.html").read_text())
    assert "Simulation" in report and "particle-steps per second" in report
    status = {r.stage: r.status for r in result.results}
    assert status == {"lab": "done", "simulate": "done", "report": "done"}
    again = run_sites([site], tmp_path / "out", resume=True, quiet=True)
    assert {r.stage: r.status for r in again.results}["simulate"] == "cached"


def test_simulation_table_errors_are_named_on_load(tmp_path):
    site = _lab_site(tmp_path / "a", TINY_SIMULATION.replace("[simulation.thermal]\n",
                                                             "[simulation.thermal]\nupdat = 3\n"))
    with pytest.raises(ConfigError, match=r"\[simulation\].*unknown key 'updat'"):
        load_site_file(site)
    site = _lab_site(tmp_path / "b", '[simulation]\nconfig = "sim.toml"\n')
    with pytest.raises(FileNotFoundError, match=r"\[simulation\] config not found.*sim\.toml"):
        load_site_file(site)
    site = _lab_site(tmp_path / "c", '[simulation]\npreset = "demo"\nmax_wall_s = -1\n')
    with pytest.raises(ConfigError, match="max_wall_s must be a positive"):
        load_site_file(site)


def test_a_failed_simulation_does_not_stop_the_site(tmp_path):
    # a time step far above the stability guard: the simulator refuses it at the start
    site = _lab_site(tmp_path / "s", TINY_SIMULATION.replace(
        "[simulation.run]\n", "[simulation.run]\ndt_s = 2e-5\n"))
    result = run_sites([site], tmp_path / "out", quiet=True)
    assert set(result.failed) == {"simulate[lab-sim]"}
    assert (tmp_path / "out" / "cones_summary.json").is_file()
    report = html.unescape((tmp_path / "out" / "report.html").read_text())
    assert "stage simulate[lab-sim]" in report
