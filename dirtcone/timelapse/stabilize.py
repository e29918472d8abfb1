"""Register each frame to the reference frame on the static part of the scene.

Every frame is registered to the reference frame, never chained frame to frame, so errors
do not accumulate: the previous frame's transform is only a starting guess.

1. Start: the previous accepted frame's transform (``initial``), when there is one and
   it holds (stage 2 below succeeds from it: the camera has not jumped); otherwise ORB
   features of the static mask on a coarse pyramid level (the longest side near
   ``coarse_size_px``), ratio-test matching and RANSAC (similarity), good to about a
   pixel of the full-resolution frame.
2. Patches of the reference frame's static region, each warped into reference
   coordinates by the current transform: first on the mid pyramid level (half
   resolution) by NCC peaks with a quadratic fit (cheap, a wide search), then at full
   resolution by NCC peaks in a window of +-``fine_margin_px`` and by ECC
   (``cv2.findTransformECC``, translation, from where the transform puts the patch: no
   search; invariant to a gain and offset of the grey levels inside each patch and so
   to a change of light); a patch whose shift was ``FINE_CONVERGED_PX`` or more is
   measured again from the updated transform (a shift measured in a resampled window
   is biased). Or, with
   ``refine="ncc"``, NCC peaks only. The patch correspondences, cleaned by RANSAC,
   give the motion model.

The model is chosen by evidence among translation, rotation+translation (rigid),
similarity, affine and homography: the one with the smallest Bayesian information
criterion on the inlier patch correspondences, i.e. the simplest that the static points
support. Each frame's result carries the model, the 3x3 matrix that maps its pixel
coordinates to the reference frame's, the RMS residual of the static points [px] and the
inlier count.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np

from dirtcone.config import require

MODELS: tuple[str, ...] = ("translation", "rigid", "similarity", "affine", "homography")
#: A patch whose full-resolution shift (measured in a window warped by the current
#: estimate) is below this [px] is settled; the others are measured again from the
#: updated estimate, in at most FINE_PASSES passes of the chosen method.
FINE_CONVERGED_PX = 0.08
FINE_PASSES = 2
NCC_FIRST = False
#: Inliers farther than max(4 x the median, this) from the RANSAC homography are
#: dropped before the model is chosen [px].
TRIM_FLOOR_PX = 0.15
MODEL_PARAMETERS = {"translation": 2, "rigid": 3, "similarity": 4, "affine": 6,
                    "homography": 8}


@dataclasses.dataclass(frozen=True)
class StabilizationOptions:
    """Options of :class:`Stabilizer`.

    ``coarse_size_px``: longest side of the pyramid level for feature matching [px].
    ``refine``: ``"ecc"`` (default), ``"ncc"`` (quadratic peak fit) or ``"none"``
    (coarse features only, upsampled, and so without a residual check: for
    comparison). ``patch_half_px``: half-size of the reference patches [full-resolution
    px]; ``search_px``: the search radius of the mid-level NCC pass around the
    predicted position [mid-level px, i.e. 2x as many full-resolution px when the mid
    level is half resolution]; ``fine_margin_px``: the margin of the full-resolution
    window that the refinement may move in [px]. ``predict``: start from the previous
    frame's transform when it holds, and run feature matching only when it does not.
    ``models``: the candidate motion models. A frame is flagged
    when fewer than ``min_inliers`` static points (or than ``min_inlier_fraction`` of the
    reference patches: most of the static scene hidden by cloud or snow) agree, or their
    RMS residual exceeds ``max_residual_px``.

    ``n_patches = 80`` (about 41 selected on a 4608x3456 static band) and 41x41 patches
    (``patch_half_px = 20``) were kept by the sweep of benchmarks/bench_timelapse_defaults.py:
    fewer or smaller patches save up to 7 ms per 4608x3456 frame and keep the synthetic
    targets, but on the real Columbia frames the registration of a frame and of the same
    frame shifted disagree by 0.11-0.30 px (median; 0.06 px with these) or fail.
    """

    coarse_size_px: int = 1280
    n_features: int = 1500
    refine: str = "ecc"
    n_patches: int = 80
    patch_half_px: int = 20
    search_px: int = 6
    fine_margin_px: int = 2
    predict: bool = True
    models: tuple[str, ...] = MODELS
    ransac_threshold_px: float = 0.6
    min_inliers: int = 12
    min_inlier_fraction: float = 0.4
    max_residual_px: float = 0.5
    residual_floor_px: float = 0.02

    def __post_init__(self):
        require(self.refine in ("ecc", "ncc", "none"), "refine",
                f"must be 'ecc', 'ncc' or 'none', got {self.refine!r}")
        require(self.n_patches >= self.min_inliers, "n_patches",
                f"must be at least min_inliers ({self.min_inliers}), got {self.n_patches}")
        require(self.patch_half_px >= 4, "patch_half_px",
                f"must be at least 4 px (9x9 patches), got {self.patch_half_px}")
        require(self.fine_margin_px >= 1, "fine_margin_px",
                f"must be at least 1, got {self.fine_margin_px}")
        require(self.coarse_size_px >= 200, "coarse_size_px",
                f"must be at least 200, got {self.coarse_size_px}")
        unknown = [m for m in self.models if m not in MODELS]
        require(not unknown and bool(self.models), "models",
                f"must be among {', '.join(MODELS)}, got {self.models}")


@dataclasses.dataclass(frozen=True)
class Registration:
    """One frame's registration to the reference frame.

    ``matrix`` maps the frame's pixel coordinates to the reference frame's (3x3,
    homogeneous). ``residual_px`` is the RMS distance of the inlier static points after
    the fit [px]; ``flag`` is ``"ok"`` or the reason the frame is not usable. ``start``
    says where the refinement started: ``"previous"`` (the previous frame's transform
    held), ``"features"`` (ORB matching), ``"previous, wide"`` (features failed, the
    previous transform with a 3x wider search) or ``""``.
    """

    matrix: np.ndarray
    model: str
    residual_px: float
    inliers: int
    flag: str = "ok"
    start: str = ""

    @property
    def ok(self) -> bool:
        return self.flag == "ok"


def failed_registration(flag: str) -> Registration:
    return Registration(matrix=np.full((3, 3), np.nan), model="none", residual_px=math.nan,
                        inliers=0, flag=flag)


#: Column names of a 3x3 matrix written row-major in the CSV files (m00 ... m22).
MATRIX_COLUMNS: tuple[str, ...] = tuple(f"m{r}{c}" for r in range(3) for c in range(3))


def apply_matrix(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Map an (N, 2) array of points [px] by a 3x3 homogeneous matrix."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    m = np.asarray(matrix, dtype=np.float64)
    h = pts @ m[:, :2].T + m[:, 2]  # (no stacking of a column of ones: this is hot)
    return h[:, :2] / h[:, 2:3]


def warp_window(image: np.ndarray, frame_to_ref: np.ndarray, x0: float, y0: float,
                width: int, height: int) -> np.ndarray:
    """The part of ``image`` that the transform puts at reference pixels
    ``[x0, x0 + width) x [y0, y0 + height)``, resampled bicubically (float32; bilinear
    resampling smooths by a sub-pixel-shift-dependent amount and biases the match)."""
    return warp_window_inverse(image, np.linalg.inv(frame_to_ref), x0, y0, width, height)


def warp_window_inverse(image: np.ndarray, ref_to_frame: np.ndarray, x0: float, y0: float,
                        width: int, height: int) -> np.ndarray:
    """:func:`warp_window` given the inverse matrix (reference px -> frame px), for loops
    over many windows of one frame (one inversion per frame, not per window)."""
    # ref_to_frame @ [[1, 0, x0], [0, 1, y0], [0, 0, 1]], written out (a hot loop)
    ref_to_frame = np.array(ref_to_frame, dtype=np.float64)
    ref_to_frame[:, 2] += ref_to_frame[:, 0] * x0 + ref_to_frame[:, 1] * y0
    ref_to_frame /= ref_to_frame[2, 2]
    flags = cv2.INTER_CUBIC | cv2.WARP_INVERSE_MAP
    if abs(ref_to_frame[2, 0]) < 1e-12 and abs(ref_to_frame[2, 1]) < 1e-12:  # affine
        return cv2.warpAffine(image, ref_to_frame[:2], (width, height), flags=flags,
                              borderMode=cv2.BORDER_REPLICATE).astype(np.float32)
    return cv2.warpPerspective(image, ref_to_frame, (width, height), flags=flags,
                               borderMode=cv2.BORDER_REPLICATE).astype(np.float32)


def subpixel_peak(score: np.ndarray) -> tuple[float, float, float]:
    """Location (x, y) and value of the maximum of a correlation surface, refined by a
    separable quadratic fit on its 3x3 neighbourhood (edge peaks are not refined)."""
    _, peak, _, (ix, iy) = cv2.minMaxLoc(score)
    x, y = float(ix), float(iy)
    h, w = score.shape
    if 0 < ix < w - 1:
        left, mid, right = score[iy, ix - 1], score[iy, ix], score[iy, ix + 1]
        denom = left - 2 * mid + right
        if denom < 0:
            x += 0.5 * (left - right) / denom
    if 0 < iy < h - 1:
        up, mid, down = score[iy - 1, ix], score[iy, ix], score[iy + 1, ix]
        denom = up - 2 * mid + down
        if denom < 0:
            y += 0.5 * (up - down) / denom
    return x, y, float(peak)


# --------------------------------------------------------------------------- model fits


def fit_model(model: str, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Least-squares 3x3 matrix of ``model`` mapping ``src`` (N, 2) onto ``dst`` (N, 2)."""
    src = np.asarray(src, np.float64)
    dst = np.asarray(dst, np.float64)
    m = np.eye(3)
    if model == "translation":
        m[:2, 2] = (dst - src).mean(axis=0)
    elif model in ("rigid", "similarity"):
        # Umeyama (1991): closed-form rotation (and scale) from the cross-covariance.
        mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
        s0, d0 = src - mu_s, dst - mu_d
        cov = d0.T @ s0 / len(src)
        u, sing, vt = np.linalg.svd(cov)
        sign = np.diag([1.0, np.sign(np.linalg.det(u @ vt)) or 1.0])
        rot = u @ sign @ vt
        scale = 1.0
        if model == "similarity":
            var_s = (s0**2).sum() / len(src)
            scale = float(np.trace(np.diag(sing) @ sign) / var_s) if var_s > 0 else 1.0
        m[:2, :2] = scale * rot
        m[:2, 2] = mu_d - scale * rot @ mu_s
    elif model == "affine":
        a = np.c_[src, np.ones(len(src))]
        sol, *_ = np.linalg.lstsq(a, dst, rcond=None)
        m[:2] = sol.T
    elif model == "homography":
        h, _ = cv2.findHomography(src, dst, 0)
        if h is None:
            raise np.linalg.LinAlgError("homography fit failed")
        m = h / h[2, 2]
    else:  # pragma: no cover - guarded by StabilizationOptions
        raise ValueError(model)
    return m


def select_model(src: np.ndarray, dst: np.ndarray, models=MODELS,
                 floor_px: float = 0.02) -> tuple[str, np.ndarray, float]:
    """The model with the smallest BIC = n ln(RSS/n) + k ln(n), n = 2N residual
    components, k = the model's parameters; ``floor_px`` bounds RSS/n from below (the
    measurement noise floor) so that fitting numerical noise earns nothing.
    Returns (model, matrix, RMS residual [px])."""
    n = 2 * len(src)
    best = None
    for model in models:
        k = MODEL_PARAMETERS[model]
        if len(src) < k:  # not enough points to pin the model down
            continue
        try:
            m = fit_model(model, src, dst)
        except np.linalg.LinAlgError:
            continue
        rss = float(((apply_matrix(m, src) - dst) ** 2).sum())
        bic = n * math.log(max(rss / n, floor_px**2)) + k * math.log(n)
        if best is None or bic < best[0]:
            best = (bic, model, m, math.sqrt(rss / len(src)))
    if best is None:
        raise np.linalg.LinAlgError("too few points for any motion model")
    return best[1], best[2], best[3]


def _hull_area(points: np.ndarray) -> float:
    """Area of the convex hull of (N, 2) points [px^2] (0 for fewer than 3)."""
    if len(points) < 3:
        return 0.0
    return float(cv2.contourArea(cv2.convexHull(np.asarray(points, np.float32))))


# --------------------------------------------------------------------------- stabiliser


def pyramid_levels(shape: tuple[int, int], coarse_size_px: int) -> int:
    """Number of halvings that bring the longest side to at most 1.5 x coarse_size_px."""
    levels, side = 0, max(shape[:2])
    while side > 1.5 * coarse_size_px:
        side /= 2
        levels += 1
    return levels


def pyramid_down(image: np.ndarray, levels: int) -> np.ndarray:
    """``levels`` halvings by 2x2 block means (``cv2.resize`` with ``INTER_AREA``, whose
    exact-halving path is about 3x faster than ``cv2.pyrDown`` at 4608x3456). Pixel i of
    a level covers pixels 2i and 2i+1 of the level below: see :func:`level_matrix`."""
    for _ in range(levels):
        h, w = image.shape[:2]
        image = cv2.resize(image, ((w + 1) // 2, (h + 1) // 2), interpolation=cv2.INTER_AREA)
    return image


def level_matrix(levels: int) -> np.ndarray:
    """3x3 matrix from full-resolution pixel coordinates to those of pyramid level
    ``levels`` (:func:`pyramid_down`): x_l = s x + (s - 1) / 2 with s = 2^-levels (pixel
    centres: level pixel 0 is the mean of full pixels 0 .. 2^levels - 1)."""
    s = 0.5**levels
    return np.array([[s, 0.0, (s - 1) / 2], [0.0, s, (s - 1) / 2], [0.0, 0.0, 1.0]])


class Stabilizer:
    """Registers frames to one reference frame (built once, reused for every frame).

    Parameters
    ----------
    reference
        The reference frame, 8-bit grey, full resolution.
    static_mask
        uint8 mask of the reference frame (non-zero = static scene) [same shape].
    options
        :class:`StabilizationOptions`.
    """

    def __init__(self, reference: np.ndarray, static_mask: np.ndarray,
                 options: StabilizationOptions = StabilizationOptions()):
        self.options = options
        self.shape = reference.shape[:2]
        self.levels = pyramid_levels(self.shape, options.coarse_size_px)
        self.scale = 0.5 ** self.levels
        self.to_coarse = level_matrix(self.levels)
        # The NCC pass runs on the half-resolution level (full resolution for frames
        # that need no pyramid): 4x fewer pixels, and the ECC pass corrects it.
        self.mid_levels = min(1, self.levels)
        self.to_mid = level_matrix(self.mid_levels)
        self.mask = (static_mask > 0).astype(np.uint8) * 255
        self.coarse_mask = np.where(self.coarse(self.mask) >= 128, 255, 0).astype(np.uint8)
        self.orb = cv2.ORB_create(nfeatures=options.n_features, fastThreshold=10)
        self.matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
        mid_ref = pyramid_down(reference, self.mid_levels)
        ref_small = pyramid_down(mid_ref, self.levels - self.mid_levels)
        self.ref_kp, self.ref_desc = self.orb.detectAndCompute(ref_small, self.coarse_mask)
        self.ref_pts = self._coarse_to_full(np.float32([k.pt for k in self.ref_kp]))
        # The frame's static region moves with the camera: look a little beyond the mask.
        grow = max(3, int(0.03 * max(ref_small.shape)))
        self.frame_mask = cv2.dilate(self.coarse_mask, np.ones((2 * grow + 1,) * 2, np.uint8))
        self.patches = self._select_patches(reference, ref_small)
        self.patch_hull_area = _hull_area(np.array([(x, y) for x, y, _ in self.patches]))
        self.mid_half_px = max(5, round(options.patch_half_px * 0.5**self.mid_levels))
        self.mid_patches = self._mid_templates(mid_ref)

    def _coarse_to_full(self, points: np.ndarray) -> np.ndarray:
        return apply_matrix(np.linalg.inv(self.to_coarse), points).reshape(-1, 2)

    def coarse(self, image: np.ndarray) -> np.ndarray:
        """The pyramid level of a full-resolution image that feature matching uses."""
        return pyramid_down(image, self.levels)

    def pyramid(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(mid level, coarse level) of a full-resolution image: the NCC pass's level
        and feature matching's (and the frame checks'), the second made from the first."""
        mid = pyramid_down(image, self.mid_levels)
        return mid, pyramid_down(mid, self.levels - self.mid_levels)

    def coarse_mask_in_frame(self, matrix: np.ndarray | None) -> np.ndarray:
        """The static mask at the pyramid level, moved into a frame's own pixels by its
        frame-to-reference ``matrix`` [full-resolution px] (None: where it lies on the
        reference), so that the frame checks look at the static scene where this frame
        sees it, not where the reference did."""
        if matrix is None:
            return self.coarse_mask
        s = self.to_coarse
        small_matrix = s @ np.asarray(matrix, np.float64) @ np.linalg.inv(s)
        h, w = self.coarse_mask.shape
        return cv2.warpPerspective(self.coarse_mask, small_matrix, (w, h),
                                   flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                                   borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    def _select_patches(self, reference: np.ndarray, small_ref: np.ndarray
                        ) -> list[tuple[float, float, np.ndarray]]:
        o = self.options
        # Room around each patch for the search (as before the mid-level pass: a
        # wider margin would drop patches near the mask's edges, which real frames
        # need; a mid-level window that reaches beyond the static region only
        # matches worse there, and RANSAC rejects it).
        reach = max(3 * o.search_px, o.fine_margin_px)
        margin = o.patch_half_px + reach + 2
        inner = cv2.erode(self.mask, np.ones((2 * margin + 1,) * 2, np.uint8))
        inner[:margin], inner[-margin:], inner[:, :margin], inner[:, -margin:] = 0, 0, 0, 0
        small_inner = np.where(self.coarse(inner) >= 255, 255, 0).astype(np.uint8)
        # Candidates of any strength, then the best one per cell of a grid over the
        # static region: patches spread over all of it (a model fitted to a cluster
        # extrapolates badly) rather than piled on its few strongest edges.
        corners = cv2.goodFeaturesToTrack(small_ref, maxCorners=20 * o.n_patches,
                                          qualityLevel=0.01, minDistance=3,
                                          mask=small_inner, blockSize=5)
        if corners is not None:
            ys, xs = np.nonzero(small_inner)
            if len(xs):
                cell = max(4.0, math.sqrt(len(xs) / o.n_patches))
                seen, kept = set(), []
                for cx, cy in corners.reshape(-1, 2):  # strongest first
                    key = (int((cx - xs.min()) // cell), int((cy - ys.min()) // cell))
                    if key not in seen:
                        seen.add(key)
                        kept.append((cx, cy))
                corners = np.array(kept[: 2 * o.n_patches], np.float32)
        patches = []
        if corners is None or not len(corners):
            return patches
        ph = o.patch_half_px
        for cx, cy in self._coarse_to_full(corners.reshape(-1, 2)):
            ix, iy = round(cx), round(cy)
            if not (0 <= iy < self.shape[0] and 0 <= ix < self.shape[1] and inner[iy, ix]):
                continue
            tpl = reference[iy - ph:iy + ph + 1, ix - ph:ix + ph + 1].astype(np.float32)
            if tpl.shape == (2 * ph + 1, 2 * ph + 1) and tpl.std() > 2.0:
                patches.append((float(ix), float(iy), tpl))
        return patches

    def _mid_templates(self, mid_ref: np.ndarray) -> list[tuple[float, float, np.ndarray]]:
        """Each patch's template on the mid level, centred on the patch centre's image
        there (x_mid, y_mid, template)."""
        hm = self.mid_half_px
        out = []
        centres = apply_matrix(self.to_mid, np.array([(x, y) for x, y, _ in self.patches]))
        for mx, my in centres.reshape(-1, 2):
            tpl = warp_window(mid_ref, np.eye(3), mx - hm, my - hm, 2 * hm + 1, 2 * hm + 1)
            out.append((float(mx), float(my), tpl))
        return out

    # ------------------------------------------------------------------ stages

    def coarse_transform(self, small: np.ndarray) -> np.ndarray | None:
        """Similarity (3x3, full-resolution px) from ORB matches on the frame's pyramid
        level ``small`` (:meth:`coarse`), or None."""
        if self.ref_desc is None or len(self.ref_kp) < 8:
            return None
        kp, desc = self.orb.detectAndCompute(small, self.frame_mask)
        if desc is None or len(kp) < 8:
            return None
        pairs = self.matcher.knnMatch(desc, self.ref_desc, k=2)
        good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < 0.8 * p[1].distance]
        if len(good) < 8:
            return None
        src = self._coarse_to_full(np.float32([kp[g.queryIdx].pt for g in good]))
        dst = self.ref_pts[[g.trainIdx for g in good]]
        m, inl = cv2.estimateAffinePartial2D(src, dst, method=cv2.RANSAC,
                                             ransacReprojThreshold=3.0 / self.scale,
                                             maxIters=2000, confidence=0.995)
        if m is None or inl is None or inl.sum() < 8:
            return None
        return np.vstack([m, [0.0, 0.0, 1.0]])

    def _mid_pass(self, mid: np.ndarray, m: np.ndarray, search: int
                  ) -> tuple[list[int], np.ndarray]:
        """NCC peaks of the mid-level templates in the frame's mid level, warped by the
        estimate ``m``: (indices of the patches found, their offsets [full px])."""
        hm = self.mid_half_px
        size = 2 * (hm + search) + 1
        ref_to_frame = self.to_mid @ np.linalg.inv(m) @ np.linalg.inv(self.to_mid)
        to_full = 2.0**self.mid_levels
        found, offsets = [], []
        for i, (mx, my, tpl) in enumerate(self.mid_patches):
            window = warp_window_inverse(mid, ref_to_frame, mx - hm - search, my - hm - search,
                                         size, size)
            score = cv2.matchTemplate(window, tpl, cv2.TM_CCOEFF_NORMED)
            x, y, peak = subpixel_peak(score)
            if peak < 0.5 or not (0 < x < score.shape[1] - 1 and 0 < y < score.shape[0] - 1):
                continue
            found.append(i)
            offsets.append(((x - search) * to_full, (y - search) * to_full))
        return found, np.array(offsets, np.float64).reshape(-1, 2)

    def _fine_pass(self, frame: np.ndarray, m: np.ndarray, indices, refine: str
                   ) -> tuple[list[int], np.ndarray]:
        """The full-resolution refinement of the patches ``indices`` from the estimate
        ``m`` (already good to a fraction of a pixel: no search, a window of the patch
        plus ``fine_margin_px``): ECC (translation) or an NCC peak with a quadratic fit.
        Returns the patches refined and their offsets [px]."""
        ph, e = self.options.patch_half_px, self.options.fine_margin_px
        size = 2 * (ph + e) + 1
        ref_to_frame = np.linalg.inv(m)
        criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-4)
        found, offsets = [], []
        for i in indices:
            cx, cy, tpl = self.patches[i]
            window = warp_window_inverse(frame, ref_to_frame, cx - ph - e, cy - ph - e,
                                         size, size)
            if refine == "ecc":
                warp = np.array([[1.0, 0.0, e], [0.0, 1.0, e]], np.float32)
                try:
                    rho, warp = cv2.findTransformECC(tpl, window, warp,
                                                     cv2.MOTION_TRANSLATION, criteria, None, 1)
                except cv2.error:
                    continue
                x, y = float(warp[0, 2]), float(warp[1, 2])
            else:
                score = cv2.matchTemplate(window, tpl, cv2.TM_CCOEFF_NORMED)
                x, y, rho = subpixel_peak(score)
                if not (0 < x < score.shape[1] - 1 and 0 < y < score.shape[0] - 1):
                    continue
            dx, dy = x - e, y - e
            if rho < 0.5 or max(abs(dx), abs(dy)) > e:
                continue
            found.append(i)
            offsets.append((dx, dy))
        return found, np.array(offsets, np.float64).reshape(-1, 2)

    def _correspondences(self, m: np.ndarray, indices: list[int], offsets: np.ndarray
                         ) -> tuple[np.ndarray, np.ndarray]:
        """(frame px, reference px) of the patches found at ``offsets`` [reference px]
        from their centres in the frame warped by ``m``."""
        dst = np.array([self.patches[i][:2] for i in indices], np.float64).reshape(-1, 2)
        return apply_matrix(np.linalg.inv(m), dst + offsets), dst

    def refine(self, frame: np.ndarray, estimate: np.ndarray, *,
               mid: np.ndarray | None = None, search_px: int | None = None) -> Registration:
        """The patch refinement from a frame-to-reference ``estimate`` (``mid``: the
        frame's mid level, :meth:`pyramid`, when the caller has it). The mid-level NCC
        pass searches ``search_px`` mid-level px (default the options') around it."""
        o = self.options
        if mid is None:
            mid = pyramid_down(frame, self.mid_levels)
        m = np.asarray(estimate, np.float64)
        search = o.search_px if search_px is None else search_px
        found, offsets = self._mid_pass(mid, m, search)
        if len(found) < o.min_inliers:
            return failed_registration(f"stabilization_failed (only {len(found)} static "
                                       f"patches matched)")
        src, dst = self._correspondences(m, found, offsets)
        # The mid level's pixels are 2^mid_levels full ones: so are its tolerances.
        reg, _ = self._fit(src, dst, tolerance=2.0**self.mid_levels)
        # Then at full resolution, every patch again (RANSAC picks the inliers afresh:
        # on real frames, a set narrowed by the mid level's looser fit is less
        # repeatable): NCC peaks in a window of +-fine_margin_px, then ECC; a patch
        # whose ECC shift was FINE_CONVERGED_PX or more is measured again from the
        # updated estimate: a shift measured in a resampled window is biased by the
        # resampling's offset-dependent smoothing (up to 0.2 px over a frame,
        # measured), so only a measurement that finds (almost) no shift is unbiased.
        passes = ["ncc"] * FINE_PASSES if o.refine == "ncc" else ["ncc"] + ["ecc"] * FINE_PASSES
        settled: dict[int, np.ndarray] = {}  # frame positions of patches that barely moved
        pending = list(range(len(self.patches)))
        for refine in passes:
            if not reg.ok:
                return reg
            m = reg.matrix
            found, offsets = self._fine_pass(frame, m, pending, refine)
            src, _ = self._correspondences(m, found, offsets)
            measured = dict(zip(found, src, strict=True))
            if refine == o.refine:
                moved = np.hypot(offsets[:, 0], offsets[:, 1]) >= FINE_CONVERGED_PX
                settled.update((i, p) for i, p, mv in zip(found, src, moved, strict=True)
                               if not mv)
                pending = [i for i, mv in zip(found, moved, strict=True) if mv]
            measured.update(settled)
            if len(measured) < o.min_inliers:
                return failed_registration(f"stabilization_failed (only {len(measured)} "
                                           f"static patches refined)")
            order = sorted(measured)
            reg, _ = self._fit(np.array([measured[i] for i in order]),
                               np.array([self.patches[i][:2] for i in order], np.float64))
            if not pending:
                break
        return reg

    def register(self, frame: np.ndarray, initial: np.ndarray | None = None, *,
                 small: np.ndarray | None = None, mid: np.ndarray | None = None,
                 coarse_matrix: np.ndarray | None = None,
                 predict: bool | None = None) -> Registration:
        """Register one full-resolution grey frame to the reference frame.

        ``initial``: the previous accepted frame's matrix; with ``options.predict`` the
        refinement starts from it, and feature matching runs only when that fails (the
        camera jumped, the frame is bad). ``small``, ``mid``: the frame's pyramid levels
        (:meth:`pyramid`) and ``coarse_matrix``: :meth:`coarse_transform` of it, when the
        caller already has them (a given ``coarse_matrix`` skips the prediction).
        ``predict``: overrides ``options.predict``."""
        o = self.options
        if frame.shape[:2] != self.shape:
            return failed_registration(f"size_changed ({frame.shape[1]}x{frame.shape[0]} "
                                       f"vs reference {self.shape[1]}x{self.shape[0]})")
        has_initial = initial is not None and bool(np.all(np.isfinite(initial)))
        if mid is None and o.refine != "none":
            mid = pyramid_down(frame, self.mid_levels)
        predict = o.predict if predict is None else predict
        if predict and has_initial and coarse_matrix is None and o.refine != "none":
            reg = self.refine(frame, initial, mid=mid)
            if reg.ok:
                return dataclasses.replace(reg, start="previous")
        if coarse_matrix is None:
            if small is None:
                small = (self.coarse(frame) if mid is None else
                         pyramid_down(mid, self.levels - self.mid_levels))
            coarse_matrix = self.coarse_transform(small)
        m, search, start = coarse_matrix, o.search_px, "features"
        if m is None:
            if not has_initial:
                return failed_registration("stabilization_failed (too few feature matches "
                                           "on the static region)")
            m, search, start = initial, 3 * o.search_px, "previous, wide"
        if o.refine == "none":  # features only: no static-point residual to check
            return Registration(matrix=m, model="similarity", residual_px=math.nan,
                                inliers=0, start=start)
        return dataclasses.replace(self.refine(frame, m, mid=mid, search_px=search),
                                   start=start)

    def _fit(self, src: np.ndarray, dst: np.ndarray, *, tolerance: float = 1.0
             ) -> tuple[Registration, np.ndarray]:
        """RANSAC-cleaned correspondences (frame -> reference px), the model chosen by
        evidence, and the checks on inliers and residual (their thresholds times
        ``tolerance``): (registration, the inlier mask of the correspondences)."""
        o = self.options
        h, inl = cv2.findHomography(src, dst, cv2.RANSAC, tolerance * o.ransac_threshold_px,
                                    maxIters=2000, confidence=0.999)
        keep = inl.ravel().astype(bool) if inl is not None else np.zeros(len(src), bool)
        if h is not None and keep.any():
            # A patch half hidden (by an occluder fixed in the frame, a cloud edge) is
            # biased by a few tenths of a pixel: inside RANSAC's threshold, but enough
            # to tip the model selection towards a wrong, bent model. Drop inliers far
            # beyond the others' spread (4x their median distance, at least
            # TRIM_FLOOR_PX x tolerance).
            r = np.linalg.norm(apply_matrix(h, src) - dst, axis=1)
            limit = max(4.0 * float(np.median(r[keep])), TRIM_FLOOR_PX * tolerance)
            keep &= r <= limit
        n_in = int(keep.sum())
        if n_in < max(o.min_inliers, o.min_inlier_fraction * len(self.patches)):
            return failed_registration(f"stabilization_failed (only {n_in} of "
                                       f"{len(self.patches)} static points agree on one "
                                       f"motion)"), keep
        # A model with more freedom than a similarity extrapolates wildly outside the
        # points that pin it down: allow it only where the inliers span most of the
        # static region (their convex hull >= half that of all reference patches).
        models = o.models
        if _hull_area(dst[keep]) < 0.5 * self.patch_hull_area:
            models = tuple(m for m in o.models if MODEL_PARAMETERS[m] <= 4) or o.models
        model, matrix, rms = select_model(src[keep], dst[keep], models, o.residual_floor_px)
        flag = "ok"
        if rms > tolerance * o.max_residual_px:
            flag = (f"stabilization_failed (residual {rms:.2f} px > "
                    f"{tolerance * o.max_residual_px} px)")
        return Registration(matrix=matrix, model=model, residual_px=rms, inliers=n_in,
                            flag=flag), keep


# --------------------------------------------------------------------------- masks


def polygon_mask(shape: tuple[int, int], polygons) -> np.ndarray:
    """uint8 mask (255 inside) of polygons given in pixel coordinates."""
    mask = np.zeros(shape[:2], np.uint8)
    for poly in polygons:
        pts = np.round(np.asarray(poly, np.float64) * 16).astype(np.int32)
        cv2.fillPoly(mask, [pts], 255, lineType=cv2.LINE_8, shift=4)
    return mask


def default_static_mask(shape: tuple[int, int], cone_tops_y_px) -> np.ndarray:
    """The default static region: the band of the frame above the highest cone top,
    less a margin of 5% of the frame height (mountains and sky line usually lie there);
    when that band is thinner than 15% of the frame, the top 30% of the frame."""
    h, w = shape[:2]
    limit = int(min(cone_tops_y_px) - 0.05 * h) if len(cone_tops_y_px) else int(0.3 * h)
    if limit < 0.15 * h:
        limit = int(0.3 * h)
    mask = np.zeros((h, w), np.uint8)
    mask[:limit] = 255
    return mask
