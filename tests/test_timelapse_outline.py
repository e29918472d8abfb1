"""The outline as measured (dirtcone/timelapse/outline.py): a textured pile on textured
ice, drawn here with known geometry; the top must come out where it was drawn, within
the error bar the measurement gives itself, and a pile that cannot be told from its
background must be refused with its reason."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import pytest

from dirtcone.timelapse.outline import OutlineOptions, measure_outline, seed_outline, top_of

SHARED_SCENE = (Path(__file__).resolve().parents[2] / "shared" / "data" / "timelapse"
                / "independent_scene")


def _scene(seed: int, *, top_y: float, plateau_px: float, pile_grey: float = 95.0,
           pile_noise: float = 12.0, ice_noise: float = 20.0, size=(160, 240),
           base_y: float = 120.0, left_x: float = 60.0, right_x: float = 180.0,
           supersample: int = 4) -> np.ndarray:
    """A pile (flat top ``plateau_px`` wide at ``top_y``, straight flanks to the base
    points) of fine gravel texture on blotchy ice, anti-aliased by supersampling, with
    sensor noise."""
    rng = np.random.default_rng(seed)
    h, w = size
    s = supersample
    yy, xx = np.mgrid[0:h * s, 0:w * s] / s - (s - 1) / (2 * s)
    mid = 0.5 * (left_x + right_x)
    half = 0.5 * plateau_px
    y_left = base_y + (top_y - base_y) * (xx - left_x) / (mid - half - left_x)
    y_right = base_y + (top_y - base_y) * (right_x - xx) / (right_x - mid - half)
    outline = np.maximum.reduce([np.full_like(xx, top_y), y_left, y_right])
    inside = (yy >= outline) & (yy <= base_y + 8) & (xx > left_x - 20) & (xx < right_x + 20)
    ice = cv2.GaussianBlur(rng.normal(0, 1, (h * s, w * s)), (0, 0), 6 * s)
    ice = 150 + ice_noise * ice / ice.std()
    img = np.where(inside, pile_grey, ice)
    share = cv2.resize(inside.astype(float), (w, h), interpolation=cv2.INTER_AREA)
    img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
    # stones of about a pixel, on the pile only (by its share of each pixel)
    img += share * pile_noise * rng.normal(0, 1, (h, w))
    return (img + rng.normal(0, 2.0, img.shape)).astype(np.float32)


@pytest.mark.parametrize("plateau_px", [0.0, 40.0])
def test_the_top_comes_out_where_it_was_drawn_within_its_own_error_bar(plateau_px):
    """Eight piles 60 px high (measured: 15 of 16 measured, errors -1.07 to +0.41 px,
    median |error| 0.30 px). A frame that fails says why (its flag); none may be far
    off."""
    top_y, base_y = 60.3, 120.0
    errors, sigmas = [], []
    for seed in range(8):
        img = _scene(seed, top_y=top_y, plateau_px=plateau_px)
        out = measure_outline(img, (120.0, top_y + 1.5), (60.0, base_y), (180.0, base_y),
                              plateau_px=plateau_px, sharp=plateau_px == 0)
        if not out.ok:
            assert out.flag and np.isnan(out.top[1])
            continue
        errors.append(out.top[1] - top_y)
        sigmas.append(out.top_sigma_px)
    errors, sigmas = np.array(errors), np.array(sigmas)
    assert len(errors) >= 7
    assert np.median(np.abs(errors)) < 0.5
    assert np.abs(errors).max() < 1.5
    # the measurement's own sigmas are neither zero nor huge, and cover most errors
    assert np.all((sigmas > 0.01) & (sigmas < 1.5))
    assert np.mean(np.abs(errors) <= 3 * sigmas + 0.2) >= 0.75


def test_a_flat_top_is_measured_as_its_level_and_its_width():
    img = _scene(7, top_y=90.0, plateau_px=50.0)
    out = seed_outline(img, (120.0, 91.0), (60.0, 120.0), (180.0, 120.0))
    assert out.ok, out.flag
    assert abs(out.top[1] - 90.0) < 0.5
    assert abs(out.plateau_px - 50.0) < 6.0


def test_the_top_does_not_depend_on_a_gain_and_offset_of_the_light():
    img = _scene(3, top_y=60.0, plateau_px=0.0)
    args = ((120.0, 61.0), (60.0, 120.0), (180.0, 120.0))
    a = measure_outline(img, *args, sharp=True)
    b = measure_outline(0.3 * img + 10.0, *args, sharp=True)  # dusk
    assert a.ok and b.ok
    # the features are standardised on the window, the energies' logs floored
    # relative to their median: a gain and an offset leave the fit as it was
    assert abs(a.top[1] - b.top[1]) < 0.01


def test_a_pile_like_its_background_is_refused_with_its_reason():
    img = _scene(1, top_y=60.0, plateau_px=0.0, pile_grey=150.0, pile_noise=0.0,
                 ice_noise=0.0)  # uniform grey: no pile to see
    out = measure_outline(img, (120.0, 61.0), (60.0, 120.0), (180.0, 120.0))
    assert not out.ok
    assert out.flag.split(" ")[0] in {"low_contrast", "no_outline", "shape_fit",
                                      "flank_fit", "top_uncertain"}
    assert np.isnan(out.top[1])


def test_a_pile_too_small_to_measure_says_so():
    img = _scene(1, top_y=118.0, plateau_px=0.0)
    out = measure_outline(img, (120.0, 118.0), (60.0, 120.0), (180.0, 120.0))
    assert out.flag.startswith("too_small")


def test_top_of_a_plateau_below_the_flanks_meeting_point():
    # flanks y = 100 - u and y = u - 100 meet at (100, 0); a plateau at y = 20 cuts them
    u, y, width = top_of((100.0, -1.0, -100.0, 1.0, 20.0))
    assert (u, y) == pytest.approx((100.0, 20.0))
    assert width == pytest.approx(40.0)
    u, y, width = top_of((100.0, -1.0, -100.0, 1.0, -5.0))
    assert (u, y, width) == pytest.approx((100.0, 0.0, 0.0))


def test_options_are_checked_by_name():
    with pytest.raises(Exception, match="foot_fraction"):
        OutlineOptions(foot_fraction=0.9)


@pytest.mark.shared
@pytest.mark.skipif(not SHARED_SCENE.is_dir(), reason="../shared is not here")
def test_the_outline_mode_on_the_independent_scene(tmp_path):
    """The scene the project did not render (../shared): with ``silhouette = "outline"``
    the tracker must give H on most good frames and within its stated accuracy (measured
    46 of 66, RMSE 1.1 cm, bias -0.2 cm; the default gives 16 of 66, RMSE 4.1 cm)."""
    import pandas as pd

    from benchmarks.score_scene import read_truth, score
    from dirtcone.timelapse.process import run_track
    from dirtcone.timelapse.site import load_timelapse_site

    site = load_timelapse_site(SHARED_SCENE / "site.toml")
    po = site.camera.processing
    options = dataclasses.replace(po, tracking=dataclasses.replace(
        po.tracking, silhouette="outline", max_top_jump_fraction=1e9))
    paths = run_track(site, tmp_path, options=options)
    res = score(read_truth(SHARED_SCENE), pd.read_csv(paths["tracks"], comment="#"))
    r = next(iter(res.values()))
    assert r["H_fraction"] >= 0.6
    assert r["H_rmse_m"] <= 0.015
    assert abs(r["H_bias_m"]) <= 0.005
    assert r["bad_recall"] >= 0.8
    assert r["z_rmse_m"] <= 0.003


def test_the_default_gives_auto_s_values_where_auto_s_silhouette_is_clean(tmp_path):
    """On the project's own demo scene every cone's reference silhouette is clean: the
    default ("outline") must then give exactly what "auto" gives, frame by frame."""
    import pandas as pd

    from dirtcone.timelapse.process import run_track
    from dirtcone.timelapse.site import load_timelapse_site
    from dirtcone.timelapse.track import TrackingOptions

    assert TrackingOptions().silhouette == "outline"
    site = load_timelapse_site(Path(__file__).resolve().parents[1] / "sample_data"
                               / "timelapse_demo" / "site.toml")
    po = site.camera.processing
    tracks = {}
    for mode in ("auto", "outline"):
        options = dataclasses.replace(po, tracking=dataclasses.replace(po.tracking,
                                                                       silhouette=mode))
        paths = run_track(site, tmp_path / mode, options=options)
        tracks[mode] = pd.read_csv(paths["tracks"], comment="#")
    a, o = tracks["auto"], tracks["outline"]
    assert a["H_m"].notna().sum() >= 8
    np.testing.assert_array_equal(a["H_m"].to_numpy(), o["H_m"].to_numpy())
    np.testing.assert_array_equal(a["z_ice_m"].to_numpy(), o["z_ice_m"].to_numpy())
