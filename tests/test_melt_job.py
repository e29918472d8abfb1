"""The fit-melt job: ablation input, weather overlap and gaps, fit.json, plots, the CLI."""

from __future__ import annotations

import json
import re
import shutil

import numpy as np
import pytest

from dirtcone.cli import main
from dirtcone.errors import ConfigError, InputDataError
from dirtcone.model.insulation import critical_thickness_m, vt0_over_vice_solar
from dirtcone.pipeline.melt_job import run_fit_melt
from dirtcone.pipeline.plots_melt import melt_ratio_curve, plot_melt_ratio
from dirtcone.weather.ablation import read_ablation

FIT_KEYS = {"model", "params", "correlation", "rmse_m", "cv_rmse_m", "aic", "bic", "n_obs",
            "TF_mm_we_per_day_K", "phi_tilde_mean", "warnings", "candidates"}


@pytest.fixture()
def demo(tmp_path, repo_dir):
    src = repo_dir / "sample_data" / "aws_demo"
    dst = tmp_path / "aws_demo"
    shutil.copytree(src, dst)
    return dst


def test_fit_melt_command_on_the_demo_site(demo, tmp_path):
    out = tmp_path / "fit.json"
    png = tmp_path / "fit.png"
    rc = main(["fit-melt", str(demo / "site.toml"), "--ablation", str(demo / "ablation.csv"),
               "--out", str(out), "--plot", str(png)])
    assert rc == 0
    fit = json.loads(out.read_text())
    assert FIT_KEYS <= set(fit)
    truth = json.loads((demo / "truth.json").read_text())
    assert truth["truth"]["model"] == "wind" and fit["model"] == "wind"
    names = {"alpha_ice": "alpha_ice", "h0_W_m2K": "h0_W_m2K", "beta_J_m3K": "beta_J_m3K"}
    for key, tkey in names.items():
        p = fit["params"][key]
        assert abs(p["value"] - truth["truth"][tkey]) < 2.5 * p["stderr"], (key, p)
    assert fit["correlation"]["names"] == ["alpha_ice", "h0_W_m2K", "beta_J_m3K"]
    assert np.allclose(np.diag(fit["correlation"]["matrix"]), 1.0)
    assert [c["model"] for c in fit["candidates"]][:3] == ["constant-T", "time-T", "wind"]
    assert fit["n_obs"] == 204
    assert fit["TF_mm_we_per_day_K"] == pytest.approx(
        fit["h_eff_mean_W_m2K"]["value"] / 334e6 * 86400e3, rel=1e-6)
    assert fit["phi_tilde_mean"] > 0
    assert "provenance" in fit and fit["provenance"]["seeds"] == {"bootstrap": 0}
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"


def test_a_named_model_is_fitted_alone(demo, tmp_path):
    fit = run_fit_melt(demo / "site.toml", demo / "ablation.csv", out=tmp_path / "f.json",
                       model="time-T+measured-albedo", bootstrap=0)
    assert fit["model"] == "time-T+measured-albedo"
    assert set(fit["params"]) == {"h_eff_W_m2K"}
    assert len(fit["candidates"]) == 1 and fit["cv_rmse_m"] is not None
    # no alpha_ice is fitted: the station's own albedo over the period stands in for it
    from dirtcone.weather.station import load_weather

    ds = load_weather(demo / "site.toml")
    t0, t1 = (np.datetime64(x) for x in fit["period_utc"])
    stamp = ds.time.values
    inside = (stamp > t0) & (stamp <= t1)  # end-labelled 10-min means inside the period
    sw_in = np.nanmean(ds.surface_downwelling_shortwave_flux_in_air.values[inside])
    sw_out = np.nanmean(ds.surface_upwelling_shortwave_flux_in_air.values[inside])
    albedo = fit["effective_albedo"]
    assert albedo["value"] == pytest.approx(sw_out / sw_in, abs=2e-3)
    assert albedo["value"] == pytest.approx(0.25, abs=0.01)  # the synthetic station's 0.25
    assert albedo["source"].startswith("station-measured")
    assert "effective_albedo" not in run_fit_melt(demo / "site.toml", demo / "ablation.csv",
                                                  out=tmp_path / "g.json", model="time-T",
                                                  bootstrap=0)


def _ablation(tmp_path, text, name="obs.csv"):
    path = tmp_path / name
    path.write_text(text)
    return path


ROWS = "".join(f"2019-06-{d:02d}T12:00:00Z,{0.05 * d:.3f}\n" for d in range(8, 16))


@pytest.mark.parametrize("text, match", [
    ("", r"obs\.csv, line 1: the file is empty"),
    ("time,z\n" + ROWS, r"obs\.csv, line 1, column 'z_ice_m': missing column 'z_ice_m'"),
    ("# a comment\ntime,z_ice_m\n" + ROWS.replace("2019-06-10T12", "2019-06-10X12"),
     r"obs\.csv, line 5, column 'time': unparseable timestamp '2019-06-10X12:00:00Z'"),
    ("time,z_ice_m\n" + ROWS.replace("0.500", "n/a"),
     r"obs\.csv, line 4, column 'z_ice_m': not a finite number: 'n/a'"),
    ("time,z_ice_m\n", r"obs\.csv, line 2: the file has a header but no observations"),
])
def test_bad_ablation_files_name_line_and_column(tmp_path, text, match):
    with pytest.raises(InputDataError, match=match):
        read_ablation(_ablation(tmp_path, text))


def test_ablation_that_does_not_overlap_the_weather(demo, tmp_path, capsys):
    obs = _ablation(tmp_path, "time,z_ice_m\n" + ROWS.replace("2019-06", "2020-06"))
    with pytest.raises(InputDataError, match=r"obs\.csv, line 2, column 'time': the ablation "
                                             r"series .* does not overlap the weather series"):
        run_fit_melt(demo / "site.toml", obs, out=tmp_path / "f.json")
    partial = _ablation(tmp_path, "time,z_ice_m\n" + ROWS + "2019-07-01T00:00:00Z,1\n",
                        name="partial.csv")
    with pytest.raises(InputDataError, match=r"partial\.csv, line 10, column 'time': "
                                             r"observation at 2019-07-01 00:00:00 UTC lies "
                                             r"outside"):
        run_fit_melt(demo / "site.toml", partial, out=tmp_path / "f.json")
    rc = main(["fit-melt", str(demo / "site.toml"), "--ablation", str(obs), "--out",
               str(tmp_path / "f.json")])
    assert rc == 2 and "does not overlap" in capsys.readouterr().err
    assert not (tmp_path / "f.json").exists()


def test_a_long_weather_gap_inside_the_period_is_an_error(demo, tmp_path):
    dat = demo / "station.dat"
    lines = dat.read_text().splitlines(keepends=True)
    # blank out the shortwave for 5 hours on 2019-06-10 (lines of the file, 1-based)
    start = next(i for i, s in enumerate(lines) if s.startswith('"2019-06-10 10:00'))
    for i in range(start, start + 30):
        parts = lines[i].split(",")
        parts[4] = '"NAN"'
        lines[i] = ",".join(parts)
    dat.write_text("".join(lines))
    with pytest.raises(InputDataError, match=rf"station\.dat, line {start + 1}, column "
                                             r"'SWin_Avg': surface_downwelling_shortwave_"
                                             r"flux_in_air has a gap of 300 min"):
        run_fit_melt(demo / "site.toml", demo / "ablation.csv", out=tmp_path / "f.json")


def test_bad_model_name_is_refused_before_reading(demo, tmp_path, capsys):
    rc = main(["fit-melt", str(demo / "site.toml"), "--ablation", "nonexistent.csv",
               "--model", "linear", "--out", str(tmp_path / "f.json")])
    assert rc == 2 and "unknown melt model 'linear'" in capsys.readouterr().err


def test_melt_ratio_curve_and_plot(tmp_path):
    e = np.linspace(0.0, 0.2, 50)
    kw = dict(delta_m=4.9e-2, alpha_dirt=0.20, alpha_ice=0.32, phi_tilde=2.4)
    ratio = melt_ratio_curve(e, **kw)
    np.testing.assert_allclose(ratio, vt0_over_vice_solar(e, 4.9e-2, 0.20, 0.32, 2.4))
    # bare dark dirt melts faster than ice: S = (1 + 0.8 * 2.4) / (1 + 0.68 * 2.4)
    assert ratio[0] == pytest.approx(2.92 / 2.632, rel=1e-6)
    e_c = float(critical_thickness_m(4.9e-2, 0.20, 0.32, 2.4))
    assert float(melt_ratio_curve(e_c, **kw)) == pytest.approx(1.0)
    assert np.all(np.diff(ratio) < 0)
    png = plot_melt_ratio(tmp_path / "ratio.png")
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_auto_without_wind_skips_the_wind_model(demo, tmp_path):
    site = demo / "site.toml"
    site.write_text(site.read_text().replace('wind_speed = "Wspeed"\n', ""))
    fit = run_fit_melt(site, demo / "ablation.csv", out=tmp_path / "f.json", bootstrap=0)
    assert [c["model"] for c in fit["candidates"]] == [
        "constant-T", "time-T", "constant-T+measured-albedo", "time-T+measured-albedo",
        "time-T+threshold", "time-T+threshold+measured-albedo", "time-T+offset",
        "time-T+offset+measured-albedo"]
    assert "skipped wind, wind+measured-albedo (no wind speed in the forcing)" in \
        fit["selection_reason"]
    assert "skipped seb, seb+measured-albedo (the energy balance needs" in \
        fit["selection_reason"]


def test_outputs_never_overwrite_inputs(demo, capsys):
    before = (demo / "ablation.csv").read_bytes()
    rc = main(["fit-melt", str(demo / "site.toml"), "--ablation", str(demo / "ablation.csv"),
               "--out", str(demo / "ablation.csv")])
    assert rc == 2 and "inputs are never overwritten" in capsys.readouterr().err
    assert (demo / "ablation.csv").read_bytes() == before
    rc = main(["weather", str(demo / "site.toml"), "--out", str(demo / "station.dat")])
    assert rc == 2 and "inputs are never overwritten" in capsys.readouterr().err


def test_an_off_grid_stamp_does_not_hide_a_gap(demo, tmp_path):
    # 10:00-15:59 UTC of 2019-06-10 deleted and the 16:00 record stamped 16:05: the gap is
    # still found (the grid is the most common step) and fit-melt refuses to bridge it
    from dirtcone.weather.qc import qc_summary
    from dirtcone.weather.station import load_weather

    dat = demo / "station.dat"
    lines = dat.read_text().splitlines(keepends=True)
    first = next(i for i, s in enumerate(lines) if s.startswith('"2019-06-10 10:00'))
    last = next(i for i, s in enumerate(lines) if s.startswith('"2019-06-10 16:00'))
    lines[last] = lines[last].replace("16:00:00", "16:05:00", 1)
    moved_line = last + 1 - (last - first)  # its line once the rows before it are deleted
    del lines[first:last]
    dat.write_text("".join(lines))
    ds = load_weather(demo / "site.toml")
    s = qc_summary(ds)
    assert s["nominal_interval_s"] == 600.0
    assert s["off_grid_lines_dropped"] == [moved_line]
    assert ["2019-06-10T09:50:00", "2019-06-10T16:10:00"] in s["gaps_utc"]
    t = ds.time.values
    gap = (t > np.datetime64("2019-06-10T09:50")) & (t < np.datetime64("2019-06-10T16:10"))
    assert gap.sum() == 37 and np.all(np.isnan(ds.air_temperature.values[gap]))
    assert np.all(np.diff(t).astype("timedelta64[s]").astype(int) == 600)
    with pytest.raises(InputDataError, match=rf"station\.dat, line {moved_line + 1}, column "
                                             r"'Tair_Avg': air_temperature has a gap of "
                                             r"370 min \(2019-06-10 10:00:00"):
        run_fit_melt(demo / "site.toml", demo / "ablation.csv", out=tmp_path / "f.json")
    assert not (tmp_path / "f.json").exists()


def test_forcing_refuses_intervals_that_do_not_join_up(demo):
    # a series that skipped quality control (irregular axis): no value is held across a hole
    from dirtcone.weather.forcing import forcing_from_weather
    from dirtcone.weather.readers import read_toa5

    ds = read_toa5(demo / "station.dat")
    keep = np.ones(ds.sizes["time"], bool)
    keep[300:336] = False
    ds = ds.isel(time=keep)
    abl = read_ablation(demo / "ablation.csv")
    line = int(ds.source_line.values[300])
    with pytest.raises(InputDataError, match=rf"station\.dat, line {line}, column 'TIMESTAMP': "
                                             r"the weather's time steps do not join up"):
        forcing_from_weather(ds, abl)


@pytest.mark.parametrize("plot, match", [
    ("fit.xyz", r"--plot .*fit\.xyz: unknown figure format '\.xyz'; use one of .*\.png"),
    ("fit", r"--plot .*fit: the file name has no suffix"),
    ("adir/", r"--plot .*adir/: is a folder"),
    ("fit.pgf", r"unknown figure format '\.pgf'"),
])
def test_a_bad_plot_path_is_refused_before_anything_is_written(demo, tmp_path, capsys, plot,
                                                               match):
    out = tmp_path / "fx.json"
    (tmp_path / "adir").mkdir(exist_ok=True)
    rc = main(["fit-melt", str(demo / "site.toml"), "--ablation", "nonexistent.csv",
               "--out", str(out), "--plot", str(tmp_path) + "/" + plot])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err
    assert re.search(match, err), err
    assert not out.exists() and list((tmp_path / "adir").iterdir()) == []


def test_the_plot_suffix_picks_the_format(demo, tmp_path):
    run_fit_melt(demo / "site.toml", demo / "ablation.csv", out=tmp_path / "f.json",
                 model="constant-T", bootstrap=0, plot=tmp_path / "fit.svg")
    assert (tmp_path / "fit.svg").read_text()[:200].count("<svg") == 1
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_a_failed_plot_leaves_no_fit_json(demo, tmp_path, monkeypatch):
    import dirtcone.pipeline.plots_melt as plots

    def broken(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(plots, "plot_melt_fit", broken)
    with pytest.raises(OSError, match="disk full"):
        run_fit_melt(demo / "site.toml", demo / "ablation.csv", out=tmp_path / "f.json",
                     model="constant-T", bootstrap=0, plot=tmp_path / "fit.png")
    assert not (tmp_path / "f.json").exists()


def test_an_ice_height_given_as_z_ice_is_refused(demo, tmp_path):
    text = (demo / "ablation.csv").read_text().splitlines()
    flipped = []
    for row in text:
        if row[:1].isdigit():
            time, z = row.split(",")
            row = f"{time},{-float(z):.4f}"
        flipped.append(row)
    obs = _ablation(tmp_path, "\n".join(flipped) + "\n", name="height.csv")
    with pytest.raises(InputDataError, match=r"height\.csv, line 3, column 'z_ice_m': z_ice "
                                             r"falls by .* did you give the height of the "
                                             r"ice surface \(up positive, e\.g\. an old "
                                             r"tracks\.csv\)\? Then negate the column"):
        run_fit_melt(demo / "site.toml", obs, out=tmp_path / "f.json")
    # a flat, noisy series (no melt to speak of) is not mistaken for a flipped one
    rng = np.random.default_rng(1)
    flat = "time,z_ice_m\n" + "".join(f"2019-06-{8 + i // 10:02d}T{8 + i % 10:02d}:00:00Z,"
                                      f"{rng.normal(0, 0.005):.4f}\n" for i in range(40))
    assert read_ablation(_ablation(tmp_path, flat, name="flat.csv")).z_ice_m.size == 40


def test_naive_ablation_times_take_the_site_timezone(demo, tmp_path):
    rows = [r for r in (demo / "ablation.csv").read_text().splitlines() if r[:1].isdigit()]
    naive = "time,z_ice_m\n" + "".join(r.replace("Z,", ",") + "\n" for r in rows[24:120])
    obs = _ablation(tmp_path, naive, name="naive.csv")
    # without [site] timezone: UTC, and fit.json says so
    fit = run_fit_melt(demo / "site.toml", obs, out=tmp_path / "f.json", model="constant-T",
                       bootstrap=0)
    assert fit["ablation_naive_timezone"] == "UTC"
    assert fit["warnings"][0].startswith("naive.csv: times without a UTC offset were taken "
                                         "as local time in 'UTC'")
    assert read_ablation(obs).times[0] == np.datetime64(rows[24][:19])
    # with it: local time, converted to UTC
    site = demo / "site.toml"
    site.write_text(site.read_text().replace('altitude_m = 2000.0',
                                             'altitude_m = 2000.0\ntimezone = "Etc/GMT-1"'))
    fit = run_fit_melt(site, obs, out=tmp_path / "f.json", model="constant-T", bootstrap=0)
    assert fit["ablation_naive_timezone"] == "Etc/GMT-1"
    assert fit["period_utc"][0] == str(np.datetime64(rows[24][:19]) - np.timedelta64(1, "h"))
    # times with an offset are taken as written
    assert read_ablation(demo / "ablation.csv", timezone="Etc/GMT-1").naive_timezone is None
    site.write_text(site.read_text().replace("Etc/GMT-1", "Europe/Zurch"))
    with pytest.raises(ConfigError, match=r"\[site\]: timezone: unknown time zone "
                                          r"'Europe/Zurch'"):
        run_fit_melt(site, obs, out=tmp_path / "f.json")


def test_a_daylight_saving_time_change_is_named_by_line(tmp_path):
    text = ("# stake readings, local clock\ntime,z_ice_m\n"
            + "".join(f"2019-03-31T0{h}:30:00,{-0.01 * h:.3f}\n" for h in range(6)))
    with pytest.raises(InputDataError, match=r"obs\.csv, line 5, column 'time': timestamp "
                                             r"2019-03-31 02:30:00 does not exist .* in time "
                                             r"zone 'Europe/Zurich'.*'Etc/GMT-1'"):
        read_ablation(_ablation(tmp_path, text), timezone="Europe/Zurich")


def test_auto_on_too_few_days_names_the_ablation_file(demo, tmp_path):
    rows = [r for r in (demo / "ablation.csv").read_text().splitlines() if r[:1].isdigit()]
    two_days = _ablation(tmp_path, "time,z_ice_m\n" + "\n".join(rows[17:51]) + "\n",
                         name="short.csv")
    with pytest.raises(InputDataError, match=r"short\.csv, column 'time': --model auto "
                                             r"chooses by leave-one-day-out cross-validation, "
                                             r"which needs observations on at least 3 UTC "
                                             r"days; these span 2"):
        run_fit_melt(demo / "site.toml", two_days, out=tmp_path / "f.json")


def test_which_ablation_times_count_as_having_an_offset(tmp_path):
    text = ("time,z_ice_m\n2019-06-08,0.0\n2019-06-09T00:00:00+02:00,0.1\n"
            "2019-06-10 00:00:00Z,0.2\n2019-06-11T00:00:00.5-0130,0.3\n"
            "2019-06-12T00:00,0.4\n")
    abl = read_ablation(_ablation(tmp_path, text), timezone="Etc/GMT-1")
    expected = ["2019-06-07T23:00:00", "2019-06-08T22:00:00", "2019-06-10T00:00:00",
                "2019-06-11T01:30:00.5", "2019-06-11T23:00:00"]
    assert list(abl.times) == [np.datetime64(x, "ns") for x in expected]
    assert abl.naive_timezone == "Etc/GMT-1"


def test_measured_albedo_is_reported_and_compared(demo, tmp_path):
    fit = run_fit_melt(demo / "site.toml", demo / "ablation.csv", out=tmp_path / "f.json",
                       bootstrap=0)
    # the synthetic station stands on a surface of albedo 0.25; the cones' ice is 0.32
    assert fit["measured_albedo"]["value"] == pytest.approx(0.25, abs=0.01)
    assert any("differs from the albedo the station measures" in w for w in fit["warnings"])


def test_measured_albedo_outside_0_1_is_an_error_naming_line_and_column(demo, tmp_path):
    site = demo / "site.toml"
    text = site.read_text()
    text = text.replace('surface_downwelling_shortwave_flux_in_air = "SWin_Avg"',
                        'surface_downwelling_shortwave_flux_in_air = "SWout_Avg"')
    text = text.replace('surface_upwelling_shortwave_flux_in_air = "SWout_Avg"',
                        'surface_upwelling_shortwave_flux_in_air = "SWin_Avg"')
    site.write_text(text)
    out = tmp_path / "f.json"
    with pytest.raises(InputDataError, match=r"station\.dat, line \d+, column 'SWin_Avg': the "
                                             r"station's measured albedo .* outside 0\.\.1"):
        run_fit_melt(site, demo / "ablation.csv", out=out, bootstrap=0)
    assert not out.exists()


def test_an_old_tracks_csv_is_read_negated_with_a_warning(tmp_path):
    from dirtcone.errors import DirtconeWarning
    from dirtcone.pipeline.melt_window import ablation_from_tracks
    from dirtcone.timelapse.process import Z_ICE_MEANING

    rows = ("2019-06-07T02:00:00+00:00,f1,c1,0.0,0.1\n"
            "2019-06-07T03:00:00+00:00,f2,c1,-0.02,0.1\n")
    old = tmp_path / "old.csv"
    old.write_text("# software: \"dirtcone\"\ntime,frame,cone,z_ice_m,H_m\n" + rows)
    with pytest.warns(DirtconeWarning, match="an old tracks.csv .* read as z_ice = -z_ice_m"):
        ab = ablation_from_tracks(old)
    assert ab.z_ice_m.tolist() == pytest.approx([0.0, 0.02])
    new = tmp_path / "new.csv"
    new.write_text(f'# z_ice_m: "{Z_ICE_MEANING}"\ntime,frame,cone,z_ice_m,H_m\n'
                   + rows.replace("-0.02", "0.02"))
    assert ablation_from_tracks(new).z_ice_m.tolist() == pytest.approx([0.0, 0.02])
