"""Stabilisation on real frames (../shared Columbia Glacier AK10, 2009: fixed camera,
moving glacier, static mountains). There is no truth for the drift: the tests check
that every frame registers with a small residual on the static background, and that a
frame warped by a known transform is recovered, alone and on top of its registration."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from dirtcone.timelapse.evaluate import read_csv
from dirtcone.timelapse.frames import read_gray
from dirtcone.timelapse.process import run_stabilize
from dirtcone.timelapse.site import load_timelapse_site
from dirtcone.timelapse.stabilize import Stabilizer, apply_matrix, polygon_mask

pytestmark = pytest.mark.shared

#: Mountains left, right and far (reference-frame px of the 3872x2592 frames).
MASK = [[[0, 0], [1900, 0], [1900, 380], [1200, 390], [0, 360]],
        [[2900, 190], [3872, 190], [3872, 470], [2900, 440]],
        [[1800, 270], [3200, 270], [3200, 370], [1800, 370]]]


@pytest.fixture(scope="module")
def columbia(shared_dir):
    folder = shared_dir / "data" / "timelapse" / "columbia_AK10_2009"
    if not folder.is_dir():
        pytest.skip("Columbia frames not in ../shared")
    return sorted(folder.glob("*.JPG"))


def test_stabilize_command_on_real_frames(columbia, tmp_path):
    site = tmp_path / "site.toml"
    site.write_text(f'[camera]\nframes = "{columbia[0].parent}"\ntimestamp = "exif"\n'
                    f'timezone = "UTC"\nstatic_mask = {MASK}\n[camera.scale]\n'
                    f'points_px = [[0.0, 0.0], [0.0, 100.0]]\nlength_m = 1.0\n')
    run_stabilize(load_timelapse_site(site, require_cones=False), tmp_path / "out")
    stab = read_csv(tmp_path / "out" / "stabilization.csv")
    assert len(stab) == 8
    assert stab["time"].iloc[0].startswith("2009-08-03T05:54:10")
    # Two of these mornings are poor, seen by eye: 08-05 is hazy (contrast down by a
    # fifth on the whole frame, about half on the mountains) and on 08-07 a low cloud
    # hides the mountain tops. The frame checks judge what the measurement needs: the
    # hazy frame's static points still register (within the residual limit below), so
    # it passes; on 08-07 too few static points agree, and it is flagged.
    flags = dict(zip(stab["frame"], stab["flag"], strict=True))
    assert not flags.pop("AK10_20090807_053410.JPG").startswith("ok")
    assert set(flags.values()) == {"ok"}
    others = stab[(stab["flag"] == "ok") & (stab["model"] != "reference")]
    assert others["residual_px"].max() < 0.5  # measured 0.17-0.34 px (daily frames)
    assert others["inliers"].min() >= 12
    # The camera drifts by about a pixel between days: a real motion was found.
    shift = np.hypot(others["m02"], others["m12"])
    assert shift.max() > 0.3


def _rigid(angle_deg, tx, ty):
    a = math.radians(angle_deg)
    return np.array([[math.cos(a), -math.sin(a), tx], [math.sin(a), math.cos(a), ty],
                     [0, 0, 1.0]])


def test_known_warp_recovered_alone_and_on_top_of_registration(columbia):
    ref = read_gray(columbia[0])
    mask = polygon_mask(ref.shape, MASK)
    stab = Stabilizer(ref, mask)
    pts = np.array([(x, y) for x, y, _ in stab.patches])
    # Alone: a frame is its own reference; a known rotation + shift is recovered.
    frame = read_gray(columbia[3])
    warp = _rigid(0.06, 3.3, -2.7)
    warped = cv2.warpAffine(frame, warp[:2], frame.shape[::-1], flags=cv2.INTER_LANCZOS4)
    own = Stabilizer(frame, mask)
    points = np.array([(x, y) for x, y, _ in own.patches])
    reg = own.register(warped)
    d = np.linalg.norm(apply_matrix(reg.matrix, apply_matrix(warp, points)) - points, axis=1)
    assert reg.ok and d.max() < 0.1
    # On top of its registration to the reference frame: M(warped) = M(frame) warp^-1,
    # for the good frames and two warps each, RMS over the static points.
    rms = []
    for k in (1, 3, 5, 6, 7):
        frame = read_gray(columbia[k])
        base = stab.register(frame)
        assert base.ok
        for warp in (_rigid(0.06, 3.3, -2.7), _rigid(-0.1, -5.2, 1.9)):
            warped = cv2.warpAffine(frame, warp[:2], frame.shape[::-1],
                                    flags=cv2.INTER_LANCZOS4)
            again = stab.register(warped)
            assert again.ok
            d = np.linalg.norm(apply_matrix(again.matrix, apply_matrix(warp, pts))
                               - apply_matrix(base.matrix, pts), axis=1)
            rms.append(math.sqrt((d**2).mean()))
    # Measured: median 0.06 px, the worst 0.28 px (where the two registrations of these
    # daily frames, each uncertain by 0.1-0.2 px, choose different models).
    assert np.median(rms) < 0.1
    assert max(rms) < 0.3


def _similarity(angle_deg, scale, tx, ty, cx, cy):
    """A similarity about (cx, cy): rotation, scale, then a shift [px]."""
    a = math.radians(angle_deg)
    c, s = scale * math.cos(a), scale * math.sin(a)
    return np.array([[c, -s, cx - c * cx + s * cy + tx], [s, c, cy - s * cx - c * cy + ty],
                     [0, 0, 1.0]])


@pytest.mark.parametrize("top_half_m", [0.12, 0.0])  # a flat-topped pile, and a cone
def test_pile_on_a_real_frame_has_the_same_H_after_a_known_similarity_warp(columbia,
                                                                            top_half_m):
    """A pile drawn onto the real ice of a Columbia frame (the far, finely textured
    glacier; its own texture, darkened, as the debris) at 3.1 mm/px: its silhouette
    gives H within 0.5 cm of the drawn one, and the same H within 0.3 cm on the frame
    after a known similarity warp (0.4 deg, x1.003, a sub-pixel shift), measured
    through that warp's inverse. On the near, crevassed ice (dark crevasses as dark as
    the debris join the pile) it is measured as well or refused, never wrong."""
    from dirtcone.timelapse.synthetic import polygon_cover
    from dirtcone.timelapse.track import ConeTracker, height_m

    px_per_m = 1 / 0.0031
    full = read_gray(columbia[0]).astype(np.float32)
    ice = full[480:1380, 1300:2500]
    cx, base_y = 600.3, 560.2
    r, a, h = 0.30 * px_per_m, top_half_m * px_per_m, 0.20 * px_per_m
    outline = np.array([[cx - r, base_y], [cx - a, base_y - h], [cx + a, base_y - h],
                        [cx + r, base_y]])
    cover = polygon_cover(outline, *ice.shape)
    ref = np.clip(ice * (1 - cover) + (0.3 * ice + 10) * cover, 0, 255).astype(np.uint8)
    points = {"top": (cx, base_y - h + 3), "left_base": (cx - r + 3, base_y - 1),
              "right_base": (cx + r - 3, base_y - 1)}
    tracker = ConeTracker("c", ref, points)
    assert tracker.use_silhouette, tracker.silhouette_note
    p0 = tracker.reference_points
    h0 = float(height_m(p0["top"][1], p0["left_base"][1], p0["right_base"][1], px_per_m))
    assert h0 == pytest.approx(0.20, abs=0.005)
    warp = _similarity(0.4, 1.003, 2.37, -1.61, *(np.array(ref.shape[::-1]) / 2))
    frame = cv2.warpPerspective(ref, warp, ref.shape[::-1], flags=cv2.INTER_LANCZOS4,
                                borderMode=cv2.BORDER_REFLECT)
    res = tracker.update(frame, np.linalg.inv(warp))
    assert all(p.ok for p in res.values()), {k: p.flag for k, p in res.items()}
    h1 = float(height_m(res["top"].y_px, res["left_base"].y_px, res["right_base"].y_px,
                        px_per_m))
    assert h1 == pytest.approx(h0, abs=0.003)
    crevassed = full[1650:2550, 1500:2700]
    ref = np.clip(crevassed * (1 - cover) + (0.3 * crevassed + 10) * cover, 0, 255)
    tracker = ConeTracker("c", ref.astype(np.uint8), points)
    if tracker.use_silhouette:  # joins cut off within the expected outline: still right
        p0 = tracker.reference_points
        assert float(height_m(p0["top"][1], p0["left_base"][1], p0["right_base"][1],
                              px_per_m)) == pytest.approx(0.20, abs=0.005)
    else:
        assert "no clean silhouette" in tracker.silhouette_note
