"""A cone's outline as the camera sees it: the pile segmented from its background, and
the top measured from the whole upper outline (the paper's H: "the difference in the
vertical axis between the top point and the mean of the two bottom points", Sec. II).

Where :mod:`dirtcone.timelapse.apex` assumed a clean dark step (Otsu's threshold,
straight edges within fixed pixel gates), this module learns what the pile and its
background look like *in the frame being measured*:

1. **Segmentation.** In a window of the stabilised frame around where the cone is
   expected (the last outline, moved with the base), a pixel is described by its grey
   level (Gaussian, ``feature_sigma_px``), its local mean and its local texture energy
   (the high-pass grey level's local RMS), and, for colour frames, its CIELAB chroma
   a*, b*. Two Gaussian classes (quadratic discriminant) are trained on this frame: the
   pile from the expected outline shrunk by a margin, the background from the part of
   the window above the base line outside the outline grown by it. The posterior P(pile)
   follows; the classes' separability (Fisher's d' along the discriminant) is the frame's
   contrast over its own noise, and the gate of :data:`min_separability`.
2. **The outline.** Along each column of the window (the image's y axis, or the local
   vertical where the camera model gives one: the window is resampled rotated), the
   upper boundary is where the posterior changes from background to pile, taken as the
   step that best fits P along the column (the minimum of the misclassified mass, robust
   to speckles) and refined to the P = 0.5 crossing (sub-pixel; a symmetric blur of the
   edge does not move it).
3. **The shape.** The boundary points y(u) are fitted by the paper's pile outline, a
   flat top between two straight flanks that it sharpens into (Fig. 2: a trapezoid, then
   a cone): ``y(u) = max(y_plateau, y_left(u), y_right(u))``, by robust least squares
   (``soft_l1``, scale from the boundary's own scatter). The top is the higher of the
   plateau's level and the flanks' meeting point; its sigma comes from the fit's
   covariance with the residual scatter, inflated by the residuals' correlation length
   along the outline (stones are a few pixels wide: neighbouring columns are not
   independent). The base zone (``foot_fraction`` of the height above the base line,
   where a cast shadow or the foot's stones lie) is left out.

Every gate is in units of what the frame measures: the separability of the two classes,
the flanks' residual scatter against the top's own sigma, the number of columns per
flank. A failure is this frame's flag, never the sequence's.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
from scipy.optimize import least_squares, minimize

from dirtcone.config import require

#: The flat top's level of a sharp cone's outline (far above any window).
_SHARP = -1e6

Point = tuple[float, float]


@dataclasses.dataclass(frozen=True)
class OutlineOptions:
    """Options of :func:`measure_outline` (lengths [window px] unless a fraction)."""

    margin_fraction: float = 0.6      # window margin around the expected cone / its width
    min_margin_px: int = 12
    train_margin_fraction: float = 0.08  # training masks: outline shrunk/grown by this x width
    min_train_margin_px: float = 2.0
    feature_sigma_px: float = 1.0
    texture_sigma_px: float = 2.0
    mean_sigma_px: float = 3.0
    chroma_sigma_px: float = 1.5
    em_iterations: int = 0            # re-trainings of the classes on their own posterior
    min_separability: float = 1.5     # Fisher's d' of the two classes
    foot_fraction: float = 0.15       # boundary points this close to the base are left out
    top_band_fraction: float = 0.55   # a cone's top fitted to the outline's upper part
    min_plateau_px: float = 2.0       # a flat top narrower than this, or than
    flat_top_fraction: float = 0.15   # this x the base's width, is a cone's top
    min_columns: int = 5              # per flank
    max_top_sigma_fraction: float = 0.08  # the top's sigma over the cone's height
    search_fraction: float = 0.35     # boundary search above the expected top / height
    min_search_px: float = 6.0
    min_cone_px: float = 4.0          # a pile lower than this is not measured
    refine_half_px: int = 4           # the edge refined in a band of +- this (0: off)
    linear_features: tuple = (0,)     # the grey level (and the chroma, always)
    passes: int = 2
    seed_tolerance_px: float = 3.0    # the reference outline's top against the pick
    seed_tolerance_fraction: float = 0.15

    def __post_init__(self):
        require(self.margin_fraction > 0, "margin_fraction", "must be positive")
        require(0 <= self.foot_fraction < 0.8, "foot_fraction", "must be in [0, 0.8)")
        require(self.min_columns >= 2, "min_columns", "must be at least 2")
        require(self.min_separability > 0, "min_separability", "must be positive")


@dataclasses.dataclass(frozen=True)
class Outline:
    """The outline measured in one window [window px]: the top and the base points on
    the given base line, the top's 1-sigma ``top_sigma_px`` along the vertical, the
    boundary's residual scatter, the classes' separability, and the flag."""

    top: Point
    left_base: Point
    right_base: Point
    top_sigma_px: float
    scatter_px: float
    separability: float
    plateau_px: float
    flag: str = "ok"
    boundary: tuple = ()   # (u, y) boundary points used, for pictures
    polygon: tuple = ()    # the fitted outline: left base, plateau ends or apex, right base

    @property
    def ok(self) -> bool:
        return self.flag == "ok"


_NAN2 = (math.nan, math.nan)


def _failed(reason: str, separability: float = math.nan) -> Outline:
    return Outline(_NAN2, _NAN2, _NAN2, math.nan, math.nan, separability, math.nan, reason)


def features(window: np.ndarray, o: OutlineOptions) -> np.ndarray:
    """Per-pixel features (H x W x k, float32): grey level, its local mean, the log of
    the local energy of its band-pass (difference of Gaussians) at a fine and a coarse
    scale, and for a colour window (BGR, 0-255) the CIELAB chroma a*, b*."""
    win = np.asarray(window, np.float32)
    if win.ndim == 3:
        lab = cv2.cvtColor(np.clip(win, 0, 255).astype(np.uint8), cv2.COLOR_BGR2LAB
                           ).astype(np.float32)
        grey = cv2.cvtColor(win, cv2.COLOR_BGR2GRAY)
        chroma = [cv2.GaussianBlur(lab[..., c], (0, 0), o.chroma_sigma_px) for c in (1, 2)]
    else:
        grey, chroma = win, []
    s = o.feature_sigma_px
    g1 = cv2.GaussianBlur(grey, (0, 0), s)
    g2 = cv2.GaussianBlur(grey, (0, 0), 2 * s)
    g4 = cv2.GaussianBlur(grey, (0, 0), 4 * s)
    mean = cv2.GaussianBlur(grey, (0, 0), o.mean_sigma_px)
    fine, coarse = grey - g2, g2 - g4
    t = o.texture_sigma_px
    e_fine = np.sqrt(cv2.GaussianBlur(fine * fine, (0, 0), t))
    e_coarse = np.sqrt(cv2.GaussianBlur(coarse * coarse, (0, 0), t))
    # the log of the energies, floored at a hundredth of their median: a gain of the
    # grey levels then shifts the feature by a constant (removed by the standardisation)
    def log_energy(e):
        return np.log(e + 0.01 * float(np.median(e)) + 1e-9)

    return np.dstack([g1, mean, log_energy(e_fine), log_energy(e_coarse), *chroma]
                     ).astype(np.float32)


@dataclasses.dataclass(frozen=True)
class _Gauss:
    mean: np.ndarray
    inv: np.ndarray
    logdet: float


def _gauss(x: np.ndarray) -> _Gauss:
    mean = x.mean(axis=0)
    cov = np.cov(x, rowvar=False) + 1e-3 * np.eye(x.shape[1])
    _sign, logdet = np.linalg.slogdet(cov)
    return _Gauss(mean, np.linalg.inv(cov), float(logdet))


def _loglik(f: np.ndarray, g: _Gauss) -> np.ndarray:
    d = f - g.mean
    return -0.5 * (np.einsum("...i,ij,...j->...", d, g.inv, d) + g.logdet)


def separability(pile: np.ndarray, back: np.ndarray) -> float:
    """Fisher's d' of two samples of features: their means' distance along the best
    linear discriminant over the pooled spread (unit-free; 0: the same distribution)."""
    cov = 0.5 * (np.cov(pile, rowvar=False) + np.cov(back, rowvar=False))
    cov = np.atleast_2d(cov) + 1e-3 * np.eye(pile.shape[1])
    dm = pile.mean(axis=0) - back.mean(axis=0)
    return float(math.sqrt(max(0.0, dm @ np.linalg.solve(cov, dm))))


def posterior(feat: np.ndarray, pile_mask: np.ndarray, back_mask: np.ndarray,
              iterations: int = 0, allowed: np.ndarray | None = None
              ) -> tuple[np.ndarray, float]:
    """P(pile) per pixel from two Gaussian classes trained on the masks (equal priors),
    and the classes' separability d'. ``iterations``: the classes re-trained that many
    times on the pixels of ``allowed`` that the posterior gives them (P > 0.9, P < 0.1),
    so that a part of the pile unlike the expected one's core (its sunlit flank) joins
    it."""
    fp, fb = feat[pile_mask], feat[back_mask]
    if len(fp) < 10 or len(fb) < 10:
        return np.full(feat.shape[:2], np.nan, np.float32), 0.0
    for it in range(iterations + 1):
        gp, gb = _gauss(fp), _gauss(fb)
        log_odds = np.clip(_loglik(feat, gp) - _loglik(feat, gb), -30, 30)
        log_odds = cv2.GaussianBlur(log_odds.astype(np.float32), (0, 0), 0.8)
        prob = (1.0 / (1.0 + np.exp(-log_odds))).astype(np.float32)
        if it == iterations or allowed is None:
            break
        new_p = (prob > 0.9) & allowed | pile_mask
        new_b = (prob < 0.1) & allowed | back_mask
        fp, fb = feat[new_p & ~(new_b & ~back_mask & ~pile_mask)], feat[new_b & ~pile_mask]
        if len(fp) < 10 or len(fb) < 10:
            break
    return prob, separability(fp, fb)


def linear_score(feat: np.ndarray, pile_mask: np.ndarray, back_mask: np.ndarray
                 ) -> tuple[np.ndarray, float, float]:
    """Fisher's linear discriminant of the two classes over ``feat`` (features that are
    linear in the image: a blurred edge gives a blurred step of the score, whose
    midpoint is the edge): (the score per pixel, the background's and the pile's mean
    score)."""
    fp, fb = feat[pile_mask].astype(float), feat[back_mask].astype(float)
    cov = 0.5 * (np.cov(fp, rowvar=False) + np.cov(fb, rowvar=False))
    cov = np.atleast_2d(cov) + 1e-3 * np.eye(feat.shape[2])
    wv = np.linalg.solve(cov, fp.mean(axis=0) - fb.mean(axis=0))
    score = feat.astype(float) @ wv
    return score, float(fb.mean(axis=0) @ wv), float(fp.mean(axis=0) @ wv)


def refine_boundary(score: np.ndarray, coarse_y: np.ndarray, m_back: float,
                    m_pile: float, half_px: int) -> np.ndarray:
    """Each column's boundary refined around its coarse position: the pile's share of a
    band of +-``half_px`` rows, from the linear score unmixed between the two classes'
    means (a mixed pixel counts by its share; a symmetric blur of the edge conserves
    the band's share, so the refined edge is unbiased by it). NaN where the band leaves
    the window."""
    h, w = score.shape
    out = np.full(w, np.nan)
    span = m_pile - m_back
    if span == 0:
        return out
    for u in np.flatnonzero(np.isfinite(coarse_y)):
        c = round(coarse_y[u])
        a, b = c - half_px, c + half_px
        if a < 0 or b > h:
            continue
        frac = np.clip((score[a:b, u] - m_back) / span, 0.0, 1.0)
        out[u] = b - float(frac.sum())
    return out


def _standardise(feat: np.ndarray, sel: np.ndarray) -> np.ndarray:
    x = feat[sel].astype(float)
    sd = x.std(axis=0)
    return (feat - x.mean(axis=0)) / np.where(sd > 0, sd, 1.0)


def region_fit(feat: np.ndarray, init, base_line: tuple[Point, Point], u_range,
               band_px: float, foot_px: float, sharp: bool = False):
    """The outline's parameters that best split a band around it into two regions, each
    as uniform as it can be in the (standardised) features (Chan and Vese's region
    competition, on the paper's outline model: the pile is what lies below
    ``y(u) = max(y_plateau, y_left(u), y_right(u))`` down to the base line). A pixel
    counts by the share of it below the outline, so the energy is smooth in the
    parameters and the edge sub-pixel. Returns (params, the band's pixels (u, y), their
    features, the inside and outside means)."""
    h, w = feat.shape[:2]
    left, right = base_line
    u0, u1 = max(0, math.floor(u_range[0])), min(w - 1, math.ceil(u_range[1]))
    cols = np.arange(u0, u1 + 1, dtype=float)
    y_init = _model(np.asarray(init, float), cols)
    base = _base_y(cols, left, right) - foot_px
    us, ys = [], []
    for u, yc, yb in zip(cols, y_init, base, strict=False):
        a = max(0, math.floor(min(yc, yb) - band_px))
        b = min(h - 1, math.floor(min(yc + band_px, yb)))
        if b > a:
            rows = np.arange(a, b + 1)
            us.append(np.full(len(rows), u))
            ys.append(rows.astype(float))
    if not us:
        raise ValueError("no pixels in the outline's band")
    us, ys = np.concatenate(us), np.concatenate(ys)
    f = feat[ys.astype(int), us.astype(int)].astype(float)

    def energy(p):
        m = np.clip(0.5 + ys - _model(p, us), 0.0, 1.0)
        wi, wo = m.sum(), (1 - m).sum()
        if wi < 5 or wo < 5:
            return 1e12
        mi = (m @ f) / wi
        mo = ((1 - m) @ f) / wo
        di, do = f - mi, f - mo
        return float(m @ (di * di).sum(1) + (1 - m) @ (do * do).sum(1))

    x0 = np.asarray(init, float)
    k = 4 if sharp else 5
    full = (lambda q: np.append(q, _SHARP)) if sharp else (lambda q: q)
    step = np.array([2.0, 0.1, 2.0, 0.1, 2.0])[:k]
    simplex = np.vstack([x0[:k]] + [x0[:k] + np.eye(k)[i] * step[i] for i in range(k)])
    res = minimize(lambda q: energy(full(q)), x0[:k], method="Nelder-Mead",
                   options={"initial_simplex": simplex, "xatol": 0.01, "fatol": 1e-3,
                            "maxiter": 1500})
    p = full(res.x)
    m = np.clip(0.5 + ys - _model(p, us), 0.0, 1.0)
    mi, mo = (m @ f) / m.sum(), ((1 - m) @ f) / (1 - m).sum()
    return p, us, ys, f, mi, mo


def column_steps(us, ys, f, mi, mo, params, half_px: float):
    """Each column's own edge in the band, given the two regions' means: the sub-pixel
    step (pile below) nearest the fitted outline that best splits the column (its
    residual against the fitted outline is the outline's roughness and noise)."""
    out_u, out_y = [], []
    di = ((f - mi) ** 2).sum(1)
    do = ((f - mo) ** 2).sum(1)
    for u in np.unique(us):
        sel = us == u
        y, a, b = ys[sel], di[sel], do[sel]
        yc = float(_model(params, np.array([u]))[0])
        best, best_e = math.nan, math.inf
        for t in np.arange(yc - half_px, yc + half_px + 1e-9, 0.25):
            m = np.clip(0.5 + y - t, 0.0, 1.0)
            e = float(m @ a + (1 - m) @ b)
            if e < best_e:
                best, best_e = t, e
        if y.min() < best < y.max():
            out_u.append(u)
            out_y.append(best)
    return np.array(out_u), np.array(out_y)


def polygon_mask(shape: tuple[int, int], polygon: np.ndarray) -> np.ndarray:
    """Boolean mask of a polygon [window px] (pixel centres inside)."""
    mask = np.zeros(shape, np.uint8)
    cv2.fillPoly(mask, [np.round(np.asarray(polygon) * 16).astype(np.int32)], 1,
                 lineType=cv2.LINE_8, shift=4)
    return mask.astype(bool)


def _base_y(u, base_left: Point, base_right: Point):
    (x0, y0), (x1, y1) = base_left, base_right
    slope = (y1 - y0) / (x1 - x0) if x1 != x0 else 0.0
    return y0 + slope * (np.asarray(u, float) - x0)


def column_boundary(prob: np.ndarray, y_from: np.ndarray, y_to: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Per column, the upper boundary of the pile between rows ``y_from`` and ``y_to``
    (floats per column): the step (background above, pile below) that best fits the
    posterior, refined to its P = 0.5 crossing. Returns (y [px], strength in 0..1: the
    misclassified mass saved by the step over the column's length; NaN where none)."""
    h, w = prob.shape
    ys = np.full(w, np.nan)
    strength = np.full(w, np.nan)
    for u in range(w):
        a = max(0, math.floor(y_from[u]))
        b = min(h, math.ceil(y_to[u]))
        if b - a < 3:
            continue
        p = prob[a:b, u].astype(float)
        # cost(k) = sum_{i<k} p_i + sum_{i>=k} (1 - p_i), k = 0..n
        cost = np.concatenate([[0.0], np.cumsum(p)]) + \
            np.concatenate([[0.0], np.cumsum((1 - p)[::-1])])[::-1]
        k = int(np.argmin(cost))
        if k == 0 or k == len(p):
            continue
        n = len(p)
        worst = min(cost[0], cost[-1])
        strength[u] = (worst - cost[k]) / n
        # the 0.5 crossing between rows k-1 (background) and k (pile)
        p0, p1 = p[k - 1], p[k]
        frac = 0.5 if p1 == p0 else float(np.clip((0.5 - p0) / (p1 - p0), 0.0, 1.0))
        ys[u] = a + k - 1 + frac
    return ys, strength


def _model(params, u):
    a_l, b_l, a_r, b_r, y_p = params
    return np.maximum.reduce([np.full_like(u, y_p), a_l + b_l * u, a_r + b_r * u])


def _apex(params) -> tuple[float, float]:
    a_l, b_l, a_r, b_r, _ = params
    if b_l == b_r:
        return math.nan, math.nan
    u = (a_r - a_l) / (b_l - b_r)
    return u, a_l + b_l * u


def top_of(params) -> tuple[float, float, float]:
    """The fitted outline's top (u, y) and its flat top's width [px]: the flanks' meeting
    point, or the plateau's middle where the plateau lies below it."""
    a_l, b_l, a_r, b_r, y_p = params
    u_apex, y_apex = _apex(params)
    if y_p > y_apex:  # the plateau cuts the flanks below their meeting point
        ul = (y_p - a_l) / b_l if b_l != 0 else math.nan
        ur = (y_p - a_r) / b_r if b_r != 0 else math.nan
        return 0.5 * (ul + ur), y_p, ur - ul
    return u_apex, y_apex, 0.0


def _correlation_length(res: np.ndarray) -> float:
    """Lags (>= 1) over which the residuals along the outline stay correlated."""
    r = res - res.mean()
    var = float(r @ r)
    if len(r) < 6 or var <= 0:
        return 1.0
    for lag in range(1, len(r) // 3):
        if float(r[:-lag] @ r[lag:]) / var < 0.5:
            return float(lag)
    return float(len(r) // 3)


def fit_shape(u: np.ndarray, y: np.ndarray, init, sharp: bool = False
              ) -> tuple[np.ndarray, float, float, float]:
    """Robust fit of the pile outline to boundary points: (params, the top's sigma along
    y [px], the residual scatter [px], the residuals' correlation length). ``sharp``: a
    cone (no flat top)."""
    k = 4 if sharp else 5
    full = (lambda q: np.append(q, _SHARP)) if sharp else (lambda q: np.asarray(q))
    x0 = np.asarray(init, float)[:k]
    first = least_squares(lambda p: _model(full(p), u) - y, x0, loss="soft_l1", f_scale=1.0)
    res = _model(full(first.x), u) - y
    scale = max(0.3, 1.4826 * float(np.median(np.abs(res - np.median(res)))))
    fit = least_squares(lambda p: _model(full(p), u) - y, first.x, loss="soft_l1",
                        f_scale=scale)
    fit.x = full(fit.x)
    fit.jac = np.hstack([fit.jac, np.zeros((len(u), 5 - k))])
    res = _model(fit.x, u) - y
    inl = np.abs(res) < 3 * scale
    scatter = float(np.sqrt(np.mean(res[inl] ** 2))) if inl.sum() > 2 else scale
    corr = _correlation_length(res[inl]) if inl.sum() > 6 else 1.0
    jac = fit.jac
    try:
        cov = np.linalg.pinv(jac.T @ jac) * scatter**2 * corr
    except np.linalg.LinAlgError:
        return fit.x, math.nan, scatter, corr
    # the top's y as a function of the parameters, differentiated numerically
    base = top_of(fit.x)[1]
    grad = np.zeros(5)
    for i in range(5):
        step = np.zeros(5)
        step[i] = 1e-4 * max(1.0, abs(fit.x[i]))
        grad[i] = (top_of(fit.x + step)[1] - base) / step[i]
    var = float(grad @ cov @ grad)
    return fit.x, math.sqrt(var) if var >= 0 else math.nan, scatter, corr


def expected_polygon(top: Point, left: Point, right: Point, plateau_px: float) -> np.ndarray:
    """The expected outline above the base line: left base, the flat top's two ends (or
    the apex twice), right base [px]."""
    half = 0.5 * max(0.0, plateau_px)
    return np.array([left, (top[0] - half, top[1]), (top[0] + half, top[1]), right], float)


def measure_outline(window: np.ndarray, top: Point, left: Point, right: Point,
                    o: OutlineOptions = OutlineOptions(), *, plateau_px: float = 0.0,
                    sharp: bool = False) -> Outline:
    """The outline of the pile in ``window`` (grey or BGR), expected at ``top`` with a
    flat top ``plateau_px`` wide, its base on the line through ``left`` and ``right``
    [window px] (the base points, from their own trackers: the base line is given, the
    flanks' ends on it are measured). Measured ``o.passes`` times, each pass expecting
    the outline that the one before measured (the classes are then trained on the
    outline as it is, not as it was)."""
    out = _measure_once(window, top, left, right, o, plateau_px, sharp)
    for _ in range(o.passes - 1):
        if not out.ok:
            break
        again = _measure_once(window, out.top, left, right, o, out.plateau_px, sharp)
        if not again.ok:
            break
        out = again
    return out


def seed_outline(window: np.ndarray, top: Point, left: Point, right: Point,
                 o: OutlineOptions = OutlineOptions()) -> Outline:
    """The outline on the reference frame, where only the three points are known (a flat
    top's width is not): measured expecting flat tops of 0 to 90 % of the base's width,
    keeping the measurement whose top is the most precise."""
    width = right[0] - left[0]
    height = 0.5 * (left[1] + right[1]) - top[1]
    tolerance = max(o.seed_tolerance_px, o.seed_tolerance_fraction * height)
    best, failure = None, None
    for frac in (0.0, 0.3, 0.6, 0.9):
        out = measure_outline(window, top, left, right, o, plateau_px=frac * width)
        if out.ok and abs(out.top[1] - top[1]) > tolerance:
            out = dataclasses.replace(out, flag=(
                f"far_from_pick (the outline's top {top[1] - out.top[1]:+.1f} px from the "
                f"site file's; at most {tolerance:.1f})"))
        if out.ok and (best is None or out.top_sigma_px < best.top_sigma_px):
            best = out
        elif failure is None and not out.ok:
            failure = out
    return best if best is not None else failure


def _initial_shape(u, y, left, right, height):
    """A first outline from the boundary points themselves: the flat top at their upper
    tenth, each flank a line through the points beside it (or through its base point)."""
    y_p = float(np.percentile(y, 10))
    near_top = u[y < y_p + max(2.0, 0.1 * height)]
    ua, ub = float(near_top.min()), float(near_top.max())

    def flank(sel, foot, sign):
        if sel.sum() >= 3 and np.ptp(u[sel]) > 1:
            b, a = np.polyfit(u[sel], y[sel], 1)
        else:
            end = ua if sign < 0 else ub
            b = (foot[1] - y_p) / (foot[0] - end) if foot[0] != end else sign * 1.0
            a = y_p - b * end
        b = min(b, -0.05) if sign < 0 else max(b, 0.05)
        return a, b

    a_l, b_l = flank(u < ua, left, -1)
    a_r, b_r = flank(u > ub, right, +1)
    return (a_l, b_l, a_r, b_r, y_p)


def _line_init(poly, left, right):
    """The outline parameters of the expected polygon (left base, flat top's ends, right
    base)."""
    def line(p, q, sign):
        b = (q[1] - p[1]) / (q[0] - p[0]) if abs(q[0] - p[0]) > 1e-6 else sign * 50.0
        b = min(b, -0.05) if sign < 0 else max(b, 0.05)
        return p[1] - b * p[0], b

    a_l, b_l = line(left, poly[1], -1)
    a_r, b_r = line(poly[2], right, +1)
    return (a_l, b_l, a_r, b_r, float(poly[1][1]))


def _measure_once(window, top, left, right, o, plateau_px, sharp=False) -> Outline:
    h, w = window.shape[:2]
    height = 0.5 * (left[1] + right[1]) - top[1]
    width = right[0] - left[0]
    if not (height >= o.min_cone_px and width > 2 * o.min_columns):
        return _failed(f"too_small (height {height:.1f} px, width {width:.1f} px)")
    feat = features(window, o)
    plateau_px = min(max(0.0, plateau_px), 0.9 * width)
    centre = min(max(top[0], left[0] + 0.5 * plateau_px + 1), right[0] - 0.5 * plateau_px - 1)
    top = (centre, top[1])
    poly = expected_polygon(top, left, right, plateau_px)
    margin = max(o.min_train_margin_px, o.train_margin_fraction * width)
    grow = max(o.min_train_margin_px, 2 * o.train_margin_fraction * width)
    inside = polygon_mask((h, w), poly)
    k_in = math.ceil(margin)
    pile = cv2.erode(inside.astype(np.uint8), np.ones((2 * k_in + 1,) * 2, np.uint8)
                     ).astype(bool)
    k_out = math.ceil(grow)
    near = cv2.dilate(inside.astype(np.uint8), np.ones((2 * k_out + 1,) * 2, np.uint8)
                      ).astype(bool)
    uu, vv = np.meshgrid(np.arange(w), np.arange(h))
    above_base = vv < _base_y(uu, left, right) - margin
    back = ~near & above_base
    if pile.sum() < 10:  # a thin pile: its expected outline shrunk less
        pile = inside & (vv < _base_y(uu, left, right) - 1)
    allowed = near & (vv < _base_y(uu, left, right) - 1)
    _prob, sep = posterior(feat, pile, back, o.em_iterations, allowed)
    if not np.isfinite(sep) or sep < o.min_separability:
        return _failed(f"low_contrast (pile against background d' {sep:.2f} < "
                       f"{o.min_separability})", sep)
    # the outline fitted to the window as a whole: region competition in a band
    grow_u = max(o.min_train_margin_px, 0.25 * width)
    band = max(o.min_search_px, o.search_fraction * height)
    init0 = _line_init(poly, left, right)
    stds = _standardise(feat, near & (vv < _base_y(uu, left, right)))
    try:
        params, us, ys_band, fb, mi, mo = region_fit(
            stds, init0, (left, right), (left[0] - grow_u, right[0] + grow_u), band,
            o.foot_fraction * height, sharp)
    except ValueError as exc:
        return _failed(f"no_outline ({exc})", sep)
    if o.refine_half_px > 0:  # again, on the features linear in the image (unbiased edge)
        lin = list(o.linear_features) + list(range(4, feat.shape[2]))
        stds_lin = stds[..., lin]
        try:
            params, us, ys_band, fb, mi, mo = region_fit(
                stds_lin, params, (left, right), (left[0] - grow_u, right[0] + grow_u),
                max(o.refine_half_px, 0.1 * height), o.foot_fraction * height, sharp)
        except ValueError as exc:
            return _failed(f"no_outline ({exc})", sep)
    u, y = column_steps(us, ys_band, fb, mi, mo, params, o.refine_half_px)
    keep = y < _base_y(u, left, right) - o.foot_fraction * height
    u, y = u[keep], y[keep]
    if len(u) < 2 * o.min_columns:
        return _failed(f"no_outline ({len(u)} columns with a pile edge)", sep)
    try:
        if not sharp:  # a flat top: its level, from the whole outline
            params, top_sigma, scatter, _corr = fit_shape(u, y, params, False)
            wide = top_of(params)[2] > max(o.min_plateau_px, o.flat_top_fraction * width)
        if sharp or not wide:
            # a cone: its top from the outline's upper part (a pile in transition has
            # flanks that steepen towards the cone growing out of its flat top, so
            # lines through the whole flank meet below the top)
            top_now = float(np.min(_model(params, u)))
            upper = y < top_now + o.top_band_fraction * (_base_y(u, left, right) - top_now)
            if upper.sum() >= 2 * o.min_columns:
                u, y = u[upper], y[upper]
            params, top_sigma, scatter, _corr = fit_shape(u, y, params, True)
    except (ValueError, np.linalg.LinAlgError) as exc:
        return _failed(f"shape_fit ({exc})", sep)
    a_l, b_l, a_r, b_r, y_p = params
    if not (b_l < 0 < b_r):
        return _failed(f"shape_fit (flank slopes {b_l:.2f}, {b_r:.2f}: not a pile)", sep)
    tu, ty, plateau = top_of(params)
    res = _model(params, u) - y
    good = np.abs(res) < 3 * scatter + 0.5
    if plateau > 0:  # a flat top: its level needs the top's columns, and a few on
        #              each flank (else it is not told from a level edge inside the pile)
        ul, ur = tu - 0.5 * plateau, tu + 0.5 * plateau
        n_top = int((good & (u >= ul) & (u <= ur)).sum())
        n_left = int((good & (u < ul)).sum())
        n_right = int((good & (u > ur)).sum())
        if n_top < 2 * o.min_columns or min(n_left, n_right) < 2:
            return _failed(f"flat_top_fit (top {n_top}, left {n_left}, right {n_right} "
                           f"columns; at least {2 * o.min_columns} on the top, 2 on each flank)", sep)
    else:
        n_left = int((good & (u < tu)).sum())
        n_right = int((good & (u > tu)).sum())
        if min(n_left, n_right) < o.min_columns:
            return _failed(f"flank_fit (left {n_left}, right {n_right} columns; at least "
                           f"{o.min_columns})", sep)
    # base points: where the flank lines meet the base line
    def meet(a, b):
        (x0, y0), (x1, y1) = left, right
        s = (y1 - y0) / (x1 - x0) if x1 != x0 else 0.0
        c = y0 - s * x0
        if b == s:
            return _NAN2
        x = (c - a) / (b - s)
        return (float(x), float(c + s * x))

    lb, rb = meet(a_l, b_l), meet(a_r, b_r)
    h_fit = float(_base_y(tu, left, right) - ty)
    if not (lb[0] < tu < rb[0]):
        return _failed("apex_outside_base", sep)
    if not np.isfinite(top_sigma) or top_sigma > o.max_top_sigma_fraction * max(h_fit, 1.0):
        return _failed(f"top_uncertain (sigma {top_sigma:.2f} px over a {h_fit:.1f} px "
                       f"high cone; at most {o.max_top_sigma_fraction:.0%})", sep)
    if plateau > 0:
        ul = (y_p - a_l) / b_l
        ur = (y_p - a_r) / b_r
        polygon = (lb, (ul, y_p), (ur, y_p), rb)
    else:
        polygon = (lb, (tu, ty), rb)
    return Outline((float(tu), float(ty)), lb, rb, float(top_sigma), scatter, sep,
                   float(plateau), "ok", tuple(zip(u.tolist(), y.tolist(), strict=False)), polygon)
