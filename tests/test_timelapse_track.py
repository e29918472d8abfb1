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
