"""Register each frame to the reference frame on the static part of the scene.

Two stages, both against the reference frame (never chained frame to frame, so errors do
not accumulate; the previous frame's transform is only a starting guess when feature
matching fails):

1. Coarse, on a pyramid level (the longest side near ``coarse_size_px``): ORB features in
   the static mask, ratio-test matching and RANSAC (similarity) -> a transform good to
   about a pixel of the full-resolution frame.
2. Fine, at full resolution: small patches of the reference frame's static region are
   matched in the frame, each warped into reference coordinates by the current
   transform, to sub-pixel precision (ECC, which is invariant to a gain and offset of the
   grey levels inside each patch and so to a change of light; or an NCC peak with a
   quadratic fit). The patch correspondences, cleaned by RANSAC, give the motion model.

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
MODEL_PARAMETERS = {"translation": 2, "rigid": 3, "similarity": 4, "affine": 6,
                    "homography": 8}


@dataclasses.dataclass(frozen=True)
class StabilizationOptions:
    """Options of :class:`Stabilizer`.

    ``coarse_size_px``: longest side of the pyramid level for feature matching [px].
    ``refine``: ``"ecc"`` (default), ``"ncc"`` (quadratic peak fit) or ``"none"``
    (coarse features only, upsampled, and so without a residual check: for comparison). ``patch_half_px``, ``search_px``: half-size of
    the reference patches and the search radius around the predicted position
    [full-resolution px]. ``models``: the candidate motion models. A frame is flagged
    when fewer than ``min_inliers`` static points (or than ``min_inlier_fraction`` of the
    reference patches: most of the static scene hidden by cloud or snow) agree, or their
    RMS residual exceeds ``max_residual_px``.
    """

    coarse_size_px: int = 1280
    n_features: int = 1500
    refine: str = "ecc"
    n_patches: int = 80
    patch_half_px: int = 20
    search_px: int = 6
    models: tuple[str, ...] = MODELS
    ransac_threshold_px: float = 0.6
    min_inliers: int = 12
    min_inlier_fraction: float = 0.4
    max_residual_px: float = 0.5
    residual_floor_px: float = 0.02

    def __post_init__(self):
        require(self.refine in ("ecc", "ncc", "none"), "refine",
                f"must be 'ecc', 'ncc' or 'none', got {self.refine!r}")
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
    the fit [px]; ``flag`` is ``"ok"`` or the reason the frame is not usable.
    """

    matrix: np.ndarray
    model: str
    residual_px: float
    inliers: int
    flag: str = "ok"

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
    h = np.c_[pts, np.ones(len(pts))] @ np.asarray(matrix, dtype=np.float64).T
    return h[:, :2] / h[:, 2:3]


def warp_window(image: np.ndarray, frame_to_ref: np.ndarray, x0: float, y0: float,
                width: int, height: int) -> np.ndarray:
    """The part of ``image`` that the transform puts at reference pixels
    ``[x0, x0 + width) x [y0, y0 + height)``, resampled bicubically (float32; bilinear
    resampling smooths by a sub-pixel-shift-dependent amount and biases the match)."""
    ref_to_frame = np.linalg.inv(frame_to_ref) @ np.array(
        [[1.0, 0.0, x0], [0.0, 1.0, y0], [0.0, 0.0, 1.0]])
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
    """``levels`` Gaussian pyramid halvings (cv2.pyrDown: blur + decimate, fast)."""
    for _ in range(levels):
        image = cv2.pyrDown(image)
    return image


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
        self.mask = (static_mask > 0).astype(np.uint8) * 255
        self.coarse_mask = np.where(self.coarse(self.mask) >= 128, 255, 0).astype(np.uint8)
        self.orb = cv2.ORB_create(nfeatures=options.n_features, fastThreshold=10)
        self.matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
        ref_small = self.coarse(reference)
        self.ref_kp, self.ref_desc = self.orb.detectAndCompute(ref_small, self.coarse_mask)
        self.ref_pts = np.float32([k.pt for k in self.ref_kp]) / self.scale
        # The frame's static region moves with the camera: look a little beyond the mask.
        grow = max(3, int(0.03 * max(ref_small.shape)))
        self.frame_mask = cv2.dilate(self.coarse_mask, np.ones((2 * grow + 1,) * 2, np.uint8))
        self.patches = self._select_patches(reference)
        self.patch_hull_area = _hull_area(np.array([(x, y) for x, y, _ in self.patches]))

    def coarse(self, image: np.ndarray) -> np.ndarray:
        """The pyramid level of a full-resolution image that feature matching uses."""
        return pyramid_down(image, self.levels)

    def coarse_mask_in_frame(self, matrix: np.ndarray | None) -> np.ndarray:
        """The static mask at the pyramid level, moved into a frame's own pixels by its
        frame-to-reference ``matrix`` [full-resolution px] (None: where it lies on the
        reference), so that the frame checks look at the static scene where this frame
        sees it, not where the reference did."""
        if matrix is None:
            return self.coarse_mask
        s = np.diag([self.scale, self.scale, 1.0])
        small_matrix = s @ np.asarray(matrix, np.float64) @ np.linalg.inv(s)
        h, w = self.coarse_mask.shape
        return cv2.warpPerspective(self.coarse_mask, small_matrix, (w, h),
                                   flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                                   borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    def _select_patches(self, reference: np.ndarray) -> list[tuple[float, float, np.ndarray]]:
        o = self.options
        margin = o.patch_half_px + 3 * o.search_px + 2
        inner = cv2.erode(self.mask, np.ones((2 * margin + 1,) * 2, np.uint8))
        inner[:margin], inner[-margin:], inner[:, :margin], inner[:, -margin:] = 0, 0, 0, 0
        small_inner = np.where(self.coarse(inner) >= 255, 255, 0).astype(np.uint8)
        small_ref = self.coarse(reference)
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
        if corners is None:
            return patches
        ph = o.patch_half_px
        for cx, cy in corners.reshape(-1, 2) / self.scale:
            ix, iy = round(cx), round(cy)
            if not inner[min(iy, self.shape[0] - 1), min(ix, self.shape[1] - 1)]:
                continue
            tpl = reference[iy - ph:iy + ph + 1, ix - ph:ix + ph + 1].astype(np.float32)
            if tpl.shape == (2 * ph + 1, 2 * ph + 1) and tpl.std() > 2.0:
                patches.append((float(ix), float(iy), tpl))
        return patches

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
        src = np.float32([kp[g.queryIdx].pt for g in good]) / self.scale
        dst = self.ref_pts[[g.trainIdx for g in good]]
        m, inl = cv2.estimateAffinePartial2D(src, dst, method=cv2.RANSAC,
                                             ransacReprojThreshold=3.0 / self.scale,
                                             maxIters=2000, confidence=0.995)
        if m is None or inl is None or inl.sum() < 8:
            return None
        return np.vstack([m, [0.0, 0.0, 1.0]])

    def _match_patch(self, frame: np.ndarray, m: np.ndarray, cx: float, cy: float,
                     tpl: np.ndarray, search: int, refine: str) -> tuple[float, float] | None:
        """Offset (dx, dy) [reference px] of the patch at (cx, cy) in the warped frame."""
        ph = self.options.patch_half_px
        size = 2 * (ph + search) + 1
        window = warp_window(frame, m, cx - ph - search, cy - ph - search, size, size)
        score = cv2.matchTemplate(window, tpl, cv2.TM_CCOEFF_NORMED)
        x, y, peak = subpixel_peak(score)
        if peak < 0.5 or not (0 < x < score.shape[1] - 1 and 0 < y < score.shape[0] - 1):
            return None
        if refine == "ecc":  # from the integer peak: ECC needs no quadratic start
            warp = np.array([[1.0, 0.0, round(x)], [0.0, 1.0, round(y)]], np.float32)
            try:
                _, warp = cv2.findTransformECC(tpl, window, warp, cv2.MOTION_TRANSLATION,
                                               (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT,
                                                50, 1e-4), None, 1)
            except cv2.error:
                return None
            x, y = float(warp[0, 2]), float(warp[1, 2])
        dx, dy = x - search, y - search
        if max(abs(dx), abs(dy)) > search:
            return None
        return dx, dy

    def register(self, frame: np.ndarray, initial: np.ndarray | None = None, *,
                 small: np.ndarray | None = None,
                 coarse_matrix: np.ndarray | None = None) -> Registration:
        """Register one full-resolution grey frame to the reference frame (``small``: its
        pyramid level, and ``coarse_matrix``: :meth:`coarse_transform` of it, when the
        caller already has them)."""
        o = self.options
        if frame.shape[:2] != self.shape:
            return failed_registration(f"size_changed ({frame.shape[1]}x{frame.shape[0]} "
                                       f"vs reference {self.shape[1]}x{self.shape[0]})")
        m = coarse_matrix if coarse_matrix is not None else self.coarse_transform(
            self.coarse(frame) if small is None else small)
        search = o.search_px
        if m is None:
            if initial is None or not np.all(np.isfinite(initial)):
                return failed_registration("stabilization_failed (too few feature matches "
                                           "on the static region)")
            m, search = initial, 3 * o.search_px
        if o.refine == "none":  # features only: no static-point residual to check
            return Registration(matrix=m, model="similarity", residual_px=math.nan,
                                inliers=0)
        # Pass 1 brings the estimate to a fraction of a pixel with cheap NCC peaks; pass 2
        # (and a third if it still moved) refines with the chosen method.
        passes = ["ncc", o.refine, o.refine] if o.refine == "ecc" else ["ncc", "ncc"]
        for refine in passes:
            ref_pts, frame_pts = [], []
            for cx, cy, tpl in self.patches:
                off = self._match_patch(frame, m, cx, cy, tpl, search, refine)
                if off is None:
                    continue
                ref_pts.append((cx, cy))
                frame_pts.append((cx + off[0], cy + off[1]))
            if len(ref_pts) < o.min_inliers:
                return failed_registration(f"stabilization_failed (only {len(ref_pts)} "
                                           f"static patches matched)")
            # Matched positions are in reference coordinates of the current estimate:
            # map them back to frame pixels to get (frame, reference) correspondences.
            src = apply_matrix(np.linalg.inv(m), np.array(frame_pts))
            dst = np.array(ref_pts)
            reg = self._fit(src, dst)
            if not reg.ok:
                return reg
            update = apply_matrix(reg.matrix, src) - apply_matrix(m, src)
            m, search = reg.matrix, o.search_px
            if refine == "ecc" and np.abs(update).max() < 0.3:
                break
        return reg

    def _fit(self, src: np.ndarray, dst: np.ndarray) -> Registration:
        """RANSAC-cleaned correspondences (frame -> reference px), the model chosen by
        evidence, and the checks on inliers and residual."""
        o = self.options
        _, inl = cv2.findHomography(src, dst, cv2.RANSAC, o.ransac_threshold_px,
                                    maxIters=2000, confidence=0.999)
        keep = inl.ravel().astype(bool) if inl is not None else np.zeros(len(src), bool)
        n_in = int(keep.sum())
        if n_in < max(o.min_inliers, o.min_inlier_fraction * len(self.patches)):
            return failed_registration(f"stabilization_failed (only {n_in} of "
                                       f"{len(self.patches)} static points agree on one "
                                       f"motion)")
        # A model with more freedom than a similarity extrapolates wildly outside the
        # points that pin it down: allow it only where the inliers span most of the
        # static region (their convex hull >= half that of all reference patches).
        models = o.models
        if _hull_area(dst[keep]) < 0.5 * self.patch_hull_area:
            models = tuple(m for m in o.models if MODEL_PARAMETERS[m] <= 4) or o.models
        model, matrix, rms = select_model(src[keep], dst[keep], models, o.residual_floor_px)
        flag = "ok"
        if rms > o.max_residual_px:
            flag = f"stabilization_failed (residual {rms:.2f} px > {o.max_residual_px} px)"
        return Registration(matrix=matrix, model=model, residual_px=rms, inliers=n_in,
                            flag=flag)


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
