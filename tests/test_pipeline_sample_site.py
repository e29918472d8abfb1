"""The sample-site generator: a tiny site (2 days, 320x240) rendered into tmp_path, its
files, both loaders on its one site file, and a truth that agrees with itself."""

from __future__ import annotations

import json
import shutil
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from dirtcone.cli import main as cli_main
from dirtcone.errors import ConfigError, InputNotFoundError
from dirtcone.model.cone import cone_curve
from dirtcone.model.insulation import phi_tilde
from dirtcone.pipeline import sample_site as ss
from dirtcone.pipeline.melt_job import run_fit_melt
from dirtcone.timelapse.site import timelapse_site_from_mapping
from dirtcone.weather.site import load_site
from dirtcone.weather.station import load_weather

TABLES = {"site", "weather", "camera", "cones", "model", "melt"}


def _without_model(data: dict) -> dict:
    """What the pipeline hands the time-lapse loader: the cones without ``model``."""
    return {**data, "cones": [{k: v for k, v in c.items() if k != "model"}
                              for c in data["cones"]]}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("site")
    ss.make_sample_site(out, seed=3, days=2, size=(320, 240))
    return out


def test_files(tiny):
    frames = sorted((tiny / "frames").glob("*.jpg"))
    assert len(frames) == 2 * 18  # hourly, 5:00 to 22:00 local
    assert frames[0].name == "IMG_20190607_050000.jpg"
    assert frames[-1].name == "IMG_20190608_220000.jpg"
    for name in ("site.toml", "aws/station.dat", "truth/truth.json", "truth/frames.csv",
                 "truth/scene_truth.csv", "truth/ablation.csv"):
        assert (tiny / name).is_file(), name
    assert not (tiny / "truth.csv").exists()  # moved into truth/
    assert (tiny / "aws" / "station.dat").read_text().startswith('"TOA5"')


def test_site_file_tables_and_both_loaders(tiny):
    data = tomllib.loads((tiny / "site.toml").read_text())
    assert set(data) == TABLES
    assert set(data["weather"]) >= {"columns", "units"}
    assert data["model"] == {"geometry": "3d", "theta_deg": 49.0, "theta0_deg": 55.0,
                             "A": 0.6, "alpha_dirt": 0.20, "lambda_W_mK": 0.73,
                             "fit": "f", "f": 1.0}
    assert data["melt"] == {"model": "auto"}
    assert [c["name"] for c in data["cones"]] == ["cone-1", "cone-2", "cone-3"]
    for cone, table in zip(data["cones"], ss.CONES, strict=True):
        assert cone["model"] == {"R0_m": table.R0_m, "e_t0_m": table.e_t0_m,
                                 "V0_m3": table.V0_m3,
                                 "sigma": {"R0_m": table.sigma_R0_m,
                                           "e_t0_m": table.sigma_e_t0_m,
                                           "V0_m3": table.sigma_V0_m3}}
    site = load_site(tiny / "site.toml")
    assert site.site.altitude_m == 2000.0 and site.weather.station_altitude_m == 2600.0
    assert site.weather_file.is_file()
    tl = timelapse_site_from_mapping(_without_model(data), base_dir=tiny)
    assert [c.name for c in tl.cones] == ["cone-1", "cone-2", "cone-3"]
    assert tl.camera.timezone == "Europe/Paris"
    assert (tl.frames_dir / tl.camera.reference_frame).is_file()
    # the renderer's scale rod: 1.5 m at the chosen image scale (125 px/m at 750 px)
    assert tl.camera.scale.px_per_m == pytest.approx(125.0 * 240 / 750, rel=1e-3)


def test_truth_is_self_consistent(tiny):
    truth = json.loads((tiny / "truth" / "truth.json").read_text())
    assert (truth["alpha_ice"], truth["h_eff_W_m2K"], truth["f"]) == (0.32, 14.8, 1.4)
    assert truth["seed"] == 3 and truth["generator_version"] == ss.GENERATOR_VERSION
    melt = truth["melt"]
    assert truth["phi_tilde"] == pytest.approx(
        float(phi_tilde(melt["shortwave_mean_W_m2"], 14.8, melt["T_air_mean_C"])))
    assert truth["delta_m"] == pytest.approx(0.73 / 14.8)
    frames = pd.read_csv(tiny / "truth" / "frames.csv", comment="#")
    z = frames["z_ice_m"].to_numpy()
    # z_ice: the lowering, positive downward, 0 at the first frame
    assert z[0] == 0.0 and np.all(np.diff(z) >= -1e-12) and z[-1] > 0.05
    assert z[-1] == pytest.approx(melt["total_lowering_m"], abs=1e-6)
    # H per frame is the field cone model on the same truth, with f = 1.4
    for cone in ss.CONES:
        p = ss.cone_parameters(cone, alpha_ice=0.32, phi_tilde_value=truth["phi_tilde"],
                               h_eff_W_m2K=14.8)
        H = cone_curve(p, z_ice_m=np.maximum(z, 0.0)).H_m
        np.testing.assert_allclose(frames[f"H_{cone.name}_m"], H, atol=2e-6)
        assert frames[f"H_{cone.name}_m"].iloc[0] == pytest.approx(cone.e_t0_m, abs=1e-6)
    # the renderer drew those arrays: its z_ice is relative to the reference frame
    scene = pd.read_csv(tiny / "truth" / "scene_truth.csv", comment="#")
    one = scene[scene.cone == "cone-2"].reset_index(drop=True)
    assert list(one["frame"]) == list(frames["frame"])
    np.testing.assert_allclose(one["H_m"], frames["H_cone-2_m"], atol=2e-6)
    ref = tomllib.loads((tiny / "site.toml").read_text())["camera"]["reference_frame"]
    i_ref = int(np.flatnonzero(frames["frame"] == ref)[0])
    np.testing.assert_allclose(one["z_ice_m"], z - z[i_ref], atol=2e-6)
    assert list(one["expected_flag"]) == list(frames["expected_flag"])
    assert set(frames.loc[frames.frame.str.endswith(("050000.jpg", "220000.jpg")),
                          "expected_flag"]) == {"dark"}
    ablation = pd.read_csv(tiny / "truth" / "ablation.csv", comment="#")
    np.testing.assert_allclose(ablation["z_ice_m"], z, atol=6e-5)


def test_station_log_reads_and_carries_the_truth_forcing(tiny):
    """The written log, read by the weather code, has the mean forcing the truth used
    (site-corrected, over the frames' period) up to the sensor noise."""
    truth = json.loads((tiny / "truth" / "truth.json").read_text())["melt"]
    ds = load_weather(tiny / "site.toml")
    t0, t1 = (np.datetime64(t.rstrip("Z")) for t in truth["mean_over_utc"])
    window = ds.sel(time=slice(t0, t1))
    T = float(window["air_temperature"].mean())
    assert T == pytest.approx(truth["T_air_mean_C"], abs=0.15)
    sw = float(window["surface_downwelling_shortwave_flux_in_air"].mean())
    assert sw == pytest.approx(truth["shortwave_mean_W_m2"], rel=0.03)


def test_melt_fit_recovers_the_truth_albedo_and_h_eff(tiny, tmp_path):
    """fit-melt on the truth z_ice and the written station log (noise, gaps) gets the
    truth back: the log and the truth come from the same forcing."""
    result = run_fit_melt(tiny / "site.toml", tiny / "truth" / "ablation.csv",
                          out=tmp_path / "fit.json", model="constant-T", bootstrap=0)
    assert result["params"]["alpha_ice"]["value"] == pytest.approx(0.32, abs=0.01)
    assert result["params"]["h_eff_W_m2K"]["value"] == pytest.approx(14.8, rel=0.02)


def test_deterministic_and_seeded(tiny, tmp_path):
    again = tmp_path / "again"
    ss.make_sample_site(again, seed=3, days=2, size=(320, 240))
    for name in ("aws/station.dat", "site.toml", "truth/ablation.csv",
                 "frames/IMG_20190607_120000.jpg", "frames/IMG_20190608_180000.jpg"):
        assert (again / name).read_bytes() == (tiny / name).read_bytes(), name
    other = tmp_path / "other"
    ss.make_sample_site(other, seed=4, days=1, size=(320, 240))
    assert ((other / "aws/station.dat").read_bytes()
            != (again / "aws/station.dat").read_bytes())


def test_cli_and_bad_options(tmp_path, capsys):
    keep = tmp_path / "cones.toml"
    keep.write_text("# untouched\n")
    assert cli_main(["sample-site", "--out", str(tmp_path), "--days", "1",
                     "--size", "320x240", "--start-hour", "10", "--end-hour", "14"]) == 0
    assert "5 frames" in capsys.readouterr().out
    assert len(list((tmp_path / "frames").glob("*.jpg"))) == 5
    assert keep.read_text() == "# untouched\n"
    assert cli_main(["sample-site", "--out", str(tmp_path / "x"), "--size", "big"]) == 2
    assert "--size" in capsys.readouterr().err
    for kwargs in ({"days": 0}, {"size": (100, 100)}, {"start_hour": 20, "end_hour": 8}):
        with pytest.raises(ConfigError):
            ss.make_sample_site(tmp_path / "y", **kwargs)


def test_bundled_sample_site(repo_dir, tmp_path):
    """The committed sample: small, complete, and loadable by both loaders."""
    folder = repo_dir / "sample_data" / "mer_de_glace"
    if not (folder / "site.toml").is_file():
        pytest.skip("sample_data/mer_de_glace not generated")
    size = sum(p.stat().st_size for p in (repo_dir / "sample_data").rglob("*") if p.is_file())
    assert size < 25e6
    assert (folder / "cones.toml").is_file()
    truth = json.loads((folder / "truth" / "truth.json").read_text())
    assert truth["n_frames"] == len(list((folder / "frames").glob("*.jpg"))) == 12 * 18
    assert truth["px_per_m"] >= 100.0
    data = tomllib.loads((folder / "site.toml").read_text())
    assert set(data) == TABLES
    # cones at two distances, each with its own scale (distance_m, focal_px, tilt_deg)
    assert {"focal_px", "tilt_deg"} <= set(data["camera"])
    assert sorted({round(c["distance_m"], 1) for c in data["cones"]}) == [4.0, 7.0]
    load_site(folder / "site.toml")
    timelapse_site_from_mapping(_without_model(data), base_dir=folder)
    shutil.copy(folder / "site.toml", tmp_path / "site.toml")  # a copy elsewhere fails
    with pytest.raises(InputNotFoundError, match="frames"):
        timelapse_site_from_mapping(_without_model(data), base_dir=tmp_path)


@pytest.mark.slow
def test_dirtcone_run_on_the_bundled_sample_site_recovers_the_truth(repo_dir, tmp_path):
    """README line 1's job: the recovered melt parameters and each cone's f against the
    truth the site was rendered from."""
    from dirtcone.pipeline.run import run_sites

    folder = repo_dir / "sample_data" / "mer_de_glace"
    if not (folder / "site.toml").is_file():
        pytest.skip("sample_data/mer_de_glace not generated")
    truth = json.loads((folder / "truth" / "truth.json").read_text())
    result = run_sites([folder / "site.toml"], tmp_path / "results", quiet=True)
    assert result.ok, result.failed
    melt = json.loads((tmp_path / "results" / "melt_fit.json").read_text())["params"]
    for key, tol in (("alpha_ice", 0.01), ("h_eff_W_m2K", 0.5)):
        est = melt[key]
        assert abs(est["value"] - truth[key]) < min(3 * est["stderr"], tol) + 1e-9, key
    cones = json.loads((tmp_path / "results" / "cones_summary.json").read_text())["cones"]
    assert set(cones) == {c["name"] for c in truth["cones"]}
    for name, cone in cones.items():  # each cone's f within its standard error
        assert abs(cone["fit"]["value"] - truth["f"]) <= cone["fit"]["stderr"], name
    report = (tmp_path / "results" / "report.html").read_text()
    for name in cones:  # the per-cone scales
        assert f"{name} scale" in report and "distance:" in report
    for name, c in cones.items():
        fit = c["fit"]
        # f within 5 % of the truth, and the truth within the total standard error
        assert abs(fit["value"] - truth["f"]) < 0.05 * truth["f"], name
        assert abs(fit["value"] - truth["f"]) < fit["stderr"], name
        assert fit["stderr"] > fit["stderr_fit"] > 0
    report = (tmp_path / "results" / "report.html").read_text()
    assert "recovered against the truth" in report
    # the tracking against the truth, with the targets (the run's tracks.csv: the
    # same as test_timelapse_apex.py's sample-site tracking, which tracks these 216 frames
    # a second time): per cone H within 0.5 cm RMS and z_ice within 1 cm RMS, at most 2 %
    # of the good frames without H, the bad frames flagged
    import math

    from dirtcone.timelapse.evaluate import read_csv

    tracks = read_csv(tmp_path / "results" / "tracks.csv")
    j = tracks.merge(read_csv(folder / "truth" / "scene_truth.csv"), on=["frame", "cone"],
                     suffixes=("", "_t"))
    assert j["flag"][j["expected_flag"] != "ok"].ne("ok").all()
    good = j[j["expected_flag"] == "ok"]
    assert set(good["cone"]) == set(cones)
    for cone, g in good.groupby("cone"):
        has_h, has_z = np.isfinite(g["H_m"]), np.isfinite(g["z_ice_m"])
        assert (g["flag"] == "ok").eq(has_h).all()   # a value is NaN exactly when flagged
        assert has_h.sum() >= 0.98 * len(g), cone
        assert math.sqrt(np.mean((g["H_m"] - g["H_m_t"])[has_h] ** 2)) <= 0.005, cone
        assert math.sqrt(np.mean((g["z_ice_m"] - g["z_ice_m_t"])[has_z] ** 2)) <= 0.01, cone
