"""Every command says what it did; commands chain (tracks.csv -> fit-melt); time zones are
checked against the sun."""

from __future__ import annotations

import json
import logging
import os
import re
import shutil
import sys
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from dirtcone.cli import main

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture()
def demo(tmp_path, repo_dir):
    dst = tmp_path / "aws_demo"
    shutil.copytree(repo_dir / "sample_data" / "aws_demo", dst)
    return dst


def _with_site_keys(site_toml, **keys):
    text = site_toml.read_text()
    extra = "".join(f"{k} = {json.dumps(v)}\n" for k, v in keys.items())
    site_toml.write_text(text.replace('name = "aws_demo"\n', 'name = "aws_demo"\n' + extra))


def test_weather_prints_a_summary_and_plots(demo, tmp_path, capsys):
    png = tmp_path / "aws.png"
    assert main(["weather", str(demo / "site.toml"), "--out", str(tmp_path / "aws.nc"),
                 "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert "1728 steps of 10 min" in out and "2019-06-07 00:10 to 2019-06-19 00:00 UTC" in out
    assert "SW in 0.98 %" in out and "T 0.17 %" in out          # 17 and 3 of 1728 removed
    assert png.stat().st_size > 30_000
    assert main(["weather", str(demo / "site.toml"), "--out", str(tmp_path / "b.nc"),
                 "-q"]) == 0
    assert capsys.readouterr().out == ""


def test_fit_melt_prints_model_and_values(demo, tmp_path, capsys):
    assert main(["fit-melt", str(demo / "site.toml"), "--ablation",
                 str(demo / "ablation.csv"), "--out", str(tmp_path / "f.json"),
                 "--bootstrap", "20"]) == 0
    out = capsys.readouterr().out
    fit = json.loads((tmp_path / "f.json").read_text())
    a = fit["params"]["alpha_ice"]
    assert out.startswith(f"{fit['model']}: alpha_ice = {a['value']:.4g} ± ")
    assert f"{fit['n_obs']} observations" in out


def _tracks_from_ablation(ablation_csv, path):
    """A tracks.csv (current form: z_ice_m the lowering, told by its ``# z_ice_m:`` line)
    whose two cones' mean z_ice is the ablation series (each cone
    offset by +-3 mm), with a flagged row, a frame-level flag and a file without a time."""
    ab = pd.read_csv(ablation_csv, comment="#")
    rows = []
    for i, (t, z) in enumerate(zip(ab["time"], ab["z_ice_m"], strict=True)):
        for cone, dz in (("cone-1", 0.003), ("cone-2", -0.003)):
            rows.append([t.replace("Z", "+00:00"), f"F{i:04d}.jpg", cone, 0.3, z + dz, "ok"])
    rows.append(["2019-06-08T12:30:00+00:00", "X1.jpg", "cone-1", np.nan, np.nan,
                 "left_base: low_correlation"])
    rows.append(["2019-06-08T12:40:00+00:00", "X2.jpg", "cone-1", np.nan, np.nan, "dark"])
    rows.append(["", "X3.jpg", "cone-1", np.nan, np.nan, "unreadable"])
    df = pd.DataFrame(rows, columns=["time", "frame", "cone", "H_m", "z_ice_m", "flag"])
    path.write_text("# provenance: {}\n# z_ice_m: bare-ice lowering, positive downward [m]\n"
                    + df.to_csv(index=False))
    return path


def test_tracks_csv_is_an_ablation_input(demo, tmp_path, capsys):
    tracks = _tracks_from_ablation(demo / "ablation.csv", tmp_path / "tracks.csv")
    common = ["--model", "constant-T", "--bootstrap", "0"]
    assert main(["fit-melt", str(demo / "site.toml"), "--ablation", str(demo / "ablation.csv"),
                 "--out", str(tmp_path / "a.json"), *common]) == 0
    assert main(["fit-melt", str(demo / "site.toml"), "--ablation", str(tracks),
                 "--out", str(tmp_path / "t.json"), *common]) == 0
    a, t = (json.loads((tmp_path / n).read_text()) for n in ("a.json", "t.json"))
    assert t["n_obs"] == a["n_obs"]                  # flagged and untimed rows left out
    for k, v in a["params"].items():
        assert t["params"][k]["value"] == pytest.approx(v["value"], rel=1e-6)
    # the same series as a file of its own
    capsys.readouterr()
    assert main(["ablation", str(tracks), "--out", str(tmp_path / "ab.csv")]) == 0
    assert f"{a['n_obs']} times" in capsys.readouterr().out
    written = pd.read_csv(tmp_path / "ab.csv", comment="#")
    source = pd.read_csv(demo / "ablation.csv", comment="#")
    assert list(written.columns) == ["time", "z_ice_m", "n_cones"]
    assert np.allclose(written["z_ice_m"], source["z_ice_m"], atol=1e-5)
    assert (written["n_cones"] == 2).all()
    assert main(["fit-melt", str(demo / "site.toml"), "--ablation", str(tmp_path / "ab.csv"),
                 "--out", str(tmp_path / "w.json"), *common]) == 0
    w = json.loads((tmp_path / "w.json").read_text())
    assert w["params"]["alpha_ice"]["value"] == pytest.approx(
        a["params"]["alpha_ice"]["value"], rel=1e-4)


def test_ablation_refuses_a_file_that_is_not_tracks(demo, tmp_path, capsys):
    assert main(["ablation", str(demo / "ablation.csv"), "--out", str(tmp_path / "x.csv")]) == 2
    assert "not a tracks.csv" in capsys.readouterr().err


def test_python_warnings_are_logged_in_words(caplog, tmp_path):
    from dirtcone.cli import _log_warning
    from dirtcone.errors import DirtconeWarning

    with caplog.at_level(logging.WARNING):
        _log_warning(DirtconeWarning("the pile is not quasi-static"), DirtconeWarning,
                     "/x/dirtcone/model/dem/simulation.py", 568)
    assert caplog.records[-1].getMessage() == "the pile is not quasi-static"
    assert caplog.records[-1].name == "dirtcone"
    saved = warnings.showwarning
    assert main(["ablation", str(tmp_path / "none.csv"), "--out", str(tmp_path / "a.csv")]) == 2
    assert warnings.showwarning is saved                  # restored after the command


# ------------------------------------------------------------------- time-zone plausibility

def test_solar_noon_and_the_equation_of_time():
    from dirtcone.pipeline.timezone_check import equation_of_time_min, solar_noon_utc_h

    # EoT: about -14 min mid-February, +16 min early November, ~0 mid-April
    assert equation_of_time_min(42) == pytest.approx(-14.2, abs=0.6)
    assert equation_of_time_min(307) == pytest.approx(16.4, abs=0.6)
    assert abs(equation_of_time_min(105)) < 1.0
    days = np.array(["2019-04-15T00:00"], dtype="datetime64[m]")
    assert solar_noon_utc_h(days, 15.0) == pytest.approx(11.0, abs=0.02)


def test_diurnal_peak_of_a_clear_sky_cycle():
    from dirtcone.pipeline.timezone_check import diurnal_peak_utc_h

    t = np.arange("2019-06-07", "2019-06-12", np.timedelta64(10, "m"), dtype="datetime64[m]")
    h = (t - t.astype("datetime64[D]")).astype(float) / 60
    sw = np.clip(np.cos((h - 13.25) / 24 * 2 * np.pi) - 0.2, 0, None) * 900
    assert diurnal_peak_utc_h(t, sw) == pytest.approx(13.25, abs=0.1)


@pytest.mark.parametrize(("zone", "fits"), [("Etc/GMT+5", "UTC"), ("Etc/GMT-3", "UTC")])
def test_a_station_zone_hours_off_is_reported(demo, tmp_path, caplog, zone, fits):
    # the demo's shortwave is computed for longitude 6.9 E, its log kept in UTC
    _with_site_keys(demo / "site.toml", longitude_deg=6.9, latitude_deg=45.9)
    text = (demo / "site.toml").read_text().replace('timezone = "UTC"', f'timezone = "{zone}"')
    (demo / "site.toml").write_text(text)
    with caplog.at_level(logging.WARNING):
        assert main(["weather", str(demo / "site.toml"), "--out", str(tmp_path / "a.nc")]) == 0
    msgs = [r.getMessage() for r in caplog.records if "solar noon" in r.getMessage()]
    assert len(msgs) == 1 and f"is {fits!r}" in msgs[0] and zone in msgs[0]


def test_the_right_station_zone_is_quiet(demo, tmp_path, caplog):
    _with_site_keys(demo / "site.toml", longitude_deg=6.9, latitude_deg=45.9)
    with caplog.at_level(logging.WARNING):
        assert main(["weather", str(demo / "site.toml"), "--out", str(tmp_path / "a.nc")]) == 0
    assert not [r for r in caplog.records if "solar noon" in r.getMessage()]


def test_zone_names():
    from dirtcone.pipeline.timezone_check import zone_name

    assert zone_name(0) == "UTC" and zone_name(1) == "Etc/GMT-1" and zone_name(-5) == "Etc/GMT+5"


# ------------------------------------------------------------------- stabilize and track

@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    from dirtcone.timelapse.scenes import synth_scene

    out = tmp_path_factory.mktemp("scene")
    return synth_scene(out, n_frames=12, size=(480, 360), seed=4, n_cones=2)


def test_track_prints_registered_and_flagged_counts(scene, tmp_path, capsys):
    assert main(["track", str(scene), "--out", str(tmp_path / "t")]) == 0
    out = capsys.readouterr().out.splitlines()
    stab = pd.read_csv(tmp_path / "t" / "stabilization.csv", comment="#")
    tracks = pd.read_csv(tmp_path / "t" / "tracks.csv", comment="#")
    n_ok = int((stab["flag"] == "ok").sum())
    assert out[0].startswith(f"12 frames: {n_ok} registered (reference included), "
                             f"{12 - n_ok} flagged (")
    for cone in ("cone-1", "cone-2"):
        n_h = int(np.isfinite(tracks.loc[tracks["cone"] == cone, "H_m"]).sum())
        assert f"{cone} H in {n_h} of " in out[0]
    assert out[1].startswith("wrote ") and "tracks.csv" in out[1]


def test_stabilize_needs_no_scale_and_a_pattern_may_hold_the_extension(scene, tmp_path,
                                                                        capsys):
    text = scene.read_text()
    start = text.index("[camera.scale]")
    no_scale = text[:start] + text[text.index("[[cones]]"):]
    no_scale = no_scale.replace('timestamp = "exif"', 'timestamp = "IMG_%Y%m%d_%H%M%S.jpg"')
    site = scene.with_name("no_scale.toml")
    site.write_text(no_scale)
    assert main(["stabilize", str(site), "--out", str(tmp_path / "s")]) == 0
    assert "12 frames: " in capsys.readouterr().out
    stab = pd.read_csv(tmp_path / "s" / "stabilization.csv", comment="#")
    assert not (stab["flag"].astype(str).str.startswith("no_timestamp")).any()
    # tracking does need the scale, and says which table
    assert main(["track", str(site), "--out", str(tmp_path / "t")]) == 2
    assert "missing table [camera.scale]" in capsys.readouterr().err


def test_progress_only_on_a_terminal_and_not_quiet(monkeypatch):
    import argparse
    import sys

    from dirtcone.commands._say import show_progress

    monkeypatch.setattr(sys.stderr, "isatty", lambda: True, raising=False)
    assert show_progress(argparse.Namespace(quiet=False))
    assert not show_progress(argparse.Namespace(quiet=True))
    monkeypatch.setattr(sys.stderr, "isatty", lambda: False, raising=False)
    assert not show_progress(argparse.Namespace(quiet=False))


def test_stabilize_draws_a_bar_per_frame(scene, tmp_path, capsys):
    from dirtcone.timelapse.process import run_stabilize
    from dirtcone.timelapse.site import load_timelapse_site

    run_stabilize(load_timelapse_site(scene, require_cones=False), tmp_path / "s",
                  progress=True)
    err = capsys.readouterr().err
    assert "frames:" in err and "frame/s" in err


def test_the_first_simulation_says_it_compiles(monkeypatch, capsys):
    import argparse

    from dirtcone.commands import simulate

    monkeypatch.setattr(simulate, "numba_cache_present", lambda: False)
    simulate.compile_notice(argparse.Namespace(command="simulate", quiet=False))
    assert "compiling the simulator's kernels" in capsys.readouterr().err
    simulate.compile_notice(argparse.Namespace(command="simulate", quiet=True))
    monkeypatch.setattr(simulate, "numba_cache_present", lambda: True)
    simulate.compile_notice(argparse.Namespace(command="simulate", quiet=False))
    assert capsys.readouterr().err == ""
    bar = simulate._Bar()
    bar(0.5, "step 10: KE = 1e-3")
    assert bar.bar.n == 500
    bar.close()


def test_cone_params_takes_a_site_file(repo_dir, tmp_path, capsys):
    from dirtcone.pipeline.cone_job import load_cone_file

    mdg = repo_dir / "sample_data" / "mer_de_glace"
    given = {"delta_m": 0.04932, "alpha_ice": 0.32, "phi_tilde": 2.4, "f": 1.4, "zmax_m": 3.0}
    from_site = load_cone_file(mdg / "site.toml", given)
    from_cones = load_cone_file(mdg / "cones.toml")
    assert [e.name for e in from_site] == [e.name for e in from_cones]
    for a, b in zip(from_site, from_cones, strict=True):
        assert a.params() == b.params()
    assert from_site[0].sigma["R0_m"] == 0.02           # [cones.model.sigma]
    # delta = lambda/h_eff, alpha_ice and <Phi~> from a melt fit
    fit = {"params": {"alpha_ice": {"value": 0.33, "stderr": 0.01}},
           "h_eff_mean_W_m2K": {"value": 14.6, "stderr": 0.2}, "phi_tilde_mean": 2.5}
    entries = load_cone_file(mdg / "site.toml", melt_fit=fit)
    assert entries[0].delta_m == pytest.approx(0.73 / 14.6)
    assert entries[0].alpha_ice == 0.33 and entries[0].phi_tilde == 2.5
    # without either, the message says what to add
    assert main(["cone", "--params", str(mdg / "site.toml"), "--out",
                 str(tmp_path / "c.csv")]) == 2
    assert "--melt-fit FIT.json" in capsys.readouterr().err


def _on_a_terminal(argv: list[str], columns: int = 100, env: dict | None = None) -> bytes:
    """What ``argv`` writes on a pseudo-terminal of 24 x ``columns`` (stdout and stderr),
    with ``env`` added to the environment."""
    import fcntl
    import os
    import pty
    import struct
    import termios

    pid, fd = pty.fork()
    if pid == 0:                                    # the child: on the terminal
        os.execvpe(argv[0], argv, {**os.environ, "PYTHONPATH": str(REPO), **(env or {})})
    fcntl.ioctl(fd, termios.TIOCSWINSZ, struct.pack("HHHH", 24, columns, 0, 0))
    out = b""
    while True:
        try:
            chunk = os.read(fd, 65536)
        except OSError:                             # the child closed the terminal
            break
        if not chunk:
            break
        out += chunk
    os.waitpid(pid, 0)
    os.close(fd)
    return out


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX pseudo-terminals")
def test_the_progress_bar_on_a_real_terminal_is_one_updating_line_and_pipes_stay_clean(
        tmp_path):
    """Issue 13: a command's bar drawn on a pseudo-terminal (tqdm): one line rewritten in
    place (carriage returns, no new lines), never wider than the terminal, cleared before
    the summary line; piped, the same command prints its summary alone."""
    import subprocess

    argv = [sys.executable, "-m", "dirtcone.cli", "synth-scene", "--frames", "8",
            "--size", "320x240"]
    # tqdm redraws at most every 0.1 s by default: how many states a fast run draws
    # depends on the machine's speed (2 on an idle one); with these (tqdm's own settings
    # from the environment) every frame redraws the bar, at any load
    raw = _on_a_terminal([*argv, "--out", str(tmp_path / "tty")], columns=100,
                         env={"TQDM_MININTERVAL": "0", "TQDM_MINITERS": "1"})
    text = raw.decode("utf-8")
    summary = f"wrote {tmp_path / 'tty' / 'site.toml'}: 8 frames of 320x240 px"
    assert summary in text, text
    before = text[:text.index(summary)]
    assert "\n" not in before                      # the bar never took a second line
    states = [s for s in before.split("\r") if s.strip()]
    assert all(s.startswith("frames:") for s in states), states
    # one state per frame, the count going up: 0/8 to 8/8
    counts = [int(m.group(1)) for m in map(re.compile(r"\| *(\d+)/8 ").search, states) if m]
    assert counts == list(range(9)), states
    assert all(len(s) <= 100 for s in before.split("\r"))     # within the terminal
    assert before.split("\r")[-1].strip() == ""    # cleared before the summary
    piped = subprocess.run([*argv, "--out", str(tmp_path / "pipe")], capture_output=True,
                           text=True, env={**os.environ, "PYTHONPATH": str(REPO)},
                           timeout=300)
    assert piped.returncode == 0
    assert "\r" not in piped.stdout + piped.stderr and "frames:" not in piped.stderr
    assert piped.stdout.startswith("wrote ") and piped.stderr == ""
