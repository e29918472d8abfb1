"""End to end on a synthetic scene with truth: stabilise, track, H and z_ice, flags, CLI,
manual picks, QA pictures, and failures flagged rather than wrong."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pandas as pd
import pytest

from dirtcone.cli import main as cli_main
from dirtcone.errors import ConfigError, InputDataError
from dirtcone.timelapse.evaluate import (
    MATRIX_COLUMNS,
    flag_scores,
    read_csv,
    stabilization_errors,
    static_grid,
    track_errors,
)
from dirtcone.timelapse.process import (
    STABILIZATION_COLUMNS,
    TRACK_COLUMNS,
    cone_row_flag,
    run_stabilize,
    run_track,
)
from dirtcone.timelapse.scenes import synth_scene
from dirtcone.timelapse.site import load_timelapse_site
from dirtcone.timelapse.stabilize import apply_matrix
from dirtcone.timelapse.synthetic import (
    DEFECTS,
    SceneSpec,
    default_bad_frames,
    night_frames,
    render_scene,
)

W, H = 640, 480


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    out = tmp_path_factory.mktemp("scene")
    site_path = synth_scene(out, n_frames=30, size=(W, H), seed=5)
    return out, site_path, read_csv(out / "truth.csv")


@pytest.fixture(scope="module")
def tracked(scene, tmp_path_factory):
    _, site_path, _ = scene
    out = tmp_path_factory.mktemp("track")
    assert cli_main(["track", str(site_path), "--out", str(out)]) == 0
    return out


def test_outputs_have_the_contract_columns_and_provenance(tracked):
    stab = read_csv(tracked / "stabilization.csv")
    tracks = read_csv(tracked / "tracks.csv")
    assert tuple(stab.columns) == STABILIZATION_COLUMNS
    assert tuple(tracks.columns) == TRACK_COLUMNS
    head = (tracked / "tracks.csv").read_text().splitlines()[:12]
    assert any(line.startswith("# version:") for line in head)
    assert any(line.startswith("# inputs_sha256:") for line in head)
    for png in ("contact_sheet.png", "stabilization_residuals.png", "H_z_ice.png"):
        assert cv2.imread(str(tracked / "qa" / png)) is not None


def test_stabilization_matches_truth_across_the_daylight_cycle(scene, tracked):
    _, _, truth = scene
    errors = stabilization_errors(truth, read_csv(tracked / "stabilization.csv"),
                                  static_grid(W, H))
    rms = math.sqrt(np.mean(np.square(list(errors.values()))))
    assert len(errors) >= 18
    assert rms < 0.3  # the target across the daylight cycle
    assert max(errors.values()) < 0.3


def test_bad_frames_flagged_with_precision_and_recall(scene, tracked):
    _, _, truth = scene
    stab = read_csv(tracked / "stabilization.csv")
    precision, recall = flag_scores(truth, stab)
    assert precision >= 0.95 and recall >= 0.95
    # Every default defect is in the scene (none lost on a night frame).
    assert set(DEFECTS) <= set(truth["expected_flag"])
    flags = dict(zip(stab["frame"], stab["flag"], strict=True))
    expected = truth.drop_duplicates("frame").set_index("frame")["expected_flag"]
    for frame, why in expected.items():
        if why != "ok":
            assert flags[frame].startswith(why), (frame, why, flags[frame])


def test_H_and_z_ice_match_truth(scene, tracked):
    _, _, truth = scene
    errors = track_errors(truth, read_csv(tracked / "tracks.csv"))
    assert errors["H_rms_m"] < 0.005 and errors["z_rms_m"] < 0.01
    assert errors["n_ok"] >= 0.9 * errors["n_good_frames_rows"]
    tracks = read_csv(tracked / "tracks.csv")
    # A flagged value is NaN, never a guess (the rule is per value: see cone_row_flag).
    flagged = tracks[tracks["flag"] != "ok"]
    assert flagged["H_m"].isna().all()
    base_bad = flagged["flag"].str.contains("left_base:|right_base:|z_ice:")
    assert flagged.loc[base_bad, "z_ice_m"].isna().all()
    point_bad = tracks["flag"].str.contains("top:|left_base:|right_base:")
    assert tracks.loc[point_bad, "H_m"].isna().all()
    assert tracks.loc[tracks["flag"] == "ok", ["H_m", "z_ice_m"]].notna().all().all()


@pytest.fixture(scope="module")
def sinking_scene(tmp_path_factory):
    """A camera sinking 4 cm/day (its rods melting out), tracked."""
    root = tmp_path_factory.mktemp("sinking")
    site_path = synth_scene(root / "scene", n_frames=20, size=(W, H), seed=6,
                            camera_sink_m_per_day=0.04, bad_frames=())
    run_track(load_timelapse_site(site_path), root / "out")
    return root / "scene", root / "out"


def _copy_with_name_times(src, work):
    """A copy of a synthetic scene timed from its file names (OpenCV drops EXIF when a
    test rewrites a frame)."""
    (work / "frames").mkdir(parents=True)
    for p in (src / "frames").iterdir():
        (work / "frames" / p.name).write_bytes(p.read_bytes())
    (work / "site.toml").write_text((src / "site.toml").read_text().replace(
        'timestamp = "exif"', 'timestamp = "IMG_%Y%m%d_%H%M%S"'))
    return work / "site.toml"


def _paint_disc(path, x, y, radius=14):
    img = cv2.imread(str(path))
    cv2.circle(img, (round(x), round(y)), radius, (40, 200, 240), -1)  # a bird, a glove
    cv2.imwrite(str(path), img, [cv2.IMWRITE_JPEG_QUALITY, 92])


def test_camera_translation_is_caught_by_the_static_scale_object(sinking_scene):
    """Stabilisation on the far background cannot see a translation, z_ice would be
    biased by the sink; the static scale rod's apparent rise reveals it, and z_ice is
    flagged instead of wrong."""
    scene, out = sinking_scene
    truth = read_csv(scene / "truth.csv")
    tracks = read_csv(out / "tracks.csv").merge(truth, on=["frame", "cone"],
                                                suffixes=("", "_t"))
    check = read_csv(out / "scale_check.csv").merge(
        truth.drop_duplicates("frame"), on="frame", suffixes=("", "_t"))
    # The first checked frame is the reference (the night frame before it is skipped).
    hours = pd.to_datetime(check["time"]) - pd.to_datetime(check["time"]).iloc[0]
    sink_m = 0.04 * hours.dt.total_seconds() / 86400
    ok = check["flag"].str.startswith(("ok", "near_field_shift"))
    # The thin rod is tracked to about a pixel (6 mm at 153 px/m), within the 1 cm limit.
    assert np.abs(check.loc[ok, "near_field_shift_m"] - sink_m[ok]).max() < 0.007
    shifted = tracks[tracks["flag"].str.startswith("z_ice: near_field_shift")]
    assert len(shifted) >= 4
    assert shifted["z_ice_m"].isna().all() and shifted["H_m"].notna().all()
    assert np.abs(shifted["H_m"] - shifted["H_m_t"]).max() < 0.005  # H is unaffected
    kept = tracks[tracks["flag"] == "ok"]
    # Below the 1 cm tolerance z_ice is kept, and off by no more than the sink.
    assert np.abs(kept["z_ice_m"] - kept["z_ice_m_t"]).max() < 0.012


def test_near_field_shift_nans_z_ice_even_when_another_point_is_flagged(sinking_scene,
                                                                         tmp_path):
    """Review finding 1: with cone-1's top occluded on a frame whose camera has sunk
    past the limit, z_ice (from the base points) must still be NaN and flagged."""
    scene, _ = sinking_scene
    truth = read_csv(scene / "truth.csv")
    site_path = _copy_with_name_times(scene, tmp_path / "work")
    victim = truth[(truth["cone"] == "cone-1") & truth["time"].str.contains("T20:00")
                   & (truth["expected_flag"] == "ok")].iloc[0]
    _paint_disc(site_path.parent / "frames" / victim["frame"], victim["top_x_px"],
                victim["top_y_px"])
    run_track(load_timelapse_site(site_path), tmp_path / "out")
    tracks = read_csv(tmp_path / "out" / "tracks.csv")
    check = read_csv(tmp_path / "out" / "scale_check.csv").set_index("frame")
    assert check.loc[victim["frame"], "flag"].startswith("near_field_shift")
    row = tracks[(tracks["frame"] == victim["frame"]) & (tracks["cone"] == "cone-1")].iloc[0]
    assert row["flag"].startswith("top:")
    assert "z_ice: near_field_shift" in row["flag"]
    assert math.isnan(row["z_ice_m"]) and math.isnan(row["H_m"])


def test_cone_row_flag_rule():
    ok = {"top": "ok", "left_base": "ok", "right_base": "ok"}
    assert cone_row_flag(ok, None) == ("ok", True)
    assert cone_row_flag(ok, "ok", manual_used=True) == ("manual", True)
    # A flagged top: H is NaN (its point is), z_ice from the base points is kept.
    assert cone_row_flag({**ok, "top": "low_correlation (0.40)"}, "ok") == (
        "top: low_correlation (0.40)", True)
    assert cone_row_flag({**ok, "left_base": "window_edge"}, None) == (
        "left_base: window_edge", False)
    flag, z_ok = cone_row_flag({**ok, "top": "refine_failed"},
                               "near_field_shift (+2.6 cm: camera translation?)")
    assert not z_ok
    assert flag == "top: refine_failed; z_ice: near_field_shift (+2.6 cm: camera translation?)"
    # The scale points failed: the guard could not run, z_ice is not trusted.
    flag, z_ok = cone_row_flag(ok, "p0: low_correlation (0.30)")
    assert not z_ok and flag == "z_ice: near_field_unchecked (p0: low_correlation (0.30))"


def test_stabilize_in_parallel_batches_equals_serial(scene, tracked, tmp_path):
    _, site_path, _ = scene
    run_stabilize(load_timelapse_site(site_path), tmp_path, workers=2)
    serial = read_csv(tracked / "stabilization.csv").set_index("frame")
    batched = read_csv(tmp_path / "stabilization.csv").set_index("frame").loc[serial.index]
    assert (batched["flag"] == serial["flag"]).all()
    ok = serial["flag"] == "ok"
    cols = list(MATRIX_COLUMNS)
    # A batch's first frame starts from feature matching, the serial run's from the
    # previous frame's transform, and ECC converges to within its tolerance of the
    # same point, where RANSAC may keep other patches. Measured: 20 of 21 frames
    # within 0.005 px, one 0.086 px (the constant-light target is 0.1 px).
    grid = static_grid(W, H)
    diffs = {}
    for name in serial.index[ok]:
        a = batched.loc[name, cols].to_numpy(float).reshape(3, 3)
        b = serial.loc[name, cols].to_numpy(float).reshape(3, 3)
        diffs[name] = float(np.abs(apply_matrix(a, grid) - apply_matrix(b, grid)).max())
    assert np.median(list(diffs.values())) < 0.01
    assert max(diffs.values()) < 0.1


def test_manual_picks_override_validate_and_export(scene, tracked, tmp_path):
    _, site_path, truth = scene
    export = read_csv(tracked / "picks_export.csv")
    assert tuple(export.columns) == ("frame", "cone", "point", "x_px", "y_px")
    # Exported picks are in each frame's own pixels: a truth point mapped by the inverse
    # of that frame's true matrix must agree with them.
    stab = read_csv(tracked / "stabilization.csv").set_index("frame")
    frame = stab.index[stab["flag"] == "ok"][5]
    row = truth[(truth["frame"] == frame) & (truth["cone"] == "cone-1")].iloc[0]
    m = row[list(MATRIX_COLUMNS)].to_numpy(float).reshape(3, 3)
    top = np.linalg.inv(m) @ [row["top_x_px"], row["top_y_px"], 1.0]
    picked = export[(export["frame"] == frame) & (export["cone"] == "cone-1")
                    & (export["point"] == "top")].iloc[0]
    assert np.hypot(picked["x_px"] - top[0] / top[2], picked["y_px"] - top[1] / top[2]) < 0.5
    # A person moves that top by 3 px: override uses it, validate reports it.
    picks = tmp_path / "picks.csv"
    picks.write_text("frame,cone,point,x_px,y_px\n"
                     f"{frame},cone-1,top,{picked['x_px']},{picked['y_px'] - 3.0}\n")
    site = load_timelapse_site(site_path)
    paths = run_track(site, tmp_path / "override", picks=picks)
    tracks = read_csv(tmp_path / "override" / "tracks.csv")
    over = tracks[(tracks["frame"] == frame) & (tracks["cone"] == "cone-1")].iloc[0]
    assert over["flag"] == "manual"
    assert over["top_y_px"] == pytest.approx(row["top_y_px"] - 3.0, abs=0.6)
    assert "picks_unused" not in paths
    paths = run_track(site, tmp_path / "validate", picks=picks, picks_mode="validate")
    val = read_csv(paths["picks_validation"]).iloc[0]
    assert val["tracked_y_px"] - val["pick_y_px"] == pytest.approx(3.0, abs=0.6)


def test_picks_that_match_no_frame_are_reported(scene, tracked, tmp_path, caplog):
    _, site_path, _ = scene
    stab = read_csv(tracked / "stabilization.csv")
    flagged = stab.loc[stab["flag"].str.startswith("blurred"), "frame"].iloc[0]
    picks = tmp_path / "picks.csv"
    picks.write_text("frame,cone,point,x_px,y_px\n"
                     "IMG_2019O607_120000.jpg,cone-1,top,300.0,200.0\n"  # a typo
                     f"{flagged},cone-2,left_base,310.0,330.0\n")
    with caplog.at_level("WARNING", logger="dirtcone.timelapse.process"):
        paths = run_track(load_timelapse_site(site_path), tmp_path / "out", picks=picks)
    assert "2 manual pick(s) matched no tracked frame" in caplog.text
    unused = read_csv(paths["picks_unused"])
    assert tuple(unused.columns) == ("frame", "cone", "point", "x_px", "y_px", "reason")
    reasons = dict(zip(unused["frame"], unused["reason"], strict=True))
    assert reasons["IMG_2019O607_120000.jpg"] == "no frame of that name"
    assert reasons[flagged].startswith("frame not tracked (blurred")


def test_occluded_point_is_flagged_not_wrong(scene, tmp_path):
    src, _, truth = scene
    site = load_timelapse_site(_copy_with_name_times(src, tmp_path / "occluded"))
    good = truth[(truth["expected_flag"] == "ok") & (truth["cone"] == "cone-1")]
    victim = good.iloc[len(good) // 2]
    _paint_disc(site.frames_dir / victim["frame"], victim["top_x_px"], victim["top_y_px"])
    run_track(site, tmp_path / "out")
    tracks = read_csv(tmp_path / "out" / "tracks.csv")
    row = tracks[(tracks["frame"] == victim["frame"]) & (tracks["cone"] == "cone-1")].iloc[0]
    assert row["flag"].startswith("top:")
    assert math.isnan(row["top_y_px"]) and math.isnan(row["H_m"])
    after = tracks[(tracks["cone"] == "cone-1") & (tracks["flag"] == "ok")]
    later = pd.merge(after, good, on=["frame", "cone"], suffixes=("", "_t"))
    later = later[later["time"] > row["time"]]
    assert len(later) >= 3  # the tracker picks the point up again after the occlusion
    assert np.abs(later["top_y_px"] - later["top_y_px_t"]).max() < 1.0


def test_synthetic_scene_is_deterministic(scene, tmp_path):
    src, _, truth = scene
    again = synth_scene(tmp_path, n_frames=30, size=(W, H), seed=5)
    t2 = read_csv(tmp_path / "truth.csv")
    pd.testing.assert_frame_equal(truth, t2)
    assert again.read_text() == (src / "site.toml").read_text()
    name = truth["frame"].iloc[3]
    assert (tmp_path / "frames" / name).read_bytes() == (src / "frames" / name).read_bytes()


@pytest.mark.parametrize("n_frames", [20, 30, 40, 48])
def test_default_defects_land_on_day_frames(n_frames):
    spec = SceneSpec(n_frames=n_frames)
    night = night_frames(spec)
    bad = default_bad_frames(n_frames, night)
    assert sorted(k for _, k in bad) == sorted(DEFECTS)
    assert len({i for i, _ in bad}) == len(DEFECTS)
    assert not any(night[i] for i, _ in bad)


def test_a_defect_on_a_night_frame_is_refused(tmp_path):
    spec = SceneSpec(width=320, height=240, n_frames=20, bad_frames=((0, "blurred"),))
    assert night_frames(spec)[0]
    z = np.zeros(20)
    with pytest.raises(ConfigError, match="night frame"):
        render_scene(tmp_path, spec, z_ice_m=z, height_m=z + 0.2)
    assert not (tmp_path / "frames").exists()


def test_cone_point_outside_the_frame_is_refused(scene, tmp_path):
    src, _, _ = scene
    text = (src / "site.toml").read_text()
    start = text.index("top_px = [", text.index('name = "cone-2"'))
    end = text.index("\n", start)
    site_path = tmp_path / "site.toml"
    site_path.write_text(text[:start] + f"top_px = [{W + 40}.0, 200.0]" + text[end:])
    (tmp_path / "frames").symlink_to(src / "frames")
    with pytest.raises(InputDataError, match=r"'cone-2' top_px .* outside the reference "
                                             r"frame .* \(640x480 px"):
        run_track(load_timelapse_site(site_path), tmp_path / "out")


def test_cli_errors_are_one_line(tmp_path, capsys):
    bad = tmp_path / "site.toml"
    bad.write_text('[camera]\nframes = "nowhere"\n[camera.scale]\npoints_px = [[0, 0], '
                   '[0, 100]]\nlength_m = 1.0\n[[cones]]\nname = "a"\ntop_px = [5, 5]\n'
                   'left_base_px = [0, 10]\nright_base_px = [10, 10]\n')
    assert cli_main(["track", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "frames folder not found" in err and len(err.strip().splitlines()) == 1
    assert cli_main(["synth-scene", "--out", str(tmp_path / "s"), "--size", "big"]) == 2
