"""A cone's top and base points measured from its silhouette (a dark pile on bright ice).

A template (:mod:`dirtcone.timelapse.track`) follows texture; a cone's top is a point of
its *outline*, the highest point of the silhouette, and the outline changes as a flat pile
sharpens into a tall cone, so a template of the reference frame's flat apex no longer
matches a sharp one and renewed templates drift. Here the outline is measured instead, in
a window of the stabilised frame around the cone (image coordinates: x to the right, y
downwards; grey levels, any range):

1. The window is smoothed (Gaussian, ``smooth_sigma_px``) and split into a dark and a
   bright class by Otsu's threshold; the pile is the connected dark component that
   covers most of the expected cone (the previous frame's outline). Its threshold is
   moved towards the dark class (``threshold_fraction`` of the way from the dark to the
   bright mean) so that a cast shadow on the ice, darker than the ice but lighter than
   the debris, is not taken for the pile.
2. Sub-pixel edge points: along the normal of each upper flank (between ``flank_from``
   and ``flank_to`` of the way from the apex to the base, clear of the rounded apex and
   of the shadowed foot) and along the vertical in the middle of the base (the pile's
   lower edge on the ice), the grey-level profile's steepest rise from dark to bright,
   refined by a parabola through the three samples around it. The edge of a blurred step
   is where its gradient peaks, whatever the two levels are (a shadow beside the flank
   lowers one level, not the position).
3. A straight line through each set of edge points (total least squares, one pass that
   drops outliers). The top is where the two flank lines meet; each base point is where
   its flank line meets the base line. These are the paper's points: the top, and the
   two points where the flanks meet the ice (Sec. II, Supplementary).

The measurement is refused (a flag with its reason; the caller makes the points NaN)
when the silhouette is not clean: too little contrast between pile and ice (fog, haze,
a dark frame: ``low_contrast``), Otsu's classes poorly separated (``no_silhouette``), the
pile's component touching the window's border (something dark joins the cone, or the
cone has left the window: ``silhouette_at_window_edge``), a component much smaller or
larger than the expected cone (``silhouette_size``), too few edge points or a flank or
base that is not straight (``flank_fit``, ``base_fit``), an apex outside its base
(``apex_outside_base``), or a silhouette whose highest point lies well below the flanks'
meeting point (``rounded_top``: a rounded top, or a top hidden by something bright; with
``rounded_top="topmost"`` the topmost sub-pixel silhouette point is taken instead).
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
from scipy import ndimage

from dirtcone.config import require

Point = tuple[float, float]


@dataclasses.dataclass(frozen=True)
class SilhouetteOptions:
    """Options of :func:`measure_silhouette` (lengths [px], fractions unit-free)."""

    margin_fraction: float = 0.5      # window margin around the expected cone / base width
    min_margin_px: int = 10
    smooth_sigma_px: float = 0.7
    threshold_fraction: float = 0.4   # pile mask: dark mean + this x (bright - dark)
    min_contrast: float = 0.25        # (bright - dark) / bright of the two classes
    min_separability: float = 0.5     # Otsu: between-class / total variance
    min_area_ratio: float = 0.4       # component area / expected cone area
    max_area_ratio: float = 2.5
    flank_from: float = 0.15          # flank samples, fraction of the way apex -> base
    flank_to: float = 0.65
    retry_flank_from: float = 0.4     # when the upper flanks are not straight (rounded top)
    retry_flank_to: float = 0.8
    base_from: float = 0.25           # base samples, fraction of the way left -> right
    base_to: float = 0.75
    profile_half_px: float = 3.0
    min_depth_px: float = 3.0         # flank samples: pile at least this thick beneath
    min_edge_points: int = 6
    max_flank_rms_px: float = 0.35
    max_base_rms_px: float = 0.5
    rounded_top: str = "flag"         # or "topmost": take the silhouette's highest point
    max_rounding_px: float = 1.0      # beyond the blunting a sharp apex shows
    flat_top: bool = True             # measure a flat top (a trapezoidal pile) as its level
    min_plateau_px: float = 6.0       # a flat top narrower than this: see _narrow_top
    plateau_from: float = 0.15        # top samples, fraction of the way along the flat top
    plateau_to: float = 0.85
    max_top_rms_px: float = 0.5
    join_band_fraction: float = 0.15  # something dark joins: retry within this band
    min_snr: float = 5.0              # (bright - dark) / noise at the cone
    sharp_plateau_px: float = 0.5     # a narrow top narrower than this: a sharp apex

    def __post_init__(self):
        require(0 < self.threshold_fraction < 1, "threshold_fraction", "must be in (0, 1)")
        require(0 <= self.flank_from < self.flank_to <= 1, "flank_from",
                "must satisfy 0 <= flank_from < flank_to <= 1")
        require(0 < self.base_from < self.base_to < 1, "base_from",
                "must satisfy 0 < base_from < base_to < 1")
        require(self.rounded_top in ("flag", "topmost"), "rounded_top",
                "must be 'flag' or 'topmost'")
        require(0 <= self.plateau_from < self.plateau_to <= 1, "plateau_from",
                "must satisfy 0 <= plateau_from < plateau_to <= 1")
        require(self.min_plateau_px >= 0, "min_plateau_px", "must be >= 0")


@dataclasses.dataclass(frozen=True)
class Silhouette:
    """The three points [window px] measured from a silhouette, with its quality:
    ``contrast`` (bright - dark) / bright, ``flank_rms_px`` the worse flank's RMS
    distance of its edge points to its line, ``base_rms_px`` the same for the base."""

    top: Point
    left_base: Point
    right_base: Point
    contrast: float
    flank_rms_px: float
    base_rms_px: float
    flag: str = "ok"
    plateau_px: float = 0.0        #: width of the flat top [window px] (0: a cone)
    edge_width_px: float = math.nan  #: median width of the outline's edges [window px]
    snr: float = math.nan          #: (bright - dark) / the window's noise
    #: the pile's outline: its component's outer contour [window px], (x, y) pairs
    outline_px: tuple = ()

    @property
    def ok(self) -> bool:
        return self.flag == "ok"


_NAN2 = (math.nan, math.nan)


def _failed(reason: str, contrast: float = math.nan) -> Silhouette:
    return Silhouette(_NAN2, _NAN2, _NAN2, contrast, math.nan, math.nan, reason)


def window_box(top: Point, left_base: Point, right_base: Point,
               options: SilhouetteOptions) -> tuple[int, int, int, int]:
    """The window (x0, y0, width, height) [px] around an expected cone: its bounding box
    grown by the margin on every side (the top may have grown, the ice lowered)."""
    width = abs(right_base[0] - left_base[0])
    m = max(options.min_margin_px, options.margin_fraction * width)
    x0 = math.floor(min(left_base[0], top[0]) - m)
    x1 = math.ceil(max(right_base[0], top[0]) + m)
    y0 = math.floor(top[1] - m)
    y1 = math.ceil(max(left_base[1], right_base[1]) + m)
    return x0, y0, x1 - x0 + 1, y1 - y0 + 1


def _profiles(image: np.ndarray, points: np.ndarray, normals: np.ndarray,
              half_px: float, step_px: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
    """Grey levels sampled (bicubic) along ``normals`` through ``points``:
    (s [px], values of shape (n_points, n_s))."""
    s = np.arange(-half_px, half_px + 1e-9, step_px)
    xs = points[:, None, 0] + s[None, :] * normals[:, None, 0]
    ys = points[:, None, 1] + s[None, :] * normals[:, None, 1]
    # Bicubic: a bilinear profile is piecewise linear between pixels and its
    # derivative's peak would snap to whole pixels.
    vals = cv2.remap(image, xs.astype(np.float32), ys.astype(np.float32), cv2.INTER_CUBIC,
                     borderMode=cv2.BORDER_REPLICATE)
    return s, vals


def edge_offsets(profiles: np.ndarray, s: np.ndarray, min_step: float,
                 first_fraction: float = 0.6) -> np.ndarray:
    """Where each profile (sampled from the pile outwards) rises steeply [same unit as
    ``s``]: the innermost peak of its derivative that reaches ``first_fraction`` of the
    steepest (a cast shadow beside the pile adds a second rise, shadow to sunlit ice,
    farther out), refined to the centroid of the part above half of it within 1.5 px;
    NaN where that peak is at the profile's end or weaker than ``min_step`` per unit of
    ``s``."""
    ds = s[1] - s[0]
    d = np.diff(profiles, axis=1) / ds          # at the midpoints
    mid = 0.5 * (s[1:] + s[:-1])
    reach = max(1, round(1.5 / ds))
    rows = np.arange(len(d))
    strongest = d.max(axis=1)
    local = np.zeros(d.shape, bool)
    local[:, 1:-1] = (d[:, 1:-1] >= d[:, :-2]) & (d[:, 1:-1] >= d[:, 2:])
    local[:, 0] = d[:, 0] >= d[:, 1]
    local[:, -1] = d[:, -1] >= d[:, -2]
    local &= d >= np.broadcast_to(np.asarray(first_fraction, float), (len(d),))[:, None] \
        * strongest[:, None]
    j = np.argmax(local, axis=1)
    peak = d[rows, j]
    idx = j[:, None] + np.arange(-reach, reach + 1)[None, :]
    inside = (idx >= 0) & (idx < d.shape[1])
    idx = np.clip(idx, 0, d.shape[1] - 1)
    wgt = np.where(inside, np.clip(d[rows[:, None], idx] - 0.5 * peak[:, None], 0.0, None), 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = (wgt * mid[idx]).sum(axis=1) / wgt.sum(axis=1)
    bad = (j == 0) | (j == d.shape[1] - 1) | (peak < min_step)
    out[bad] = np.nan
    return out


def _tls(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centroid, unit direction and unit normal of the total-least-squares line through
    ``points`` (n, 2): the principal axis of their 2x2 scatter matrix, in closed form
    (the same line as an SVD of the centred points, without its cost)."""
    c = points.mean(axis=0)
    d = points - c
    sxx, syy, sxy = float(d[:, 0] @ d[:, 0]), float(d[:, 1] @ d[:, 1]), float(d[:, 0] @ d[:, 1])
    theta = 0.5 * math.atan2(2.0 * sxy, sxx - syy)
    direction = np.array([math.cos(theta), math.sin(theta)])
    return c, direction, np.array([-direction[1], direction[0]])


def _median(values: np.ndarray) -> float:
    """The median of a 1-D array (``np.median`` without its overhead on short arrays)."""
    n = len(values)
    half = n // 2
    if n % 2:
        return float(np.partition(values, half)[half])
    part = np.partition(values, (half - 1, half))
    return 0.5 * float(part[half - 1] + part[half])


def fit_line(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, int]:
    """Total-least-squares line through ``points`` (n, 2): (centroid, unit direction,
    RMS distance of the kept points [px], number kept), after one pass that drops points
    farther than 3 robust sigmas (at least 0.3 px) from the first fit."""
    keep = np.ones(len(points), bool)
    for _ in range(2):
        c, _, normal = _tls(points[keep])
        res = np.abs((points - c) @ normal)
        sigma = 1.4826 * _median(res[keep])
        keep = res <= max(3.0 * sigma, 0.3)
        if keep.sum() < 2:
            keep[:] = True
            break
    p = points[keep]
    c, direction, normal = _tls(p)
    rms = float(np.sqrt(np.mean(((p - c) @ normal) ** 2)))
    return c, direction, rms, int(keep.sum())


def fill_holes(mask: np.ndarray) -> np.ndarray:
    """``mask`` (bool) with its holes filled: every pixel not reached from outside the
    image through 4-connected background (as ``scipy.ndimage.binary_fill_holes`` with
    its default structure), by one flood fill."""
    h, w = mask.shape
    padded = np.zeros((h + 2, w + 2), np.uint8)
    padded[1:-1, 1:-1] = mask
    cv2.floodFill(padded, None, (0, 0), 2, flags=4)
    return padded[1:-1, 1:-1] != 2


def intersect(c1, d1, c2, d2) -> np.ndarray | None:
    """Where the lines c1 + t d1 and c2 + u d2 meet (None when nearly parallel)."""
    a = np.array([[d1[0], -d2[0]], [d1[1], -d2[1]]])
    if abs(np.linalg.det(a)) < 1e-6:
        return None
    t, _ = np.linalg.solve(a, np.asarray(c2) - np.asarray(c1))
    return np.asarray(c1) + t * np.asarray(d1)


def _flank_samples(apex, foot, inside, options, span):
    """Where the flank from ``apex`` to ``foot`` [window px] is sampled, between the
    fractions ``span`` of the way, and its outward normals: (points, normals)."""
    apex, foot = np.asarray(apex, float), np.asarray(foot, float)
    length = float(np.hypot(*(foot - apex)))
    d = (foot - apex) / max(length, 1e-9)
    n = np.array([d[1], -d[0]])
    if np.dot(n, apex - np.asarray(inside)) + np.dot(n, foot - np.asarray(inside)) < 0:
        n = -n  # outwards: from the dark pile to the bright ice
    count = min(96, max(8, int(2 * length * (span[1] - span[0]))))
    t = np.linspace(span[0], span[1], count) * length
    pts = apex[None, :] + t[:, None] * d[None, :]
    # Only where the pile is thick enough under the flank (measured along the inward
    # normal down to the base): near a flat pile's feet the thin dark layer's blurred
    # profile moves the steepest rise.
    if -n[1] > 1e-6:
        depth = (max(apex[1], foot[1]) - pts[:, 1]) / -n[1]
        pts = pts[depth >= options.min_depth_px]
    return pts, np.repeat(n[None, :], len(pts), axis=0)


def _base_samples(tl, tr, left, right, options):
    """Where the pile's lower edge is sampled between its two base corners (where the
    pile above is at least ``min_depth_px`` thick), normals downwards: (points, normals).
    ``tl``, ``tr``: the top's corners (the same point for a cone)."""
    tl, tr, left, right = (np.asarray(p, float) for p in (tl, tr, left, right))
    width = float(right[0] - left[0])
    count = min(96, max(6, int(width * (options.base_to - options.base_from))))
    t = np.linspace(options.base_from, options.base_to, count)
    pts = left[None, :] + t[:, None] * (right - left)[None, :]
    xp = [left[0], tl[0], tr[0] + 1e-9, right[0]]
    flank_y = np.interp(pts[:, 0], xp, [left[1], tl[1], tr[1], right[1]])
    pts = pts[pts[:, 1] - flank_y >= options.min_depth_px]
    return pts, np.repeat(np.array([[0.0, 1.0]]), len(pts), axis=0)  # onto the ice


def _top_samples(tl, tr, base_y, options):
    """Where a flat top is sampled between its corners ``tl``, ``tr`` (between the
    fractions ``plateau_from`` and ``plateau_to`` of its width, where the pile below is
    at least ``min_depth_px`` thick), normals upwards: (points, normals)."""
    tl, tr = np.asarray(tl, float), np.asarray(tr, float)
    width = float(tr[0] - tl[0])
    count = min(96, max(3, int(2 * width * (options.plateau_to - options.plateau_from))))
    t = np.linspace(options.plateau_from, options.plateau_to, count)
    pts = tl[None, :] + t[:, None] * (tr - tl)[None, :]
    pts = pts[base_y - pts[:, 1] >= options.min_depth_px]
    return pts, np.repeat(np.array([[0.0, -1.0]]), len(pts), axis=0)  # up, off the pile


def _edge_points(image, samples, options, min_step):
    """Sub-pixel edge points along each set of (points, normals) [window px]: the
    profiles of all sets sampled in one call, each point moved along its normal to
    where its profile rises most steeply (points without a clear edge dropped).
    Returns the points of each set and the steepest rise [grey/px] of every kept point."""
    sets = [(p, n) for p, n in samples if len(p)]
    if not sets:
        return [np.zeros((0, 2)) for _ in samples], np.zeros(0)
    pts = np.concatenate([p for p, _ in sets])
    normals = np.concatenate([n for _, n in sets])
    # Flank profiles (the first two sets) take the innermost strong rise (a cast shadow
    # beside a flank); the base's and the top's the steepest.
    first = np.concatenate([np.full(len(p), 0.6 if i < 2 else 1.0)
                            for i, (p, _) in enumerate(samples) if len(p)])
    s, prof = _profiles(image, pts, normals, options.profile_half_px)
    off = edge_offsets(prof, s, min_step, first)
    good = np.isfinite(off)
    slope = np.diff(prof, axis=1).max(axis=1) / (s[1] - s[0])
    moved = pts + np.where(good, off, 0.0)[:, None] * normals
    out, start = [], 0
    for p, _ in samples:
        stop = start + len(p)
        out.append(moved[start:stop][good[start:stop]])
        start = stop
    return out, slope[good]


def _topmost(image, apex, base_y, dark, bright, half_px):
    """The silhouette's highest point on the column through ``apex``: where the grey
    level, going down from above the apex, first falls to the middle of the two
    classes [window px, sub-pixel by linear interpolation], or None."""
    x, y = float(apex[0]), float(apex[1])
    s = np.arange(-half_px, max(base_y - y, half_px) + 1e-9, 0.25)
    vals = cv2.remap(image, np.full((1, len(s)), x, np.float32),
                     (y + s)[None, :].astype(np.float32), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE)[0]
    level = 0.5 * (dark + bright)
    below = np.nonzero(vals <= level)[0]
    if len(below) == 0 or below[0] == 0:
        return None
    j = below[0]
    frac = (vals[j - 1] - level) / max(vals[j - 1] - vals[j], 1e-9)
    return x, y + s[j - 1] + frac * (s[j] - s[j - 1])


def _column_edge_y(image, x: float, y: float, half_px: float) -> float:
    """Where the grey level rises most steeply going up the column ``x`` from about
    ``y`` (from the dark pile to the bright background above) [window px], or NaN."""
    centre = np.array([[x, y]])
    s, prof = _profiles(image, centre, np.array([[0.0, -1.0]]), half_px)
    off = edge_offsets(prof, s, 0.0)[0]
    return y - off if math.isfinite(off) else math.nan


def _blunting_px(left_dir, right_dir, plateau_px: float, sigma_px: float,
                 half_px: float) -> float:
    """How far below a top of width ``plateau_px`` (0: a sharp apex) [px] its blurred
    silhouette's edge lies on its middle column (:func:`_column_edge_y`): the top drawn
    with the measured flank directions (unit vectors from the top down its flanks),
    blurred by a Gaussian of ``sigma_px``, and measured as the frame is."""
    size, top_y, ss = 40, 14.0, 8
    cx = size / 2
    length = 2.0 * size
    half = 0.5 * plateau_px
    poly = np.array([(cx - half, top_y), (cx + half, top_y),
                     (cx + half + length * right_dir[0], top_y + length * right_dir[1]),
                     (cx - half + length * left_dir[0], top_y + length * left_dir[1])])
    big = np.zeros((size * ss, size * ss), np.float32)
    pts = np.round(((poly + 0.5) * ss - 0.5) * 16).astype(np.int32)
    cv2.fillPoly(big, [pts], 1.0, lineType=cv2.LINE_AA, shift=4)
    img = 1.0 - cv2.resize(big, (size, size), interpolation=cv2.INTER_AREA)
    img = cv2.GaussianBlur(img, (0, 0), math.sqrt(max(sigma_px ** 2 - 1.0 / 12.0, 0.04)))
    return _column_edge_y(img, cx, top_y + 1.0, half_px) - top_y


def _narrow_top(img, apex, lines, edge_width_px, o):
    """The highest point of a top narrower than ``min_plateau_px``, or of a sharp apex
    [window px]: the edge on the middle column (:func:`_column_edge_y`) raised by the
    blunting that a top of that width shows under the image's blur
    (:func:`_blunting_px`, the blur from the measured edge width), and no higher than
    the flanks' meeting point ``apex``. The width is where the flank lines cross the
    level found: a few fixed-point steps from the sharp apex. None without an edge."""
    dirs = []
    for side in ("left", "right"):
        d = np.asarray(lines[side][1], float)
        dirs.append(d if d[1] > 0 else -d)  # down the flank
    if dirs[0][0] > 0 or dirs[1][0] < 0:
        return None
    edge = _column_edge_y(img, apex[0], apex[1] + 1.0, o.profile_half_px + 1.0)
    if not math.isfinite(edge):
        return None
    sigma = edge_width_px / math.sqrt(2 * math.pi) if math.isfinite(edge_width_px) else 1.0
    spread = dirs[1][0] / dirs[1][1] - dirs[0][0] / dirs[0][1]
    y = apex[1]
    for _ in range(3):
        b = _blunting_px(dirs[0], dirs[1], max((y - apex[1]) * spread, 0.0), sigma,
                         o.profile_half_px + 1.0)
        if not math.isfinite(b):
            return None
        y = max(apex[1], edge - b)
    return apex[0], y


def _at_y(line, y: float) -> tuple[float, float]:
    """The point of the line (centre, direction) at height ``y`` [px]."""
    c, d = np.asarray(line[0], float), np.asarray(line[1], float)
    t = (y - c[1]) / d[1] if abs(d[1]) > 1e-9 else 0.0
    return float(c[0] + t * d[0]), float(y)


def _fit_outline(img, tl, tr, left, right, inside, o, min_step, span):
    """Flank, base and (for a flat top) top lines from the coarse outline, refitted once
    from the fitted one: (top-left and top-right corners, left and right foot, flank
    fits, base fit, top fit or None, steepest rises of the edge points) or the reason
    it failed. The corners are one point, where the flanks meet, for a cone."""
    lines, base_line, top_line, slopes = {}, None, None, np.zeros(0)
    # Where the flank samples are measured from: the coarse top, then the flanks'
    # meeting point; with rounded_top="topmost", always the silhouette's top level (a
    # rounded top's flanks meet far above it, and samples from there reach the arc).
    coarse_top_y = min(tl[1], tr[1])
    sl, sr = tl, tr
    for _ in range(2):
        fits = {}
        base_y = 0.5 * (left[1] + right[1])
        flat = o.flat_top and tr[0] - tl[0] >= o.min_plateau_px
        (left_pts, right_pts, bpts, tpts), slopes = _edge_points(img, (
            _flank_samples(sl, left, inside, o, span),
            _flank_samples(sr, right, inside, o, span),
            _base_samples(tl, tr, left, right, o),
            _top_samples(tl, tr, base_y, o) if flat else (np.zeros((0, 2)),) * 2),
            o, min_step)
        for side, pts in (("left", left_pts), ("right", right_pts)):
            if len(pts) < o.min_edge_points:
                return f"flank_fit ({side} flank: {len(pts)} edge points)"
            fits[side] = fit_line(pts)
        if len(bpts) < o.min_edge_points:
            return f"base_fit ({len(bpts)} edge points)"
        base_line = fit_line(bpts)
        top_line = fit_line(tpts) if len(tpts) >= 3 else None
        lines = fits
        apex = intersect(fits["left"][0], fits["left"][1], fits["right"][0], fits["right"][1])
        lb = intersect(fits["left"][0], fits["left"][1], base_line[0], base_line[1])
        rb = intersect(fits["right"][0], fits["right"][1], base_line[0], base_line[1])
        if apex is None or lb is None or rb is None:
            return "flank_fit (parallel lines)"
        tl = tr = sl = sr = tuple(apex)
        if o.rounded_top == "topmost" and apex[1] < coarse_top_y:
            sl, sr = (_at_y(fits[side], coarse_top_y) for side in ("left", "right"))
        if top_line is not None:
            a = intersect(fits["left"][0], fits["left"][1], top_line[0], top_line[1])
            b = intersect(fits["right"][0], fits["right"][1], top_line[0], top_line[1])
            if a is not None and b is not None and a[0] < b[0] and a[1] > apex[1]:
                tl, tr = sl, sr = tuple(a), tuple(b)  # the top line cuts the flanks
            else:
                top_line = None
        left, right = tuple(lb), tuple(rb)
    flank_rms = max(lines["left"][2], lines["right"][2])
    if flank_rms > o.max_flank_rms_px:
        return f"flank_fit ({flank_rms:.2f} px RMS)"
    if base_line[2] > o.max_base_rms_px:
        return f"base_fit ({base_line[2]:.2f} px RMS)"
    if top_line is not None and top_line[2] > o.max_top_rms_px:
        return f"top_fit ({top_line[2]:.2f} px RMS: the top is neither flat nor a point)"
    return tl, tr, left, right, lines, base_line, top_line, slopes


def noise_sigma(image: np.ndarray) -> float:
    """The sensor noise of a grey image [grey levels], by Immerkaer's fast estimate
    (J. Immerkaer, CVIU 64, 1996): the mean absolute response to the difference of two
    Laplacians, which cancels smooth structure, scaled for white Gaussian noise."""
    img = image.astype(np.float32)
    kernel = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)
    r = cv2.filter2D(img, cv2.CV_32F, kernel)[1:-1, 1:-1]
    if r.size == 0:
        return math.nan
    # The median, not the mean, of |r|: edges of the pile add a few large responses.
    return float(np.median(np.abs(r))) / 0.6745 / 6.0


def measure_silhouette(window: np.ndarray, expected_top: Point, expected_left: Point,
                       expected_right: Point, options: SilhouetteOptions = SilhouetteOptions(),
                       *, expected_plateau_px: float = 0.0,
                       max_plateau_px: float | None = None) -> Silhouette:
    """Measure a dark pile's top and base points in ``window`` (grey, 2-D, any range;
    the pile dark on brighter ice), given where it is expected (e.g. the previous
    frame's outline, whose flat top was ``expected_plateau_px`` wide) [window px].

    The top is the highest point of the outline, as the paper defines H: the level of
    the flat top (at its middle) while the pile is a trapezoid at least
    ``min_plateau_px`` wide there, the flanks' meeting point once it is a cone. A flat
    top wider than ``max_plateau_px`` (a pile only sharpens: a top that widens is
    hidden or cut by something bright) is flagged ``plateau_grew``. See the module's
    docstring for the method and the other flags."""
    o = options
    noise = noise_sigma(window)
    img = cv2.GaussianBlur(window.astype(np.float32), (0, 0), o.smooth_sigma_px)
    lo, hi = float(img.min()), float(img.max())
    if hi - lo < 1e-6:
        return _failed("no_silhouette (flat window)")
    u8 = np.round(255 * (img - lo) / (hi - lo)).astype(np.uint8)
    t_otsu, _ = cv2.threshold(u8, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    dark_px = img[u8 <= t_otsu]
    bright_px = img[u8 > t_otsu]
    if len(dark_px) == 0 or len(bright_px) == 0:
        return _failed("no_silhouette (one grey class)")
    dark, bright = float(np.median(dark_px)), float(np.median(bright_px))
    contrast = (bright - dark) / max(abs(bright), 1e-9)
    snr = (bright - dark) / max(noise, 1e-6)
    w0, w1 = len(dark_px) / img.size, len(bright_px) / img.size
    separability = w0 * w1 * (dark_px.mean() - bright_px.mean()) ** 2 / max(img.var(), 1e-12)
    if contrast < o.min_contrast:
        return _failed(f"low_contrast ({contrast:.2f} < {o.min_contrast})", contrast)
    if snr < o.min_snr:
        return _failed(f"low_contrast (signal to noise {snr:.1f} < {o.min_snr:g}: too dark "
                       f"or noisy at the cone)", contrast)
    if separability < o.min_separability:
        return _failed(f"no_silhouette (separability {separability:.2f})", contrast)
    mask = img <= dark + o.threshold_fraction * (bright - dark)
    labels, n_labels = ndimage.label(mask)
    if n_labels == 0:
        return _failed("no_silhouette (no dark pile)", contrast)
    expected = np.zeros(mask.shape, np.uint8)
    half = 0.5 * expected_plateau_px
    shape = np.array([expected_left, (expected_top[0] - half, expected_top[1]),
                      (expected_top[0] + half, expected_top[1]), expected_right])
    cv2.fillPoly(expected, [np.round(shape * 16).astype(np.int32)], 1, lineType=cv2.LINE_8,
                 shift=4)
    overlap = np.bincount(labels[expected > 0], minlength=n_labels + 1)
    overlap[0] = 0
    label = int(np.argmax(overlap))
    if overlap[label] == 0:
        return _failed("no_silhouette (no dark pile where the cone is expected)", contrast)
    comp = fill_holes(labels == label)
    if not _touches_border(comp):
        return _measure_component(img, comp, expected, o, dark, bright, contrast, snr,
                                  expected_plateau_px=expected_plateau_px,
                                  max_plateau_px=max_plateau_px)
    # Something dark joins the pile (a crevasse, a dirt band, a leg) or the pile left its
    # window. Try once within the expected outline grown by a band, opened to cut thin
    # joins: accepted only if that outline then passes every check.
    width = float(np.ptp(shape[:, 0]))
    radius = max(2, round(o.join_band_fraction * width))
    band = cv2.dilate(expected, cv2.getStructuringElement(
        cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))) > 0
    opened = cv2.morphologyEx((comp & band).astype(np.uint8), cv2.MORPH_OPEN,
                              cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))) > 0
    labels2, n2 = ndimage.label(opened)
    why = ("silhouette_at_window_edge (something dark joins the cone, or the cone left "
           "its window)")
    if n2 == 0:
        return _failed(why, contrast)
    overlap2 = np.bincount(labels2[expected > 0], minlength=n2 + 1)
    overlap2[0] = 0
    comp2 = fill_holes(labels2 == int(np.argmax(overlap2)))
    rim = band & ~(cv2.erode(band.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0)
    if _touches_border(comp2) or (comp2 & rim).any():
        # Still joined after the opening: something wide and dark (a person, an animal,
        # a shadowed crevasse) against the pile, not a thin join.
        return _failed(why, contrast)
    sil = _measure_component(img, comp2, expected, o, dark, bright, contrast, snr,
                             expected_plateau_px=expected_plateau_px,
                             max_plateau_px=max_plateau_px)
    if not sil.ok:
        return _failed(f"{why[:-1]}; within the expected outline: {sil.flag})", contrast)
    return sil


def _touches_border(comp: np.ndarray) -> bool:
    ys, xs = np.nonzero(comp)
    h, w = comp.shape
    return bool(ys.min() == 0 or xs.min() == 0 or ys.max() == h - 1 or xs.max() == w - 1)


def _measure_component(img, comp, expected, o, dark, bright, contrast, snr, *,
                       expected_plateau_px, max_plateau_px) -> Silhouette:
    """The outline's points from the pile's component ``comp`` (see
    :func:`measure_silhouette`)."""
    ys, xs = np.nonzero(comp)
    h = comp.shape[0]
    area_ratio = len(ys) / max(float(expected.sum()), 1.0)
    if not o.min_area_ratio <= area_ratio <= o.max_area_ratio:
        return _failed(f"silhouette_size ({area_ratio:.2f} x the expected cone)", contrast)
    # Coarse outline from the component: the top's corners (its top row), the lower
    # edge, the two feet.
    top_row = ys.min()
    top_xs = xs[ys <= top_row + 1]
    tl = (float(top_xs.min()) + 0.5, float(top_row) - 0.5)
    tr = (float(top_xs.max()) - 0.5, float(top_row) - 0.5)
    if tr[0] - tl[0] < o.min_plateau_px:
        tl = tr = (float(xs[ys == top_row].mean()), float(top_row) - 0.5)
    has = comp.any(axis=0)
    bottoms = (h - 1 - np.argmax(comp[::-1], axis=0))[has]
    base_y = float(np.median(bottoms)) + 0.5
    foot_rows = ys >= base_y - 1.5
    left = (float(xs[foot_rows].min()) - 0.5, base_y)
    right = (float(xs[foot_rows].max()) + 0.5, base_y)
    min_step = 0.15 * (bright - dark)  # per px: a real edge rises far faster than that
    inside = ((tl[0] + tr[0] + left[0] + right[0]) / 4, (tl[1] + 2 * base_y) / 3)
    fit = _fit_outline(img, tl, tr, left, right, inside, o, min_step,
                       (o.flank_from, o.flank_to))
    if isinstance(fit, str) and fit.startswith("flank_fit"):
        # A rounded top bends the upper flanks: fit them lower down.
        fit = _fit_outline(img, tl, tr, left, right, inside, o, min_step,
                           (o.retry_flank_from, o.retry_flank_to))
    if isinstance(fit, str):
        return _failed(fit, contrast)
    tl, tr, left, right, lines, base_line, top_line, slopes = fit
    plateau = float(tr[0] - tl[0])
    edge_width = (bright - dark) / float(np.median(slopes)) if len(slopes) else math.nan
    if top_line is not None and plateau >= o.min_plateau_px:
        apex = (0.5 * (tl[0] + tr[0]), 0.5 * (tl[1] + tr[1]))
        if max_plateau_px is not None and plateau > max_plateau_px:
            return _failed(f"plateau_grew (a flat top {plateau:.1f} px wide where it was "
                           f"at most {max_plateau_px:.1f}: the top hidden or cut?)", contrast)
    else:
        apex, plateau = tl, 0.0
    if not (left[0] < apex[0] < right[0]) or apex[1] >= min(left[1], right[1]):
        return _failed("apex_outside_base", contrast)
    if plateau == 0.0 and o.flat_top and expected_plateau_px > 0:
        # The pile had a flat top: it may still have a narrow one (it only sharpens).
        top = _narrow_top(img, apex, lines, edge_width, o)
        if top is None:
            return _failed("rounded_top (no edge on the apex's column)", contrast)
        spread = abs(lines["left"][1][0] / lines["left"][1][1]) \
            + abs(lines["right"][1][0] / lines["right"][1][1])
        plateau = (top[1] - apex[1]) * spread
        if plateau < o.sharp_plateau_px:
            plateau = 0.0  # sharp from now on: the flanks' meeting point
        else:
            apex = top
    elif plateau == 0.0:
        # A sharp apex looks blunted by about the height where the cone is ~2 px wide.
        spread = abs(lines["left"][1][0] / lines["left"][1][1]) \
            + abs(lines["right"][1][0] / lines["right"][1][1])
        topmost = _topmost(img, apex, 0.5 * (left[1] + right[1]), dark, bright,
                           o.profile_half_px)
        if topmost is None:
            return _failed("rounded_top (no silhouette on the apex's column)", contrast)
        rounding = topmost[1] - apex[1]
        allowed = 2.0 / max(spread, 1e-3) + o.max_rounding_px
        if rounding > allowed:
            if o.rounded_top == "flag" and not o.flat_top:
                return _failed(f"rounded_top (silhouette {rounding:.1f} px below the "
                               f"flanks' meeting point)", contrast)
            apex = topmost  # a narrow flat or rounded top: its highest point
    return Silhouette(top=(float(apex[0]), float(apex[1])),
                      left_base=(float(left[0]), float(left[1])),
                      right_base=(float(right[0]), float(right[1])),
                      contrast=contrast,
                      flank_rms_px=max(lines["left"][2], lines["right"][2]),
                      base_rms_px=base_line[2], plateau_px=plateau,
                      edge_width_px=edge_width, snr=snr, outline_px=_contour(comp))


def _contour(comp: np.ndarray) -> tuple:
    """The outer contour of a component mask, (x, y) [window px] at pixel centres."""
    contours, _ = cv2.findContours(comp.astype(np.uint8), cv2.RETR_EXTERNAL,
                                   cv2.CHAIN_APPROX_SIMPLE)
    if not contours:
        return ()
    c = max(contours, key=cv2.contourArea)[:, 0, :]
    return tuple((float(x), float(y)) for x, y in c)
