"""H and z_ice from the tracked pixel positions: values, the mean of the two base
points (not either one alone) and the sign convention (image y grows downwards)."""

from __future__ import annotations

import numpy as np
import pytest

from dirtcone.timelapse.track import height_m, ice_lowering_m


def test_height_is_from_the_top_to_the_mean_of_the_two_base_points():
    # Base points at different heights in the image (a sloping ice surface).
    top_y, left_y, right_y, px_per_m = 100.0, 300.0, 340.0, 200.0
    assert height_m(top_y, left_y, right_y, px_per_m) == pytest.approx(1.1)  # (320-100)/200
    # Either base alone would give 1.0 or 1.2 m.
    assert height_m(top_y, right_y, left_y, px_per_m) == pytest.approx(1.1)
    h = height_m(np.array([100.0, 90.0]), np.array([300.0, 310.0]),
                 np.array([340.0, 330.0]), px_per_m)
    np.testing.assert_allclose(h, [1.1, 1.15])


def test_z_ice_is_the_lowering_of_the_mean_base_point_positive_downward():
    ref_base_y = 0.5 * (300.0 + 340.0)
    px_per_m = 200.0
    assert ice_lowering_m(300.0, 340.0, ref_base_y, px_per_m) == pytest.approx(0.0)
    # The left base moves down 10 px, the right base 30 px: the mean lowers 20 px.
    assert ice_lowering_m(310.0, 370.0, ref_base_y, px_per_m) == pytest.approx(0.1)
    # Only one base point moving: half its motion counts.
    assert ice_lowering_m(340.0, 340.0, ref_base_y, px_per_m) == pytest.approx(0.1)
    assert ice_lowering_m(300.0, 380.0, ref_base_y, px_per_m) == pytest.approx(0.1)
    # Base points moving up in the image (smaller y): the ice rose, z_ice is negative.
    assert ice_lowering_m(290.0, 330.0, ref_base_y, px_per_m) == pytest.approx(-0.05)
