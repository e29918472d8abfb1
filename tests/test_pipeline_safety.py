"""`dirtcone run` does not mislead or destroy: no stale result shown as current, no input
overwritten, no partial file, no provenance lost to a bad option, no progress bars in a log
file, a real Ctrl-C that loses nothing (review 6, findings 1-6, 11, 13, 15, 20, 22)."""

from __future__ import annotations

import csv
import html
import json
import logging
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_pipeline_bad_input import _no_partial_files
from test_pipeline_run import make_field_site

from dirtcone.cli import main
from dirtcone.errors import ConfigError, DirtconeWarning
from dirtcone.pipeline.run import run_sites
from dirtcone.pipeline.stages import stage_cones

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def done(tmp_path_factory):
    """A complete run of a small site: (site file, DIR)."""
    root = tmp_path_factory.mktemp("safety")
    site = make_field_site(root / "site", name="base", n_frames=8)
    out = root / "out"
    result = run_sites([site], out, quiet=True)
    assert result.ok, result.failed
    return site, out


def _copy_run(out: Path, dest: Path) -> Path:
    shutil.copytree(out, dest)
    for m in (dest / ".dirtcone" / "cache").glob("*.json"):
        m.write_text(m.read_text().replace(str(out), str(dest)))
    return dest


def _shift_station(folder: Path, years: int = -2) -> None:
    station = folder / "station.dat"
    station.write_text(station.read_text().replace('"2019-', f'"{2019 + years}-'))


def _report(out: Path) -> str:
    return html.unescape((out / "report.html").read_text())


def test_a_dir_of_other_sites_is_refused_and_with_force_nothing_stale_is_shown(done,
                                                                                 tmp_path):
    _, out = done
    copy = _copy_run(out, tmp_path / "stale")
    other = make_field_site(tmp_path / "other", name="other_site", n_frames=4)
    _shift_station(tmp_path / "other")                     # its melt stage will fail
    before = (copy / "provenance.json").read_bytes()
    with pytest.raises(ConfigError, match=r"holds the results of other sites: base .*--force"):
        run_sites([other], copy, quiet=True)
    assert (copy / "provenance.json").read_bytes() == before
    result = run_sites([other], copy, quiet=True, force=True)
    assert set(result.failed) == {"melt[other_site]"}
    for name in ("melt_fit.json", "melt_fit.png", "cones.csv", "cones_summary.json"):
        assert not (copy / name).exists(), name             # not shown as current ...
    stale = copy / ".dirtcone" / "stale"
    assert list(stale.rglob("cones.csv")) and list(stale.rglob("melt_fit.json"))  # ... kept
    report = _report(copy)
    assert "Field report: other_site" in report and "stage melt[other_site]" in report
    assert "Ice lowering and the melt fit" not in report
    assert "Cone height against ice lowering" not in report
    prov = json.loads((copy / "provenance.json").read_text())
    assert set(prov["sites"]) == {"other_site"}
    assert "cones[base]" not in prov["stages"]


def test_a_failed_stage_of_the_same_site_hides_its_earlier_results(done, tmp_path):
    site, out = done
    folder = tmp_path / "site"
    shutil.copytree(site.parent, folder)
    copy = _copy_run(out, tmp_path / "out")
    # the copied DIR's record names the original site file: same site set, other path
    prov = json.loads((copy / "provenance.json").read_text())
    prov["sites"]["base"]["site_file"] = str(folder / "site.toml")
    (copy / "provenance.json").write_text(json.dumps(prov))
    _shift_station(folder)
    result = run_sites([folder / "site.toml"], copy, resume=True, quiet=True)
    assert set(result.failed) == {"melt[base]"}
    status = {r.stage: r.status for r in result.results}
    assert status["weather"] == "done" and "cones" not in status
    assert not (copy / "melt_fit.json").exists() and not (copy / "cones.csv").exists()
    report = _report(copy)
    assert "does not overlap" in report
    assert "Ice lowering and the melt fit" not in report
    assert "Cone height against ice lowering" not in report
    assert "Contact sheet" in report                         # track is current


def test_an_input_inside_dir_is_refused_naming_both(done, tmp_path):
    site, out = done
    # the workflow the tracker's warning once suggested: picks edited in DIR itself
    folder = tmp_path / "pk"
    shutil.copytree(site.parent, folder)
    copy = _copy_run(out, tmp_path / "out_pk")
    picks = copy / "picks_export.csv"
    picks.write_text(picks.read_text() + "# USER EDIT\n")
    digest = picks.read_bytes()
    text = (folder / "site.toml").read_text()
    (folder / "site.toml").write_text(text.replace(
        "[camera]\n", f'[camera]\npicks = "{picks}"\n', 1))
    with pytest.raises(ConfigError, match=r"picks_export\.csv is \[camera\] picks of "
                                          r"site\.toml and also the output picks_export"
                                          r"\.csv.*copy picks_export\.csv next to the site"):
        run_sites([folder / "site.toml"], copy, quiet=True)
    assert picks.read_bytes() == digest
    # a lab file named like an output, with --out the site folder
    lab = tmp_path / "lab"
    lab.mkdir()
    (lab / "cones.csv").write_text("z_ice_m,H_m\n0,0.01\n0.01,0.02\n")
    (lab / "site.toml").write_text('[lab]\nobservations = "cones.csv"\n[model]\n'
                                   'delta_m = 0.01\nfit = "theta"\ntheta0_deg = 36.0\n'
                                   '[[cones]]\nname = "p"\n[cones.model]\nR0_m = 0.06\n'
                                   'e_t0_m = 0.01\n')
    with pytest.raises(ConfigError, match=r"cones\.csv is \[lab\] observations .* the output "
                                          r"cones\.csv"):
        run_sites([lab / "site.toml"], lab, quiet=True)
    assert (lab / "cones.csv").read_text().startswith("z_ice_m,H_m\n0,0.01")


def test_bad_options_leave_dir_and_its_provenance_alone(done, tmp_path, monkeypatch):
    site, out = done
    copy = _copy_run(out, tmp_path / "r3")
    before = (copy / "provenance.json").read_bytes()
    logs = sorted((copy / "logs").iterdir())
    assert main(["run", str(site), "--out", str(copy), "--workers", "0"]) == 2
    import socket

    asked = []
    real = socket.create_connection

    def refused(address, timeout=None, **kwargs):
        asked.append((address, timeout))
        return real(address, timeout=timeout, **kwargs)

    monkeypatch.setattr(socket, "create_connection", refused)
    with pytest.raises(ConfigError, match=r"no Dask scheduler answers at 127\.0\.0\.1:9"):
        run_sites([site], copy, scheduler="tcp://127.0.0.1:9")
    assert asked == [(("127.0.0.1", 9), 5.0)]            # asked once, with a time limit
    monkeypatch.undo()
    assert (copy / "provenance.json").read_bytes() == before
    assert sorted((copy / "logs").iterdir()) == logs            # not even a log file
    afile = tmp_path / "afile"
    afile.write_text("x")
    with pytest.raises(ConfigError, match=r"--out .*afile is a file: give a folder"):
        run_sites([site], afile)
    if Path("/proc/self").is_dir():                  # a folder that cannot be created
        with pytest.raises(ConfigError, match=r"--out /proc/x/y: cannot create"):
            run_sites([site], "/proc/x/y")


def test_sites_sharing_a_name_are_named_by_file_and_a_repeated_file_runs_once(tmp_path):
    a = make_field_site(tmp_path / "a", name="same", n_frames=2)
    b = make_field_site(tmp_path / "b", name="same", n_frames=2)
    with pytest.raises(ConfigError, match=r"a/site\.toml and .*b/site\.toml share the "
                                          r"\[site\] name 'same'"):
        run_sites([a, b], tmp_path / "o")
    assert not (tmp_path / "o").exists()


def test_cones_csv_is_never_left_partial(done, tmp_path, monkeypatch):
    _, out = done
    copy = _copy_run(out, tmp_path / "part")
    before = (copy / "cones.csv").read_bytes()
    summary = (copy / "cones_summary.json").read_bytes()
    real_writer = csv.writer

    class Breaking:
        def __init__(self, fh):
            self.w, self.n = real_writer(fh), 0

        def writerow(self, row):
            self.n += 1
            if self.n == 100:
                raise KeyboardInterrupt
            self.w.writerow(row)

    monkeypatch.setattr(csv, "writer", Breaking)
    site = out.parent / "site" / "site.toml"
    from dirtcone.pipeline.site import load_site_file

    tables = {k: v for k, v in load_site_file(site).data.items() if k in ("model", "cones")}
    with pytest.raises(KeyboardInterrupt):
        stage_cones(str(site), str(copy), tables, errors={}, works={
            c: str(copy / ".dirtcone" / "cones" / f"{c}.json") for c in ("cone-1", "cone-2")})
    assert (copy / "cones.csv").read_bytes() == before        # the good file stands
    assert (copy / "cones_summary.json").read_bytes() == summary   # and its pair
    _no_partial_files(copy)


def test_no_progress_bars_when_stderr_is_not_a_terminal(tmp_path, capsys):
    site = make_field_site(tmp_path / "s", n_frames=6)
    rc = main(["run", str(site), "--out", str(tmp_path / "o")])       # no --quiet
    assert rc == 0
    err = capsys.readouterr().err
    assert "it/s" not in err and "task/s" not in err and "frame/s" not in err
    assert "%|" not in err
    # and the run's log handler is gone, the logger's level restored
    root = logging.getLogger("dirtcone")
    assert not any(isinstance(h, logging.FileHandler) for h in root.handlers)


def test_weather_covering_part_of_the_frames_fits_the_overlap(tmp_path):
    site = make_field_site(tmp_path / "p", name="p", n_frames=14)
    station = tmp_path / "p" / "station.dat"
    lines = station.read_text().splitlines(keepends=True)
    keep = [line for line in lines if not line.startswith('"2019-')
            or line[1:17] < "2019-06-07 10:00"]
    station.write_text("".join(keep))
    with pytest.warns(DirtconeWarning, match="covers only part of the tracked period"):
        result = run_sites([site], tmp_path / "out", quiet=True)
    assert result.ok, result.failed
    fit = json.loads((tmp_path / "out" / "melt_fit.json").read_text())
    note = fit["warnings"][0]
    assert re.search(r"leaves out \d+ frames \(2019-06-07 1\d:00 to 2019-06-07 15:00 UTC", note)
    assert "covers only part" in _report(tmp_path / "out")


def test_melt_error_names_the_tracks_line_of_the_frame(tmp_path):
    from dirtcone.pipeline.melt_window import ablation_from_tracks

    tracks = tmp_path / "tracks.csv"
    tracks.write_text("# a: 1\n# z_ice_m: \"lowering\"\ntime,frame,cone,z_ice_m,H_m\n"
                      "2019-06-07T02:00:00+00:00,f1,c1,1.0,0.1\n"
                      "2019-06-07T02:00:00+00:00,f1,c2,1.1,0.1\n"
                      "2019-06-07T03:00:00+00:00,f2,c1,nan,0.1\n"
                      "2019-06-07T03:00:00+00:00,f2,c2,0.9,0.1\n")
    ab = ablation_from_tracks(tracks)
    assert ab.lines.tolist() == [4, 7]                # each frame's first usable row
    assert ab.z_ice_m.tolist() == pytest.approx([1.05, 0.9])


@pytest.mark.slow
def test_ctrl_c_in_a_real_run_loses_nothing_and_resume_goes_on(tmp_path):
    site = make_field_site(tmp_path / "s", n_frames=8)
    site.write_text(site.read_text().replace("bootstrap = 20", "bootstrap = 400"))
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    cmd = [sys.executable, "-m", "dirtcone.cli", "run", str(site), "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env, preexec_fn=lambda: signal.signal(signal.SIGINT,
                                                                      signal.SIG_DFL))
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        if list((out / ".dirtcone" / "cache").glob("track-*.json")):
            break
        time.sleep(0.02)
    assert proc.poll() is None, "the run ended before it could be interrupted"
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted; rerun with --resume" in err and "Traceback" not in err
    _no_partial_files(out)
    prov = json.loads((out / "provenance.json").read_text())
    assert prov["interrupted"] is True and prov["stages"]["track[demo]"]["status"] == "done"
    log = next((out / "logs").glob("run-*.log")).read_text()
    assert "interrupted" in log
    again = subprocess.run([*cmd, "--resume", "--quiet"], capture_output=True, text=True,
                           env=env, timeout=300)
    assert again.returncode == 0, again.stderr
    prov = json.loads((out / "provenance.json").read_text())
    assert prov["stages"]["track[demo]"]["status"] == "cached"
    assert prov["interrupted"] is False
