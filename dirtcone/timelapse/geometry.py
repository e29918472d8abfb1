"""Camera geometry: a pinhole camera, its pose from ground-control points, a cone's H and
z_ice measured along the true vertical at the cone, and their standard errors.

Frames and units (SI, unit-free floats):

- the *local frame* [m]: x, y horizontal, z up (the true vertical), any origin (e.g. a
  stake); ground-control points (GCPs) and cone positions are given in it;
- the *camera frame* [m]: OpenCV's, x to the right of the image, y down, z along the
  optical axis; ``x_cam = R x_local + t`` (``R`` the rotation, ``t`` the translation);
- *pixels*: x to the right, y down, origin at the centre of the top-left pixel.

The camera model is OpenCV's pinhole with two radial distortion terms: a point with
normalised coordinates ``(x, y) = (X/Z, Y/Z)`` is imaged at

    u = f x (1 + k1 r^2 + k2 r^4) + c_x,   v = f y (1 + k1 r^2 + k2 r^4) + c_y,

``r^2 = x^2 + y^2`` (focal length ``f`` [px], principal point ``(c_x, c_y)`` [px]).

A cone is measured in the *vertical plane at the cone*: the plane through the cone's
foot (the middle of its base on the ice) that contains the true vertical and faces the
camera (its normal is the horizontal direction from the camera to the foot). The top
and the two base points, seen along their rays, are intersected with that plane; H is
the difference of their heights along the true vertical (not along the image's y axis,
which a tilted camera and a cone off the image centre turn away from the vertical), and
z_ice is the base's lowering since the reference frame (positive downward, as everywhere
in dirtcone). The paper's H is
this vertical distance from the top to the base (Sec. II and Supplementary).

Three ways give the foot's position (see :mod:`dirtcone.timelapse.scales` for the site
file): (a) a vertical scale rod beside the cone (no camera model: its image gives the
vertical's direction and the px/m at the cone); (b) the cone's distance from the camera
with the focal length and the camera's tilt; (c) the camera's pose from GCPs, the foot
then where the base points' rays meet the ice surface (``ground_z_m``). ``single`` is
the former behaviour: one px/m from the scale object, along the image's y axis.

Errors are propagated to first order: ``sigma^2 = J C J^T``, with ``J`` the derivatives
of (H, z_ice) by every input (the points, the frame's stabilisation error, the scale's
parameters) and ``C`` their covariance (:func:`propagate`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence

import cv2
import numpy as np
from scipy import optimize, stats

from dirtcone.errors import ConfigError

UP = np.array([0.0, 0.0, 1.0])

#: The methods of a cone's scale, in :attr:`ConeScale.method` and tracks.csv's
#: ``scale_method`` column.
METHODS = ("single", "scale", "distance", "pose")


# --------------------------------------------------------------------------- camera


def rotation_from_angles(tilt_deg: float, roll_deg: float = 0.0,
                         heading_deg: float = 0.0) -> np.ndarray:
    """The local-to-camera rotation ``R`` of a camera whose optical axis points towards
    ``heading_deg`` (from +y towards +x) and ``tilt_deg`` below the horizontal, rolled by
    ``roll_deg`` about the optical axis (positive: the camera's right side down)
    [deg]. Rows of ``R``: the camera's x (right), y (down) and
    z (forward) axes in the local frame."""
    h, t, r = (math.radians(a) for a in (heading_deg, tilt_deg, roll_deg))
    forward = np.array([math.sin(h) * math.cos(t), math.cos(h) * math.cos(t), -math.sin(t)])
    right = np.array([math.cos(h), -math.sin(h), 0.0])
    down = np.cross(forward, right)
    right, down = (math.cos(r) * right + math.sin(r) * down,
                   -math.sin(r) * right + math.cos(r) * down)
    return np.array([right, down, forward])


def _distort(xy: np.ndarray, k1: float, k2: float) -> np.ndarray:
    r2 = np.sum(xy * xy, axis=-1, keepdims=True)
    return xy * (1.0 + k1 * r2 + k2 * r2 * r2)


def _undistort(xy_d: np.ndarray, k1: float, k2: float) -> np.ndarray:
    """Inverse of :func:`_distort` by Newton's method on the radius (exact to 1e-12 for
    |k1|, |k2| < 0.5 within the image)."""
    if k1 == 0.0 and k2 == 0.0:
        return xy_d
    rd = np.sqrt(np.sum(xy_d * xy_d, axis=-1))
    ru = rd.copy()
    for _ in range(30):
        r2 = ru * ru
        g = ru * (1 + k1 * r2 + k2 * r2 * r2) - rd
        dg = 1 + 3 * k1 * r2 + 5 * k2 * r2 * r2
        step = g / np.where(np.abs(dg) < 1e-12, 1e-12, dg)
        ru = ru - step
        if np.max(np.abs(step), initial=0.0) < 1e-13:
            break
    scale = np.where(rd > 0, ru / np.where(rd > 0, rd, 1.0), 1.0)
    return xy_d * scale[..., None]


@dataclasses.dataclass(frozen=True, eq=False)
class PinholeCamera:
    """A pinhole camera with radial distortion (see the module docstring).

    ``focal_px`` [px], ``principal_px`` (c_x, c_y) [px], ``rotation`` 3x3 (local to
    camera), ``translation_m`` [m] (``x_cam = R x + t``), ``k1``, ``k2`` unit-free."""

    focal_px: float
    principal_px: tuple[float, float]
    rotation: np.ndarray
    translation_m: np.ndarray
    k1: float = 0.0
    k2: float = 0.0

    @classmethod
    def from_angles(cls, focal_px: float, principal_px: tuple[float, float], *,
                    tilt_deg: float, roll_deg: float = 0.0, heading_deg: float = 0.0,
                    center_m: Sequence[float] = (0.0, 0.0, 0.0), k1: float = 0.0,
                    k2: float = 0.0) -> PinholeCamera:
        """A camera at ``center_m`` [m] looking ``tilt_deg`` down (see
        :func:`rotation_from_angles`)."""
        rot = rotation_from_angles(tilt_deg, roll_deg, heading_deg)
        return cls(float(focal_px), (float(principal_px[0]), float(principal_px[1])), rot,
                   -rot @ np.asarray(center_m, float), float(k1), float(k2))

    @classmethod
    def from_rvec(cls, focal_px: float, principal_px: tuple[float, float],
                  rvec: Sequence[float], tvec_m: Sequence[float], k1: float = 0.0,
                  k2: float = 0.0) -> PinholeCamera:
        """A camera from OpenCV's rotation vector (Rodrigues) and translation [m]."""
        rot, _ = cv2.Rodrigues(np.asarray(rvec, float).reshape(3, 1))
        return cls(float(focal_px), (float(principal_px[0]), float(principal_px[1])), rot,
                   np.asarray(tvec_m, float).ravel(), float(k1), float(k2))

    @property
    def center_m(self) -> np.ndarray:
        """The projection centre in the local frame [m]: ``-R^T t``."""
        return -self.rotation.T @ self.translation_m

    @property
    def camera_matrix(self) -> np.ndarray:
        f, (cx, cy) = self.focal_px, self.principal_px
        return np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])

    def to_camera(self, points_m) -> np.ndarray:
        """Local points (N, 3) [m] in the camera frame (N, 3) [m]."""
        return np.asarray(points_m, float).reshape(-1, 3) @ self.rotation.T + self.translation_m

    def project(self, points_m) -> np.ndarray:
        """Pixels (N, 2) of local points (N, 3) [m]; NaN for points behind the camera."""
        cam = self.to_camera(points_m)
        z = np.where(cam[:, 2] > 1e-9, cam[:, 2], np.nan)
        xy = _distort(cam[:, :2] / z[:, None], self.k1, self.k2)
        return xy * self.focal_px + np.asarray(self.principal_px)

    def rays(self, points_px) -> np.ndarray:
        """Unit directions (N, 3) in the local frame of the rays through pixels (N, 2)
        (they start at :attr:`center_m`)."""
        px = np.asarray(points_px, float).reshape(-1, 2)
        xy = _undistort((px - np.asarray(self.principal_px)) / self.focal_px, self.k1, self.k2)
        d = np.column_stack([xy, np.ones(len(xy))]) @ self.rotation
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def tilt_deg(self) -> float:
        """The optical axis' angle below the horizontal [deg]."""
        return math.degrees(math.asin(float(np.clip(-self.rotation[2] @ UP, -1, 1))))


# --------------------------------------------------------------------------- the cone's plane


def intersect_ground(camera: PinholeCamera, points_px, ground_z_m: float) -> np.ndarray:
    """Where the rays through pixels (N, 2) meet the horizontal plane z = ``ground_z_m``
    (N, 3) [m]; NaN where a ray does not come down to it in front of the camera."""
    o, d = camera.center_m, camera.rays(points_px)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (ground_z_m - o[2]) / d[:, 2]
    s = np.where(s > 0, s, np.nan)
    return o + s[:, None] * d


def plane_normal(camera: PinholeCamera, foot_m) -> np.ndarray:
    """The unit normal of the vertical plane at a cone: the horizontal direction from the
    camera to the foot ``foot_m`` (3,) [m]."""
    v = np.asarray(foot_m, float) - camera.center_m
    v[2] = 0.0
    norm = np.linalg.norm(v)
    if not norm > 1e-9:
        raise ConfigError("the cone's foot lies straight below the camera: no vertical plane "
                          "faces the camera there")
    return v / norm


def intersect_vertical_plane(camera: PinholeCamera, foot_m, points_px) -> np.ndarray:
    """The points (N, 3) [m] where the rays through pixels (N, 2) meet the vertical
    plane at the cone whose foot is ``foot_m`` (3,) [m] (:func:`plane_normal`)."""
    foot = np.asarray(foot_m, float)
    n = plane_normal(camera, foot)
    o, d = camera.center_m, camera.rays(points_px)
    s = ((foot - o) @ n) / (d @ n)
    return o + s[:, None] * d


def vertical_heights_m(camera: PinholeCamera, foot_m, top_px, left_px, right_px
                       ) -> tuple[float, float]:
    """(H, z_base) [m] of a cone in its vertical plane: H = z_top - (z_left + z_right)/2,
    the heights of the top and of the base points along the true vertical, and z_base
    the base's height (the mean of the two) in the local frame (paper Sec. II: H is the
    vertical distance from the apex to the base)."""
    p = intersect_vertical_plane(camera, foot_m, [top_px, left_px, right_px])
    z_base = 0.5 * (p[1, 2] + p[2, 2])
    return float(p[0, 2] - z_base), float(z_base)


def foot_on_ground(camera: PinholeCamera, left_px, right_px, ground_z_m: float) -> np.ndarray:
    """A cone's foot (3,) [m]: the middle of where its two base points' rays meet the
    ice surface z = ``ground_z_m`` [m]."""
    g = intersect_ground(camera, [left_px, right_px], ground_z_m)
    return 0.5 * (g[0] + g[1])


def foot_at_distance(camera: PinholeCamera, left_px, right_px, distance_m: float
                     ) -> np.ndarray:
    """A cone's foot (3,) [m] at ``distance_m`` [m] from the projection centre (lens to
    the middle of the cone's base, as a laser rangefinder gives it) along the ray
    through the middle of its two base points' pixels."""
    mid = 0.5 * (np.asarray(left_px, float) + np.asarray(right_px, float))
    return camera.center_m + distance_m * camera.rays(mid)[0]


def rod_distance_m(camera: PinholeCamera, foot_px, top_px, length_m: float) -> float:
    """The distance [m] from the lens to the foot of a vertical rod ``length_m`` long
    whose foot and top are imaged at ``foot_px`` and ``top_px``: the least-squares
    solution (D, s) of ``D r_foot + L e_z = s r_top`` (the rod's top, reached from its
    foot along the true vertical, lies on the top's ray)."""
    r = camera.rays([foot_px, top_px])
    a = np.column_stack([r[0], -r[1]])
    (d, _), *_ = np.linalg.lstsq(a, -length_m * UP, rcond=None)
    return float(d)


def cone_points_px(camera: PinholeCamera, foot_m, height_m: float, half_width_m: float
                   ) -> np.ndarray:
    """The forward model: pixels (3, 2) of a cone's top, left and right base points, for
    a cone standing on ``foot_m`` (3,) [m] with height ``height_m`` [m] and base
    half-width ``half_width_m`` [m] (the base points lie in the vertical plane at the
    cone, across the line of sight, where the flanks meet the ice)."""
    foot = np.asarray(foot_m, float)
    across = np.cross(UP, plane_normal(camera, foot))  # to the image's left
    return camera.project(np.array([foot + height_m * UP, foot + half_width_m * across,
                                    foot - half_width_m * across]))


def vertical_scale_at(camera: PinholeCamera, foot_m) -> tuple[float, np.ndarray]:
    """The image scale along the true vertical at ``foot_m`` [px/m] and the unit image
    direction (2,) of "up" there: the image of a 1 cm vertical step from the foot,
    divided by its length (the local value of the metres per px that the cone's H
    uses, reported per cone)."""
    foot = np.asarray(foot_m, float)
    step = 0.01
    p = camera.project(np.array([foot, foot + step * UP]))
    d = p[1] - p[0]
    length = float(np.linalg.norm(d))
    return length / step, d / length


# --------------------------------------------------------------------------- GCP pose


@dataclasses.dataclass(frozen=True, eq=False)
class PoseFit:
    """A camera pose fitted to ground-control points.

    ``params`` = (rvec (3), tvec [m] (3), k1, k2) and ``cov`` their covariance (8x8;
    rows and columns of k1, k2 are zero when the distortion is not fitted);
    ``residuals_px`` (N, 2) the reprojection residuals, ``rms_residual_px`` their RMS
    distance."""

    camera: PinholeCamera
    params: np.ndarray
    cov: np.ndarray
    residuals_px: np.ndarray
    rms_residual_px: float
    fitted_distortion: bool


def check_gcps(image_px, local_m, *, size_px: tuple[int, int] | None = None,
               where: str = "[camera.gcp]", names: Sequence[str] | None = None) -> None:
    """Refuse ground-control points that cannot give a pose: fewer than 4, image points
    outside the frame (``size_px`` = (width, height)), points collinear in the image or
    in space, coordinates plainly in millimetres or in map coordinates."""
    img = np.asarray(image_px, float).reshape(-1, 2)
    loc = np.asarray(local_m, float).reshape(-1, 3)
    n = len(img)

    def label(i):
        return f"point {i + 1}" + (f" ({names[i]!r})" if names else "")

    if n < 4 or len(loc) != n:
        raise ConfigError(f"{where}: a camera pose needs at least 4 ground-control points "
                          f"(image px and local x, y, z m each), got {n}; add points spread "
                          f"over the frame (stakes, the scale object's ends, marked stones)")
    if not (np.all(np.isfinite(img)) and np.all(np.isfinite(loc))):
        raise ConfigError(f"{where}: coordinates must be finite numbers")
    if size_px is not None:
        w, h = size_px
        for i, (x, y) in enumerate(img):
            if not (0 <= x <= w - 1 and 0 <= y <= h - 1):
                raise ConfigError(f"{where} {label(i)}: px = [{x}, {y}] lies outside the "
                                  f"frame ({w}x{h} px); give the point in the reference "
                                  f"frame's pixels")
    extent = float(np.max(loc.max(axis=0) - loc.min(axis=0)))
    if extent > 300.0:
        raise ConfigError(f"{where}: the points span {extent:.0f} 'm', far more than a "
                          f"time-lapse scene: the coordinates look like millimetres; give "
                          f"x, y, z in metres")
    if np.max(np.abs(loc)) > 1e4:
        raise ConfigError(f"{where}: local coordinates up to {np.max(np.abs(loc)):.0f} look "
                          f"like map coordinates (UTM?): subtract an origin near the "
                          f"camera so that x, y, z are metres on a local frame")
    for what, pts, tol in (("in the image", img, 1e-3), ("in space", loc, 1e-3)):
        c = pts - pts.mean(axis=0)
        sv = np.linalg.svd(c, compute_uv=False)
        if sv[0] <= 0 or sv[1] / sv[0] < tol:
            raise ConfigError(f"{where}: the {n} ground-control points are collinear "
                              f"{what}: they fix no pose; add points off that line")


def _gcp_residuals(p, img, loc, focal_px, principal_px, sigma_px, fit_k):
    cam = PinholeCamera.from_rvec(focal_px, principal_px, p[:3], p[3:6],
                                  *(p[6:8] if fit_k else (0.0, 0.0)))
    r = (cam.project(loc) - img) / sigma_px[:, None]
    return np.nan_to_num(r.ravel(), nan=1e6)


#: The false-refusal rate of the pose's chi-square test (a correct pose with correctly
#: stated point precisions is refused this often).
POSE_TEST_ALPHA = 1e-3


def fit_pose(image_px, local_m, *, focal_px: float, principal_px: tuple[float, float],
             size_px: tuple[int, int] | None = None, sigma_px: float = 0.5,
             sigma_m: float = 0.0, max_residual_px: float | None = None,
             distortion: bool | None = None, where: str = "[camera.gcp]",
             names: Sequence[str] | None = None) -> PoseFit:
    """The camera's pose from ground-control points: image ``image_px`` (N, 2) [px] and
    local ``local_m`` (N, 3) [m], with a known focal length [px] and principal point.

    OpenCV's ``solvePnP`` (SQPnP) gives the start; a weighted least-squares fit of the
    reprojection (``scipy.optimize.least_squares``) refines it, with k1 and k2 when
    ``distortion`` (default: when at least 6 points are given). Each point's weight is
    1 / sigma_i^2, ``sigma_i^2 = sigma_px^2 + (sigma_m f / Z_i)^2`` (the pick's
    precision and the survey's, seen at the point's depth Z_i). The covariance of the
    parameters is ``(J^T J)^-1`` times ``max(1, chi^2 / dof)`` (scaled up when the
    residuals show the stated precisions are optimistic). Refused (ConfigError) when the
    points are degenerate (:func:`check_gcps`), when the residuals' chi-square against
    the points' sigmas exceeds its ``1 - POSE_TEST_ALPHA`` quantile (the points do not
    fit one pose within their stated precisions), or, where ``max_residual_px`` is
    given, when the RMS residual exceeds it [px].
    """
    check_gcps(image_px, local_m, size_px=size_px, where=where, names=names)
    img = np.asarray(image_px, float).reshape(-1, 2)
    loc = np.asarray(local_m, float).reshape(-1, 3)
    n = len(img)
    fit_k = (n >= 6) if distortion is None else bool(distortion)
    if fit_k and n < 6:
        raise ConfigError(f"{where}: fitting the distortion k1, k2 needs at least 6 points, "
                          f"got {n}")
    k_mat = np.array([[focal_px, 0, principal_px[0]], [0, focal_px, principal_px[1]],
                      [0, 0, 1]], float)
    ok, rvec, tvec = cv2.solvePnP(loc.reshape(-1, 1, 3), img.reshape(-1, 1, 2), k_mat, None,
                                  flags=cv2.SOLVEPNP_SQPNP)
    if not ok:
        raise ConfigError(f"{where}: OpenCV found no camera pose for these points; check "
                          f"that each image point matches its local coordinates")
    p0 = np.concatenate([rvec.ravel(), tvec.ravel(), [0.0, 0.0] if fit_k else []])
    z = PinholeCamera.from_rvec(focal_px, principal_px, p0[:3], p0[3:6]).to_camera(loc)[:, 2]
    if np.any(z <= 0):
        raise ConfigError(f"{where}: the best pose puts some points behind the camera; "
                          f"check the points' image and local coordinates")
    sigma_i = np.sqrt(sigma_px ** 2 + (sigma_m * focal_px / z) ** 2)
    fit = optimize.least_squares(_gcp_residuals, p0, method="lm", x_scale="jac",
                                 args=(img, loc, focal_px, principal_px, sigma_i, fit_k))
    p = fit.x
    cam = PinholeCamera.from_rvec(focal_px, principal_px, p[:3], p[3:6],
                                  *(p[6:8] if fit_k else (0.0, 0.0)))
    res = cam.project(loc) - img
    rms = float(np.sqrt(np.mean(np.sum(res ** 2, axis=1))))
    dof = 2 * n - len(p)
    chi2 = float(np.sum(fit.fun ** 2))
    norm = np.hypot(*(res / sigma_i[:, None]).T)  # each point's residual over its sigma
    worst = int(np.nanargmax(norm))
    label = f"point {worst + 1}{f' ({names[worst]!r})' if names else ''}"
    # the residuals judged against the points' own precisions: refused when chi^2 is
    # beyond its 99.9 % quantile for the fit's degrees of freedom (a correct pose with
    # 1 cm of survey noise at 3 m is some px off, and passes; a wrong point does not)
    limit = float(stats.chi2.ppf(1 - POSE_TEST_ALPHA, dof)) if dof > 0 else math.inf
    if not chi2 <= limit and n > 4:
        # one wrong point drags the fit and may not be the worst residual itself: name
        # the point whose leaving-out lowers the chi-square most
        best = math.inf
        for i in range(n):
            keep = np.arange(n) != i
            ok_i, rv, tv = cv2.solvePnP(loc[keep].reshape(-1, 1, 3),
                                        img[keep].reshape(-1, 1, 2), k_mat, None,
                                        flags=cv2.SOLVEPNP_SQPNP)
            if not ok_i:
                continue
            start = np.concatenate([rv.ravel(), tv.ravel(), p[6:8] if fit_k else []])
            f_i = optimize.least_squares(
                _gcp_residuals, start, method="lm", x_scale="jac",
                args=(img[keep], loc[keep], focal_px, principal_px, sigma_i[keep], fit_k))
            c_i = float(np.sum(f_i.fun ** 2))
            if c_i < best:
                best, worst = c_i, i
        label = f"point {worst + 1}{f' ({names[worst]!r})' if names else ''}"
    if not chi2 <= limit:
        raise ConfigError(
            f"{where}: the camera pose does not fit the points within their precisions "
            f"(chi-square {chi2:.1f} for {dof} degrees of freedom, at most {limit:.1f}; "
            f"reprojection residual {rms:.2f} px RMS; the point that fits worst: {label}, "
            f"{np.hypot(*res[worst]):.1f} px, {norm[worst]:.1f} sigma): check that point's "
            f"pixels and coordinates, or its units, or the stated sigma_px and sigma_m")
    if max_residual_px is not None and not rms <= max_residual_px:
        raise ConfigError(
            f"{where}: the camera pose's reprojection residual is {rms:.2f} px RMS, over "
            f"max_residual_px = {max_residual_px} (worst: {label}, "
            f"{np.hypot(*res[worst]):.1f} px): check that point's pixels and coordinates, "
            f"or its units")
    jac = fit.jac
    inflate = max(1.0, chi2 / dof) if dof > 0 else 1.0
    try:
        cov_p = np.linalg.inv(jac.T @ jac) * inflate
    except np.linalg.LinAlgError:
        raise ConfigError(f"{where}: the points do not fix the pose (singular fit); add "
                          f"points spread in depth and across the frame") from None
    cov = np.zeros((8, 8))
    k = len(p)
    cov[:k, :k] = cov_p
    params = np.concatenate([p, [0.0, 0.0]])[:8] if not fit_k else p
    return PoseFit(cam, params, cov, res, rms, fit_k)


# --------------------------------------------------------------------------- per-cone scale

#: The 10 measured pixel coordinates of a cone's row: (top x, y, left base x, y, right
#: base x, y) on this frame and (left base x, y, right base x, y) on the reference frame.
POINT_INPUTS = ("top_x", "top_y", "left_x", "left_y", "right_x", "right_y",
                "ref_left_x", "ref_left_y", "ref_right_x", "ref_right_y")


def _rod_measure(values, pts, along_rod: bool):
    """(H, z_ice) (M,) each, of rows ``pts`` (M, 10) with a rod scale."""
    p0, p1, length = values[0:2], values[2:4], values[4]
    d = p1 - p0
    px_per_m = math.hypot(d[0], d[1]) / length
    if along_rod:  # "up" along the rod, from its lower point to its upper one
        up = d if d[1] < 0 else -d
        up = up / np.linalg.norm(up)
    else:
        up = np.array([0.0, -1.0])
    top, base = pts[:, 0:2], 0.5 * (pts[:, 2:4] + pts[:, 4:6])
    ref_base = 0.5 * (pts[:, 6:8] + pts[:, 8:10])
    return (top - base) @ up / px_per_m, (ref_base - base) @ up / px_per_m


def _plane_measure(camera: PinholeCamera, pts, *, ground_z_m=None, distance_m=None):
    """(H, z_ice) (M,) each, of rows ``pts`` (M, 10), measured in each row's vertical
    plane; the foot from the reference base points' rays, on the ice z = ``ground_z_m``
    or at ``distance_m`` along the ray of their middle (vectorised
    :func:`foot_on_ground`, :func:`foot_at_distance`, :func:`vertical_heights_m`)."""
    m = len(pts)
    o = camera.center_m
    d = camera.rays(pts.reshape(m * 5, 2)).reshape(m, 5, 3)
    with np.errstate(divide="ignore", invalid="ignore"):
        if ground_z_m is not None:
            s = (ground_z_m - o[2]) / d[:, 3:5, 2]
            s = np.where(s > 0, s, np.nan)
            foot = (o + s[..., None] * d[:, 3:5]).mean(axis=1)
        else:
            mid = camera.rays(0.5 * (pts[:, 6:8] + pts[:, 8:10]))
            foot = o + distance_m * mid
        n = foot - o
        n[:, 2] = 0.0
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        s = np.einsum("mj,mj->m", foot - o, n)[:, None] / np.einsum("mkj,mj->mk", d, n)
    z = o[2] + s * d[..., 2]
    z_base = 0.5 * (z[:, 1] + z[:, 2])
    return z[:, 0] - z_base, 0.5 * (z[:, 3] + z[:, 4]) - z_base


@dataclasses.dataclass(frozen=True, eq=False)
class ConeScale:
    """How one cone's pixels become metres, with the uncertainty of that conversion.

    ``method``: ``"single"`` (the scale object's px/m along the image's y axis),
    ``"scale"`` (a vertical rod beside the cone: alone, its px/m and its direction;
    with a camera, the ice level at the cone), ``"distance"`` (the cone's distance from
    the lens) or ``"pose"`` (the ice surface's height at the cone in the GCPs' frame).
    ``names``/``values``/``cov``: the uncertain parameters, their values and covariance
    (for :func:`propagate`). ``fixed``: what is taken as exact: ``"camera"`` (None, or
    ``"angles"``: focal length, tilt and roll among the parameters, or ``"pose"``: the
    GCP pose's rotation vector, translation and k1, k2 among them), ``"principal_px"``,
    ``"focal_px"`` (with a pose). ``note`` says what the method assumes."""

    method: str
    names: tuple[str, ...]
    values: np.ndarray
    cov: np.ndarray
    fixed: dict = dataclasses.field(default_factory=dict)
    note: str = ""

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")

    def _at(self, v, name: str, default: float = 0.0) -> float:
        return float(v[self.names.index(name)]) if name in self.names else default

    def camera(self, values=None) -> PinholeCamera | None:
        """The camera of this scale (None for a rod alone or the single scale)."""
        v = self.values if values is None else values
        kind, c = self.fixed.get("camera"), self.fixed.get("principal_px")
        if kind == "angles":
            return PinholeCamera.from_angles(self._at(v, "focal_px"), c,
                                             tilt_deg=self._at(v, "tilt_deg"),
                                             roll_deg=self._at(v, "roll_deg"),
                                             k1=self._at(v, "k1"))
        if kind == "pose":
            i = self.names.index("rx")
            return PinholeCamera.from_rvec(self.fixed["focal_px"], c, v[i:i + 3],
                                           v[i + 3:i + 6], v[i + 6], v[i + 7])
        return None

    def _ice_level_m(self, cam: PinholeCamera, v) -> float:
        """The ice level z [m] at the cone: given (``pose``), or the rod's foot."""
        if self.method == "pose":
            return self._at(v, "ground_z_m")
        p0, p1 = np.asarray(v[0:2]), np.asarray(v[2:4])
        foot, top = (p0, p1) if p0[1] > p1[1] else (p1, p0)
        d = rod_distance_m(cam, foot, top, self._at(v, "length_m"))
        return float((cam.center_m + d * cam.rays(foot)[0])[2])

    def foot_m(self, ref_left_px, ref_right_px, values=None) -> np.ndarray | None:
        """The cone's foot (3,) [m] in this scale's camera frame (None without a
        camera)."""
        v = self.values if values is None else values
        cam = self.camera(v)
        if cam is None:
            return None
        if self.method == "distance":
            return foot_at_distance(cam, ref_left_px, ref_right_px, self._at(v, "distance_m"))
        return foot_on_ground(cam, ref_left_px, ref_right_px, self._ice_level_m(cam, v))

    def measure(self, pts, values=None) -> tuple[float, float]:
        """(H, z_ice) [m] from the 10 pixel coordinates :data:`POINT_INPUTS` (z_ice: the
        base's lowering along the true vertical since the reference frame, positive as
        the ice melts; paper Sec. II)."""
        h, z = self.measure_rows(np.asarray(pts, float).reshape(1, 10), values)
        return float(h[0]), float(z[0])

    def measure_rows(self, rows, values=None) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`measure` of many rows (M, 10) at once: (H (M,), z_ice (M,)) [m]."""
        rows = np.asarray(rows, float)
        v = self.values if values is None else np.asarray(values, float)
        cam = self.camera(v)
        if cam is None:
            return _rod_measure(v, rows, along_rod=self.method == "scale")
        if self.method == "distance":
            return _plane_measure(cam, rows, distance_m=self._at(v, "distance_m"))
        return _plane_measure(cam, rows, ground_z_m=self._ice_level_m(cam, v))

    def local_scale(self, ref_left_px, ref_right_px) -> tuple[float, np.ndarray]:
        """The px/m along the vertical at the cone's foot and the image direction of up
        (see :func:`vertical_scale_at`)."""
        v = self.values
        cam = self.camera()
        if cam is None:
            d = v[2:4] - v[0:2]
            up = np.array([0.0, -1.0]) if self.method == "single" else (
                (d if d[1] < 0 else -d) / np.linalg.norm(d))
            return math.hypot(d[0], d[1]) / v[4], up
        return vertical_scale_at(cam, self.foot_m(ref_left_px, ref_right_px))


_POSE_NAMES = ("rx", "ry", "rz", "tx_m", "ty_m", "tz_m", "k1", "k2")


def _with_camera(names, values, sigmas, camera, pose):
    """The parameters of a rod or a distance, joined by those of its camera: a pose
    (its covariance) or the angles of ``camera`` (their sigmas). Returns (names,
    values, covariance, fixed)."""
    cov = np.diag(np.asarray(sigmas, float) ** 2)
    if pose is not None:
        k = len(names)
        full = np.zeros((k + 8, k + 8))
        full[:k, :k] = cov
        full[k:, k:] = pose.cov
        return (names + _POSE_NAMES, np.concatenate([values, pose.params[:8]]), full,
                {"camera": "pose", "focal_px": pose.camera.focal_px,
                 "principal_px": pose.camera.principal_px})
    if camera is not None:
        extra = ("focal_px", "tilt_deg", "roll_deg")
        vals = [camera["focal_px"], camera["tilt_deg"], camera.get("roll_deg", 0.0)]
        sig = [camera.get("focal_sigma_px", 0.0), camera.get("tilt_sigma_deg", 1.0),
               camera.get("roll_sigma_deg", 1.0)]
        return (names + extra, np.concatenate([values, vals]),
                np.diag(np.concatenate([np.asarray(sigmas, float), sig]) ** 2),
                {"camera": "angles", "principal_px": tuple(camera["principal_px"])})
    return names, values, cov, {}


def rod_scale(points_px, length_m: float, *, sigma_px: float, length_sigma_m: float,
              along_rod: bool, camera: dict | None = None, pose: PoseFit | None = None
              ) -> ConeScale:
    """A ``scale`` (``along_rod``: a vertical rod beside the cone) or ``single`` scale
    from two points [px] a known ``length_m`` apart; the points' precision ``sigma_px``
    [px, each coordinate] and the length's tolerance ``length_sigma_m`` [m] (1 sigma).

    Alone, a rod gives a first-order scale: its px/m and its direction, applied to the
    cone (exact only where the image scale does not change along the cone's height and
    between the rod and the cone). With a camera, ``pose`` (GCPs) or ``camera`` =
    {"focal_px", "principal_px", "tilt_deg", "roll_deg" and their sigmas
    "focal_sigma_px", "tilt_sigma_deg", "roll_sigma_deg"}, the rod gives the height of
    the ice it stands on instead (its foot at :func:`rod_distance_m` along its ray), the
    cone's foot is where the cone's base points' rays meet that ice level, and the cone
    is measured in its vertical plane (the rod must stand on the ice at the cone's
    level, anywhere near it)."""
    (x0, y0), (x1, y1) = points_px
    names = ("p0_x_px", "p0_y_px", "p1_x_px", "p1_y_px", "length_m")
    values = np.array([x0, y0, x1, y1, length_m], float)
    sig = [sigma_px] * 4 + [length_sigma_m]
    if not along_rod:
        camera = pose = None
    names, values, cov, fixed = _with_camera(names, values, sig, camera, pose)
    if pose is not None:
        note = ("a vertical rod beside the cone, with the GCPs' camera pose: the rod gives "
                "the ice level, and so the cone's distance")
    elif camera is not None:
        note = ("a vertical rod beside the cone, with the camera's focal length, tilt and "
                "roll: the rod gives the ice level, and so the cone's distance")
    elif along_rod:
        note = ("a vertical rod beside the cone: H along the rod's image direction at its "
                "px/m (first order: add [camera] tilt_deg and the focal length for the "
                "camera model)")
    else:
        note = ("one px/m along the image's y axis: assumes every cone is at the scale "
                "object's distance and the camera level")
    return ConeScale("scale" if along_rod else "single", names, values, cov, fixed=fixed,
                     note=note)


def distance_scale(*, distance_m: float, distance_sigma_m: float = 0.05,
                   focal_px: float | None = None, principal_px=None,
                   tilt_deg: float | None = None, roll_deg: float = 0.0, k1: float = 0.0,
                   focal_sigma_px: float = 0.0, tilt_sigma_deg: float = 1.0,
                   roll_sigma_deg: float = 1.0, pose: PoseFit | None = None) -> ConeScale:
    """A ``distance`` scale: the cone's foot at ``distance_m`` [m] from the lens, seen by
    the camera of ``pose`` (GCPs), or by a camera ``tilt_deg`` down and rolled
    ``roll_deg`` [deg] with focal length ``focal_px`` [px] (and ``k1``). Near the image
    centre and for a level camera this is the familiar px/m = f / D; the camera model
    adds the tilt's foreshortening (cos of the angle between the vertical and the image
    plane) and the position in the frame."""
    if not distance_m > 0:
        raise ConfigError(f"distance_m: must be positive, got {distance_m}")
    camera = None
    names, values, sig = ("distance_m",), np.array([distance_m], float), [distance_sigma_m]
    if pose is None:
        camera = {"focal_px": focal_px, "principal_px": principal_px, "tilt_deg": tilt_deg,
                  "roll_deg": roll_deg, "focal_sigma_px": focal_sigma_px,
                  "tilt_sigma_deg": tilt_sigma_deg, "roll_sigma_deg": roll_sigma_deg}
    names, values, cov, fixed = _with_camera(names, values, sig, camera, pose)
    if pose is None and k1:
        names += ("k1",)
        values = np.concatenate([values, [k1]])
        cov = np.pad(cov, ((0, 1), (0, 1)))
    note = ("the foot at the given distance from the lens, with the GCPs' camera pose"
            if pose is not None else "camera model from focal length, tilt and roll; the "
            "foot at the given distance from the lens")
    return ConeScale("distance", names, values, cov, fixed=fixed, note=note)


def pose_scale(pose: PoseFit, *, ground_z_m: float = 0.0, ground_z_sigma_m: float = 0.05
               ) -> ConeScale:
    """A ``pose`` scale: the fitted camera, and the cone's foot where its reference base
    points' rays meet the ice surface z = ``ground_z_m`` [m] (1 sigma
    ``ground_z_sigma_m``)."""
    names, values, cov, fixed = _with_camera(("ground_z_m",), np.array([ground_z_m]),
                                             [ground_z_sigma_m], None, pose)
    return ConeScale("pose", names, values, cov, fixed=fixed,
                     note=f"camera pose from GCPs ({pose.rms_residual_px:.2f} px RMS); the "
                     f"foot on the ice at z = {ground_z_m:g} m")


# --------------------------------------------------------------------------- errors


#: The stabilisation error at a cone over the frame's residual (per coordinate), scaled
#: by the leverage of the cone's position: on two rendered scenes (640x480 and 960x720,
#: benchmarks/bench_geometry.py --rendered) the error at the cones was 0.64 and 0.55
#: times the affine leverage model's prediction (5.3 and 3.3 times the residual).
LEVERAGE_FACTOR = 0.6


def stabilization_sigma_px(residual_px: float, *, factor: float | None = None,
                           static_points_px=None, at_px=None) -> float:
    """The standard error [px, each coordinate] of the stabilisation at a cone, from
    the frame's RMS residual of the static points ``residual_px`` (stabilization.csv,
    an RMS distance: per coordinate it is 1/sqrt(2) of it).

    The residual is what the fit left over, on the points that made it; the cones lie
    away from them, below the static band, where an error of the fitted rotation or
    tilt grows with the distance. With the static points' positions
    ``static_points_px`` (N, 2) and the cone's ``at_px`` [px] the error is scaled by the
    leverage of an affine fit at the cone, ``sqrt(h(p) / (3 / N))``, ``h(p) = phi^T
    (Phi^T Phi)^-1 phi``, ``phi = (1, x, y)``, relative to its mean over the points,
    and by ``factor`` (default :data:`LEVERAGE_FACTOR`, calibrated on rendered scenes:
    the leverage model takes every patch's error as independent, which overstates the
    extrapolation). Without them the error is ``factor`` (default 3.3) times the
    residual per coordinate: the synthetic benchmark's error extrapolated to the cones
    was 0.060 px RMS for a median residual of 0.018 px (docs/timelapse.md)."""
    with_points = static_points_px is not None and at_px is not None
    if factor is None:
        factor = LEVERAGE_FACTOR if with_points else 3.3
    if not math.isfinite(residual_px):
        return math.nan
    sigma = factor * residual_px / math.sqrt(2.0)
    if with_points:
        s = np.asarray(static_points_px, float).reshape(-1, 2)
        if len(s) >= 4:
            m = s.mean(axis=0)
            scale = max(float(np.std(s - m)), 1.0)
            phi = np.column_stack([np.ones(len(s)), (s - m) / scale])
            a = np.linalg.pinv(phi.T @ phi)
            q = np.array([1.0, *((np.asarray(at_px, float) - m) / scale)])
            sigma *= math.sqrt(max(1.0, float(q @ a @ q) / (3.0 / len(s))))
    return sigma


#: The precision [px] of a tracked point when the tracker gives no better figure: on the
#: synthetic benchmark H's RMS error was 0.076 cm at 153 px/m, 0.12 px, so 0.1 px for
#: each of the top and the mean base (docs/timelapse.md, accuracy table).
DEFAULT_POINT_SIGMA_PX = 0.1


def point_sigma_px(fb_error_px: float, *, floor_px: float = DEFAULT_POINT_SIGMA_PX) -> float:
    """The standard error [px, each coordinate] of a tracked point from its forward-
    backward error ``fb_error_px`` (track.py): the distance between the start and the
    end of a forward and a backward match, each with an error of sigma per coordinate,
    has an RMS of 2 sigma, so sigma ~ fb / 2; never below ``floor_px`` (one frame's fb
    error is one draw; the silhouette's points, which carry no fb error, get the floor)."""
    if not math.isfinite(fb_error_px):
        return floor_px
    return max(floor_px, 0.5 * fb_error_px)


def jacobian(func: Callable[[np.ndarray], np.ndarray], x: np.ndarray, steps: np.ndarray
             ) -> np.ndarray:
    """Central-difference derivatives of ``func`` (R^n -> R^m) at ``x``; a component
    with a zero step gets a zero column."""
    x = np.asarray(x, float)
    f0 = np.asarray(func(x), float)
    jac = np.zeros((f0.size, x.size))
    for i, h in enumerate(steps):
        if h == 0:
            continue
        e = np.zeros_like(x)
        e[i] = h
        jac[:, i] = (np.asarray(func(x + e)) - np.asarray(func(x - e))) / (2 * h)
    return jac


@dataclasses.dataclass(frozen=True)
class Measurement:
    """One cone's values on one frame [m] with their standard errors [m] (1 sigma)."""

    H_m: float
    z_ice_m: float
    H_sigma_m: float
    z_ice_sigma_m: float
    #: the part of ``H_sigma_m`` that the scale's parameters give: one draw for the
    #: whole series of a cone (a systematic error), not a frame-to-frame scatter
    H_scale_sigma_m: float = math.nan


def propagate(scale: ConeScale, pts, point_sigma_px, *, stab_sigma_px: float = 0.0,
              include_scale: bool = True, cache: dict | None = None,
              cache_px: float = 2.0) -> Measurement:
    """H, z_ice and their standard errors, to first order: ``sigma^2 = J C J^T``.

    ``pts``: the 10 pixel coordinates :data:`POINT_INPUTS`; ``point_sigma_px``: their
    standard errors [px] (10 values, or 5 per point, or one for all);
    ``stab_sigma_px``: this frame's stabilisation error at the cone [px per coordinate],
    a shift common to its three current points (it cancels in H to first order and
    enters z_ice whole); the scale's parameters with their covariance (``scale.cov``),
    unless ``include_scale`` is False. The scale's error is the same on every frame of
    a cone (a systematic error of its series, not a scatter). A missing (NaN) top gives
    a NaN H and keeps z_ice; a missing base point gives NaN for both; an unknown (NaN)
    ``stab_sigma_px`` a NaN z_ice error.

    ``cache`` (a dict kept per cone by the caller): the derivatives by the scale's
    parameters, the costly part (a camera per parameter), are reused while no point has
    moved more than ``cache_px`` [px] since they were computed (they change with the
    points' positions by about ``cache_px`` over the cone's size in px, relatively)."""
    pts = np.array(pts, float)
    if not np.all(np.isfinite(pts[2:])):  # a base point missing: neither value is known
        return Measurement(math.nan, math.nan, math.nan, math.nan)
    top_missing = not np.all(np.isfinite(pts[0:2]))
    if top_missing:  # z_ice needs no top: measure it with a stand-in, report H as NaN
        pts[0:2] = 0.5 * (pts[2:4] + pts[4:6]) - np.array([0.0, 10.0])
    sig = np.broadcast_to(np.asarray(point_sigma_px, float), (10,)) \
        if np.ndim(point_sigma_px) == 0 or len(point_sigma_px) in (1, 10) \
        else np.repeat(np.asarray(point_sigma_px, float), 2)
    k = len(scale.values)

    n_pts = 12  # the 10 coordinates and the common shift (x, y)
    stab_known = math.isfinite(stab_sigma_px)  # unknown: z_ice's error is unknown
    var_pts = np.concatenate([sig ** 2, [stab_sigma_px ** 2 if stab_known else 0.0] * 2])
    var_par = np.diag(scale.cov) if include_scale else np.zeros(k)
    # the points' derivatives in one batch of rows (the camera does not change)
    steps = np.where(var_pts > 0, 1e-3 * np.sqrt(var_pts), 0.0)
    x0 = np.concatenate([pts, [0.0, 0.0]])
    offsets = np.vstack([np.zeros(n_pts), np.diag(steps), -np.diag(steps)])
    x = x0 + offsets
    rows = x[:, :10].copy()
    rows[:, 0:6] += np.tile(x[:, 10:12], 3)
    hz = np.column_stack(scale.measure_rows(rows))
    h, z = hz[0]
    with np.errstate(invalid="ignore", divide="ignore"):
        jac_pts = np.where(steps > 0, (hz[1:n_pts + 1] - hz[n_pts + 1:]).T
                           / np.where(steps > 0, 2 * steps, 1.0), 0.0)
    c = jac_pts @ np.diag(var_pts) @ jac_pts.T
    if include_scale and np.any(var_par > 0):
        row = rows[:1]
        cached = None if cache is None else cache.get("par")
        if cached is not None and np.max(np.abs(cached[0] - row[0])) <= cache_px:
            jac_par = cached[1]
        else:
            par_steps = np.where(var_par > 0, 1e-3 * np.sqrt(var_par), 0.0)

            def func(values):
                return np.concatenate(scale.measure_rows(row, values))

            jac_par = jacobian(func, scale.values, par_steps)
            if cache is not None:
                cache["par"] = (row[0].copy(), jac_par)
        c_scale = jac_par @ scale.cov @ jac_par.T
        c = c + c_scale
    else:
        c_scale = np.zeros((2, 2))
    h_scale = float(math.sqrt(c_scale[0, 0])) if c_scale[0, 0] >= 0 else math.nan
    h_sigma = float(math.sqrt(c[0, 0])) if c[0, 0] >= 0 else math.nan
    z_sigma = float(math.sqrt(c[1, 1])) if c[1, 1] >= 0 and stab_known else math.nan
    if top_missing:
        h, h_sigma, h_scale = math.nan, math.nan, math.nan
    return Measurement(float(h), float(z), h_sigma, z_sigma, h_scale)
