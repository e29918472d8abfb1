"""The point tracker near the image edge: a window that the warp would pad with
replicated edge pixels is flagged, not matched."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from dirtcone.timelapse.track import PointTracker, TrackingOptions, window_sizes_px


@pytest.fixture(scope="module")
def texture():
    rng = np.random.default_rng(1)
    img = cv2.GaussianBlur(rng.uniform(0, 255, (240, 320)).astype(np.float32), (0, 0), 1.5)
    return cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)


def _tracker(image, x, y):
    return PointTracker(image, x, y, template_half_px=12, search_px=10,
                        options=TrackingOptions())


def test_point_inside_is_tracked(texture):
    result = _tracker(texture, 160.0, 120.0).update(texture, np.eye(3))
    assert result.ok
    assert result.x_px == pytest.approx(160.0, abs=0.05)


@pytest.mark.parametrize("x, y", [(2.0, 120.0), (160.0, 236.0), (310.0, 120.0)])
def test_point_whose_window_leaves_the_image_is_flagged(texture, x, y):
    result = _tracker(texture, x, y).update(texture, np.eye(3))
    assert result.flag.startswith("near_image_edge")
    assert np.isnan(result.x_px) and np.isnan(result.y_px)


def test_window_mapped_into_the_frame_is_checked(texture):
    # Inside the reference frame, but this frame's camera has turned: the point's
    # window lies 130 px further left in the frame's own pixels, past its edge.
    frame_to_ref = np.array([[1.0, 0.0, 130.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    shifted = np.zeros_like(texture)
    shifted[:, :-130] = texture[:, 130:]
    tracker = _tracker(texture, 150.0, 120.0)
    assert tracker.update(shifted, frame_to_ref).flag.startswith("near_image_edge")


def test_window_sizes_follow_the_object_within_bounds():
    o = TrackingOptions()
    assert window_sizes_px(100.0, o, template_fraction=0.16, search_fraction=0.12) == (16, 12)
    assert window_sizes_px(10.0, o, template_fraction=0.16, search_fraction=0.12) == (
        o.min_template_half_px, o.min_search_px)
    assert window_sizes_px(1e4, o, template_fraction=0.16, search_fraction=0.12) == (
        o.max_template_half_px, o.max_search_px)
    assert window_sizes_px(400.0, o, template_fraction=0.04, search_fraction=None) == (16, 16)


@pytest.mark.parametrize("scale", [0.6, 1.6])
def test_bad_match_is_flagged_by_the_forward_backward_check(texture, scale):
    # The scene around the point magnified or shrunk: the template no longer fits, and
    # this frame's template refined back into the reference does not return.
    frame = cv2.warpAffine(texture, cv2.getRotationMatrix2D((160.0, 120.0), 0.0, scale),
                           texture.shape[::-1])
    result = _tracker(texture, 160.0, 120.0).update(frame, np.eye(3))
    assert "forward_backward" in result.flag
    assert result.fb_error_px > TrackingOptions().max_fb_error_px
    assert np.isnan(result.x_px) and np.isnan(result.y_px)


def test_looser_ecc_termination_keeps_the_sub_pixel_position(texture):
    # A known sub-pixel shift: the default stop (correlation change 1e-3) lands where
    # the old, tighter one (1e-5) does, and on the truth.
    default = TrackingOptions().ecc_eps
    shift = np.float32([[1.0, 0.0, 0.37], [0.0, 1.0, -0.61]])
    frame = cv2.warpAffine(texture, shift, texture.shape[::-1], flags=cv2.INTER_CUBIC)
    found = {}
    for eps in (1e-5, default):
        o = TrackingOptions(ecc_eps=eps, fb_ecc_eps=min(eps, 1e-4))
        r = PointTracker(texture, 160.0, 120.0, template_half_px=12, search_px=10,
                         options=o).update(frame, np.eye(3))
        assert r.ok
        found[eps] = (r.x_px, r.y_px)
    assert found[default] == pytest.approx(found[1e-5], abs=0.01)
    assert found[default] == pytest.approx((160.37, 119.39), abs=0.05)


def test_ecc_termination_options_are_checked():
    from dirtcone.errors import ConfigError

    with pytest.raises(ConfigError, match="ecc_eps"):
        TrackingOptions(ecc_eps=0.0)
    with pytest.raises(ConfigError, match="fb_ecc_eps"):
        TrackingOptions(fb_ecc_eps=-1e-4)
    with pytest.raises(ConfigError, match="ecc_max_iterations"):
        TrackingOptions(ecc_max_iterations=0)


def test_template_bounds_are_checked():
    from dirtcone.errors import ConfigError

    with pytest.raises(ConfigError, match="max_template_half_px"):
        TrackingOptions(min_template_half_px=20, max_template_half_px=16)
    with pytest.raises(ConfigError, match="max_template_half_px"):
        TrackingOptions(min_template_half_px=0)
    # The default cap (33x33) binds only for cones wider than 100 px.
    o = TrackingOptions()
    assert window_sizes_px(380.0, o, template_fraction=o.template_fraction,
                           search_fraction=o.search_fraction)[0] == 16
    assert window_sizes_px(60.0, o, template_fraction=o.template_fraction,
                           search_fraction=o.search_fraction)[0] == 10
