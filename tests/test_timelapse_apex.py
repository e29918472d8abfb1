"""A cone's top and base points from its silhouette (timelapse/apex.py) and in the cone
tracker: a flat pile sharpening into a tall cone is followed to the accuracy the issue
asks (H within 0.5 cm RMS, z_ice within 1 cm, at the sample site's 125 px/m), and a
cone hidden, fogged or cut off is flagged, not measured."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from dirtcone.timelapse.apex import SilhouetteOptions, measure_silhouette
from dirtcone.timelapse.synthetic import SceneRenderer, SceneSpec
from dirtcone.timelapse.track import ConeTracker, TrackingOptions

PX_PER_M = 125.0  # the sample site's scale


def _draw(shape, inside, *, dark=70.0, bright=190.0, noise=2.0, seed=0, ss=8):
    """A dark shape on bright ground, anti-aliased by supersampling ``inside(x, y)``
    (pixel centres at integer coordinates), slightly blurred, with noise."""
    h, w = shape
    sub = (np.arange(ss) + 0.5) / ss - 0.5
    ys = (np.arange(h)[:, None] + sub[None, :]).ravel()
    xs = (np.arange(w)[:, None] + sub[None, :]).ravel()
    cover = np.broadcast_to(inside(xs[None, :], ys[:, None]), (len(ys), len(xs)))
    cover = cover.astype(np.float32)
    cover = cover.reshape(h, ss, w, ss).mean(axis=(1, 3))
    img = bright - (bright - dark) * cover
    img = cv2.GaussianBlur(img, (0, 0), 0.6)
    return img + np.random.default_rng(seed).normal(0, noise, img.shape).astype(np.float32)


def _triangle(apex, left, right):
    (ax, ay), (lx, by), (rx, _) = apex, left, right

    def inside(x, y):
        left_ok = (x - lx) * (ay - by) - (y - by) * (ax - lx) <= 0
        right_ok = (x - rx) * (ay - by) - (y - by) * (ax - rx) >= 0
        return left_ok & right_ok & (y <= by)
    return inside


@pytest.mark.parametrize("height_px", [5.6, 12.0, 25.0, 45.0])
def test_triangle_points_are_recovered_to_a_fraction_of_a_pixel(height_px):
    apex, left, right = (40.3, 60.0 - height_px), (25.2, 60.0), (55.4, 60.0)
    img = _draw((90, 80), _triangle(apex, left, right))
    sil = measure_silhouette(img, (apex[0], apex[1] + 2), (left[0] + 1, 59.0),
                             (right[0] - 1, 59.0))
    assert sil.ok, sil.flag
    # The flattest pile (flanks at 20 degrees) is the hardest: its thin feet blur.
    tol = 0.2 if height_px < 10 else 0.1
    for got, true in ((sil.top, apex), (sil.left_base, left), (sil.right_base, right)):
        assert got[1] == pytest.approx(true[1], abs=tol)
    assert sil.top[0] == pytest.approx(apex[0], abs=0.1)
    if height_px > 10:  # a foot's x is ill-conditioned where a flank meets the ice flat
        assert sil.left_base[0] == pytest.approx(left[0], abs=0.25)
        assert sil.right_base[0] == pytest.approx(right[0], abs=0.25)
    assert sil.flank_rms_px < 0.2


def _rounded(apex, left, right, radius):
    """A triangle whose apex is replaced by the inscribed arc of ``radius`` [px];
    returns the shape and the y of its highest point."""
    (ax, ay), (lx, by), _ = apex, left, right
    beta = math.atan2(ax - lx, by - ay)  # half-angle at the apex
    cy = ay + radius / math.sin(beta)
    tangent_y = cy - radius * math.sin(beta)
    tri = _triangle(apex, left, right)

    def inside(x, y):
        disc = (x - ax) ** 2 + (y - cy) ** 2 <= radius ** 2
        return tri(x, y) & ((y >= tangent_y) | disc)
    return inside, cy - radius


def test_rounded_top_is_flagged_or_taken_at_its_highest_point():
    apex, left, right = (40.0, 15.0), (25.0, 60.0), (55.0, 60.0)
    shape, top_y = _rounded(apex, left, right, radius=8.0)
    img = _draw((90, 80), shape)
    guide = ((40.0, top_y + 2), (26.0, 59.0), (54.0, 59.0))
    # By default (flat_top) a blunt top wide enough is measured as a top line (the line
    # averages the arc over its middle), or its curved flanks fail their fit.
    # Either way, never a wrong value: a measured top within half a pixel, or a flag.
    sil = measure_silhouette(img, *guide)
    if sil.ok:
        assert sil.top[1] == pytest.approx(top_y, abs=0.5)
    else:
        assert sil.flag.split(" ")[0] in ("rounded_top", "flank_fit", "top_fit")
    # Without flat tops, the cone-only rules: flagged, or the topmost point.
    sil = measure_silhouette(img, *guide, SilhouetteOptions(flat_top=False))
    assert not sil.ok and sil.flag.split(" ")[0] in ("rounded_top", "flank_fit")
    assert math.isnan(sil.top[1])
    sil = measure_silhouette(img, *guide, SilhouetteOptions(flat_top=False,
                                                            rounded_top="topmost"))
    # measured: the flanks are fitted from the silhouette's top level down (not from
    # where they meet, far above the arc), and the top is the arc's highest point
    assert sil.ok, sil.flag
    assert sil.top[1] == pytest.approx(top_y, abs=0.3)
    assert sil.top[0] == pytest.approx(apex[0], abs=0.3)


def test_unclean_silhouettes_are_flagged():
    apex, left, right = (40.0, 30.0), (25.0, 60.0), (55.0, 60.0)
    guide = ((40.0, 32.0), (26.0, 59.0), (54.0, 59.0))
    tri = _triangle(apex, left, right)
    fog = 0.2 * _draw((90, 80), tri) + 0.8 * 215
    assert measure_silhouette(fog, *guide).flag.startswith("low_contrast")
    # Something dark (a person's leg) across the cone and out of the window.
    leg = _draw((90, 80), lambda x, y: tri(x, y) | ((x > 35) & (x < 45) & (y < 50)))
    assert measure_silhouette(leg, *guide).flag.startswith("silhouette_at_window_edge")
    # Something bright hiding the apex: the silhouette's top is flat, not the cone's.
    cut = _draw((90, 80), lambda x, y: tri(x, y) & (y > 40))
    flag = measure_silhouette(cut, *guide, max_plateau_px=2.0).flag  # it was a cone
    assert flag.startswith("plateau_grew")
    flag = measure_silhouette(cut, *guide, SilhouetteOptions(flat_top=False)).flag
    assert flag != "ok" and flag.split(" ")[0] in ("rounded_top", "flank_fit")
    # No cone at all where one is expected.
    assert not measure_silhouette(_draw((90, 80), lambda x, y: x < -1), *guide).ok


# --------------------------------------------------------------------- in the tracker


class _Scene:
    """One cone on the synthetic renderer's ice at 125 px/m, under the daylight cycle
    (moving shadow, shading and exposure), sharpening from a 4.5 cm pile to 40 cm."""

    n = 36

    def __init__(self):
        self.spec = SceneSpec(width=400, height=300, n_cones=1, px_per_m=PX_PER_M,
                              cone_radius_m=0.12, seed=3)
        self.renderer = SceneRenderer(self.spec)
        self.layout = self.renderer.cones[0]
        self.heights_m = np.linspace(0.045, 0.40, self.n)
        self.lowering_m = np.linspace(0.0, 0.25, self.n)
        self.hours = 6 + (np.arange(self.n) * 5) % 15
        self.rng = np.random.default_rng(4)

    def truth(self, i):
        return self.renderer.cone_points(self.layout, self.heights_m[i], self.lowering_m[i])

    def frame(self, i, edit=None):
        scene = self.renderer.scene(float(self.hours[i]), [self.heights_m[i]],
                                    float(self.lowering_m[i]), day_phase=i / self.n)
        if edit is not None:
            scene = edit(scene, self.renderer.margin)
        colour = self.renderer.camera_image(scene, np.eye(3))
        colour += self.rng.normal(0, 2.0, colour.shape).astype(np.float32)
        return cv2.cvtColor(np.clip(colour, 0, 255).astype(np.uint8), cv2.COLOR_BGR2GRAY)

    def tracker(self, options=None):
        top, left, right = self.truth(0)
        return ConeTracker("c", self.frame(0), {"top": top, "left_base": left,
                                                "right_base": right},
                           options or TrackingOptions())


@pytest.fixture(scope="module")
def scene():
    return _Scene()


def _h_and_z(results, ref_base_y):
    base_y = 0.5 * (results["left_base"].y_px + results["right_base"].y_px)
    return ((base_y - results["top"].y_px) / PX_PER_M, -(base_y - ref_base_y) / PX_PER_M)


def test_sharpening_cone_is_followed_within_the_issue_target(scene):
    tracker = scene.tracker()
    assert tracker.use_silhouette
    ref = tracker.reference_points
    ref_base_y = 0.5 * (ref["left_base"][1] + ref["right_base"][1])
    dh, dz = [], []
    for i in range(scene.n):
        res = tracker.update(scene.frame(i), np.eye(3))
        assert all(r.ok for r in res.values()), (i, {p: r.flag for p, r in res.items()})
        h, z = _h_and_z(res, ref_base_y)
        dh.append(h - scene.heights_m[i])
        dz.append(z + scene.lowering_m[i])
    assert math.sqrt(np.mean(np.square(dh))) <= 0.005 * 0.5  # a quarter of the target
    assert math.sqrt(np.mean(np.square(dz))) <= 0.01 * 0.5
    assert abs(np.mean(dh)) < 0.002  # no lag of the top as the apex sharpens


def test_templates_alone_lag_the_sharpening_apex(scene):
    """Why the silhouette: the same cone with templates only ("off") lags the apex by
    centimetres, far outside the target."""
    tracker = scene.tracker(TrackingOptions(silhouette="off"))
    errors = []
    for i in range(scene.n):
        res = tracker.update(scene.frame(i), np.eye(3))
        if all(r.ok for r in res.values()):
            errors.append(_h_and_z(res, tracker.reference_points["left_base"][1])[0]
                          - scene.heights_m[i])
    assert len(errors) > scene.n // 2
    assert math.sqrt(np.mean(np.square(errors))) > 0.01  # measured: 2.2 cm, bias -2.0 cm


def _occlude(scene_img, m, *, x0, x1, y0, y1, value):
    out = scene_img.copy()
    out[round(y0 + m):round(y1 + m), round(x0 + m):round(x1 + m)] = value
    return out


@pytest.mark.parametrize("what", ["person", "fog", "snow_on_top"])
def test_hidden_cone_is_flagged_then_found_again(scene, what):
    tracker = scene.tracker()
    bad = 20
    for i in range(bad):
        tracker.update(scene.frame(i), np.eye(3))
    (tx, ty), (lx, by), (rx, _) = scene.truth(bad)
    if what == "person":  # dark, from above the cone down across it
        edit = lambda s, m: _occlude(s, m, x0=tx - 4, x1=tx + 6, y0=ty - 60,  # noqa: E731
                                     y1=by - 5, value=40.0)
    elif what == "fog":   # a bank of fog over the cone's part of the ice
        def edit(s, m):
            out = s.copy()
            sl = np.s_[round(ty + m - 40):round(by + m + 30), round(lx + m - 40):round(rx + m + 40)]
            out[sl] = 0.2 * out[sl] + 0.8 * 215
            return out
    else:                 # bright snow over the top half
        edit = lambda s, m: _occlude(s, m, x0=lx - 2, x1=rx + 2,  # noqa: E731
                                     y0=ty - 3, y1=0.5 * (ty + by), value=200.0)
    res = tracker.update(scene.frame(bad, edit), np.eye(3))
    assert not res["top"].ok and res["top"].flag.startswith("silhouette:")
    assert math.isnan(res["top"].y_px)
    res = tracker.update(scene.frame(bad + 1), np.eye(3))
    assert all(r.ok for r in res.values())
    assert res["top"].y_px == pytest.approx(scene.truth(bad + 1)[0][1], abs=0.3)


def test_auto_mode_falls_back_to_templates_without_a_silhouette():
    rng = np.random.default_rng(1)
    img = cv2.GaussianBlur(rng.uniform(0, 255, (240, 320)).astype(np.float32), (0, 0), 1.5)
    img = cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    points = {"top": (160.0, 100.0), "left_base": (130.0, 140.0), "right_base": (190.0, 140.0)}
    tracker = ConeTracker("c", img, points, TrackingOptions(silhouette="auto"))
    assert not tracker.use_silhouette and "off" in tracker.silhouette_note
    res = tracker.update(img, np.eye(3))
    assert res["top"].ok and res["top"].x_px == pytest.approx(160.0, abs=0.05)


def test_large_cone_is_measured_in_a_reduced_window():
    """A cone 240 px wide (k = 3 at the default 64 px) in a frame shifted by a known
    sub-pixel translation: its points come back in reference pixels, the top within
    0.15 px and the base within 0.5 px (0.15 px of the reduced window, times k)."""
    apex, left, right = (300.3, 200.2), (180.1, 430.0), (420.6, 430.0)
    ref = _draw((620, 600), _triangle(apex, left, right), ss=4)
    frame = cv2.warpAffine(ref, np.float32([[1, 0, 3.4], [0, 1, -2.2]]), (600, 620),
                           flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)
    frame_to_ref = np.array([[1, 0, -3.4], [0, 1, 2.2], [0, 0, 1.0]])
    guess = {"top": (301.0, 203.0), "left_base": (182.0, 429.0), "right_base": (418.0, 429.0)}
    tracker = ConeTracker("c", np.clip(ref, 0, 255).astype(np.uint8), guess)
    assert tracker.use_silhouette
    res = tracker.update(np.clip(frame, 0, 255).astype(np.uint8), frame_to_ref)
    assert all(r.ok for r in res.values())
    assert res["top"].x_px == pytest.approx(apex[0], abs=0.15)
    assert res["top"].y_px == pytest.approx(apex[1], abs=0.15)
    for p, true in (("left_base", left), ("right_base", right)):
        assert res[p].y_px == pytest.approx(true[1], abs=0.5)


def _fit_line_svd(points):
    """fit_line as it was written first (SVDs, np.median): the reference."""
    keep = np.ones(len(points), bool)
    for _ in range(2):
        p = points[keep]
        c = p.mean(axis=0)
        _, _, vt = np.linalg.svd(p - c, full_matrices=False)
        res = (points - c) @ vt[1]
        sigma = 1.4826 * np.median(np.abs(res[keep]))
        keep = np.abs(res) <= max(3.0 * sigma, 0.3)
        if keep.sum() < 2:
            keep[:] = True
            break
    p = points[keep]
    c = p.mean(axis=0)
    _, _, vt = np.linalg.svd(p - c, full_matrices=False)
    return c, vt[0], float(np.sqrt(np.mean(((p - c) @ vt[1]) ** 2))), int(keep.sum())


def test_closed_form_line_fit_and_hole_filling_match_their_references():
    from scipy import ndimage

    from dirtcone.timelapse.apex import fill_holes, fit_line

    rng = np.random.default_rng(4)
    for i in range(300):
        n = int(rng.integers(6, 80))
        angle = rng.uniform(0, np.pi)
        t = rng.uniform(-30, 30, n)
        pts = np.c_[t * np.cos(angle), t * np.sin(angle)] + rng.normal(0, 0.2, (n, 2))
        if i % 3 == 0:
            pts[:3] += rng.normal(0, 5, (3, 2))  # outliers for the second pass
        c, d, rms, kept = fit_line(pts)
        c_ref, d_ref, rms_ref, kept_ref = _fit_line_svd(pts)
        assert kept == kept_ref
        assert c == pytest.approx(c_ref, abs=1e-9)
        assert abs(abs(float(d @ d_ref)) - 1.0) < 1e-9  # the same line, either sense
        assert rms == pytest.approx(rms_ref, abs=1e-9)
    for _ in range(100):
        mask = rng.random((40, 50)) < rng.uniform(0.2, 0.8)
        assert (fill_holes(mask) == ndimage.binary_fill_holes(mask)).all()
