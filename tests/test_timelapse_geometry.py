"""Camera geometry (dirtcone.timelapse.geometry): the pinhole model, the pose from
ground-control points, H along the true vertical, and the error bars, against exact
synthetic projections."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dirtcone.errors import ConfigError
from dirtcone.timelapse import geometry as g

SIZE = (4608, 3456)
CENTRE = ((SIZE[0] - 1) / 2, (SIZE[1] - 1) / 2)
FOCAL = 3200.0


def _camera(tilt_deg=20.0, k1=0.0, k2=0.0, roll_deg=0.0):
    return g.PinholeCamera.from_angles(FOCAL, CENTRE, tilt_deg=tilt_deg, roll_deg=roll_deg,
                                       center_m=(0.0, 0.0, 2.0), k1=k1, k2=k2)


def _gcps(camera, n=8):
    """Stakes' feet and tops spread over the scene in front of the camera (local m)."""
    xs = [-3.0, 3.0, -1.5, 2.0, -2.5, 1.0, 0.5, -0.5, 3.5, -3.5]
    ys = [5.0, 6.0, 8.0, 9.0, 11.0, 12.0, 6.5, 10.0, 13.0, 7.5]
    zs = [0.0, 1.5, 0.0, 1.5, 0.0, 1.5, 0.8, 0.3, 1.0, 0.6]
    local = np.column_stack([xs[:n], ys[:n], zs[:n]])
    return camera.project(local), local


def _row(camera, foot, h, half_width, ref_foot=None, ref_h=None):
    """The 10 pixel coordinates of a cone's row (this frame and the reference's base)."""
    now = g.cone_points_px(camera, foot, h, half_width)
    ref = g.cone_points_px(camera, foot if ref_foot is None else ref_foot,
                           h if ref_h is None else ref_h, half_width)
    return np.concatenate([now.ravel(), ref[1], ref[2]])


def test_project_and_rays_are_inverse_with_distortion():
    cam = _camera(tilt_deg=15.0, k1=-0.08, k2=0.01, roll_deg=2.0)
    pts = np.array([[1.0, 6.0, 0.0], [-2.5, 10.0, 1.3], [3.0, 4.0, -0.5]])
    px = cam.project(pts)
    d = cam.rays(px)
    expected = (pts - cam.center_m) / np.linalg.norm(pts - cam.center_m, axis=1)[:, None]
    np.testing.assert_allclose(d, expected, atol=1e-10)


def test_tilted_camera_looks_down_its_tilt():
    cam = _camera(tilt_deg=20.0)
    assert cam.tilt_deg() == pytest.approx(20.0)
    # A point on the optical axis images at the principal point.
    ahead = cam.center_m + 5.0 * np.array([0.0, math.cos(math.radians(20)),
                                           -math.sin(math.radians(20))])
    np.testing.assert_allclose(cam.project(ahead)[0], CENTRE, atol=1e-9)


def test_level_camera_scale_at_the_image_centre_is_f_over_distance():
    cam = _camera(tilt_deg=0.0)
    foot = np.array([0.0, 7.0, 2.0])  # on the optical axis
    px_per_m, up = g.vertical_scale_at(cam, foot)
    assert px_per_m == pytest.approx(FOCAL / 7.0, rel=1e-3)
    np.testing.assert_allclose(up, [0.0, -1.0], atol=1e-9)


def test_tilt_foreshortens_the_vertical_and_turns_it_off_centre():
    """On the optical axis a vertical is seen at cos(tilt) f / D px/m (the vertical
    makes the tilt's angle with the image plane); off the centre it leans."""
    cam = _camera(tilt_deg=25.0)
    t = math.radians(25.0)
    foot = cam.center_m + 7.0 * np.array([0.0, math.cos(t), -math.sin(t)])
    px_per_m, up = g.vertical_scale_at(cam, foot)
    assert px_per_m == pytest.approx(math.cos(t) * FOCAL / 7.0, rel=1e-3)
    np.testing.assert_allclose(up, [0.0, -1.0], atol=1e-9)
    _, up_right = g.vertical_scale_at(cam, np.array([3.0, 6.0, 0.0]))  # right, below
    assert abs(up_right[0]) > 0.05  # "up" leans off the image's y axis


def test_pose_from_exact_gcps_is_recovered_with_distortion():
    cam = _camera(tilt_deg=20.0, k1=-0.05, k2=0.004)
    img, local = _gcps(cam, n=10)
    pose = g.fit_pose(img, local, focal_px=FOCAL, principal_px=CENTRE, size_px=SIZE)
    assert pose.fitted_distortion
    assert pose.rms_residual_px < 1e-6
    np.testing.assert_allclose(pose.camera.center_m, cam.center_m, atol=1e-6)
    assert pose.camera.k1 == pytest.approx(-0.05, abs=1e-6)
    assert pose.camera.k2 == pytest.approx(0.004, abs=1e-5)


@pytest.mark.parametrize("foot", [(2.5, 7.0, 0.0), (-3.0, 11.0, 0.0), (0.8, 4.0, 0.0)])
def test_tilted_20_deg_off_centre_cone_gives_true_H_within_3_mm(foot):
    """The issue's target: a camera tilted 20 deg down, a cone off the image centre, H
    within 0.3 cm; with GCP picks of 0.5 px noise, for the pose method, and exactly for
    the distance method with the true tilt. The single scale (a rod elsewhere) fails."""
    cam = _camera(tilt_deg=20.0)
    img, local = _gcps(cam)
    rng = np.random.default_rng(3)
    pose = g.fit_pose(img + rng.normal(0, 0.5, img.shape), local, focal_px=FOCAL,
                      principal_px=CENTRE, size_px=SIZE, distortion=False)
    row = _row(cam, foot, 1.2, 0.4)
    assert abs(g.pose_scale(pose).measure(row)[0] - 1.2) < 0.003
    dist = float(np.linalg.norm(np.asarray(foot) - cam.center_m))
    by_distance = g.distance_scale(focal_px=FOCAL, principal_px=CENTRE, tilt_deg=20.0,
                                   distance_m=dist)
    assert by_distance.measure(row)[0] == pytest.approx(1.2, abs=1e-5)
    rod_foot = np.array([0.0, 6.0, 0.0])
    rod = cam.project(np.array([rod_foot, rod_foot + np.array([0, 0, 1.5])]))
    single = g.rod_scale(rod, 1.5, sigma_px=0.3, length_sigma_m=0.005, along_rod=False)
    assert abs(single.measure(row)[0] - 1.2) > 0.01


def test_z_ice_follows_the_true_vertical():
    cam = _camera(tilt_deg=20.0)
    img, local = _gcps(cam)
    pose = g.fit_pose(img, local, focal_px=FOCAL, principal_px=CENTRE, size_px=SIZE)
    foot = np.array([-2.0, 9.0, 0.0])
    row = _row(cam, foot - np.array([0, 0, 0.45]), 1.6, 0.4, ref_foot=foot, ref_h=1.2)
    h, z = g.pose_scale(pose).measure(row)
    assert h == pytest.approx(1.6, abs=1e-6)
    assert z == pytest.approx(0.45, abs=1e-6)  # lowering, positive down


def test_rod_beside_the_cone_is_close_but_first_order():
    cam = _camera(tilt_deg=10.0)
    foot = np.array([1.0, 6.0, 0.0])
    rod = cam.project(np.array([foot + np.array([0.5, 0, 0]), foot + np.array([0.5, 0, 1.2])]))
    scale = g.rod_scale(rod, 1.2, sigma_px=0.3, length_sigma_m=0.003, along_rod=True)
    h, _ = scale.measure(_row(cam, foot, 1.2, 0.4))
    assert h == pytest.approx(1.2, rel=0.02)


def test_rod_with_the_camera_angles_is_exact():
    """A rod on the ice anywhere near the cone, with the camera's tilt and focal length:
    the rod fixes the ice level, the camera model the rest."""
    cam = _camera(tilt_deg=25.0)
    foot = np.array([1.5, 4.0, 0.0])
    rod_foot = foot + np.array([0.6, 0.4, 0.0])
    rod = cam.project(np.array([rod_foot, rod_foot + np.array([0, 0, 1.5])]))
    angles = {"focal_px": FOCAL, "principal_px": CENTRE, "tilt_deg": 25.0, "roll_deg": 0.0}
    scale = g.rod_scale(rod, 1.5, sigma_px=0.3, length_sigma_m=0.003, along_rod=True,
                        camera=angles)
    row = _row(cam, foot - np.array([0, 0, 0.2]), 1.4, 0.4, ref_foot=foot, ref_h=1.2)
    h, z = scale.measure(row)
    assert h == pytest.approx(1.4, abs=1e-6)
    assert z == pytest.approx(0.2, abs=1e-6)
    first_order = g.rod_scale(rod, 1.5, sigma_px=0.3, length_sigma_m=0.003, along_rod=True)
    assert abs(first_order.measure(row)[0] - 1.4) > 0.01


@pytest.mark.parametrize(("change", "message"), [
    ("few", "at least 4 ground-control points"),
    ("collinear_image", "collinear in the image"),
    ("collinear_space", "collinear"),
    ("outside", "outside the frame"),
    ("mm", "millimetres"),
    ("utm", "map coordinates"),
    ("swapped", "reprojection residual"),
])
def test_bad_gcps_are_refused_with_a_clear_message(change, message):
    cam = _camera()
    img, local = _gcps(cam)
    if change == "few":
        img, local = img[:3], local[:3]
    elif change == "collinear_image":
        img = np.column_stack([np.linspace(100, 4000, len(img)), np.full(len(img), 2000.0)])
    elif change == "collinear_space":
        local = np.column_stack([np.linspace(-2, 2, 6), np.linspace(5, 10, 6), np.zeros(6)])
        img = cam.project(local) + np.array([[0, 0], [0, 5], [0, -5], [0, 3], [0, 0], [0, 1]])
    elif change == "outside":
        img = img.copy()
        img[2] = [5000.0, 100.0]
    elif change == "mm":
        local = local * 1000.0
    elif change == "utm":
        local = local + np.array([340000.0, 5090000.0, 1900.0])
    elif change == "swapped":
        img = img.copy()
        img[[0, 4]] = img[[4, 0]]
    with pytest.raises(ConfigError, match=message):
        g.fit_pose(img, local, focal_px=FOCAL, principal_px=CENTRE, size_px=SIZE,
                   distortion=False)


def test_distance_must_be_positive():
    with pytest.raises(ConfigError, match="distance_m: must be positive"):
        g.distance_scale(focal_px=FOCAL, principal_px=CENTRE, tilt_deg=10.0, distance_m=0.0)


def test_point_and_stabilisation_sigmas():
    assert g.point_sigma_px(0.6) == pytest.approx(0.3)
    assert g.point_sigma_px(0.02) == g.DEFAULT_POINT_SIGMA_PX
    assert g.point_sigma_px(math.nan) == g.DEFAULT_POINT_SIGMA_PX
    static = np.array([(x, y) for x in range(0, 4600, 500) for y in range(0, 900, 300)], float)
    inside = g.stabilization_sigma_px(0.02, static_points_px=static, at_px=(2300, 450))
    below = g.stabilization_sigma_px(0.02, static_points_px=static, at_px=(2300, 3000))
    assert below > 2 * inside
    assert inside == pytest.approx(g.LEVERAGE_FACTOR * 0.02 / math.sqrt(2), rel=0.3)
    assert g.stabilization_sigma_px(0.02) == pytest.approx(3.3 * 0.02 / math.sqrt(2))


def test_propagation_matches_the_analytic_single_scale_error():
    """Single scale: H = dy / s, s = d / L; sigma_H^2 = (sigma_top^2 + sigma_base^2 / 2)
    / s^2 + H^2 (2 sigma_p^2 / d^2 + (sigma_L / L)^2) for a vertical rod."""
    rod = ((100.0, 1500.0), (100.0, 400.0))
    scale = g.rod_scale(rod, 1.5, sigma_px=0.4, length_sigma_m=0.004, along_rod=False)
    row = np.array([500, 1000, 400, 1300, 600, 1300, 400, 1300, 600, 1300], float)
    m = g.propagate(scale, row, 0.2, stab_sigma_px=0.0)
    s, d = 1100 / 1.5, 1100.0
    h = 300 / s
    expected = math.sqrt((0.2 ** 2 + 0.2 ** 2 / 2) / s ** 2
                         + h ** 2 * (2 * 0.4 ** 2 / d ** 2 + (0.004 / 1.5) ** 2))
    assert m.H_m == pytest.approx(h)
    assert m.H_sigma_m == pytest.approx(expected, rel=1e-4)


def _coverage_trials(n_trials, seed=12):
    """Monte Carlo over noisy GCP picks and surveys, ice-surface heights, tracked points
    and stabilisation shifts: the fraction of trials where |H - H_true| and |z - z_true|
    lie within 1 and 2 propagated sigmas."""
    rng = np.random.default_rng(seed)
    cam = _camera(tilt_deg=20.0)
    img, local = _gcps(cam)
    sig_gcp_px, sig_gcp_m, sig_ground, sig_pt, sig_stab = 0.5, 0.01, 0.02, 0.15, 0.1
    hits = np.zeros((2, 2))
    for _ in range(n_trials):
        loc_true = local + rng.normal(0, sig_gcp_m, local.shape)
        img_obs = cam.project(loc_true) + rng.normal(0, sig_gcp_px, img.shape)
        pose = g.fit_pose(img_obs, local, focal_px=FOCAL, principal_px=CENTRE, size_px=SIZE,
                          sigma_px=sig_gcp_px, sigma_m=sig_gcp_m, distortion=False,
                          max_residual_px=15.0)
        scale = g.pose_scale(pose, ground_z_m=0.0, ground_z_sigma_m=sig_ground)
        foot = np.array([rng.uniform(-3, 3), rng.uniform(5, 12), rng.normal(0, sig_ground)])
        h_true, dz_true = rng.uniform(0.5, 1.5), -rng.uniform(0.1, 0.8)
        row = _row(cam, foot + np.array([0, 0, dz_true]), h_true, 0.4, ref_foot=foot, ref_h=h_true)
        row += rng.normal(0, sig_pt, 10)
        row[:6] += np.tile(rng.normal(0, sig_stab, 2), 3)
        m = g.propagate(scale, row, sig_pt, stab_sigma_px=sig_stab)
        for j, (err, sigma) in enumerate(((m.H_m - h_true, m.H_sigma_m),
                                          (m.z_ice_m + dz_true, m.z_ice_sigma_m))):
            hits[j, 0] += abs(err) <= sigma
            hits[j, 1] += abs(err) <= 2 * sigma
    return hits / n_trials


def test_error_bars_cover_the_truth_as_stated():
    """The issue's target: 1 sigma covers the true H in 60-75 % of cases, 2 sigma in at
    least 90 % (and z_ice likewise)."""
    cover = _coverage_trials(300)
    assert 0.60 <= cover[0, 0] <= 0.75, cover
    assert cover[0, 1] >= 0.90, cover
    assert 0.60 <= cover[1, 0] <= 0.75, cover
    assert cover[1, 1] >= 0.90, cover


# --------------------------------------------------------------------------- site file

SITE_HEAD = """
[camera]
frames = "frames"
timestamp = "IMG_%Y%m%d_%H%M%S"
{camera}

[camera.scale]
points_px = [[{rod0x}, {rod0y}], [{rod1x}, {rod1y}]]
length_m = 1.5
"""

CONE = """
[[cones]]
name = "{name}"
top_px = [{tx}, {ty}]
left_base_px = [{lx}, {ly}]
right_base_px = [{rx}, {ry}]
{extra}
"""


def _scene_site(tmp_path, *, camera="", cones=(), gcp=None, exif=None):
    """A site file for the 20-deg camera: cones given as (name, foot, extra keys)."""
    from PIL import Image

    cam = _camera(tilt_deg=20.0)
    rod_foot = np.array([0.0, 6.0, 0.0])
    rod = cam.project(np.array([rod_foot, rod_foot + np.array([0, 0, 1.5])]))
    text = SITE_HEAD.format(camera=camera, rod0x=rod[0, 0], rod0y=rod[0, 1], rod1x=rod[1, 0],
                            rod1y=rod[1, 1])
    for name, foot, extra in cones:
        p = g.cone_points_px(cam, foot, 1.2, 0.4)
        text += CONE.format(name=name, tx=p[0, 0], ty=p[0, 1], lx=p[1, 0], ly=p[1, 1],
                            rx=p[2, 0], ry=p[2, 1], extra=extra)
    if gcp is not None:
        img, local = gcp
        rows = ",\n  ".join(f'{{ name = "g{i}", px = [{u}, {v}], m = [{x}, {y}, {z}] }}'
                            for i, ((u, v), (x, y, z)) in enumerate(zip(img, local, strict=True)))
        text += f"\n[camera.gcp]\nsigma_px = 0.5\nsigma_m = 0.0\npoints = [\n  {rows}\n]\n"
    (tmp_path / "frames").mkdir(exist_ok=True)
    ref = tmp_path / "frames" / "IMG_20190607_050000.jpg"
    ex = Image.Exif()
    for tag, value in (exif or {}).items():
        ex.get_ifd(0x8769)[tag] = value
    Image.fromarray(np.zeros((SIZE[1] // 16, SIZE[0] // 16), np.uint8)).save(ref, exif=ex)
    path = tmp_path / "site.toml"
    path.write_text(text)
    return path, ref, cam


def _scales(path, ref):
    from dirtcone.timelapse.scales import cone_scales
    from dirtcone.timelapse.site import load_timelapse_site

    return cone_scales(load_timelapse_site(path), SIZE, ref)


def _dist(cam, foot):
    return float(np.linalg.norm(np.asarray(foot) - cam.center_m))


def test_site_without_new_keys_keeps_the_single_scale_and_says_so(tmp_path):
    from dirtcone.timelapse.scales import assumption_note

    path, ref, _ = _scene_site(tmp_path, cones=[("c1", (2.0, 9.0, 0.0), "")])
    scales = _scales(path, ref)
    assert scales.by_cone["c1"].method == "single"
    assert "scale object's distance" in assumption_note(scales)


def test_site_scale_per_cone_by_each_method(tmp_path):
    cam = _camera(tilt_deg=20.0)
    img, local = _gcps(cam)
    foot_b, foot_c = (2.0, 9.0, 0.0), (-1.0, 4.5, 0.0)
    path, ref, cam = _scene_site(
        tmp_path, camera=f"focal_px = {FOCAL}\ntilt_deg = 20.0",
        cones=[("far", foot_b, f"distance_m = {_dist(cam, foot_b)}"),
               ("near", foot_c, "")], gcp=(img, local))
    scales = _scales(path, ref)
    # for "far" the distance (5 cm of 9 m) is a smaller error than the pose's foot on an
    # ice surface known to 5 cm, seen at a grazing angle; both agree
    assert {n: s.method for n, s in scales.by_cone.items()} == {"far": "distance",
                                                                 "near": "pose"}
    for name, foot in (("far", foot_b), ("near", foot_c)):
        row = _row(cam, foot, 1.2, 0.4)
        assert scales.by_cone[name].measure(row)[0] == pytest.approx(1.2, abs=0.003)
    assert scales.summary["far"]["ratio_to_single_scale"] > 1.2  # farther than the rod


def test_focal_length_from_exif(tmp_path):
    from dirtcone.timelapse.scales import focal_px_from_exif

    foot = (2.0, 9.0, 0.0)
    cam = _camera(tilt_deg=20.0)
    # 8 mm lens; a sensor of 4608 px over 11.52 mm: 400 px/mm -> 3200 px
    path, ref, _ = _scene_site(tmp_path, camera="tilt_deg = 20.0",
                               cones=[("c", foot, f"distance_m = {_dist(cam, foot)}")],
                               exif={0x920A: 8.0, 0xA20E: 400.0, 0xA210: 4})
    assert focal_px_from_exif(ref, SIZE[0]) == (pytest.approx(3200.0), pytest.approx(
        "EXIF FocalLength 8 mm, FocalPlaneXResolution"))
    scales = _scales(path, ref)
    assert scales.by_cone["c"].method == "distance"
    assert scales.by_cone["c"].measure(_row(cam, foot, 1.2, 0.4))[0] == pytest.approx(
        1.2, abs=1e-4)


@pytest.mark.parametrize(("camera", "extra", "exif", "message"), [
    ("tilt_deg = 20.0", "distance_m = 8.0", {}, r"no EXIF FocalLength.*add \[camera\] focal_px"),
    ("tilt_deg = 20.0", "distance_m = 8.0", {0x920A: 8.0},
     r"no FocalPlaneXResolution: add \[camera\] sensor_width_mm"),
    (f"focal_px = {FOCAL}", "distance_m = 8.0", {}, r"add \[camera\] tilt_deg"),
    (f"focal_px = {FOCAL}\ntilt_deg = 20.0", "distance_m = 0.0", {},
     "distance_m: must lie between 0.5 and 100 m"),
    (f"focal_px = {FOCAL}\ntilt_deg = 20.0", "distance_m = -3.0", {},
     "distance_m: must lie between 0.5 and 100 m"),
    (f"focal_px = {FOCAL}\ntilt_deg = 20.0", "distance_m = 5.0", {},
     r"two scale sources disagree: its scale \(rod\) .* distance_m gives"),
])
def test_bad_scale_keys_are_refused(tmp_path, camera, extra, exif, message):
    cam = _camera(tilt_deg=20.0)
    foot = np.array([2.0, 9.0, 0.0])
    if "5.0" in extra:  # a rod beside the cone, and a distance 40 % short
        rod = cam.project(np.array([foot + np.array([0.5, 0, 0]),
                                    foot + np.array([0.5, 0, 1.2])]))
        extra += (f"\nscale = {{ points_px = [[{rod[0, 0]}, {rod[0, 1]}], "
                  f"[{rod[1, 0]}, {rod[1, 1]}]], length_m = 1.2 }}")
    path, ref, _ = _scene_site(tmp_path, camera=camera, cones=[("c", foot, extra)], exif=exif)
    with pytest.raises(ConfigError, match=message):
        _scales(path, ref)


@pytest.mark.parametrize(("change", "message"), [
    ("few", "at least 4 ground-control points"),
    ("outside", "outside the frame"),
    ("mm", "millimetres"),
    ("collinear", "collinear"),
])
def test_bad_gcps_in_the_site_file_are_refused(tmp_path, change, message):
    cam = _camera(tilt_deg=20.0)
    img, local = _gcps(cam)
    if change == "few":
        img, local = img[:3], local[:3]
    elif change == "outside":
        img = img.copy()
        img[1] = [-40.0, 10.0]
    elif change == "mm":
        local = local * 1000
    elif change == "collinear":
        local = np.column_stack([np.linspace(-2, 2, 8), np.linspace(5, 10, 8), np.zeros(8)])
    path, ref, _ = _scene_site(tmp_path, camera=f"focal_px = {FOCAL}",
                               cones=[("c", (1.0, 7.0, 0.0), "")], gcp=(img, local))
    with pytest.raises(ConfigError, match=message):
        _scales(path, ref)


# --------------------------------------------------------------------------- the track job


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """A rendered scene (single scale: the renderer has no pinhole camera) tracked by
    the CLI, with the scale object's precision stated as exact (it is, there)."""
    from dirtcone.cli import main as cli_main
    from dirtcone.timelapse.scenes import synth_scene

    src = tmp_path_factory.mktemp("scene")
    site = synth_scene(src, n_frames=30, size=(640, 480), seed=5)
    text = site.read_text().replace("length_m = 1.5\n",
                                    "length_m = 1.5\nsigma_px = 0.0\nlength_sigma_m = 0.0\n", 1)
    site.write_text(text)
    out = tmp_path_factory.mktemp("track")
    assert cli_main(["track", str(site), "--out", str(out)]) == 0
    return src, site, out


def test_tracks_carry_error_bars_that_cover_the_truth(rendered):
    from dirtcone.timelapse.evaluate import read_csv

    src, _, out = rendered
    tracks = read_csv(out / "tracks.csv")
    assert {"H_sigma_m", "z_ice_sigma_m", "scale_method"} <= set(tracks.columns)
    assert set(tracks["scale_method"]) == {"single"}
    head = (out / "tracks.csv").read_text()
    assert "scale object's distance" in head  # the single scale's caveat, in provenance
    ok = tracks[tracks["flag"] == "ok"]
    assert (ok["H_sigma_m"] > 0).all() and (ok["z_ice_sigma_m"] > 0).all()
    assert tracks.loc[tracks["z_ice_m"].isna(), "z_ice_sigma_m"].isna().all()
    j = ok.merge(read_csv(src / "truth.csv"), on=["frame", "cone"], suffixes=("", "_t"))
    err = (j["H_m"] - j["H_m_t"]).abs()
    # 42 values: the 1-sigma band is wide; the 60-75 % is checked by the
    # Monte Carlo above and reported by benchmarks/bench_geometry.py --rendered
    assert 0.5 <= float(np.mean(err <= j["H_sigma_m"])) <= 0.85
    assert float(np.mean(err <= 2 * j["H_sigma_m"])) >= 0.9


@pytest.mark.parametrize(("extra", "message"), [
    ("distance_m = 6.0", "add [camera] tilt_deg"),
    ("distance_m = -1.0", "distance_m: must lie between 0.5 and 100 m"),
])
def test_bad_scale_keys_exit_2_and_write_nothing(rendered, tmp_path, capsys, extra, message):
    from dirtcone.cli import main as cli_main

    src, site, _ = rendered
    text = site.read_text()
    at = text.index('name = "cone-1"')
    bad = tmp_path / "site.toml"
    bad.write_text(text[:at] + extra + "\n" + text[at:])
    (tmp_path / "frames").symlink_to(src / "frames")
    out = tmp_path / "out"
    assert cli_main(["track", str(bad), "--out", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists() or not any(out.rglob("*"))


def test_track_job_uses_each_cones_scale(rendered, tmp_path):
    """Wiring: a cone with distance_m is measured by the camera model (the renderer
    draws no pinhole camera, so only the method and the size of its correction are
    checked here; the geometry itself is checked on exact projections above)."""
    import json

    from dirtcone.cli import main as cli_main
    from dirtcone.timelapse.evaluate import read_csv

    src, site, _ = rendered
    text = site.read_text()
    rod = text[text.index("points_px = [[", text.index("[camera.scale]")):]
    (x0, y0), (x1, y1) = json.loads(rod[len("points_px = "):rod.index("\n")])
    px_per_m = math.hypot(x1 - x0, y1 - y0) / 1.5
    distance = 8.0
    text = text.replace('frames = "frames"\n', f'frames = "frames"\nfocal_px = '
                        f'{px_per_m * distance}\ntilt_deg = 0.0\n', 1)
    at = text.index('name = "cone-1"')
    text = text[:at] + f"distance_m = {distance}\n" + text[at:]
    new_site = tmp_path / "site.toml"
    new_site.write_text(text)
    (tmp_path / "frames").symlink_to(src / "frames")
    out = tmp_path / "out"
    assert cli_main(["track", str(new_site), "--out", str(out)]) == 0
    tracks = read_csv(out / "tracks.csv")
    methods = tracks.groupby("cone")["scale_method"].first().to_dict()
    assert methods == {"cone-1": "distance", "cone-2": "single"}
    header = next(line for line in (out / "tracks.csv").read_text().splitlines()
                  if line.startswith("# cone_scales:"))
    summary = json.loads(header[len("# cone_scales: "):])
    # 8 m from the lens but off the image's centre, the cone's depth along the optical
    # axis is 8 m x cos(angle off the axis): a few % more px/m, a few % less H
    assert 0.94 < summary["cone-1"]["ratio_to_single_scale"] < 1.0
    ok = tracks[(tracks["flag"] == "ok") & (tracks["cone"] == "cone-1")]
    assert (ok["H_sigma_m"] > 0).all() and len(ok) > 10


def test_pose_with_a_rod_or_a_distance_is_exact_and_tighter():
    """The GCPs' camera with a rod beside the cone (the ice level) or the cone's
    distance: exact on exact projections, and a smaller error than the pose's foot on
    an ice surface known to 5 cm."""
    cam = _camera(tilt_deg=20.0)
    img, local = _gcps(cam)
    pose = g.fit_pose(img, local, focal_px=FOCAL, principal_px=CENTRE, size_px=SIZE)
    foot = np.array([-1.5, 8.0, 0.1])  # the ice 10 cm above the GCPs' z = 0
    rod_foot = foot + np.array([0.5, 0.3, 0.0])
    rod = cam.project(np.array([rod_foot, rod_foot + np.array([0, 0, 1.5])]))
    row = _row(cam, foot - np.array([0, 0, 0.3]), 1.5, 0.4, ref_foot=foot, ref_h=1.2)
    with_rod = g.rod_scale(rod, 1.5, sigma_px=0.3, length_sigma_m=0.003, along_rod=True,
                           pose=pose)
    with_distance = g.distance_scale(distance_m=float(np.linalg.norm(foot - cam.center_m)),
                                     pose=pose)
    on_ice = g.pose_scale(pose, ground_z_m=0.1)
    for scale in (with_rod, with_distance, on_ice):
        h, z = scale.measure(row)
        assert h == pytest.approx(1.5, abs=1e-6) and z == pytest.approx(0.3, abs=1e-6)
    sigmas = [g.propagate(s, row, 0.1).H_sigma_m for s in (with_rod, with_distance, on_ice)]
    assert sigmas[0] < sigmas[2] and sigmas[1] < sigmas[2]


def _near_gcps(camera):
    """Stakes' feet and tops 2.5-4 m in front of the camera (local m): there 1 cm of
    survey error is about 10 px."""
    xs = [-1.0, 1.0, -0.5, 0.8, -1.2, 0.4, 0.2, -0.3]
    ys = [2.5, 2.8, 3.2, 3.5, 3.8, 4.0, 3.0, 3.6]
    zs = [0.0, 0.8, 0.0, 0.8, 0.0, 0.8, 0.4, 0.2]
    local = np.column_stack([xs, ys, zs])
    return camera.project(local), local


def test_a_correct_pose_with_centimetre_survey_noise_at_three_metres_is_kept():
    """The pose is judged against the points' own precisions (chi-square), not a fixed
    number of pixels: 1 cm of survey noise at 3 m puts points some px off a correct
    pose (the former 3 px limit refused it); a point with swapped coordinates is still
    refused, named."""
    cam = _camera(tilt_deg=20.0)
    img, local = _near_gcps(cam)
    rng = np.random.default_rng(4)
    refused, rms = 0, []
    for _ in range(200):
        surveyed = local + rng.normal(0, 0.01, local.shape)
        picked = img + rng.normal(0, 0.5, img.shape)
        try:
            pose = g.fit_pose(picked, surveyed, focal_px=FOCAL, principal_px=CENTRE,
                              size_px=SIZE, sigma_px=0.5, sigma_m=0.01, distortion=False)
            rms.append(pose.rms_residual_px)
        except ConfigError:
            refused += 1
    assert max(rms) > 3.0          # the old fixed limit would have refused these
    assert refused <= 2            # the test's false-refusal rate is 0.1 %
    bad = local.copy()
    bad[3] = bad[3][[1, 0, 2]]     # x and y swapped
    with pytest.raises(ConfigError, match=r"chi-square .* point 4"):
        g.fit_pose(img, bad, focal_px=FOCAL, principal_px=CENTRE, size_px=SIZE,
                   sigma_px=0.5, sigma_m=0.01, distortion=False)


def test_max_residual_px_still_caps_the_residual_where_given():
    cam = _camera(tilt_deg=20.0)
    img, local = _near_gcps(cam)
    rng = np.random.default_rng(5)
    surveyed = local + rng.normal(0, 0.01, local.shape)
    with pytest.raises(ConfigError, match=r"max_residual_px = 0\.1"):
        g.fit_pose(img, surveyed, focal_px=FOCAL, principal_px=CENTRE, size_px=SIZE,
                   sigma_px=0.5, sigma_m=0.01, distortion=False, max_residual_px=0.1)
