"""`dirtcone run` on the issue's bad inputs: frames with no usable timestamp, weather that
does not overlap the frames, a cone whose points leave the image. Each gives a clear
message in the site's report and in the run's log, the other sites go on, and no partial
output is left behind."""

from __future__ import annotations

import html
import re
from pathlib import Path

import cv2
import pytest
from test_pipeline_run import make_field_site

from dirtcone.pipeline.run import run_sites


def _log_text(out: Path) -> str:
    logs = sorted((out / "logs").glob("run-*.log"))
    assert logs, f"no run log in {out / 'logs'}"
    return logs[-1].read_text()


def _no_partial_files(out: Path) -> None:
    leftovers = [p for p in out.rglob("*") if p.is_file()
                 and (p.name.startswith(".") or re.search(r"\.(tmp|part)$", p.name))]
    assert not leftovers, leftovers


def _check(out: Path, stage: str, pattern: str, site_out: Path | None = None) -> None:
    """``out``: the run's folder (its log); ``site_out``: the site's (its report)."""
    site_out = site_out or out
    report = html.unescape((site_out / "report.html").read_text())
    assert not stage or f"stage {stage}" in report
    assert re.search(pattern, report), "the report does not say why"
    assert re.search(pattern, _log_text(out)), "the log does not say why"
    _no_partial_files(out)


@pytest.fixture()
def good_site(tmp_path):
    return make_field_site(tmp_path / "good", name="good", n_frames=6)


def test_frames_without_a_usable_timestamp(tmp_path, good_site):
    site = make_field_site(tmp_path / "a", name="a", n_frames=6)
    for p in sorted((tmp_path / "a" / "frames").iterdir()):    # PNGs carry no EXIF
        image = cv2.imread(str(p))
        p.unlink()
        cv2.imwrite(str(p.with_suffix(".png")), image)
    result = run_sites([site, good_site], tmp_path / "out", quiet=True)
    assert set(result.failed) == {"track[a]"}
    _check(tmp_path / "out", "track[a]",
           r"none of the 6 frames .* no_timestamp.*set \[camera\] timestamp",
           site_out=tmp_path / "out" / "a")
    assert not (tmp_path / "out" / "a" / "tracks.csv").exists()
    assert (tmp_path / "out" / "good" / "cones_summary.json").is_file()


def test_weather_that_does_not_overlap_the_frames(tmp_path):
    site = make_field_site(tmp_path / "b", name="b", n_frames=6)
    station = tmp_path / "b" / "station.dat"
    station.write_text(station.read_text().replace('"2019-', '"2017-'))   # two years early
    result = run_sites([site], tmp_path / "out", quiet=True)
    assert set(result.failed) == {"melt[b]"}
    _check(tmp_path / "out", "melt[b]",
           r"does not overlap the weather series of .*station\.dat.*check the dates")
    assert not (tmp_path / "out" / "melt_fit.json").exists()
    assert (tmp_path / "out" / "tracks.csv").is_file()          # the stage before stands


def test_a_cone_outside_the_image(tmp_path):
    site = make_field_site(tmp_path / "c", name="c", n_frames=6)
    text = site.read_text()
    text = re.sub(r"top_px = \[320\.000,", "top_px = [3200.000,", text)
    text = re.sub(r"left_base_px = \[280\.296,", "left_base_px = [3180.296,", text)
    text = re.sub(r"right_base_px = \[359\.704,", "right_base_px = [3259.704,", text)
    site.write_text(text)
    result = run_sites([site], tmp_path / "out", quiet=True)
    assert set(result.failed) == {"track[c]"}
    _check(tmp_path / "out", "track[c]",
           r"\[\[cones\]\] 'cone-1' top_px = \[3200\.0, .*lies outside the reference frame")
    assert not (tmp_path / "out" / "tracks.csv").exists()


def test_a_cone_whose_points_leave_the_image_while_tracked(tmp_path):
    # the cone sits at the bottom edge: its search windows leave the frame at once
    site = make_field_site(tmp_path / "d", name="d", n_frames=6)
    text = site.read_text()
    text = text.replace("top_px = [320.000, 557.575]", "top_px = [320.000, 700.575]")
    text = text.replace("left_base_px = [280.296, 576.318]", "left_base_px = [280.296, 716.3]")
    text = text.replace("right_base_px = [359.704, 576.318]",
                        "right_base_px = [359.704, 716.3]")
    site.write_text(text)
    result = run_sites([site], tmp_path / "out", quiet=True)
    # the other cone is tracked and modelled: the site goes on; the lost one is a failure
    assert set(result.failed) == {"cones[d/cone-1]"}, result.failed
    assert (tmp_path / "out" / "cones.csv").is_file()
    out = tmp_path / "out"
    pattern = r"cone-1: its points leave the image in \d+ of \d+ good frames"
    assert re.search(pattern, html.unescape((out / "report.html").read_text()))
    assert re.search(pattern, _log_text(out))
    assert not re.search(r"cone-2: its points leave", _log_text(out))
    _no_partial_files(out)


def test_tracking_summary_tallies_frame_and_point_flags():
    import pandas as pd

    from dirtcone.pipeline.tracking_summary import summarize_tracks, tracking_warnings

    nan = float("nan")
    tracks = pd.DataFrame({
        "cone": ["a"] * 5 + ["b"] * 5,
        "H_m": [0.1, nan, nan, nan, 0.1, 0.1, 0.1, 0.1, 0.1, nan],
        "flag": ["ok", "dark (median grey 8 < 30)",
                 "top: ambiguous_peak (ratio 0.95); left_base: window_edge",
                 "top: ambiguous_peak (ratio 0.97)", "ok",
                 "ok", "ok", "ok", "ok", "foggy (contrast 0.01)"]})
    s = summarize_tracks(tracks)
    assert (s["a"].n_frames, s["a"].n_good_frames, s["a"].n_values, s["a"].n_lost) == \
        (5, 4, 2, 2)
    assert s["a"].reasons == {"top: ambiguous_peak": 2, "left_base: window_edge": 1}
    assert (s["b"].n_good_frames, s["b"].n_lost) == (4, 0)
    w = tracking_warnings(s)
    assert len(w) == 1 and w[0].startswith("a: H is missing in 2 of 4 good frames")
    assert "top: ambiguous_peak (2)" in w[0]


def test_some_frames_without_a_timestamp_are_named_in_the_report_and_the_log(tmp_path):
    site = make_field_site(tmp_path / "e", name="e", n_frames=10)
    frames = sorted((tmp_path / "e" / "frames").iterdir())
    for p in frames[-2:]:                                       # two PNGs: no EXIF time
        image = cv2.imread(str(p))
        p.unlink()
        cv2.imwrite(str(p.with_suffix(".png")), image)
    result = run_sites([site], tmp_path / "out", quiet=True)
    assert not any(k.startswith("track") for k in result.failed)
    names = ", ".join(p.with_suffix(".png").name for p in frames[-2:])
    pattern = (rf"2 frame\(s\) skipped \(no_timestamp\): {re.escape(names)}; set "
               rf"\[camera\] timestamp")
    _check(tmp_path / "out", "", pattern)
