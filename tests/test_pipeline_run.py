"""`dirtcone run`: stages, outputs and their contracts, resume, failures, lab sites, Dask."""

from __future__ import annotations

import contextlib
import csv
import json
import re
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from dirtcone.cli import main
from dirtcone.errors import ConfigError, InputNotFoundError
from dirtcone.pipeline.run import run_sites
from dirtcone.pipeline.site import load_site_file

REPO = Path(__file__).resolve().parents[1]
TL = REPO / "sample_data" / "timelapse_demo"
AWS = REPO / "sample_data" / "aws_demo"

MODEL = """
[model]
geometry = "3d"
theta_deg = 49.0
theta0_deg = 55.0
A = 0.6
alpha_dirt = 0.20
lambda_W_mK = 0.73
fit = "f"
band_samples = 40

[melt]
model = "constant-T"
bootstrap = 20
"""


def make_field_site(folder: Path, name: str = "demo", n_frames: int = 14,
                    cone_model: str = 'R0_m = 0.24\ne_t0_m = 0.045\nV0_m3 = 0.007\n') -> Path:
    """A small field site: demo frames, the demo station, and a cone model per cone."""
    folder.mkdir(parents=True)
    (folder / "frames").mkdir()
    for p in sorted((TL / "frames").iterdir())[:n_frames]:
        shutil.copy(p, folder / "frames" / p.name)
    shutil.copy(AWS / "station.dat", folder / "station.dat")
    aws = (AWS / "site.toml").read_text().replace('name = "aws_demo"', f'name = "{name}"')
    tl = (TL / "site.toml").read_text()
    tl = re.sub(r'(right_base_px = \[[^\]]*\]\n)',
                r'\1[cones.model]\n' + cone_model.replace('\\', r'\\') +
                '[cones.model.sigma]\nV0_m3 = 0.001\n', tl)
    site = folder / "site.toml"
    site.write_text(aws + "\n" + tl + MODEL)
    return site


@pytest.fixture(scope="module")
def field_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("field")
    site = make_field_site(root / "site")
    out = root / "out"
    return site, out, run_sites([site], out, quiet=True)


def test_field_run_writes_every_output_with_its_contract(field_run):
    site, out, result = field_run
    assert result.ok, result.failed
    for name in ("report.html", "tracks.csv", "stabilization.csv", "aws.nc", "melt_fit.json",
                 "cones.csv", "cones_summary.json", "provenance.json"):
        assert (out / name).is_file(), name
    with open(out / "cones.csv") as fh:
        lines = fh.read().splitlines()
    comments = [line for line in lines if line.startswith("# ")]
    assert any(c.startswith("# inputs_sha256") for c in comments)       # provenance lines
    header = next(csv.reader([lines[len(comments)]]))
    assert header[:6] == ["z_ice_m", "h_m", "e_t_m", "H_m", "regime", "cone"]
    tracks = [line for line in (out / "tracks.csv").read_text().splitlines()
              if not line.startswith("#")]
    assert tracks[0].split(",")[:3] == ["time", "frame", "cone"]
    fit = json.loads((out / "melt_fit.json").read_text())
    for key in ("model", "params", "correlation", "rmse_m", "cv_rmse_m", "aic", "bic",
                "n_obs", "TF_mm_we_per_day_K", "phi_tilde_mean", "warnings", "candidates"):
        assert key in fit
    cones = json.loads((out / "cones_summary.json").read_text())
    assert set(cones["cones"]) == {"cone-1", "cone-2"} and cones["errors"] == {}
    assert cones["from_melt_fit"]["delta_m"] == pytest.approx(
        0.73 / fit["h_eff_mean_W_m2K"]["value"])
    # the 1D-heat evidence is computed (and cached) by the cones stage, not the report
    assert all(0.5 < c["heat_2d_over_1d_centre"] < 1.5 for c in cones["cones"].values())
    summary_inputs = cones["provenance"]["inputs_sha256"]
    assert {Path(p).name for p in summary_inputs} == {"site.toml", "melt_fit.json",
                                                      "tracks.csv"}
    assert "aws.nc" in {Path(p).name for p in fit["provenance"]["inputs_sha256"]}
    prov = json.loads((out / "provenance.json").read_text())
    assert prov["version"] and str(site) in prov["inputs_sha256"]
    assert set(prov["timings_s"]["demo"]) == {"track", "weather", "melt", "cone cone-1",
                                              "cone cone-2", "cones", "report"}
    # every input hashed, the frames included, per stage and for the run
    frames = sorted(p.name for p in (site.parent / "frames").iterdir())
    track_inputs = prov["stages"]["track[demo]"]["inputs_sha256"]
    assert sorted(Path(p).name for p in track_inputs) == frames
    assert {"station.dat", frames[0]} <= {Path(p).name for p in prov["inputs_sha256"]}
    # the resolved configuration: defaults included
    resolved = prov["sites"]["demo"]["resolved_config"]
    assert resolved["melt"] == {"model": "constant-T", "ablation": None, "bootstrap": 20,
                                "seed": 0, "ablation_column": None, "ablation_sensor": "sonic",
                                "reset_threshold_m": 0.15, "max_reset_gap_hours": 6.0}
    assert resolved["model"]["n_points"] == 301 and resolved["model"]["band_samples"] == 40
    assert "max_fill_gap_minutes" in resolved["weather"]["qc"]
    assert prov["interrupted"] is False and prov["failed"] == {}
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") >= 5
    for title in ("Cone height against ice lowering and time", "Ice lowering and the melt fit",
                  "Station series at the site", "The setup on the reference frame",
                  "Each cone in the first, middle, last and lowest-quality frame",
                  "Registration of each frame to the reference", "Why this model",
                  "Time spent", "2D/1D flux at centre",
                  "frames good / total", "total ice lowering", "station to site",
                  "image scale", 'href="tracks.csv"', 'href="#warnings"'):
        assert title in html
    assert (out / "qa" / "setup.png").is_file()
    assert list((out / "logs").glob("run-*.log"))


def test_resume_skips_current_stages_and_keeps_outputs(field_run):
    site, out, _ = field_run
    before = (out / "cones.csv").read_bytes()
    result = run_sites([site], out, resume=True, quiet=True)
    status = {f"{r.stage}[{r.entity}]": r.status for r in result.results}
    assert status == {"track[demo]": "cached", "weather[demo]": "cached",
                      "melt[demo]": "cached", "cone[demo/cone-1]": "cached",
                      "cone[demo/cone-2]": "cached", "cones[demo]": "cached",
                      "report[demo]": "done"}
    assert (out / "cones.csv").read_bytes() == before
    # a cached stage keeps the seconds of the run that made it, and says so
    track = next(r for r in result.results if r.stage == "track")
    assert track.seconds > 0.1
    html = (out / "report.html").read_text()
    assert re.search(r"<td>track</td>\s*<td>[0-9.]+ \(cached\)</td>", html)


def test_resume_notices_a_lost_qa_figure(field_run, tmp_path):
    site, out, _ = field_run
    copy = tmp_path / "out"
    shutil.copytree(out, copy)
    _retarget(copy, out)
    (copy / "qa" / "contact_sheet.png").unlink()
    result = run_sites([site], copy, resume=True, quiet=True)
    status = {r.stage: r.status for r in result.results}
    assert status["track"] == "done" and (copy / "qa" / "contact_sheet.png").is_file()
    assert "Contact sheet" in (copy / "report.html").read_text()


def _retarget(copy: Path, original: Path) -> None:
    """A copied DIR's manifests name the original's files: point them at the copy."""
    for m in (copy / ".dirtcone" / "cache").glob("*.json"):
        m.write_text(m.read_text().replace(str(original), str(copy)))


@contextlib.contextmanager
def _edited_field_run(field_run, dest: Path):
    """The module's field run for a test that edits its site and resumes in its DIR,
    without paying for a first run: yields ``(site file, DIR)``, and afterwards puts the
    site folder and DIR back as they were (copies with their times, made before), so
    that the fixture stays as it was for the other tests."""
    site, out, result = field_run
    assert result.ok, result.failed
    saved = {folder: dest / "saved" / name
             for folder, name in ((site.parent, "site"), (out, "out"))}
    for folder, copy in saved.items():
        shutil.copytree(folder, copy, symlinks=True)
    try:
        yield site, out
    finally:
        for folder, copy in saved.items():
            shutil.rmtree(folder)
            shutil.copytree(copy, folder, symlinks=True)


def test_a_failing_site_is_reported_and_the_other_goes_on(tmp_path):
    good = make_field_site(tmp_path / "good", name="good", n_frames=8)
    bad = make_field_site(tmp_path / "bad", name="bad", n_frames=8)
    (tmp_path / "bad" / "station.dat").write_text("")           # an empty station log
    result = run_sites([good, bad], tmp_path / "out", quiet=True)
    assert "weather[bad]" in result.failed and "empty" in result.failed["weather[bad]"]
    assert not any(k.endswith("[good]") for k in result.failed)
    assert (tmp_path / "out" / "good" / "report.html").is_file()
    html = (tmp_path / "out" / "bad" / "report.html").read_text()
    assert "stage weather[bad]" in html                           # the report says so
    assert not (tmp_path / "out" / "bad" / "melt_fit.json").exists()


def test_a_failing_cone_is_reported_and_the_others_go_on(tmp_path):
    site = make_field_site(tmp_path / "s", n_frames=8,
                           cone_model='R0_m = 0.24\ne_t0_m = 0.045\nV0_m3 = 0.007\n')
    text = site.read_text().replace("V0_m3 = 0.007\n", "V0_m3 = 1e-9\n", 1)
    site.write_text(text)
    rc = main(["run", str(site), "--out", str(tmp_path / "out"), "--quiet"])
    assert rc == 1                                      # something failed: exit code 1
    cones = json.loads((tmp_path / "out" / "cones_summary.json").read_text())
    assert re.search("too little dirt|no solution", cones["errors"]["cone-1"])
    assert "V0_m3 = 1e-09" in cones["errors"]["cone-1"]       # the input to check
    assert "cone-2" in cones["cones"]
    prov = json.loads((tmp_path / "out" / "provenance.json").read_text())
    assert list(prov["failed"]) == ["cones[demo/cone-1]"]
    assert "V0_m3" in prov["failed"]["cones[demo/cone-1]"]
    again = run_sites([site], tmp_path / "out", resume=True, quiet=True)
    assert not again.ok and list(again.failed) == ["cones[demo/cone-1]"]   # cached, too


def test_site_file_errors_name_the_key_and_the_path(tmp_path):
    site = make_field_site(tmp_path / "s", n_frames=2)
    text = site.read_text()
    site.write_text(text.replace("[melt]", "[melts]"))
    with pytest.raises(ConfigError, match=r"unknown table \[melts\]; did you mean \[melt\]"):
        load_site_file(site)
    site.write_text(text.replace("lambda_W_mK", "lamda_W_mK"))
    with pytest.raises(ConfigError, match="unknown key 'lamda_W_mK'; did you mean "
                                          "'lambda_W_mK'"):
        load_site_file(site)
    # [weather] and [camera] are checked on load, before any stage runs
    site.write_text(text.replace("lapse_rate_K_per_km", "lapse_rate_K_per_kmm"))
    with pytest.raises(ConfigError, match=r"\[weather\].*lapse_rate_K_per_kmm.*did you mean"):
        load_site_file(site)
    site.write_text(text)
    (tmp_path / "s" / "station.dat").rename(tmp_path / "s" / "station.bak")
    with pytest.raises(InputNotFoundError, match=r"\[weather\] file.*station\.dat"):
        load_site_file(site)
    (tmp_path / "s" / "station.bak").rename(tmp_path / "s" / "station.dat")
    shutil.rmtree(tmp_path / "s" / "frames")
    rc = main(["run", str(site), "--out", str(tmp_path / "o"), "--quiet"])
    assert rc == 2 and not (tmp_path / "o").exists()      # refused before any work
    with pytest.raises(InputNotFoundError, match=r"nope\.toml"):
        run_sites([tmp_path / "nope.toml"], tmp_path / "o2")
    with pytest.raises(ConfigError, match="is a folder: give its site file"):
        load_site_file(tmp_path / "s")


def test_lab_site_fits_theta(tmp_path):
    from dirtcone.model.cone import ConeParameters, cone_curve

    p = ConeParameters(geometry="3d", R0_m=0.064, e_t0_m=0.012, theta0_deg=36.0,
                       theta_deg=23.5, A=0.6, delta_m=0.0108)
    c = cone_curve(p, np.linspace(0, 0.08, 25))
    rng = np.random.default_rng(3)
    lines = ["z_ice_m,H_m,h_m,e_t_m"] + [
        f"{z},{H + rng.normal(0, 3e-4)},{h},{e + rng.normal(0, 2e-4)}"
        for z, H, h, e in zip(c.z_ice_m, c.H_m, c.h_m, c.e_t_m, strict=True)]
    (tmp_path / "lab.csv").write_text("\n".join(lines) + "\n")
    (tmp_path / "site.toml").write_text("""
[site]
name = "lab-3d"
[lab]
observations = "lab.csv"
[model]
geometry = "3d"
theta0_deg = 36.0
A = 0.6
delta_m = 0.0108
fit = "theta"
band_samples = 40
[[cones]]
name = "pile"
[cones.model]
R0_m = 0.064
e_t0_m = 0.012
[cones.model.sigma]
e_t0_m = 0.001
""")
    result = run_sites([tmp_path / "site.toml"], tmp_path / "out", quiet=True)
    assert result.ok, result.failed
    s = json.loads((tmp_path / "out" / "cones_summary.json").read_text())["cones"]["pile"]
    assert abs(s["fit"]["value"] - 23.5) < 3 * s["fit"]["stderr"] + 0.05
    assert "Lab report" in (tmp_path / "out" / "report.html").read_text()
    # the band from [cones.model.sigma] (and the fit's error)
    assert set(s["band_sigmas"]) == {"e_t0_m", "theta_deg"} and s["band"]["n_samples"] == 40
    header = next(line for line in (tmp_path / "out" / "cones.csv").read_text().splitlines()
                  if not line.startswith("#"))
    assert header.endswith("H_lower_m,H_upper_m")
    # a second pile in a lab site is refused, not dropped
    text = (tmp_path / "site.toml").read_text()
    (tmp_path / "site.toml").write_text(text + text[text.index("[[cones]]"):].replace(
        '"pile"', '"pile-2"'))
    with pytest.raises(ConfigError, match=r"a lab site models one pile.*pile, pile-2"):
        load_site_file(tmp_path / "site.toml")


@pytest.mark.slow
def test_two_sites_on_a_dask_local_cluster_equal_the_serial_run(tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    a = make_field_site(tmp_path / "a", name="a", n_frames=8)
    b = make_field_site(tmp_path / "b", name="b", n_frames=10)
    serial = run_sites([a, b], tmp_path / "serial", quiet=True)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        dask = run_sites([a, b], tmp_path / "dask", scheduler=cluster.scheduler_address,
                         quiet=True)
    assert serial.ok and dask.ok
    for name in ("a", "b"):
        for f in ("cones.csv", "tracks.csv"):
            s = [line for line in (tmp_path / "serial" / name / f).read_text().splitlines()
                 if not line.startswith("#")]
            d = [line for line in (tmp_path / "dask" / name / f).read_text().splitlines()
                 if not line.startswith("#")]
            assert s == d, f"{name}/{f}"
        js = json.loads((tmp_path / "serial" / name / "melt_fit.json").read_text())
        jd = json.loads((tmp_path / "dask" / name / "melt_fit.json").read_text())
        assert js["params"] == jd["params"]
    # the workers' log records reach the run's log file
    log = next((tmp_path / "dask" / "logs").glob("run-*.log")).read_text()
    assert "[worker]" in log and "frames from 2019-06-07" in log


def test_an_interrupted_run_resumes_where_it_stopped(tmp_path, monkeypatch):
    import dataclasses

    from dirtcone.errors import ModelDomainError
    from dirtcone.pipeline import stages

    site = make_field_site(tmp_path / "s", n_frames=8)
    original = stages.STAGES

    def failing(**kwargs):                   # (a bad [model] value fails on load now)
        raise ModelDomainError("no answer for this pile")

    monkeypatch.setattr(stages, "STAGES", tuple(                    # the cones stage fails
        dataclasses.replace(s, func=failing) if s.name == "cone" else s for s in original))
    first = run_sites([site], tmp_path / "out", quiet=True)
    assert set(first.failed) == {"cones[demo/cone-1]", "cones[demo/cone-2]"}
    assert "no answer" in first.failed["cones[demo/cone-1]"]
    assert (tmp_path / "out" / "melt_fit.json").is_file()            # nothing written is lost
    monkeypatch.setattr(stages, "STAGES", original)                 # the user fixes it
    again = run_sites([site], tmp_path / "out", resume=True, quiet=True)
    status = {r.stage: r.status for r in again.results}
    assert status == {"track": "cached", "weather": "cached", "melt": "cached",
                      "cone": "done", "cones": "done", "report": "done"}
    assert again.ok


def test_a_task_per_cone_editing_one_cone_reruns_only_it(field_run, tmp_path):
    with _edited_field_run(field_run, tmp_path) as (site, out):     # a complete first run
        summary = json.loads((out / "cones_summary.json").read_text())["cones"]
        text = site.read_text()
        i = text.rindex("V0_m3 = 0.007")                          # cone-2's pile
        site.write_text(text[:i] + "V0_m3 = 0.0075" + text[i + len("V0_m3 = 0.007"):])
        again = run_sites([site], out, resume=True, quiet=True)
        status = {f"{r.stage}[{r.entity}]": r.status for r in again.results}
        assert status["cone[demo/cone-1]"] == "cached" and status["cone[demo/cone-2]"] == "done"
        assert status["cones[demo]"] == "done" and status["melt[demo]"] == "cached"
        assert status["track[demo]"] == "cached" and status["weather[demo]"] == "cached"
        new = json.loads((out / "cones_summary.json").read_text())["cones"]
        assert new["cone-1"] == summary["cone-1"]
        assert new["cone-2"]["params"]["V0_m3"] == 0.0075
        assert summary["cone-2"]["params"]["V0_m3"] == 0.007


def _tracks(out: Path):
    return pd.read_csv(out / "tracks.csv", comment="#")


def test_site_file_picks_override_the_tracker_and_a_change_reruns_it(field_run, tmp_path):
    """(moved from test_pipeline_picks.py: on the field run, not a first run of its own)"""
    with _edited_field_run(field_run, tmp_path) as (site, out):
        tracked = _tracks(out)
        row = tracked[(tracked.cone == "cone-1") & tracked.H_m.notna()].iloc[-1]
        frame = row.frame
        # one pick, 3 px above the tracked top (in the frame's own pixels, from the export)
        export = pd.read_csv(out / "picks_export.csv", comment="#")
        top = export[(export.frame == frame) & (export.cone == "cone-1") &
                     (export.point == "top")].iloc[0]
        (site.parent / "picks.csv").write_text(
            f"frame,cone,point,x_px,y_px\n{frame},cone-1,top,{top.x_px},{top.y_px - 3.0}\n")
        site.write_text(site.read_text().replace("[camera]\n",
                                                 '[camera]\npicks = "picks.csv"\n', 1))
        again = run_sites([site], out, resume=True, quiet=True)
        status = {r.stage: r.status for r in again.results}
        assert status["track"] == "done"              # the picks are an input of the stage
        picked = _tracks(out)
        new = picked[(picked.frame == frame) & (picked.cone == "cone-1")].iloc[0]
        assert "manual" in new.flag
        px_per_m = (0.5 * (row.left_y_px + row.right_y_px) - row.top_y_px) / row.H_m
        # the frame is nearly the reference's pose: 3 px in its pixels are ~3 px there
        assert new.H_m == pytest.approx(row.H_m + 3.0 / px_per_m, abs=0.3 / px_per_m)


@pytest.mark.slow
def test_field_report_opens_in_a_real_browser(field_run, tmp_path):
    from browser import images_loaded, screenshot

    _, out, _ = field_run
    html = (out / "report.html").read_text()
    assert images_loaded(out / "report.html", n_expected=html.count("<img "))
    for width in (1280, 800):
        shot = screenshot(out / "report.html", tmp_path / f"report_{width}.png",
                          size=f"{width},4000")
        assert shot.stat().st_size > 50_000
