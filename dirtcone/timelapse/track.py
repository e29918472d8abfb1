"""Track a cone's top and base points in stabilised (reference-frame) coordinates.

Each point is followed by normalised cross-correlation (NCC) of a small template on
high-pass filtered grey levels (the image less its Gaussian blur: a smooth change of
light, such as the sun moving or an exposure change, hardly alters it, and NCC ignores
what remains of a gain and offset). The peak is refined to sub-pixel by a quadratic fit.

Template policy (anchored key template): the reference frame's template is used as long
as it still correlates well (peak >= ``anchor_peak``), so there is no drift while the
cone looks like it did; when it no longer does (the cone's shape or the light has
changed) the most recent *key* template is used, and the key is renewed from the current
frame whenever its own peak falls below ``refresh_peak``. Each renewal can add a small
error, so renewals are only made from frames whose match passed every check.

Quality of each value: the correlation ``peak``, the ``peak_ratio`` (second-best peak
outside the main one over the best: near 1 means ambiguous), the forward-backward error
(the current frame's template matched back into the template's own frame must land where
it started) [px], and the window-edge test (a peak at the border of the search window
means the point may lie outside it). A value failing any check is NaN with its reason;
so is a point whose search window, mapped into the frame, leaves the image
(``near_image_edge``: the warp would pad it with replicated edge pixels).

Silhouette (:mod:`dirtcone.timelapse.apex`): a cone's top is the highest point of its
outline, which a template of a changing shape does not follow (a flat pile's apex does
not look like a sharp cone's). Where the cone is a dark pile on brighter ice (the
field's debris cones), :class:`ConeTracker` measures all three points from the
silhouette in a window of the stabilised frame around where the cone was last seen: the
top where the two fitted flank lines meet, the base points where they meet the base
line. ``silhouette="auto"`` uses it for a cone whose silhouette is clean on
the reference frame and close to the site file's points, else templates alone (logged);
``"on"`` always, ``"off"`` never. With it, a frame whose silhouette is not clean gives a
NaN top with the reason (``silhouette: ...``), never the template's top, and the base
points fall back to their templates (so z_ice may still be known). ``"outline"`` (the
default) does the same, and for a cone whose silhouette is not clean on the reference
frame takes the top from the outline as measured (:mod:`dirtcone.timelapse.outline`:
the pile segmented from its background in each frame) instead of from templates.
"""

from __future__ import annotations

import dataclasses
import logging
import math

import cv2
import numpy as np

from dirtcone.config import require
from dirtcone.timelapse.apex import SilhouetteOptions, measure_silhouette, window_box
from dirtcone.timelapse.outline import OutlineOptions, measure_outline, seed_outline
from dirtcone.timelapse.stabilize import apply_matrix, subpixel_peak, warp_window

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class TrackingOptions:
    """Options of :class:`PointTracker` (sizes as fractions of the cone's base width,
    bounded by the ``min_*`` and ``max_*`` values [px]: a larger template adds little
    precision and costs time). ``max_template_half_px = 16`` (templates at most 33x33):
    on a 4608x3456 scene with 380 px wide cones it tracks 4.4 ms per frame faster than 32
    with the same H error (benchmarks/bench_timelapse_defaults.py); smaller cones use
    ``template_fraction`` of their base width and are not affected."""

    template_fraction: float = 0.16
    search_fraction: float = 0.12
    min_template_half_px: int = 8
    max_template_half_px: int = 16
    min_search_px: int = 6
    max_search_px: int = 32
    highpass_sigma_px: float = 4.0
    anchor_peak: float = 0.85
    refresh_peak: float = 0.92
    min_peak: float = 0.6
    max_peak_ratio: float = 0.92
    max_fb_error_px: float = 0.5
    ecc_max_iterations: int = 60  # ECC stops after so many iterations ...
    ecc_eps: float = 1e-3         # ... or when the correlation changes by less than this
    fb_ecc_eps: float = 1e-4      # the same for the forward-backward check's ECC
    max_shape_change: float = 0.35
    refresh_stretch: float = 0.12
    #: "outline" (the default): as "auto" where the reference frame's silhouette is clean
    #: (the clean dark step; a frame where it is not clean flagged), and the outline as
    #: measured for the top, tried on every frame, where it is not
    #: (:mod:`dirtcone.timelapse.outline`): the same values as "auto" on the project's
    #: own scenes, H on 55 of 66 frames at 0.73 cm RMSE against 16 at 4.1 cm on
    #: ../shared's independent scene (docs/timelapse.md)
    silhouette: str = "outline"
    silhouette_options: SilhouetteOptions = dataclasses.field(
        default_factory=SilhouetteOptions)
    #: ``silhouette = "outline"``: the top from the outline as measured
    #: (:mod:`dirtcone.timelapse.outline`: the pile segmented from its background in
    #: each frame, the paper's outline fitted to it), the base points from their templates
    outline_options: OutlineOptions = dataclasses.field(default_factory=OutlineOptions)
    max_top_jump_fraction: float = math.inf  # "outline": a top this far (x H) + 3 px from
    #   the last one, moved with the base, is refused (off: 0.15 locked onto a wrong top
    #   on the independent scene, 14 of 66 frames against 46)
    max_silhouette_offset: float = 0.25  # "auto": reference outline vs site points / width
    silhouette_base_px: float = 64.0  # wider cones are measured in a reduced window
    max_edge_width_ratio: float = 1.8  # outline edges wider than this x the reference's
    plateau_growth_px: float = 2.0     # a flat top may seem to widen by this much + 10 %
    top_fallback: str = "none"         # or "template": the top's template where the
    #                                    silhouette fails (flagged, see cone_row_flag)

    def __post_init__(self):
        require(self.silhouette in ("auto", "on", "off", "outline"), "silhouette",
                "must be 'auto', 'on', 'off' or 'outline'")
        require(self.top_fallback in ("none", "template"), "top_fallback",
                "must be 'none' or 'template'")
        require(self.max_edge_width_ratio > 1, "max_edge_width_ratio", "must be above 1")
        require(0 < self.min_peak < self.refresh_peak <= 1.0, "min_peak",
                "must satisfy 0 < min_peak < refresh_peak <= 1")
        require(self.template_fraction > 0 and self.search_fraction > 0, "template_fraction",
                "template_fraction and search_fraction must be positive")
        require(1 <= self.min_template_half_px <= self.max_template_half_px,
                "max_template_half_px", "must satisfy 1 <= min_template_half_px <= "
                f"max_template_half_px, got {self.min_template_half_px} and "
                f"{self.max_template_half_px}")
        require(self.ecc_max_iterations >= 1, "ecc_max_iterations", "must be at least 1")
        require(self.ecc_eps > 0 and self.fb_ecc_eps > 0, "ecc_eps",
                "ecc_eps and fb_ecc_eps must be positive")


@dataclasses.dataclass(frozen=True)
class PointResult:
    """One tracked point in reference-frame pixels, with its quality and flag."""

    x_px: float
    y_px: float
    peak: float
    peak_ratio: float
    fb_error_px: float
    flag: str = "ok"

    @property
    def ok(self) -> bool:
        return self.flag == "ok"


def highpass(image: np.ndarray, sigma_px: float) -> np.ndarray:
    img = image.astype(np.float32)
    return img - cv2.GaussianBlur(img, (0, 0), sigma_px)


@dataclasses.dataclass
class _Key:
    x: float
    y: float
    template: np.ndarray
    window: np.ndarray   # high-passed stabilised window of the key frame
    x0: float            # reference coordinates of the window's top-left pixel
    y0: float


class PointTracker:
    """Follows one point through frames, given each frame's frame-to-reference matrix."""

    def __init__(self, reference: np.ndarray, x_px: float, y_px: float, *,
                 template_half_px: int, search_px: int, options: TrackingOptions):
        self.options = options
        self.th = template_half_px
        self.search = search_px
        self.x, self.y = float(x_px), float(y_px)
        identity = np.eye(3)
        self.anchor = self._make_key(reference, identity, self.x, self.y)
        self.key = self.anchor

    def _window(self, frame, matrix, x, y):
        half = self.th + self.search + 2
        x0, y0 = round(x) - half, round(y) - half
        win = warp_window(frame, matrix, x0, y0, 2 * half + 1, 2 * half + 1)
        return highpass(win, self.options.highpass_sigma_px), float(x0), float(y0)

    def _window_leaves_image(self, shape, matrix) -> bool:
        """Whether the search window (template included), mapped into the frame's own
        pixels, reaches outside the image: the warp would fill it with replicated edge
        pixels, which the match would take for texture."""
        half = self.th + self.search + 2
        x0, y0 = round(self.x) - half, round(self.y) - half
        x1, y1 = x0 + 2 * half, y0 + 2 * half
        corners = apply_matrix(np.linalg.inv(matrix),
                               np.array([(x0, y0), (x1, y0), (x0, y1), (x1, y1)], float))
        h, w = shape[:2]
        return bool((corners < 0).any() or (corners[:, 0] > w - 1).any()
                    or (corners[:, 1] > h - 1).any())

    def _make_key(self, frame, matrix, x, y) -> _Key:
        win, x0, y0 = self._window(frame, matrix, x, y)
        tpl = cv2.getRectSubPix(win, (2 * self.th + 1, 2 * self.th + 1), (x - x0, y - y0))
        return _Key(x=x, y=y, template=tpl, window=win, x0=x0, y0=y0)

    def _match(self, window, template):
        score = cv2.matchTemplate(window, template, cv2.TM_CCOEFF_NORMED)
        x, y, peak = subpixel_peak(score)
        return score, x, y, peak

    def _refine(self, window, template, x, y, eps=None):
        """Sub-pixel position of the template's centre in ``window`` (window pixels) by
        ECC with an affine warp about the initial match (x, y = template's top-left):
        the affine part absorbs a slow change of the cone's shape (a steeper flank, a
        stretch), the centre's image gives the point. Returns (cx, cy, rho, stretch) or
        None when ECC does not converge. ECC stops when the correlation changes by less
        than ``eps`` (default ``ecc_eps``, 1e-3: 3-5 iterations on the benchmark's
        points where 1e-5 took 4-11, for positions within 0.002 px)."""
        warp = np.array([[1.0, 0.0, x], [0.0, 1.0, y]], np.float32)
        o = self.options
        try:
            rho, warp = cv2.findTransformECC(template, window, warp, cv2.MOTION_AFFINE,
                                             (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT,
                                              o.ecc_max_iterations,
                                              o.ecc_eps if eps is None else eps), None, 1)
        except cv2.error:
            return None
        c = float(self.th)
        cx = warp[0, 0] * c + warp[0, 1] * c + warp[0, 2]
        cy = warp[1, 0] * c + warp[1, 1] * c + warp[1, 2]
        stretch = float(np.abs(warp[:, :2] - np.eye(2)).max())
        return float(cx), float(cy), float(rho), stretch

    @staticmethod
    def _peak_ratio(score, x, y, peak, exclude_px):
        masked = score.copy()
        ix, iy = round(x), round(y)
        masked[max(0, iy - exclude_px):iy + exclude_px + 1,
               max(0, ix - exclude_px):ix + exclude_px + 1] = -1.0
        second = float(masked.max()) if masked.size else -1.0
        return max(0.0, second) / peak if peak > 0 else math.inf

    def seed(self, frame: np.ndarray, matrix: np.ndarray, x_px: float, y_px: float) -> None:
        """Put the point at a known position (a manual pick) and take a key template there."""
        self.x, self.y = float(x_px), float(y_px)
        self.key = self._make_key(frame, matrix, self.x, self.y)

    def update(self, frame: np.ndarray, matrix: np.ndarray) -> PointResult:
        """Find the point in a frame (full-resolution grey, with its matrix to the
        reference); on success the tracker moves there."""
        o = self.options
        if self._window_leaves_image(frame.shape, matrix):
            return PointResult(math.nan, math.nan, math.nan, math.nan, math.nan,
                               "near_image_edge (the search window leaves the frame)")
        win, x0, y0 = self._window(frame, matrix, self.x, self.y)
        half_tpl = self.th
        best = None
        keys = [self.anchor] if self.key is self.anchor else [self.anchor, self.key]
        for key in keys:
            score, sx, sy, ncc_peak = self._match(win, key.template)
            refined = self._refine(win, key.template, sx, sy)
            if refined is None:
                continue
            candidate = (refined[2], key, score, sx, sy, ncc_peak, refined)
            if key is self.anchor and refined[2] >= o.anchor_peak \
                    and refined[3] <= o.refresh_stretch:
                best = candidate  # the reference template still fits: no drift
                break
            # A template deformed past the limit loses to one within it, whatever its
            # correlation: a stale anchor stretched to fit a changed cone would be
            # flagged, where the key renewed since then matches undeformed.
            if best is None or (refined[3] <= o.max_shape_change,
                                refined[2]) > (best[6][3] <= o.max_shape_change, best[0]):
                best = candidate
        if best is None:
            return PointResult(math.nan, math.nan, math.nan, math.nan, math.nan,
                               "refine_failed (ECC did not converge)")
        _, key, score, sx, sy, ncc_peak, (cx, cy, rho, stretch) = best
        ratio = self._peak_ratio(score, sx, sy, ncc_peak, max(2, half_tpl // 2))
        x, y = x0 + cx, y0 + cy
        # Forward-backward: this frame's template at the found point, refined back into
        # the key's own frame, must return to the key's position. It starts there with
        # no change of shape, independently of the forward warp (starting from that
        # warp's inverse saves ECC iterations but lets a bad forward fit confirm itself:
        # 0.07-0.6 px where this start gives 2-3 px, see docs/timelapse.md).
        back_tpl = cv2.getRectSubPix(win, (2 * half_tpl + 1,) * 2, (cx, cy))
        back = self._refine(key.window, back_tpl, key.x - key.x0 - half_tpl,
                            key.y - key.y0 - half_tpl, eps=self.options.fb_ecc_eps)
        fb = (math.inf if back is None else
              math.hypot(key.x0 + back[0] - key.x, key.y0 + back[1] - key.y))
        peak = rho  # the correlation after the affine refinement
        flags = []
        h, w = score.shape
        if not (0.5 < sx < w - 1.5 and 0.5 < sy < h - 1.5):
            flags.append("window_edge")
        if stretch > o.max_shape_change:
            flags.append(f"shape_change ({stretch:.2f})")
        if peak < o.min_peak:
            flags.append(f"low_correlation ({peak:.2f})")
        if ratio > o.max_peak_ratio:
            flags.append(f"ambiguous_peak (ratio {ratio:.2f})")
        if fb > o.max_fb_error_px:
            flags.append(f"forward_backward ({fb:.2f} px)")
        if flags:
            return PointResult(math.nan, math.nan, peak, ratio, fb, "; ".join(flags))
        self.x, self.y = x, y
        if key is self.anchor and peak >= o.anchor_peak and stretch <= o.refresh_stretch:
            self.key = self.anchor
        elif peak < o.refresh_peak or stretch > o.refresh_stretch:
            self.key = self._make_key(frame, matrix, x, y)
        return PointResult(x, y, peak, ratio, fb)


def window_sizes_px(length_px: float, options: TrackingOptions, *,
                    template_fraction: float, search_fraction: float | None
                    ) -> tuple[int, int]:
    """Template half-size and search radius [px] for an object ``length_px`` long (a
    cone's base width, a scale rod), as fractions of it within the options' bounds;
    ``search_fraction=None``: search as far as the template's half-size."""
    th = min(options.max_template_half_px,
             max(options.min_template_half_px, round(template_fraction * length_px)))
    if search_fraction is None:
        return th, max(options.min_search_px, th)
    search = min(options.max_search_px,
                 max(options.min_search_px, round(search_fraction * length_px)))
    return th, search


def _window_leaves_frame(shape, matrix, x0, y0, width, height) -> bool:
    """Whether reference pixels [x0, x0 + width) x [y0, y0 + height), mapped into the
    frame by the inverse of ``matrix``, reach outside the frame's image."""
    corners = apply_matrix(np.linalg.inv(matrix), np.array(
        [(x0, y0), (x0 + width - 1, y0), (x0, y0 + height - 1),
         (x0 + width - 1, y0 + height - 1)], float))
    h, w = shape[:2]
    return bool((corners < 0).any() or (corners[:, 0] > w - 1).any()
                or (corners[:, 1] > h - 1).any())


_POINTS = ("top", "left_base", "right_base")


def _clip_to_frame(shape, matrix, box, expected, min_margin_px):
    """The window ``box`` (x0, y0, width, height) [reference px] cut to the part of the
    reference plane that the frame sees (its corners mapped by ``matrix``, 2 px in), or
    None when that cuts into the expected cone grown by ``min_margin_px``."""
    h, w = shape[:2]
    corners = apply_matrix(matrix, np.array([(0, 0), (w - 1, 0), (0, h - 1),
                                             (w - 1, h - 1)], float))
    fx0, fx1 = math.ceil(max(corners[0, 0], corners[2, 0])) + 2, \
        math.floor(min(corners[1, 0], corners[3, 0])) - 2
    fy0, fy1 = math.ceil(max(corners[0, 1], corners[1, 1])) + 2, \
        math.floor(min(corners[2, 1], corners[3, 1])) - 2
    x0, y0, bw, bh = box
    nx0, ny0 = max(x0, fx0), max(y0, fy0)
    nx1, ny1 = min(x0 + bw - 1, fx1), min(y0 + bh - 1, fy1)
    pts = np.array(list(expected.values()), float)
    if (nx0 > pts[:, 0].min() - min_margin_px or nx1 < pts[:, 0].max() + min_margin_px
            or ny0 > pts[:, 1].min() - min_margin_px or ny1 < pts[:, 1].max() + min_margin_px):
        return None
    return nx0, ny0, nx1 - nx0 + 1, ny1 - ny0 + 1


def _reduced_window(frame, frame_to_ref, x0, y0, width, height, k: int) -> np.ndarray:
    """The stabilised window whose pixel (a, b) is reference point (x0 + k a, y0 + k b),
    from the frame averaged over k x k blocks (``cv2.INTER_AREA``) before the warp, so
    that the reduction does not alias (float32)."""
    ref_corners = np.array([(x0, y0), (x0 + k * width, y0), (x0, y0 + k * height),
                            (x0 + k * width, y0 + k * height)], float)
    fc = apply_matrix(np.linalg.inv(frame_to_ref), ref_corners)
    fh, fw = frame.shape[:2]
    fx0 = max(0, int(np.floor(fc[:, 0].min())) - 2 * k)
    fy0 = max(0, int(np.floor(fc[:, 1].min())) - 2 * k)
    fx1 = min(fw, int(np.ceil(fc[:, 0].max())) + 2 * k)
    fy1 = min(fh, int(np.ceil(fc[:, 1].max())) + 2 * k)
    fx1, fy1 = fx0 + (fx1 - fx0) // k * k, fy0 + (fy1 - fy0) // k * k
    small = cv2.resize(frame[fy0:fy1, fx0:fx1].astype(np.float32),
                       ((fx1 - fx0) // k, (fy1 - fy0) // k), interpolation=cv2.INTER_AREA)
    # window -> reference -> frame -> reduced frame (whose pixel u averages frame
    # pixels fx0 + k u ... fx0 + k u + k - 1, centred at fx0 + k u + (k - 1) / 2)
    s_ref = np.array([[k, 0.0, x0], [0.0, k, y0], [0.0, 0.0, 1.0]])
    c = (k - 1) / 2
    s_frame = np.array([[k, 0.0, fx0 + c], [0.0, k, fy0 + c], [0.0, 0.0, 1.0]])
    win_to_small = np.linalg.inv(s_frame) @ np.linalg.inv(frame_to_ref) @ s_ref
    win_to_small /= win_to_small[2, 2]
    return cv2.warpPerspective(small, win_to_small, (width, height),
                               flags=cv2.INTER_CUBIC | cv2.WARP_INVERSE_MAP,
                               borderMode=cv2.BORDER_REPLICATE)


class ConeTracker:
    """The three points of one cone: templates for each, and, where the cone is a dark
    pile on brighter ice, its silhouette for all three (see the module docstring)."""

    def __init__(self, name: str, reference: np.ndarray, points: dict[str, tuple[float, float]],
                 options: TrackingOptions = TrackingOptions()):
        self.name = name
        self.options = options
        width = abs(points["right_base"][0] - points["left_base"][0])
        th, search = window_sizes_px(width, options, template_fraction=options.template_fraction,
                                     search_fraction=options.search_fraction)
        self.points = {p: PointTracker(reference, x, y, template_half_px=th, search_px=search,
                                       options=options)
                       for p, (x, y) in points.items()}
        #: The points on the reference frame (z_ice is measured from their base).
        self.reference_points = {p: tuple(map(float, xy)) for p, xy in points.items()}
        self.use_silhouette = False
        self.silhouette_note = "off"
        self.plateau_px = None        # the flat top's width where last seen [reference px]
        self.edge_width_px = math.nan  # the reference outline's edge width [window px]
        self.use_outline = options.silhouette == "outline" and set(_POINTS) <= set(points)
        self.top_method = ""          # "outline": which method gave the last top
        self.sharp = False            # "outline": the pile was seen sharp (it only sharpens)
        self._sharp_seen = 0          # ... on so many frames in a row
        self.outline_note = ""
        if self.use_outline:
            out = self._outline(reference, np.eye(3), self.reference_points, seed=True)
            if out is not None and out.ok:
                self.reference_points = {**self.reference_points, "top": out.top}
                self.plateau_px = out.plateau_px
                self.outline_note = "on"
            else:
                why = "its window leaves the frame" if out is None else out.flag
                self.outline_note = (f"not measurable on the reference frame ({why}); every "
                                     f"frame still tries it")
                log.warning("cone %s: its outline cannot be told from the background on "
                            "the reference frame (%s); look at the cone on the page of "
                            "`dirtcone pick` and check its three points; every frame "
                            "still tries it", name, why)
        ref = self.reference_points
        #: the top's offset from the base's middle [reference px]: the next frame's
        #: top is expected there (an axisymmetric pile's top stays over its base)
        self.top_offset_px = ref["top"][0] - 0.5 * (ref["left_base"][0]
                                                    + ref["right_base"][0])
        if options.silhouette != "off" and set(_POINTS) <= set(points):
            sil = self._measure(reference, np.eye(3), self.reference_points)
            if sil is not None and sil.ok:
                offset = max(math.hypot(sil_xy[0] - points[p][0], sil_xy[1] - points[p][1])
                             for p, sil_xy in zip(_POINTS, self._as_points(sil), strict=True))
                if options.silhouette == "on" or offset <= options.max_silhouette_offset * width:
                    self.use_silhouette = True
                    self.silhouette_note = "on"
                    self.reference_points = dict(zip(_POINTS, self._as_points(sil),
                                                     strict=True))
                    self.plateau_px = sil.plateau_px
                    self.edge_width_px = sil.edge_width_px
                else:
                    self.silhouette_note = (f"off (the outline on the reference frame is "
                                            f"{offset:.1f} px from the site file's points)")
            elif options.silhouette == "on":
                self.use_silhouette = True
                self.silhouette_note = "on (not clean on the reference frame: " + (
                    "window leaves the frame" if sil is None else sil.flag) + ")"
            else:
                self.silhouette_note = "off (no clean silhouette on the reference frame: " + (
                    "window leaves the frame" if sil is None else sil.flag) + ")"
            log.info("cone %s: silhouette %s", name, self.silhouette_note)
        self.last = dict(self.reference_points)  # where the cone was last seen
        #: The base level [reference px] of the two base points' templates on the last
        #: frame, where the silhouette gives the points and both templates passed (else
        #: NaN), and on the reference frame (the site file's points, where the templates
        #: were cut): an independent measurement of the base's motion (see
        #: :func:`dirtcone.timelapse.process.reference_offset_px`).
        self.template_base_y = math.nan
        self.template_reference_base_y = 0.5 * (points["left_base"][1]
                                                + points["right_base"][1])

    def _outline(self, frame, matrix, expected: dict, *, seed: bool = False,
                 plateau_px: float | None = None, sharp: bool | None = None):
        """The outline measured in the stabilised window around ``expected`` [reference
        px] (:mod:`dirtcone.timelapse.outline`), its points in reference px; None when the
        window leaves the frame."""
        oo = self.options.outline_options
        top, left, right = (expected[p] for p in _POINTS)
        width = abs(right[0] - left[0])
        height = 0.5 * (left[1] + right[1]) - top[1]
        margin = max(oo.min_margin_px, oo.margin_fraction * max(width, height))
        x0 = math.floor(min(left[0], top[0]) - margin)
        y0 = math.floor(top[1] - margin)
        x1 = math.ceil(max(right[0], top[0]) + margin)
        y1 = math.ceil(max(left[1], right[1]) + 0.3 * margin)
        if _window_leaves_frame(frame.shape, matrix, x0, y0, x1 - x0, y1 - y0):
            return None
        win = warp_window(frame, matrix, x0, y0, x1 - x0, y1 - y0)
        local = [(expected[p][0] - x0, expected[p][1] - y0) for p in _POINTS]
        if seed:
            out = seed_outline(win, *local, oo)
        else:
            out = measure_outline(
                win, *local, oo,
                plateau_px=(self.plateau_px or 0.0) if plateau_px is None else plateau_px,
                sharp=self.sharp if sharp is None else sharp)
        if not out.ok:
            return out
        shift = lambda xy: (xy[0] + x0, xy[1] + y0)  # noqa: E731
        return dataclasses.replace(out, top=shift(out.top), left_base=shift(out.left_base),
                                   right_base=shift(out.right_base))

    def _update_outline(self, frame, matrix) -> dict[str, PointResult]:
        """"outline": where the reference frame's silhouette is clean, as ``"auto"`` (the
        silhouette's three points, and a frame where it is not clean flagged); elsewhere
        the base points from their templates and the top from the outline as measured
        (:meth:`_outline_top`), tried on every frame."""
        if self.use_silhouette:
            # a frame whose clean step fails (a person, fog, snow over the pile, a drop)
            # keeps its flag: the outline there would measure what hides the pile
            self.top_method = "silhouette"
            return self._update_silhouette(frame, matrix)
        results = {p: self.points[p].update(frame, matrix) for p in ("left_base", "right_base")}
        return self._outline_top(frame, matrix, results)

    def _outline_top(self, frame, matrix, results) -> dict[str, PointResult]:
        """The top from the outline as measured, in a window around where it was last
        seen moved with the base, given the base points ``results``."""
        nan = math.nan
        self.top_method = "outline"
        bases = [results[p] for p in ("left_base", "right_base")]
        if not all(r.ok for r in bases):
            why = "outline: no base line (" + ", ".join(
                f"{p}: {r.flag}" for p, r in results.items() if not r.ok) + ")"
            return {"top": PointResult(nan, nan, nan, nan, nan, why), **results}
        base_y = 0.5 * (bases[0].y_px + bases[1].y_px)
        last_base = 0.5 * (self.last["left_base"][1] + self.last["right_base"][1])
        mid_x = 0.5 * (bases[0].x_px + bases[1].x_px)
        expected = {"top": (mid_x + self.top_offset_px,
                            self.last["top"][1] + base_y - last_base),
                    "left_base": (bases[0].x_px, bases[0].y_px),
                    "right_base": (bases[1].x_px, bases[1].y_px)}
        out = self._outline(frame, matrix, expected)
        if out is None or not out.ok:
            why = "near_image_edge (the window leaves the frame)" if out is None else out.flag
            return {"top": PointResult(nan, nan, nan, nan, nan, f"outline: {why}"), **results}
        height = base_y - expected["top"][1]
        jump = abs(out.top[1] - expected["top"][1])
        limit = self.options.max_top_jump_fraction * max(height, 0.0) + 3.0
        if jump > limit:
            return {"top": PointResult(nan, nan, nan, nan, nan,
                                       f"outline: jump (the top {jump:.1f} px from where "
                                       f"it was last seen, moved with the base; at most "
                                       f"{limit:.1f})"), **results}
        self.plateau_px = out.plateau_px
        # a pile only sharpens: seen sharp on two frames in a row, it stays sharp
        self._sharp_seen = (self._sharp_seen + 1) if out.plateau_px <= 0 else 0
        self.sharp = self.sharp or self._sharp_seen >= 2
        self.last = {"top": out.top, "left_base": expected["left_base"],
                     "right_base": expected["right_base"]}
        #: the top's own 1-sigma along the image's y [reference px] on the last frame
        self.top_sigma_px = out.top_sigma_px
        return {"top": PointResult(*out.top, nan, nan, nan), **results}

    def _measure(self, frame, matrix, expected: dict):
        """The silhouette in the stabilised window around ``expected`` points [reference
        px], with its points in reference px; None when the window leaves the frame.

        A cone wider than ``silhouette_base_px`` is measured in a window reduced by an
        integer factor k (area-averaged, then warped): a sub-pixel edge of that window is
        then k times coarser in pixels, but the cone is k times larger on the sensor, so
        the error in metres is that of a cone of ``silhouette_base_px``, and the work
        does not grow with the image's resolution."""
        so = self.options.silhouette_options
        x0, y0, w, h = window_box(expected["top"], expected["left_base"],
                                  expected["right_base"], so)
        if _window_leaves_frame(frame.shape, matrix, x0, y0, w, h):
            clipped = _clip_to_frame(frame.shape, matrix, (x0, y0, w, h), expected,
                                     so.min_margin_px)
            if clipped is None:
                return None
            x0, y0, w, h = clipped
        width = abs(expected["right_base"][0] - expected["left_base"][0])
        k = max(1, int(width // self.options.silhouette_base_px))
        if k == 1:
            win = warp_window(frame, matrix, x0, y0, w, h)
        else:
            win = _reduced_window(frame, matrix, x0, y0, -(-w // k), -(-h // k), k)
        local = [((expected[p][0] - x0) / k, (expected[p][1] - y0) / k) for p in _POINTS]
        plateau = self.plateau_px or 0.0
        max_plateau = (None if self.plateau_px is None else
                       (1.1 * self.plateau_px + self.options.plateau_growth_px * k) / k)
        sil = measure_silhouette(win, *local, so, expected_plateau_px=plateau / k,
                                 max_plateau_px=max_plateau)
        if not sil.ok:
            return sil
        return dataclasses.replace(sil, **{p: (x0 + k * xy[0], y0 + k * xy[1]) for p, xy in zip(
            _POINTS, (sil.top, sil.left_base, sil.right_base), strict=True)},
            plateau_px=k * sil.plateau_px,
            outline_px=tuple((x0 + k * x, y0 + k * y) for x, y in sil.outline_px))

    @staticmethod
    def _as_points(sil):
        return sil.top, sil.left_base, sil.right_base

    def _guide(self, results: dict[str, PointResult]) -> dict:
        """Where the cone is expected: the base points from their templates when those
        passed, else where the outline was last seen; the top moved with the base."""
        guide = {}
        for p in ("left_base", "right_base"):
            r = results.get(p)
            guide[p] = (r.x_px, r.y_px) if r is not None and r.ok else self.last[p]
        dy = 0.5 * (guide["left_base"][1] + guide["right_base"][1]
                    - self.last["left_base"][1] - self.last["right_base"][1])
        guide["top"] = (self.last["top"][0], self.last["top"][1] + dy)
        return guide

    def update(self, frame: np.ndarray, matrix: np.ndarray) -> dict[str, PointResult]:
        self.top_sigma_px = math.nan
        if self.use_outline:
            out = self._update_outline(frame, matrix)
            return {p: out[p] for p in self.points}
        if not self.use_silhouette:
            return {p: t.update(frame, matrix) for p, t in self.points.items()}
        return self._update_silhouette(frame, matrix)

    def _update_silhouette(self, frame: np.ndarray, matrix: np.ndarray
                           ) -> dict[str, PointResult]:
        fallback = self.options.top_fallback == "template" and not self.use_outline
        results = {p: t.update(frame, matrix) for p, t in self.points.items()
                   if p != "top" or fallback}
        bases = [results[p] for p in ("left_base", "right_base")]
        self.template_base_y = (0.5 * (bases[0].y_px + bases[1].y_px)
                                if all(r.ok for r in bases) else math.nan)
        sil = self._measure(frame, matrix, self._guide(results))
        nan = math.nan
        if sil is not None and sil.ok and math.isfinite(self.edge_width_px) \
                and sil.edge_width_px > self.options.max_edge_width_ratio * self.edge_width_px:
            # A drop on the lens or a local blur over this cone: its outline is soft,
            # and its base templates see the same blur; all three points are flagged.
            why = (f"silhouette: local_blur (edges {sil.edge_width_px:.1f} px wide, "
                   f"{self.edge_width_px:.1f} on the reference: a drop on the lens?)")
            return {p: PointResult(nan, nan, nan, nan, nan, why) for p in self.points}
        if sil is None or not sil.ok:
            why = "near_image_edge (the window leaves the frame)" if sil is None else sil.flag
            top = results.pop("top", None)
            if top is not None and top.ok:
                top = dataclasses.replace(top, flag=f"template (silhouette: {why})")
            else:
                top = PointResult(nan, nan, nan, nan, nan, f"silhouette: {why}")
            return {"top": top, **results}
        self.plateau_px = sil.plateau_px
        self.last = dict(zip(_POINTS, self._as_points(sil), strict=True))
        out = {"top": PointResult(*sil.top, math.nan, math.nan, math.nan)}
        if fallback:  # the top's template searches where the outline's top is
            self.points["top"].x, self.points["top"].y = sil.top
        for p in ("left_base", "right_base"):
            r = results[p]
            out[p] = PointResult(*self.last[p], r.peak, r.peak_ratio, r.fb_error_px)
            if not r.ok:  # keep the template's search where the base is
                self.points[p].x, self.points[p].y = self.last[p]
        return {p: out[p] for p in self.points}


# --------------------------------------------------------------------------- metric


def height_m(top_y_px, left_y_px, right_y_px, px_per_m: float):
    """H = vertical distance from the top to the mean of the two base points [m]
    (image y grows downwards), as in the paper (Sec. II and Supplementary)."""
    return (0.5 * (np.asarray(left_y_px) + np.asarray(right_y_px))
            - np.asarray(top_y_px)) / px_per_m


def ice_lowering_m(left_y_px, right_y_px, reference_base_y_px: float, px_per_m: float):
    """z_ice [m]: the bare-ice lowering since the reference frame, positive downward (as in
    the paper): the downward motion in the image of the mean of the two base points,
    divided by the scale."""
    base_y = 0.5 * (np.asarray(left_y_px) + np.asarray(right_y_px))
    return (base_y - reference_base_y_px) / px_per_m
