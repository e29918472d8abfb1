"""Stabilisation: known transforms recovered to sub-pixel, model chosen by evidence,
failures flagged rather than wrong."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from dirtcone.timelapse.stabilize import (
    StabilizationOptions,
    Stabilizer,
    apply_matrix,
    default_static_mask,
    fit_model,
    polygon_mask,
    select_model,
)
from dirtcone.timelapse.synthetic import SceneRenderer, SceneSpec, rotation_homography

W, H = 640, 480


@pytest.fixture(scope="module")
def scene():
    spec = SceneSpec(width=W, height=H, daylight=False, seed=3)
    renderer = SceneRenderer(spec)
    canvas = renderer.scene(12.0, [0.2, 0.2], 0.0, 0.5)
    mask = polygon_mask((H, W), [[(0, 0), (W, 0), (W, 0.45 * H), (0, 0.45 * H)]])

    def frame(frame_to_ref, noise_seed=0):
        img = renderer.camera_image(canvas, frame_to_ref).mean(axis=2)
        img += np.random.default_rng(noise_seed).normal(0, 2.0, img.shape)
        return np.clip(img, 0, 255).astype(np.uint8)

    ref = frame(np.eye(3))
    return frame, ref, mask, Stabilizer(ref, mask)


# Where the static texture is (mountains; the sky above is featureless).
GRID = np.array([(x, y) for x in np.linspace(30, W - 30, 8)
                 for y in np.linspace(0.3 * H, 0.44 * H, 4)])


def _error_px(m, truth):
    d = apply_matrix(m, GRID) - apply_matrix(truth, GRID)
    return float(np.sqrt((d**2).sum(axis=1).mean()))


def test_subpixel_translation_recovered_and_translation_model_chosen(scene):
    frame, _, _, stab = scene
    truth = np.array([[1, 0, 2.37], [0, 1, -1.61], [0, 0, 1.0]])
    reg = stab.register(frame(truth, 1))
    assert reg.ok and reg.model == "translation"
    assert _error_px(reg.matrix, truth) < 0.05
    assert reg.residual_px < 0.1 and reg.inliers >= 20


def test_rotation_and_camera_tilt_recovered(scene):
    frame, _, _, stab = scene
    roll = rotation_homography(0.0, 0.0, 0.3, 1.1 * W, (W - 1) / 2, (H - 1) / 2)
    reg = stab.register(frame(np.linalg.inv(roll), 2))
    assert reg.ok and reg.model == "rigid"
    assert _error_px(reg.matrix, np.linalg.inv(roll)) < 0.05
    tilt = np.linalg.inv(rotation_homography(0.4, -0.3, 0.1, 0.7 * W, (W - 1) / 2,
                                             (H - 1) / 2))
    reg = stab.register(frame(tilt / tilt[2, 2], 3))
    assert reg.ok and reg.model in ("affine", "homography")
    assert _error_px(reg.matrix, tilt / tilt[2, 2]) < 0.08


def test_each_refinement_is_better_than_features_alone(scene):
    frame, ref, mask, _ = scene
    truth = np.array([[1, 0, -3.3], [0, 1, 0.45], [0, 0, 1.0]])
    img = frame(truth, 4)
    errors = {refine: _error_px(Stabilizer(ref, mask, StabilizationOptions(refine=refine))
                                .register(img).matrix, truth)
              for refine in ("none", "ncc", "ecc")}
    assert errors["ecc"] < 0.05 < errors["none"]
    assert errors["ncc"] < errors["none"]


def test_uses_previous_transform_when_features_fail(scene):
    frame, _, _, stab = scene
    truth = np.array([[1, 0, 4.2], [0, 1, 3.1], [0, 0, 1.0]])
    img = frame(truth, 5)
    guess = np.array([[1, 0, 2.0], [0, 1, 1.5], [0, 0, 1.0]])
    stab_no_orb = Stabilizer.__new__(Stabilizer)
    stab_no_orb.__dict__.update(stab.__dict__)
    stab_no_orb.coarse_transform = lambda _img: None
    reg = stab_no_orb.register(img, initial=guess)
    assert reg.ok and _error_px(reg.matrix, truth) < 0.05
    assert not stab_no_orb.register(img).ok  # and no guess: flagged, not wrong


def test_unrelated_or_resized_frames_are_flagged(scene):
    _, ref, _, stab = scene
    noise = np.random.default_rng(9).integers(0, 255, ref.shape, dtype=np.uint8)
    reg = stab.register(noise)
    assert not reg.ok and "stabilization_failed" in reg.flag
    assert np.isnan(reg.matrix).all()
    assert stab.register(ref[:400]).flag.startswith("size_changed")


def test_model_fits_and_evidence():
    rng = np.random.default_rng(0)
    src = rng.uniform(0, 1000, (60, 2))
    similarity = np.array([[0.999, -0.02, 3.0], [0.02, 0.999, -2.0], [0, 0, 1]])
    dst = apply_matrix(similarity, src)
    assert np.allclose(fit_model("similarity", src, dst), similarity, atol=1e-9)
    assert np.allclose(fit_model("affine", src, dst), similarity, atol=1e-9)
    noisy = dst + rng.normal(0, 0.05, dst.shape)
    model, _, rms = select_model(src, noisy)
    assert model == "similarity" and rms < 0.08
    shifted = src + np.array([1.5, -0.5]) + rng.normal(0, 0.05, src.shape)
    assert select_model(src, shifted)[0] == "translation"


def test_default_mask_lies_above_the_cones():
    mask = default_static_mask((480, 640), [300.0, 280.0])
    rows = np.flatnonzero(mask.any(axis=1))
    assert rows.min() == 0 and rows.max() < 280 - 0.05 * 480


@pytest.mark.parametrize(("nuisance", "mild", "severe"), [
    ("shake_px", 5.0, 320.0),
    ("shake_px", 100.0, 320.0),  # the checks must follow the static band (review 9)
    ("blur_sigma_px", 0.4, 6.0),
    ("occluded_fraction", 0.3, 0.9),
    ("light_gain", 0.5, 0.1),
])
def test_past_the_failure_point_frames_are_flagged_not_wrong(scene, nuisance, mild, severe):
    """The failure envelope in small: a mild nuisance is registered within 0.1 px, a
    severe one is flagged (by the frame checks or the stabiliser), never accepted wrong."""
    from dirtcone.timelapse.frames import QualityThresholds, frame_stats
    from dirtcone.timelapse.process import check_frame

    frame, ref, _, stab = scene
    ref_stats = frame_stats(stab.coarse(ref), stab.coarse_mask)

    def outcome(value):
        shift = value if nuisance == "shake_px" else 1.3
        truth = np.array([[1, 0, 0.8 * shift], [0, 1, -0.6 * shift], [0, 0, 1.0]])
        img = frame(truth, 7).astype(np.float32)
        if nuisance == "blur_sigma_px":
            img = cv2.GaussianBlur(img, (0, 0), value)
        elif nuisance == "occluded_fraction":
            img[: int(0.45 * H), : int(value * W)] = 200.0
        elif nuisance == "light_gain":
            img = img * value
        img = np.clip(img, 0, 255).astype(np.uint8)
        small = stab.coarse(img)
        reason, _, coarse_m = check_frame(stab, small, ref_stats, QualityThresholds())
        reg = stab.register(img, small=small, coarse_matrix=coarse_m)
        if reason is None and reg.ok:
            return None, _error_px(reg.matrix, truth)
        return reason or reg.flag, None

    flag, error = outcome(mild)
    assert flag is None and error < 0.1
    flag, error = outcome(severe)
    assert flag is not None and error is None


def test_pyramid_level_coordinates_follow_level_matrix():
    """A bright dot keeps its position through the INTER_AREA halvings, as level_matrix
    says (x_l = s x + (s - 1) / 2), so full-resolution and level coordinates agree."""
    from dirtcone.timelapse.stabilize import level_matrix, pyramid_down

    img = np.zeros((256, 320), np.float32)
    x, y = 121.0, 87.0
    img[int(y) - 1:int(y) + 3, int(x) - 1:int(x) + 3] = 255.0  # 4x4 block, centre +0.5
    for levels in (1, 2):
        small = pyramid_down(img, levels)
        ys, xs = np.mgrid[: small.shape[0], : small.shape[1]]
        cx, cy = (small * xs).sum() / small.sum(), (small * ys).sum() / small.sum()
        expected = apply_matrix(level_matrix(levels), np.array([[x + 0.5, y + 0.5]]))[0]
        assert abs(cx - expected[0]) < 1e-6 and abs(cy - expected[1]) < 1e-6


def test_warp_window_inverse_is_warp_window():
    from dirtcone.timelapse.stabilize import warp_window, warp_window_inverse

    img = np.random.default_rng(1).integers(0, 255, (120, 160), dtype=np.uint8)
    m = np.array([[1.01, 0.02, 3.3], [-0.015, 0.99, -2.1], [1e-5, -2e-5, 1.0]])
    a = warp_window(img, m, 40.5, 30.0, 31, 25)
    b = warp_window_inverse(img, np.linalg.inv(m), 40.5, 30.0, 31, 25)
    assert a.dtype == np.float32 and np.array_equal(a, b)


@pytest.mark.parametrize("coarse_size_px", [1280, 320])  # mid level = full res, half res
def test_refinement_from_an_estimate_recovers_a_known_warp(scene, coarse_size_px):
    """The patch refinement alone (mid-level NCC, then full-resolution ECC), started
    from an estimate a few pixels and a rotation off, recovers a known homography."""
    frame, ref, mask, _ = scene
    stab = Stabilizer(ref, mask, StabilizationOptions(coarse_size_px=coarse_size_px))
    assert stab.mid_levels == (0 if coarse_size_px == 1280 else 1)
    truth = np.linalg.inv(rotation_homography(0.15, -0.1, 0.2, 1.1 * W, (W - 1) / 2,
                                              (H - 1) / 2))
    truth /= truth[2, 2]
    img = frame(truth, 11)
    a = math.radians(0.1)
    off = np.array([[math.cos(a), -math.sin(a), 3.4], [math.sin(a), math.cos(a), -2.6],
                    [0, 0, 1.0]])
    reg = stab.refine(img, off @ truth)
    assert reg.ok and reg.inliers >= 20
    assert _error_px(reg.matrix, truth) < 0.05


def test_previous_transform_is_the_start_and_a_jump_falls_back_to_features(scene):
    frame, _, _, stab = scene
    previous = np.array([[1, 0, 1.2], [0, 1, -0.8], [0, 0, 1.0]])
    truth = np.array([[1, 0, 2.9], [0, 1, -2.2], [0, 0, 1.0]])  # moved 2 px since
    reg = stab.register(frame(truth, 12), previous)
    assert reg.ok and reg.start == "previous" and _error_px(reg.matrix, truth) < 0.05
    # A pole settles: 40 px from the previous frame, far beyond the patch search.
    jump = np.array([[1, 0, 33.0], [0, 1, 24.0], [0, 0, 1.0]])
    reg = stab.register(frame(jump, 13), previous)
    assert reg.ok and reg.start == "features" and _error_px(reg.matrix, jump) < 0.05


@pytest.mark.parametrize("defect", ["occluded", "fog"])
def test_hidden_or_foggy_static_patches_are_flagged_from_the_previous_start(scene, defect):
    """As `track` runs (from the previous frame's transform): a frame whose static
    patches are hidden (by a textured occluder, which keeps the contrast and sharpness
    the frame checks look at: the stabiliser must catch it) or fogged (the checks
    catch it) is flagged, never registered wrong."""
    from dirtcone.timelapse.frames import QualityThresholds, frame_stats
    from dirtcone.timelapse.process import check_and_register

    frame, ref, _, stab = scene
    ref_stats = frame_stats(stab.coarse(ref), stab.coarse_mask)
    truth = np.array([[1, 0, 1.5], [0, 1, -1.0], [0, 0, 1.0]])
    img = frame(truth, 14).astype(np.float32)
    if defect == "occluded":
        clutter = np.random.default_rng(15).uniform(0, 255, (int(0.45 * H), int(0.9 * W)))
        img[: int(0.45 * H), : int(0.9 * W)] = cv2.GaussianBlur(clutter, (0, 0), 1.5)
    else:
        img = 0.3 * img + 0.7 * 230.0
    img = np.clip(img, 0, 255).astype(np.uint8)
    reason, _, reg = check_and_register(stab, img, ref_stats, QualityThresholds(),
                                        initial=np.eye(3))
    if defect == "occluded":
        assert reason is None and not reg.ok and "stabilization_failed" in reg.flag
        assert np.isnan(reg.matrix).all()
    else:
        assert reason.startswith("low_contrast") and reg is None
    # and the same frame without the defect is accepted from that start
    reason, _, reg = check_and_register(stab, frame(truth, 14), ref_stats,
                                        QualityThresholds(), initial=np.eye(3))
    assert reason is None and reg.ok and reg.start == "previous"
    assert _error_px(reg.matrix, truth) < 0.05


def test_patch_options_are_checked():
    from dirtcone.errors import ConfigError

    with pytest.raises(ConfigError, match="n_patches"):
        StabilizationOptions(n_patches=8)  # fewer than min_inliers = 12 could never pass
    with pytest.raises(ConfigError, match="patch_half_px"):
        StabilizationOptions(patch_half_px=3)
    assert StabilizationOptions(n_patches=12, min_inliers=12).n_patches == 12
