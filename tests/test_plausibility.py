"""Plausibility across cones and inputs: bounds on the scale inputs, each refusal naming its
key; a NaN never passes a comparison of sources; a cone whose lowering disagrees with the
others' is named and left out of the melt fit's average (reliability review 2, findings
4, 5, 11)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_timelapse_geometry import FOCAL, _camera, _dist, _scales, _scene_site

from dirtcone.errors import ConfigError
from dirtcone.pipeline.melt_window import ablation_from_tracks, cone_outliers
from dirtcone.timelapse.scales import check_focal_px, check_rod_direction

FOOT = (2.0, 9.0, 0.0)


@pytest.mark.parametrize(("camera", "extra", "message"), [
    (f"focal_px = {FOCAL}\ntilt_deg = 20.0", "distance_m = 0.01",
     r"distance_m: must lie between 0.5 and 100 m"),
    (f"focal_px = {FOCAL}\ntilt_deg = 20.0", "distance_m = 1e6",
     r"distance_m: must lie between 0.5 and 100 m"),
    (f"focal_px = {FOCAL}\ntilt_deg = 20.0", "distance_m = 9.2\ndistance_sigma_m = 1e6",
     r"distance_sigma_m: must be at most half of distance_m"),
    (f"focal_px = {FOCAL}\ntilt_deg = -80.0", "distance_m = 9.2",
     r"tilt_deg: must lie between -60 and 60 degrees"),
    ("focal_px = 1e9\ntilt_deg = 20.0", "distance_m = 9.2",
     r"\[camera\] focal_px = 1e\+09 px gives a field of view"),
    ("focal_px = 1\ntilt_deg = 20.0", "distance_m = 9.2",
     r"\[camera\] focal_px = 1 px gives a field of view"),
    (f"focal_px = {FOCAL}\ntilt_deg = 20.0",
     "scale = { points_px = [[100.0, 540.0], [300.0, 540.0]], length_m = 0.5 }",
     r"'c' scale.points_px: the rod's points .* lean 90 deg from the image's vertical"),
])
def test_implausible_scale_inputs_are_refused_naming_the_key(tmp_path, camera, extra,
                                                              message):
    path, ref, _ = _scene_site(tmp_path, camera=camera, cones=[("c", FOOT, extra)])
    with pytest.raises(ConfigError, match=message):
        _scales(path, ref)


def test_a_plausible_distance_still_works(tmp_path):
    cam = _camera(tilt_deg=20.0)
    path, ref, _ = _scene_site(tmp_path, camera=f"focal_px = {FOCAL}\ntilt_deg = 20.0",
                               cones=[("c", FOOT, f"distance_m = {_dist(cam, FOOT)}")])
    assert _scales(path, ref).by_cone["c"].method == "distance"


def test_the_checks_alone():
    check_focal_px(1000.0, 1920, "f")                 # 88 deg: fine
    with pytest.raises(ConfigError, match="f = 1e\\+09 px"):
        check_focal_px(1e9, 1920, "f")
    with pytest.raises(ConfigError, match="f = nan px"):
        check_focal_px(math.nan, 1920, "f")
    check_rod_direction([[10, 500], [12, 300]], 0.0, "rod")
    check_rod_direction([[10, 500], [200, 300]], 20.0, "rod")   # a rolled camera
    with pytest.raises(ConfigError, match="rod: the rod's points"):
        check_rod_direction([[100.0, 540.0], [300.0, 540.0]], 0.0, "rod")
    with pytest.raises(ConfigError, match="rod: the rod's points"):
        check_rod_direction([[100.0, 540.0], [100.0, math.nan]], 0.0, "rod")


# ----------------------------------------------------------- cones agreeing in the melt fit

HEADER = ("# z_ice_m: \"bare-ice lowering since the reference frame, positive downward [m]\"\n"
          "time,frame,cone,H_m,z_ice_m,flag,H_sigma_m,z_ice_sigma_m\n")


def _tracks(path, factors: dict[str, float], n: int = 20, noise_m: float = 0.002):
    rng = np.random.default_rng(0)
    rows = []
    for i in range(n):
        t = f"2019-06-{7 + i // 4:02d}T{6 + 3 * (i % 4):02d}:00:00+00:00"
        truth = 0.04 * i
        for cone, k in factors.items():
            z = k * truth + rng.normal(0, noise_m)
            rows.append(f"{t},IMG_{i}.jpg,{cone},0.23,{z:.5f},,0.003,{0.003 * k:.5f}\n")
    path.write_text(HEADER + "".join(rows))
    return path


def test_a_cone_whose_lowering_disagrees_is_named_and_left_out(tmp_path):
    tracks = _tracks(tmp_path / "tracks.csv", {"cone-1": 10.0, "cone-2": 1.0, "cone-3": 1.0})
    bad, score = cone_outliers(tracks)
    assert bad == ["cone-1"] and score["cone-1"] > 3
    notes = []
    ab = ablation_from_tracks(tracks, notes)
    assert any(n.startswith("cone_outlier:") and "cone-1" in n and "cone-2" not in n
               for n in notes), notes
    assert ab.path == tracks
    assert ab.z_ice_m[-1] == pytest.approx(0.04 * 19, abs=0.01)   # cones 2 and 3 only


def test_cones_that_agree_are_all_averaged(tmp_path):
    tracks = _tracks(tmp_path / "tracks.csv", {"cone-1": 1.1, "cone-2": 1.0, "cone-3": 0.95})
    assert cone_outliers(tracks)[0] == []
    notes = []
    ab = ablation_from_tracks(tracks, notes)
    assert not [n for n in notes if "cone_outlier" in n]
    assert ab.z_ice_m[-1] == pytest.approx(0.04 * 19 * (1.1 + 1.0 + 0.95) / 3, abs=0.01)


def test_two_cones_cannot_name_an_outlier(tmp_path):
    tracks = _tracks(tmp_path / "tracks.csv", {"cone-1": 10.0, "cone-2": 1.0})
    assert cone_outliers(tracks)[0] == []
