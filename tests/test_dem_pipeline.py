"""The simulate job and CLI: configuration, outputs and their keys, guards, the sweep."""

from __future__ import annotations

import json
import warnings

import pytest
import xarray as xr

from dirtcone.cli import main
from dirtcone.errors import ConfigError, DirtconeWarning
from dirtcone.pipeline.simulate_job import (
    SUMMARY_KEYS,
    attach_cone_model_fit,
    load_simulation_config,
    resolve_config,
    run_simulation_job,
)

# the tiny piles' flank avalanches pass I = 1e-2 (its own test below checks the warning)
pytestmark = pytest.mark.filterwarnings(
    "ignore:the inertial number reached:dirtcone.errors.DirtconeWarning")

TINY = """
preset = "demo"
[pile]
e_t0_over_r = 8.0
R0_over_r = 16.0
build_side_angle_deg = 25.0   # an 8 <r> pile cut at 35 deg avalanches at mu = 0.3
[run]
z_ice_end_m = 0.0015
settle_max_steps = 40000
output_every_updates = 2
n_snapshots = 2
[thermal]
update_every_steps = 500
"""


def test_config_file_overrides_preset_and_names_bad_keys(tmp_path):
    p = tmp_path / "sim.toml"
    p.write_text(TINY)
    cfg = load_simulation_config(p)
    assert cfg.pile.e_t0_over_r == 8.0
    assert cfg.contact.k_n_N_m == pytest.approx(100.0)   # from the demo preset
    bad = tmp_path / "bad.toml"
    bad.write_text('preset = "demo"\n[contact]\nmuu = 0.3\n')
    with pytest.raises(ConfigError, match=r"did you mean 'mu'"):
        load_simulation_config(bad)
    bad.write_text('preset = "dmeo"\n')
    with pytest.raises(ConfigError, match="unknown preset"):
        load_simulation_config(bad)
    bad.write_text('[run]\ndt_s = -1.0\n')
    with pytest.raises(ConfigError, match=r"run.dt_s"):
        load_simulation_config(bad)
    with pytest.raises(ConfigError, match="either"):
        resolve_config(None, preset_name=None)
    cfg = resolve_config(preset_name="paper", mu=0.3, seed=5)
    assert cfg.contact.mu == 0.3 and cfg.run.seed == 5
    assert cfg.run.dt_s == 5e-7 and cfg.contact.gamma_n_N_s_m == 0.01   # Table S-I


def test_implausible_friction_is_warned_about_and_non_finite_refused(tmp_path):
    p = tmp_path / "mu.toml"
    p.write_text('preset = "demo"\n[contact]\nmu = 7.0\n')
    with pytest.warns(DirtconeWarning, match=r"mu = 7 .*contact\.mu"):
        load_simulation_config(p)
    with pytest.warns(DirtconeWarning, match="mu = 2"):
        resolve_config(preset_name="demo", mu=2.0)
    p.write_text('preset = "demo"\n[contact]\nmu = nan\n')
    with pytest.raises(ConfigError, match=r"\[contact\]: mu: must be a finite"):
        load_simulation_config(p)
    with warnings.catch_warnings():
        warnings.simplefilter("error", DirtconeWarning)
        resolve_config(preset_name="demo", mu=1.0)          # plausible: silent


def test_simulate_cli_writes_outputs_with_summary_keys(tmp_path, capsys):
    p = tmp_path / "sim.toml"
    p.write_text(TINY)
    out = tmp_path / "run"
    assert main(["simulate", str(p), "--mu", "0.3", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    for key in SUMMARY_KEYS:
        assert key in summary
    assert summary["n_grains"] > 100 and summary["n_steps"] > 40000
    assert summary["provenance"]["config"]["contact"]["mu"] == 0.3
    assert 10 < summary["theta0_deg"] < 70
    assert summary["z_ice_final_m"] == pytest.approx(0.0015, rel=0.05)
    assert summary["max_inertial_number"] > 0
    fit = summary["cone_model_fit"]          # theta of the cone model fitted to the run
    assert fit is not None and 0.5 < fit["theta_deg"] < 85 and fit["theta_stderr_deg"] > 0
    assert len(fit["H_model_m"]) == len(fit["z_ice_m"]) == 200
    ds = xr.open_dataset(out / "sim.nc")
    assert ds["y_ice"].dims == ("time", "x")
    assert ds["H_m"].attrs["units"] == "m"
    assert "provenance" in ds.attrs
    # the bare ice far away sank by z_ice
    assert float(ds["y_ice"][-1, 0]) == pytest.approx(-summary["z_ice_final_m"], rel=0.02)
    ds.close()
    assert (out / "profiles.png").stat().st_size > 1000
    assert len(list((out / "snapshots").glob("snap_*.png"))) == 2


def test_simulate_refuses_unsafe_time_step_with_clear_error(tmp_path, capsys):
    p = tmp_path / "sim.toml"
    p.write_text(TINY.replace("[run]", "[run]\ndt_s = 2e-5"))
    assert main(["simulate", str(p), "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "exceeds" in err and "force_dt" in err and "--force-dt" in err
    assert not (tmp_path / "x").exists()          # a failed run leaves no empty --out


def test_lammps_pile_preset_runs_and_reports(tmp_path):
    cfg = resolve_config(preset_name="lammps-pile")
    table_cfg = cfg.__class__(scenario="lammps-pile", lammps_steps=2000)
    summary = run_simulation_job(table_cfg, tmp_path / "lp")
    assert summary["n_grains"] == 4000 and summary["n_steps"] == 2000
    assert summary["theta_cone_deg"] is None and summary["A"] is None
    # 2000 steps = 1 ms of free fall from rest: the centre of mass dropped g t^2 / 2
    assert summary["com_height_m"] == pytest.approx(0.01225723 - 0.5 * 10 * 1e-3 ** 2,
                                                    abs=1e-8)


def _sweep_file(tmp_path):
    p = tmp_path / "sweep.toml"
    p.write_text(TINY.replace("n_snapshots = 2", "n_snapshots = 0")
                 + "[sweep]\nmu = [0.3, 0.6]\n")
    return p


def _sweep_records(out):
    return {r["name"]: r for r in json.loads((out / "sweep.json").read_text())["runs"]}


@pytest.fixture(scope="module")
def serial_sweep(tmp_path_factory):
    """The two-run sweep, serial: run once for the tests below (its outputs and the
    reference the 2-worker sweep is compared with)."""
    root = tmp_path_factory.mktemp("sweep")
    p = _sweep_file(root)
    assert main(["sweep", str(p), "--out", str(root / "serial")]) == 0
    return p, root / "serial"


def test_sweep_runs_each_combination_through_the_executor(serial_sweep):
    _, out = serial_sweep
    rec = json.loads((out / "sweep.json").read_text())
    assert [r["ok"] for r in rec["runs"]] == [True, True]
    assert len(list(out.glob("run_*/summary.json"))) == 2
    assert (out / "sweep.csv").read_text().startswith("# ")


def test_sweep_with_two_worker_processes_matches_the_serial_sweep(serial_sweep, tmp_path):
    p, serial_out = serial_sweep
    assert main(["sweep", str(p), "--out", str(tmp_path / "w2"), "--workers", "2"]) == 0
    serial, par = _sweep_records(serial_out), _sweep_records(tmp_path / "w2")
    assert sorted(par) == sorted(serial) and len(par) == 2
    for name, rec in par.items():                 # deterministic: the same numbers
        assert rec["ok"]
        assert rec["theta0_deg"] == serial[name]["theta0_deg"]
        assert rec["com_height_m"] == serial[name]["com_height_m"]
    assert len(list((tmp_path / "w2").glob("run_*/summary.json"))) == 2
    assert (tmp_path / "w2" / "sweep.csv").read_text().startswith("# ")


def test_sweep_on_a_dask_cluster(tmp_path):
    distributed = pytest.importorskip("distributed")
    p = _sweep_file(tmp_path)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=None) as cluster:
        assert main(["sweep", str(p), "--out", str(tmp_path / "dask"), "--scheduler",
                     cluster.scheduler_address]) == 0
    recs = _sweep_records(tmp_path / "dask")
    assert len(recs) == 2 and all(r["ok"] for r in recs.values())
    assert {round(r["theta0_deg"], 6) for r in recs.values()} == {
        round(json.loads(f.read_text())["theta0_deg"], 6)
        for f in (tmp_path / "dask").glob("run_*/summary.json")}


@pytest.mark.parametrize("stop", [False, True])
def test_sweep_records_any_failure_and_stop_on_error_stops_submitting(tmp_path, monkeypatch,
                                                                       stop):
    import dirtcone.pipeline.simulate_job as job

    calls = []

    def fake_job(cfg, out, **kw):
        calls.append(cfg.contact.mu)
        if cfg.contact.mu == 0.3:
            raise RuntimeError("a bug in the run")
        return {"n_grains": 1}

    monkeypatch.setattr(job, "run_simulation_job", fake_job)
    p = tmp_path / "sweep.toml"
    p.write_text('preset = "demo"\n[sweep]\nmu = [0.3, 0.6, 0.9]\n'
                 f"stop_on_error = {'true' if stop else 'false'}\n")
    res = job.run_sweep(p, tmp_path / "sw")
    rec = json.loads((tmp_path / "sw" / "sweep.json").read_text())["runs"]
    assert [r["name"] for r in rec] == [r["name"] for r in res] and len(rec) == 3
    assert not rec[0]["ok"] and "RuntimeError: a bug in the run" in rec[0]["error"]
    if stop:
        assert calls == [0.3]                        # the serial executor ran no other
        assert [r["ok"] for r in rec[1:]] == [False, False]
        assert all("not run: stop_on_error" in r["error"] for r in rec[1:])
    else:
        assert calls == [0.3, 0.6, 0.9]
        assert [r["ok"] for r in rec[1:]] == [True, True]


def test_cone_model_link_stores_a_fit():
    s = attach_cone_model_fit({"A": 0.6}, {"theta_deg": 26.0, "H_model_m": [0.0, 1e-3]})
    assert s["cone_model_fit"] == {"theta_deg": 26.0, "H_model_m": [0.0, 1e-3]}


@pytest.mark.shared
def test_paper_preset_is_table_s1(shared_dir):
    import tomllib

    from dirtcone.model.dem.simulation import paper_preset

    sim = tomllib.loads((shared_dir / "reference" / "paper_values.toml").read_text())[
        "simulation"]
    cfg = paper_preset(table_s1=True)
    assert cfg.grains.mean_radius_m == sim["mean_radius_m"]
    assert cfg.grains.polydispersity == sim["polydispersity"]
    assert cfg.grains.area_density_kg_m2 == sim["area_density_kg_m2"]
    assert cfg.grains.fixed_grain_radius_over_mean == sim["fixed_grain_radius_over_mean"]
    assert cfg.run.dt_s == sim["dt_s"] and cfg.run.v_ice_m_s == sim["v_ice_m_s"]
    assert cfg.run.g_m_s2 == sim["g_m_s2"]
    assert cfg.contact.k_n_N_m == sim["k_n_N_m"]
    assert cfg.contact.k_t_over_k_n == sim["k_t_over_k_n"]
    assert cfg.contact.gamma_n_N_s_m == sim["gamma_N_s_m"]
    assert cfg.contact.mu in sim["mu"]
    assert cfg.contact.dimer_cohesion_N == sim["dimer_cohesion_N"]
    assert cfg.contact.dimer_rotational_spring_N_m_rad == sim[
        "dimer_rotational_spring_N_m_rad"]
    assert cfg.thermal.update_every_steps == sim["thermal_update_every_steps"]
    assert cfg.thermal.lambda_W_mK == sim["lambda_eff_W_mK"]
    assert cfg.thermal.h_eff_W_m2K == sim["h_eff_W_m2K"]
    assert cfg.thermal.T_air_C == sim["T_air_C"]
    lo, hi = sim["e_t0_over_r"]
    assert lo <= cfg.pile.e_t0_over_r <= hi
    lo, hi = sim["R0_over_r"]
    assert lo <= cfg.pile.R0_over_r <= hi


def test_paper_preset_is_table_s1_with_the_chosen_speedups():
    import dataclasses

    from dirtcone.model.dem.config import PAPER_SPEEDUPS, paper_preset, with_speedups

    for mu in (0.3, 0.6):
        assert paper_preset(mu) == with_speedups(paper_preset(mu, table_s1=True),
                                                 **PAPER_SPEEDUPS)
    base = paper_preset(table_s1=True)
    fast = with_speedups(base, v_ice_speedup=10, stiffness_scale=0.1)
    # the ice moves as far per heat update; the same steps per contact period
    per_update = (fast.run.v_ice_m_s * fast.run.dt_s * fast.thermal.update_every_steps)
    assert per_update == pytest.approx(base.run.v_ice_m_s * base.run.dt_s
                                       * base.thermal.update_every_steps, rel=1e-4)
    assert fast.contact.k_n_N_m * fast.run.dt_s ** 2 == pytest.approx(
        base.contact.k_n_N_m * base.run.dt_s ** 2)
    assert dataclasses.replace(fast, contact=base.contact, run=base.run,
                               thermal=base.thermal) == base


def test_paper_preset_at_low_friction_is_cut_at_an_angle_its_pile_holds():
    assert resolve_config(preset_name="paper").pile.build_side_angle_deg == 35.0
    low = resolve_config(preset_name="paper", mu=0.3)
    assert low.contact.mu == 0.3 and low.pile.build_side_angle_deg == 30.0
    assert resolve_config(preset_name="demo").pile.build_side_angle_deg == 35.0
    assert resolve_config(preset_name="demo", mu=0.3).pile.build_side_angle_deg == 30.0


def test_cone_model_gets_the_settled_piles_measured_volume():
    """The fit's V0 is the area between the ice line and the grain top after settling (a
    trapezoid here: base 2 R, top 2 (R - e/tan 30 deg)), and its foot the measured one."""
    import math

    import numpy as np

    from dirtcone.model.dem.simulation import SimulationResult, demo_preset
    from dirtcone.pipeline.simulate_job import cone_model_fit_inputs

    x = np.linspace(-0.03, 0.03, 6001)
    R, e = 0.012, 0.005
    top = np.clip(np.minimum(e, (R - np.abs(x)) * math.tan(math.radians(30))), 0, None)
    res = SimulationResult(config=demo_preset(), x_m=x, y_ice_m=[np.zeros_like(x)],
                           y_top_m=[top])
    d = cone_model_fit_inputs(res)
    assert d["V0_m2"] == pytest.approx((2 * R - e / math.tan(math.radians(30))) * e, rel=1e-4)
    # the foot where the layer is thicker than 5 % of e: R - 0.05 e / tan 30
    assert d["R0_measured_m"] == pytest.approx(R - 0.05 * e / math.tan(math.radians(30)),
                                               abs=2e-5)


def test_a_cut_that_avalanches_is_flagged_and_warned_about():
    import dataclasses

    from dirtcone.model.dem.simulation import demo_preset, run_cone

    cfg = demo_preset(0.3)
    cfg = dataclasses.replace(
        cfg, pile=dataclasses.replace(cfg.pile, e_t0_over_r=12.0, R0_over_r=24.0,
                                      build_side_angle_deg=80.0),
        run=dataclasses.replace(cfg.run, z_ice_end_m=0.0, settle_max_steps=100000))
    with pytest.warns(DirtconeWarning, match="cut at 80 deg, avalanched to theta0"):
        res = run_cone(cfg)
    assert res.pile_avalanched and res.theta0_deg < 75.0


def test_inertial_number_is_the_shear_rate_relative_to_the_sinking_ice():
    import math

    import numpy as np

    from dirtcone.model.dem.engine import ContactLaw, GrainSystem, disk_mass_kg
    from dirtcone.model.dem.simulation import inertial_number

    r, e, g, width = 2.5e-4, 5e-3, 10.0, 0.02
    rng = np.random.default_rng(0)
    n = 400
    x, y = rng.uniform(0, width, n), rng.uniform(0, e, n)
    rad = np.full(n, r)
    s = GrainSystem(x, y, rad, disk_mass_kg(rad, 2.0), ContactLaw(k_n_N_m=1e3,
                    k_t_N_m=285.0, mu=0.6), box_width_m=width)
    xg = np.linspace(0, width, 41)[:-1]
    v_c = 5e-3 * (1 + 0.5 * np.sin(2 * np.pi * xg / width))   # the ice melts unevenly
    sink = -np.interp(x, xg, v_c, period=width)
    scale = 2 * r / math.sqrt(0.8 * g * e)
    # the cover sinking rigidly with the ice under it does not shear: I = 0
    s.vy[:] = sink
    s.vx[:] = 0.0
    assert inertial_number(s, e, g, r, ice_line=(xg, v_c, width)) < 1e-12
    assert inertial_number(s, e, g, r) > 0.5 * 5e-3 / e * scale      # the old estimate
    # a simple shear vx = gdot (y - y_base) on top of the sinking: rms = gdot e / sqrt 3
    gdot = 0.2
    s.vx[:] = gdot * y
    expect = gdot * math.sqrt(np.mean(y ** 2)) / e * scale
    assert inertial_number(s, e, g, r, ice_line=(xg, v_c, width)) == pytest.approx(
        expect, rel=1e-9)
    assert expect == pytest.approx(gdot / math.sqrt(3) * scale, rel=0.1)


def test_inertial_number_above_the_limit_warns_and_is_flagged(tmp_path, monkeypatch):
    import dirtcone.model.dem.simulation as sim

    p = tmp_path / "tiny.toml"
    p.write_text(TINY)
    cfg = load_simulation_config(p)
    monkeypatch.setattr(sim, "MAX_QUASI_STATIC_INERTIAL", 1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error", DirtconeWarning)
        res = sim.run_cone(cfg)                                  # below the limit: silent
    assert not res.inertial_number_exceeded
    # tracked after every heat update, not only at the outputs (every 2nd update here)
    assert res.max_inertial_number >= max(res.series["inertial_number"][1:])
    assert 0 < res.max_inertial_z_ice_m <= res.series["z_ice_m"][-1]
    monkeypatch.setattr(sim, "MAX_QUASI_STATIC_INERTIAL", 0.5 * res.max_inertial_number)
    with pytest.warns(DirtconeWarning, match="inertial number reached"):
        res2 = sim.run_cone(cfg)
    assert res2.inertial_number_exceeded
    assert res2.max_inertial_number == res.max_inertial_number   # deterministic
