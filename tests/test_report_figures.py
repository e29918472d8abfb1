"""The report's crop strips draw the pile's silhouette outline (issue 13 item 2), from
the tracker's own silhouette measurement (timelapse/apex.py)."""

from __future__ import annotations

import cv2
import numpy as np
import pandas as pd

from dirtcone.pipeline.report_figures import crop_strips, silhouette_outline

TOP, LEFT, RIGHT = (160.0, 80.0), (100.0, 170.0), (220.0, 170.0)


def _frame(path=None) -> np.ndarray:
    """Bright ice (with a little noise), a dark triangular pile on it."""
    rng = np.random.default_rng(3)
    img = np.clip(rng.normal(200, 3, (260, 320)), 0, 255).astype(np.uint8)
    tri = np.array([LEFT, TOP, RIGHT], np.float32)
    cv2.fillPoly(img, [np.round(tri * 16).astype(np.int32)], 60, lineType=cv2.LINE_AA,
                 shift=4)
    bgr = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    if path is not None:
        cv2.imwrite(str(path), bgr)
    return bgr


def _distance_to_triangle(p) -> float:
    def seg(a, b):
        a, b = np.asarray(a), np.asarray(b)
        t = np.clip(np.dot(p - a, b - a) / np.dot(b - a, b - a), 0, 1)
        return float(np.linalg.norm(p - (a + t * (b - a))))
    return min(seg(LEFT, TOP), seg(TOP, RIGHT), seg(RIGHT, LEFT))


def test_the_outline_follows_the_piles_edge_not_the_three_points():
    pts = {"top": TOP, "left_base": LEFT, "right_base": RIGHT}
    outline = silhouette_outline(_frame(), pts)
    assert outline is not None and len(outline) >= 4
    assert np.allclose(outline[0], outline[-1])                    # closed
    assert max(_distance_to_triangle(p) for p in outline) < 2.5     # on the pile's edge
    area = 0.5 * abs(np.dot(outline[:-1, 0], outline[1:, 1])
                     - np.dot(outline[1:, 0], outline[:-1, 1]))
    assert abs(area - 0.5 * 120 * 90) < 0.08 * 5400               # the triangle
    # no pile where the points are: no outline (the strip draws the dashed points line)
    assert silhouette_outline(np.full((260, 320, 3), 200, np.uint8), pts) is None


def test_the_crop_strip_draws_the_outline_with_its_legend(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    frames = tmp_path / "frames"
    frames.mkdir()
    rows = []
    for i in range(3):
        name = f"IMG_{i}.jpg"
        _frame(frames / name)
        rows.append({"time": f"2019-06-07T0{6 + i}:00:00", "frame": name, "cone": "c1",
                     "top_x_px": TOP[0], "top_y_px": TOP[1], "left_x_px": LEFT[0],
                     "left_y_px": LEFT[1], "right_x_px": RIGHT[0], "right_y_px": RIGHT[1],
                     "H_m": 0.3, "quality": 0.9 - 0.1 * i, "flag": "ok"})
    fig = crop_strips(pd.DataFrame(rows), pd.DataFrame(), frames)
    assert fig is not None
    labels = [t.get_text() for leg in fig.legends for t in leg.get_texts()]
    assert "silhouette outline" in labels
    assert "top to base (no clean silhouette)" not in labels
    drawn = [line for ax in fig.axes for line in ax.get_lines() if len(line.get_xdata()) > 4]
    assert drawn                                     # the outline, more than three points
