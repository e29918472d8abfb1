"""Rendered frames through a tilted pinhole camera (issue #12, "vertical done right"):
a camera 20 deg down, a pile off the image's centre, and each scale method (a) the rod
beside the cone, (b) its distance with the focal length and the tilt, (c) a GCP pose,
gives the true H within 0.3 cm from the tracked frames; the single scale does not."""

from __future__ import annotations

import numpy as np
import pytest

from dirtcone.errors import ConfigError
from dirtcone.pipeline.scenes import pinhole_field_scene
from dirtcone.timelapse import geometry
from dirtcone.timelapse.evaluate import read_csv
from dirtcone.timelapse.process import run_track
from dirtcone.timelapse.site import load_timelapse_site
from dirtcone.timelapse.synthetic import FieldOptions, FieldRenderer, SceneSpec


def _spec(**field):
    opts = dict(cone_x=(0.3,), tilt_deg=20.0, camera_height_m=1.2, cone_distance_m=(2.5,))
    return SceneSpec(width=640, height=480, n_cones=1, field=FieldOptions(**{**opts, **field}))


def test_pinhole_points_are_the_camera_projections():
    """The drawn points are the projections of the pile's foot and top, and the
    measurement model gets H back from them (to the plane's second order)."""
    r = FieldRenderer(_spec())
    c = r.field_cones[0]
    assert np.linalg.norm(c.foot_m - r.camera.center_m) == pytest.approx(2.5)
    top, left, right = r.field_points(0, 0.4, 0.3, 0.05)
    foot = c.foot_m - 0.05 * geometry.UP
    np.testing.assert_allclose(top, r.camera.project(foot + 0.4 * geometry.UP)[0])
    assert left[1] == pytest.approx(right[1], abs=1e-9)  # the base stays level
    assert top[0] != pytest.approx(0.5 * (left[0] + right[0]), abs=0.5)  # leans: off-centre
    H, _ = geometry.vertical_heights_m(r.camera, foot, top, left, right)
    assert H == pytest.approx(0.4, abs=2e-3)


def test_pinhole_options_are_checked():
    with pytest.raises(ConfigError, match="cone_distance_m"):
        FieldOptions(cone_x=(0.3,), tilt_deg=10.0)
    with pytest.raises(ConfigError, match="cone_distance_m"):
        FieldOptions(cone_x=(0.3,), tilt_deg=10.0, camera_height_m=3.0, cone_distance_m=(2.0,))
    with pytest.raises(ConfigError, match="cone_base_y"):
        FieldOptions(cone_x=(0.3,), cone_base_y=(0.7,), tilt_deg=10.0, cone_distance_m=(3.0,))
    with pytest.raises(ConfigError, match="scale_method"):
        FieldOptions(scale_method="laser")


@pytest.mark.slow
def test_tilted_camera_each_method_gives_the_true_H_on_rendered_frames(tmp_path):
    sites = pinhole_field_scene(tmp_path / "scene", n_frames=16)
    truth = read_csv(tmp_path / "scene" / "truth.csv")
    errors = {}
    for method, site in sites.items():
        tracks = read_csv(run_track(load_timelapse_site(site), tmp_path / method)["tracks"])
        assert set(tracks["scale_method"]) == {method}
        j = tracks.merge(truth, on=["frame", "cone"], suffixes=("", "_t"))
        ok = j[j["cone_flag"] == "ok"]
        assert np.isfinite(ok["H_m"]).mean() >= 0.95, method
        dh = (ok["H_m"] - ok["H_m_t"]).dropna()
        errors[method] = (float(np.sqrt(np.mean(dh ** 2))), float(dh.mean()))
    for method in ("scale", "distance", "pose"):
        rms, bias = errors[method]
        assert rms <= 0.003 and abs(bias) <= 0.003, (method, errors)
    assert errors["single"][0] > 0.01, errors  # one px/m along y: foreshortened, wrong
