"""The field report's numbers and checks: uncertainties as a scientist writes them, the
verdicts against a synthetic site's truth, a run without cone models, and run --check."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pandas as pd
import pytest

from dirtcone.cli import main
from dirtcone.pipeline.field_report import pm, verdict


def test_values_are_rounded_to_their_uncertainty():
    assert pm(1.417, 0.3) == "1.42 ± 0.30"
    assert pm(15.151357, 0.18601) == "15.15 ± 0.19"
    assert pm(0.0493, 0.00059, "cm", 100) == "4.930 ± 0.059 cm"
    assert pm(2.445) == "2.445" and pm(None) == "–" and pm(float("nan"), 1.0) == "–"


def test_verdicts():
    assert verdict(15.15, 14.8, 0.19) == ("+1.8 sigma", "agrees")
    assert verdict(15.35, 14.8, 0.19)[1] == "marginal"
    assert verdict(16.0, 14.8, 0.19)[1] == "differs"
    assert verdict(2.445, 2.494) == ("-2.0 %", "agrees")          # no sigma: relative
    assert verdict(2.2, 2.494)[1] == "differs"


def test_truth_section_covers_every_recovered_quantity(tmp_path, repo_dir):
    from dirtcone.pipeline.cone_job import ConesSummaryRecord
    from dirtcone.pipeline.field_report import _truth_section
    from dirtcone.pipeline.melt_job import MeltFitRecord
    from dirtcone.pipeline.site import load_site_file

    site = load_site_file(repo_dir / "sample_data" / "mer_de_glace" / "site.toml")
    truth = json.loads((site.base_dir / "truth" / "truth.json").read_text())
    scene = pd.read_csv(site.base_dir / "truth" / "scene_truth.csv", comment="#")
    tracks = scene[["time", "frame", "cone", "H_m", "z_ice_m"]].copy()
    tracks["H_m"] += 0.004                           # half a pixel (125 px/m) too high
    tracks.to_csv(tmp_path / "tracks.csv", index=False)
    ab = pd.read_csv(site.base_dir / "truth" / "ablation.csv", comment="#")
    melt = {"params": {"alpha_ice": {"value": 0.3271, "stderr": 0.0055},
                       "h_eff_W_m2K": {"value": 15.15, "stderr": 0.19}},
            "h_eff_mean_W_m2K": {"value": 15.15, "stderr": 0.19}, "phi_tilde_mean": 2.445,
            "series": {"time_utc": list(ab["time"].str.rstrip("Z")),
                       "z_ice_m": list(ab["z_ice_m"]), "fits_z_ice_m": {}, "chosen": "x",
                       "z_convention": "lowering"}}
    cones = {"cone-1": {"fit": {"name": "f", "value": 1.9, "stderr": 0.1}}}
    # the report reads the melt fit and the cones through their records
    sec = _truth_section(site, tmp_path, MeltFitRecord(melt),
                         ConesSummaryRecord({"cones": cones}).cones, 125.0)
    rows = {r[0]: r for r in sec.tables[0].rows}
    assert rows["alpha_ice"][4] == "agrees" and rows["h_eff (W m-2 K-1)"][3] == "+1.8 sigma"
    assert rows["<Phi~>"][4] == "agrees"
    assert rows["delta"][1] == "4.932 cm"
    assert rows["total lowering"][2] == "89.82 cm" and rows["total lowering"][4] == "agrees"
    assert rows["f of cone-1"][4] == "differs"                    # 5 sigma off
    h = rows[f"cone-1: tracked H, RMS error over {int((scene['cone'] == 'cone-1').sum())} "
             f"frames"]
    assert h[2] == "4.0 mm" and h[3] == "0.50 px" and h[4] == "agrees"
    assert truth["f"] == 1.4
    # no correlation in the file: no joint row (it needs the covariance)
    assert not any(k.endswith("jointly") for k in rows)


def test_truth_verdict_is_joint_on_a_ridge(tmp_path, repo_dir):
    """Issue #23: each parameter 'agrees' alone (-0.7 and -0.1 sigma) while the pair, on
    a ridge of correlation +0.992, is 4.6 sigma (sqrt d2) from the truth: the joint row
    says 'differs'."""
    from dirtcone.pipeline.field_report import _truth_section
    from dirtcone.pipeline.melt_job import MeltFitRecord
    from dirtcone.pipeline.site import load_site_file

    site = load_site_file(repo_dir / "sample_data" / "mer_de_glace" / "site.toml")
    sa, sh, r = 0.007, 0.23, 0.992
    melt = {"params": {"alpha_ice": {"value": 0.32 - 0.7 * sa, "stderr": sa},
                       "h_eff_W_m2K": {"value": 14.8 - 0.1 * sh, "stderr": sh}},
            "correlation": {"names": ["alpha_ice", "h_eff_W_m2K"],
                            "matrix": [[1.0, r], [r, 1.0]]}}
    sec = _truth_section(site, tmp_path, MeltFitRecord(melt), {}, None)
    rows = {row[0]: row for row in sec.tables[0].rows}
    assert rows["alpha_ice"][4] == "agrees" and rows["h_eff (W m-2 K-1)"][4] == "agrees"
    joint = rows["alpha_ice and h_eff (W m-2 K-1) jointly"]
    d2 = (0.49 - 2 * r * 0.07 + 0.01) / (1 - r * r)
    assert f"d2 = {d2:.1f}" in joint[3] and joint[4] == "differs"
    assert 4.5 < math.sqrt(d2) < 5.0        # the issue: 4.6 on the rounded sigmas


def test_H_inf_uncertainty_against_a_finite_difference():
    from dirtcone.model.cone import ConeParameters, cone_state
    from dirtcone.pipeline.report_figures import H_inf_uncertainty

    p = {"geometry": "3d", "e_t0_m": 0.045, "theta_deg": 49.0, "A": 0.6, "delta_m": 0.049,
         "V0_m3": 0.007, "f": 1.4, "alpha_ice": 0.32, "alpha_dirt": 0.2, "phi_tilde": 2.4}
    base = cone_state(ConeParameters(**p))
    moved = cone_state(ConeParameters(**{**p, "f": 1.5}))
    sH, se = H_inf_uncertainty(p, {"f": 0.1})
    assert sH == pytest.approx(abs(moved.H_inf_m - base.H_inf_m), rel=1e-12)
    assert se == pytest.approx(0.0, abs=1e-15)        # e_t,inf does not depend on f
    sH2, se2 = H_inf_uncertainty(p, {"f": 0.1, "delta_m": 0.001})
    assert sH2 > sH and se2 > 0


def test_lowering_has_one_sign():
    from dirtcone.pipeline.report_figures import lowering_cm

    assert np.allclose(lowering_cm([0.01, -0.1, -0.5], convention="level"), [0, 11, 51])      # a level, m
    assert np.allclose(lowering_cm([0.0, 0.1, 0.5]), [0, 10, 50])  # the default


# ----------------------------------------------------------------------------- runs

def _site_without_cone_models(tmp_path):
    from test_pipeline_run import make_field_site

    site = make_field_site(tmp_path / "site", n_frames=10)
    text = re.sub(r"\[cones\.model\]\n(?:[^\[\n][^\n]*\n)*\[cones\.model\.sigma\]\n"
                  r"(?:[^\[\n][^\n]*\n)*", "", site.read_text())
    assert "[cones.model]" not in text
    site.write_text(text)
    return site


def test_run_without_cone_models_tracks_fits_melt_and_reports(tmp_path, capsys):
    from dirtcone.pipeline.run import run_sites

    site = _site_without_cone_models(tmp_path)
    result = run_sites([site], tmp_path / "out", quiet=True)
    assert result.ok, result.failed
    assert sorted(r.stage for r in result.results) == ["melt", "report", "track", "weather"]
    html = (tmp_path / "out" / "report.html").read_text()
    assert "No cone has a [cones.model] table" in html
    assert "Ice lowering and the melt fit" in html and "Station series at the site" in html
    assert "Each cone in the first, middle, last and lowest-quality frame" in html


def test_run_check_draws_the_setup_and_stops(tmp_path, capsys):
    site = _site_without_cone_models(tmp_path)
    out = tmp_path / "out"
    assert main(["run", str(site), "--out", str(out), "--check"]) == 0
    text = capsys.readouterr().out
    assert "camera: 10 frames" in text and "station: " in text and "1728 steps" in text
    assert "(run: track, weather and melt only)" in text
    assert (out / "qa" / "setup.png").stat().st_size > 10_000
    assert not (out / "tracks.csv").exists() and not (out / "report.html").exists()


def test_a_camera_clock_hours_off_is_reported(tmp_path, repo_dir):
    from dirtcone.pipeline.timezone_check import camera_timezone_warning
    from dirtcone.timelapse.frames import discover_frames

    folder = repo_dir / "sample_data" / "mer_de_glace" / "frames"
    right = discover_frames(folder, timestamp="exif", timezone="Europe/Paris").frames
    wrong = discover_frames(folder, timestamp="exif", timezone="America/New_York").frames
    assert camera_timezone_warning(right, longitude_deg=6.94,
                                   declared_zone="Europe/Paris") is None
    w = camera_timezone_warning(wrong, longitude_deg=6.94, declared_zone="America/New_York")
    assert w is not None and "Etc/GMT-2" in w and "[camera] timezone" in w


def test_crop_frames_first_middle_last_and_worst():
    from dirtcone.pipeline.report_figures import pick_frames

    rows = pd.DataFrame({"H_m": [np.nan, 0.1, 0.2, np.nan, 0.3, 0.4],
                         "quality": [np.nan, 0.99, 0.95, np.nan, 0.7, 0.98]})
    chosen = pick_frames(rows)
    assert chosen["first"] == 1 and chosen["last"] == 5
    assert chosen.get("middle = worst") == 4                    # one frame, both labels
    rows.loc[2, "quality"] = 0.5
    assert pick_frames(rows)["worst"] == 2


def test_melt_ridge_figure_draws_the_fits_ellipses():
    """The report's alpha_ice / h ridge: the ellipses follow the fit's correlation; a fit
    without alpha_ice or without standard errors draws none."""
    from dirtcone.pipeline.report_figures import melt_ridge_figure

    params = {"alpha_ice": {"value": 0.32, "stderr": 0.01},
              "h_eff_W_m2K": {"value": 14.8, "stderr": 0.5}}
    corr = {"names": ["alpha_ice", "h_eff_W_m2K"], "matrix": [[1, 0.99], [0.99, 1]]}
    fig = melt_ridge_figure(params, corr, truth={"alpha_ice": 0.33, "h_eff_W_m2K": 15.2})
    ax = fig.axes[0]
    one_sigma = ax.lines[0].get_xydata()
    # along a +0.99 ridge the ellipse's points rise with alpha_ice
    assert np.corrcoef(one_sigma.T)[0, 1] > 0.95
    assert one_sigma[:, 0].max() == pytest.approx(0.33, abs=1e-3)     # alpha + 1 sigma
    assert "+0.990" in ax.get_title()
    assert melt_ridge_figure({"h_eff_W_m2K": params["h_eff_W_m2K"]}, corr) is None
    no_se = {k: {"value": v["value"], "stderr": None} for k, v in params.items()}
    assert melt_ridge_figure(no_se, corr) is None
