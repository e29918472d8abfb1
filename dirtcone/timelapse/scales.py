"""Each cone's scale from the site file: the tables and keys, and their checks.

Keys (see docs/timelapse.md, "A scale for each cone"):

- ``[[cones]] scale = {points_px = [[x, y], [x, y]], length_m = 1.0}``: (a) a vertical
  rod beside the cone, its foot and top [px] and length [m] (with ``sigma_px`` and
  ``length_sigma_m``, the picks' and the tape's 1-sigma precision);
- ``[[cones]] distance_m`` (and ``distance_sigma_m``): (b) the distance from the lens to
  the middle of the cone's base [m], with ``[camera] tilt_deg`` (and ``roll_deg``) and
  the focal length: ``[camera] focal_px``, or EXIF FocalLength with ``[camera]
  sensor_width_mm`` or the EXIF FocalPlaneXResolution;
- ``[camera.gcp]``: (c) ground-control points (``points = [{name, px, m}, ...]``, image
  px and local x, y, z m); each cone's foot is then where its base points' rays meet
  the ice surface ``[[cones]] ground_z_m`` (default 0: the local frame's z = 0 is the
  ice at the cones). With a pose, a cone's rod or distance is measured with the pose's
  camera (no tilt_deg needed), and the candidate with the smallest error is used.

The checks that need no image run when the site file is loaded (the dataclasses'
``__post_init__``); those that need the reference frame (points outside it, the focal
length from EXIF, the pose's residual, two scale sources that disagree) run in
:func:`cone_scales`, before the track job writes anything. With none of these keys a
cone gets the ``single`` scale of ``[camera.scale]``, which assumes every cone is at the
scale object's distance.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
from typing import TYPE_CHECKING

import numpy as np
from PIL import Image

from dirtcone.config import require
from dirtcone.errors import ConfigError
from dirtcone.timelapse import geometry

if TYPE_CHECKING:
    from dirtcone.timelapse.site import TimelapseSite

log = logging.getLogger(__name__)

Point = tuple[float, float]

#: Two scale sources of a cone disagree when their H on the reference frame differs by
#: more than this many combined standard errors (3: a 0.3 % chance for consistent ones).
AGREEMENT_SIGMAS = 3.0
#: the horizontal field of view a time-lapse camera's focal length may give [deg]: from a
#: long telephoto to a fisheye's edge
FIELD_OF_VIEW_RANGE_DEG = (1.0, 150.0)
#: how far a rod's image may lean from the image's vertical (beyond the camera's roll)
MAX_ROD_LEAN_DEG = 30.0
#: the cone heights accepted on the reference frame [m]: a scale that gives less or more
#: is wrong (a distance in mm, a focal length off by 1000)
H_RANGE_M = (0.005, 20.0)


def check_focal_px(focal_px: float, width_px: int, source: str) -> None:
    """ConfigError naming ``source`` unless the focal length [px] gives a horizontal field
    of view 2 atan(w / 2f) within :data:`FIELD_OF_VIEW_RANGE_DEG` for an image ``width_px``
    wide."""
    lo, hi = FIELD_OF_VIEW_RANGE_DEG
    fov = math.degrees(2 * math.atan2(width_px / 2, focal_px)) if focal_px > 0 else 180.0
    if not (math.isfinite(fov) and lo <= fov <= hi):
        f_lo = width_px / (2 * math.tan(math.radians(hi / 2)))
        f_hi = width_px / (2 * math.tan(math.radians(lo / 2)))
        raise ConfigError(f"{source} = {focal_px:g} px gives a field of view of {fov:.3g} deg "
                          f"for the {width_px} px wide frames, outside {lo:g}-{hi:g} deg: "
                          f"give the focal length in pixels ({f_lo:.0f} to {f_hi:.0f} px "
                          f"here; focal length [mm] x width [px] / sensor width [mm])")


def check_rod_direction(points_px, roll_deg: float, what: str) -> None:
    """ConfigError naming ``what`` when a rod's two points do not lie roughly along the
    image's vertical (:data:`MAX_ROD_LEAN_DEG` beyond the camera's roll): a rod lying down,
    or two mis-clicked points, gives no height scale."""
    (x0, y0), (x1, y1) = points_px
    lean = math.degrees(math.atan2(abs(x1 - x0), abs(y1 - y0)))
    limit = MAX_ROD_LEAN_DEG + abs(roll_deg)
    if not lean <= limit:
        raise ConfigError(f"{what}: the rod's points [{x0:g}, {y0:g}] and [{x1:g}, {y1:g}] "
                          f"lean {lean:.0f} deg from the image's vertical (at most "
                          f"{limit:g} deg): a scale rod stands upright; give its foot and "
                          f"its top")


@dataclasses.dataclass(frozen=True)
class ConeScaleObject:
    """``[[cones]] scale``: a vertical rod beside the cone (its foot and top [px] on the
    reference frame, its length [m]); ``sigma_px`` the picks' precision [px, each
    coordinate] and ``length_sigma_m`` the length's [m] (1 sigma)."""

    points_px: tuple[Point, Point]
    length_m: float
    sigma_px: float = 0.3
    length_sigma_m: float = 0.005

    def __post_init__(self):
        require(self.length_m > 0, "length_m", f"must be positive, got {self.length_m}")
        (x0, y0), (x1, y1) = self.points_px
        require(math.hypot(x1 - x0, y1 - y0) > 1.0, "points_px",
                f"the two points must be more than 1 px apart, got {self.points_px}")
        require(self.sigma_px >= 0 and self.length_sigma_m >= 0, "sigma_px",
                "sigma_px and length_sigma_m must not be negative")


@dataclasses.dataclass(frozen=True)
class GcpPoint:
    """One ground-control point: ``px`` on the reference frame, ``m`` = local x, y, z
    [m] (z up), an optional ``name`` for messages."""

    px: Point
    m: tuple[float, float, float]
    name: str = ""


@dataclasses.dataclass(frozen=True)
class GcpConfig:
    """``[camera.gcp]``: the points, the picks' precision ``sigma_px`` [px], the survey's
    ``sigma_m`` [m] (1 sigma), and ``distortion`` ("auto": k1, k2 fitted from 6 points
    on; "on", "off"). The pose is judged by a chi-square test of its residuals against
    these precisions; ``max_residual_px`` [px], where given, also caps the RMS
    reprojection residual."""

    points: tuple[GcpPoint, ...]
    sigma_px: float = 0.5
    sigma_m: float = 0.01
    max_residual_px: float | None = None
    distortion: str = "auto"

    def __post_init__(self):
        require(self.distortion in ("auto", "on", "off"), "distortion",
                f"must be 'auto', 'on' or 'off', got {self.distortion!r}")
        require(self.sigma_px > 0 and self.sigma_m >= 0, "sigma_px",
                "sigma_px must be positive and sigma_m not negative")
        require(self.max_residual_px is None or self.max_residual_px > 0, "max_residual_px",
                "must be positive")
        geometry.check_gcps(self.image_px, self.local_m, where="points", names=self.names)
        require(self.distortion != "on" or len(self.points) >= 6, "distortion",
                f"'on' needs at least 6 points, got {len(self.points)}")

    @property
    def image_px(self) -> np.ndarray:
        return np.array([p.px for p in self.points], float).reshape(-1, 2)

    @property
    def local_m(self) -> np.ndarray:
        return np.array([p.m for p in self.points], float).reshape(-1, 3)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.points)


# --------------------------------------------------------------------------- focal length

_EXIF_IFD = 0x8769
_FOCAL_LENGTH, _FP_XRES, _FP_UNIT, _PIXEL_X = 0x920A, 0xA20E, 0xA210, 0xA002
_UNIT_MM = {2: 25.4, 3: 10.0, 4: 1.0, 5: 1e-3}


def focal_px_from_exif(path: str | os.PathLike, width_px: int, *,
                       sensor_width_mm: float | None = None) -> tuple[float, str]:
    """The focal length [px] of a frame from its EXIF: FocalLength [mm] times the
    pixels per mm of the sensor, ``width_px / sensor_width_mm`` when the sensor's width
    is given, else FocalPlaneXResolution (per FocalPlaneResolutionUnit; scaled by
    width / PixelXDimension for a resized frame). Returns (focal_px, how it was found);
    ConfigError naming the key to add when EXIF lacks what is needed."""
    try:
        with Image.open(path) as img:
            ifd = img.getexif().get_ifd(_EXIF_IFD)
    except OSError as exc:
        raise ConfigError(f"cannot read the EXIF of {path}: {exc}") from None
    focal_mm = ifd.get(_FOCAL_LENGTH)
    name = os.path.basename(path)
    if focal_mm is None or not float(focal_mm) > 0:
        raise ConfigError(f"{name} has no EXIF FocalLength, which [[cones]] distance_m "
                          f"needs: add [camera] focal_px (the focal length in pixels: "
                          f"focal length [mm] x image width [px] / sensor width [mm])")
    focal_mm = float(focal_mm)
    if sensor_width_mm is not None:
        return (focal_mm * width_px / sensor_width_mm,
                f"EXIF FocalLength {focal_mm:g} mm, [camera] sensor_width_mm")
    xres, unit = ifd.get(_FP_XRES), ifd.get(_FP_UNIT, 2)
    if xres is None or not float(xres) > 0 or unit not in _UNIT_MM:
        raise ConfigError(f"{name} has EXIF FocalLength ({focal_mm:g} mm) but no "
                          f"FocalPlaneXResolution: add [camera] sensor_width_mm (the "
                          f"sensor's width, from the camera's data sheet) or [camera] "
                          f"focal_px")
    px_per_mm = float(xres) / _UNIT_MM[unit]
    full_width = ifd.get(_PIXEL_X)
    if full_width and float(full_width) > 0:
        px_per_mm *= width_px / float(full_width)
    return focal_mm * px_per_mm, f"EXIF FocalLength {focal_mm:g} mm, FocalPlaneXResolution"


# --------------------------------------------------------------------------- the cones' scales


@dataclasses.dataclass(frozen=True, eq=False)
class ConeScales:
    """The scale of each cone (by name), the pose when GCPs were given, and one line per
    cone for the report (method, px/m and "up" at the cone, the ratio of H to the naive
    single-scale H on the reference frame, the scale's own error)."""

    by_cone: dict[str, geometry.ConeScale]
    pose: geometry.PoseFit | None
    report: tuple[str, ...]
    summary: dict


def _reference_row(cone) -> np.ndarray:
    return np.array([*cone.top_px, *cone.left_base_px, *cone.right_base_px,
                     *cone.left_base_px, *cone.right_base_px], float)


def _inside(what: str, points, size_px) -> None:
    w, h = size_px
    for x, y in points:
        if not (0 <= x <= w - 1 and 0 <= y <= h - 1):
            raise ConfigError(f"{what} = [{x}, {y}] lies outside the reference frame "
                              f"({w}x{h} px); give the point in the reference frame's "
                              f"pixels")


def cone_scales(site: TimelapseSite, size_px: tuple[int, int],
                reference_path: str | os.PathLike | None = None) -> ConeScales:
    """Each cone's :class:`~dirtcone.timelapse.geometry.ConeScale` (see the module
    docstring), given the reference frame's size (width, height) [px] and file (for
    EXIF). Where a cone has several sources their reference H must agree within
    :data:`AGREEMENT_SIGMAS` combined standard errors (else ConfigError naming both);
    the one with the smallest error is used."""
    cam = site.camera
    where = site.source.name if site.source is not None else "site.toml"
    principal = ((size_px[0] - 1) / 2.0, (size_px[1] - 1) / 2.0)
    single = geometry.rod_scale(cam.scale.points_px, cam.scale.length_m,
                                sigma_px=cam.scale.sigma_px,
                                length_sigma_m=cam.scale.length_sigma_m, along_rod=False)
    focal = None

    def focal_px() -> tuple[float, str]:
        nonlocal focal
        if focal is None:
            if cam.focal_px is not None:
                focal = (cam.focal_px, "[camera] focal_px")
            elif reference_path is None:
                raise ConfigError(f"{where}: add [camera] focal_px (no frame to read "
                                  f"EXIF from)")
            else:
                focal = focal_px_from_exif(reference_path, size_px[0],
                                           sensor_width_mm=cam.sensor_width_mm)
            check_focal_px(focal[0], size_px[0], f"{where} {focal[1]}")
        return focal

    pose = None
    if cam.gcp is not None:
        f, _ = focal_px()
        g = cam.gcp
        pose = geometry.fit_pose(g.image_px, g.local_m, focal_px=f, principal_px=principal,
                                 size_px=size_px, sigma_px=g.sigma_px, sigma_m=g.sigma_m,
                                 max_residual_px=g.max_residual_px,
                                 distortion=None if g.distortion == "auto"
                                 else g.distortion == "on",
                                 where=f"{where} [camera.gcp]", names=g.names)
        log.info("camera pose from %d GCPs: %.2f px RMS, tilt %.1f deg",
                 len(g.points), pose.rms_residual_px, pose.camera.tilt_deg())
    by_cone, lines, summary = {}, [], {}
    for cone in site.cones:
        label = f"{where} [[cones]] {cone.name!r}"
        candidates: list[tuple[str, geometry.ConeScale]] = []
        if cone.scale is not None:
            _inside(f"{label} scale.points_px", cone.scale.points_px, size_px)
            check_rod_direction(cone.scale.points_px, cam.roll_deg,
                                f"{label} scale.points_px")
            camera = None
            if pose is None and cam.tilt_deg is not None:  # the rod: the ice level
                try:
                    f, _ = focal_px()
                except ConfigError:  # no focal length: the rod alone (first order)
                    f = None
                if f is not None:
                    camera = {"focal_px": f, "principal_px": principal,
                              "tilt_deg": cam.tilt_deg, "roll_deg": cam.roll_deg,
                              "focal_sigma_px": cam.focal_sigma_fraction * f,
                              "tilt_sigma_deg": cam.tilt_sigma_deg,
                              "roll_sigma_deg": cam.roll_sigma_deg}
            candidates.append(("scale", geometry.rod_scale(
                cone.scale.points_px, cone.scale.length_m, sigma_px=cone.scale.sigma_px,
                length_sigma_m=cone.scale.length_sigma_m, along_rod=True, camera=camera,
                pose=pose)))
        if cone.distance_m is not None and pose is not None:
            candidates.append(("distance", geometry.distance_scale(
                distance_m=cone.distance_m, distance_sigma_m=cone.distance_sigma_m,
                pose=pose)))
        elif cone.distance_m is not None:
            if cam.tilt_deg is None:
                raise ConfigError(f"{label}: distance_m needs the camera's tilt: add "
                                  f"[camera] tilt_deg (degrees below the horizontal, e.g. "
                                  f"from an inclinometer on the camera's back)")
            f, _ = focal_px()
            candidates.append(("distance", geometry.distance_scale(
                focal_px=f, principal_px=principal, tilt_deg=cam.tilt_deg,
                roll_deg=cam.roll_deg, distance_m=cone.distance_m,
                focal_sigma_px=cam.focal_sigma_fraction * f, tilt_sigma_deg=cam.tilt_sigma_deg,
                roll_sigma_deg=cam.roll_sigma_deg, distance_sigma_m=cone.distance_sigma_m)))
        if pose is not None:
            candidates.append(("pose", geometry.pose_scale(
                pose, ground_z_m=cone.ground_z_m, ground_z_sigma_m=cone.ground_z_sigma_m)))
        if cone.px_per_m is not None:  # a known image scale at this cone, along y
            length_m = cam.scale.distance_px / cone.px_per_m
            candidates.append(("px_per_m", geometry.rod_scale(
                cam.scale.points_px, length_m, sigma_px=cam.scale.sigma_px,
                length_sigma_m=cam.scale.length_sigma_m * length_m / cam.scale.length_m,
                along_rod=False)))
        if not candidates:
            candidates.append(("single", single))
        row = _reference_row(cone)
        results = []
        for key, scale in candidates:
            m = geometry.propagate(scale, row, 0.0, include_scale=True)
            if not (math.isfinite(m.H_m) and m.H_m > 0):
                raise ConfigError(f"{label}: the {key} scale gives no positive H on the "
                                  f"reference frame ({m.H_m:.3g} m): check its keys")
            lo, hi = H_RANGE_M
            if not lo <= m.H_m <= hi:
                raise ConfigError(f"{label}: {_source(key)} gives H = {m.H_m:.4g} m on the "
                                  f"reference frame, outside {lo:g}-{hi:g} m: check its "
                                  f"keys (metres, pixels) and the cone's points")
            if not (math.isfinite(m.H_sigma_m) and m.H_sigma_m >= 0):
                # (a NaN sigma defeats every comparison: it is refused, never passed)
                raise ConfigError(f"{label}: {_source(key)} gives H = {m.H_m:.3f} m with no "
                                  f"finite error ({m.H_sigma_m}): its points or keys are "
                                  f"degenerate (two points level, a zero length); check them")
            results.append((key, scale, m))
        for i, (k1, _, m1) in enumerate(results):
            for k2, _, m2 in results[i + 1:]:
                sigma = math.hypot(m1.H_sigma_m, m2.H_sigma_m)
                if not (abs(m1.H_m - m2.H_m) <= AGREEMENT_SIGMAS * sigma):
                    raise ConfigError(
                        f"{label}: two scale sources disagree: {_source(k1)} gives H = "
                        f"{m1.H_m:.3f} +- {m1.H_sigma_m:.3f} m on the reference frame, "
                        f"{_source(k2)} gives {m2.H_m:.3f} +- {m2.H_sigma_m:.3f} m (more "
                        f"than {AGREEMENT_SIGMAS:g} combined sigmas apart): check both, "
                        f"or remove the wrong one")
        key, scale, m = min(results, key=lambda r: r[2].H_sigma_m)
        by_cone[cone.name] = scale
        naive = single.measure(row)[0]
        px_per_m, up = scale.local_scale(cone.left_base_px, cone.right_base_px)
        ratio = m.H_m / naive
        lean = math.degrees(math.atan2(up[0], -up[1]))
        summary[cone.name] = {"scale_method": key, "px_per_m": round(px_per_m, 3),
                              "vertical_lean_deg": round(lean, 2),
                              "ratio_to_single_scale": round(ratio, 4),
                              "scale_sigma_m_at_reference_H": round(m.H_sigma_m, 5)}
        lines.append(f"cone {cone.name}: scale {key} ({scale.note}); {px_per_m:.1f} px/m, "
                     f"vertical {lean:+.1f} deg from the image's y axis; H on the reference "
                     f"frame {m.H_m:.3f} +- {m.H_sigma_m:.3f} m (scale only), "
                     f"{ratio:.3f} x the single scale's")
    for line in lines:
        log.info(line)
    return ConeScales(by_cone, pose, tuple(lines), summary)


def _source(key: str) -> str:
    return {"scale": "its scale (rod)", "distance": "distance_m",
            "pose": "the camera pose of [camera.gcp]", "single": "[camera.scale]",
            "px_per_m": "its px_per_m"}[key]


def assumption_note(scales: ConeScales) -> str | None:
    """The report's caveat when a cone uses the single scale."""
    singles = [n for n, s in scales.by_cone.items() if s.method == "single"]
    if not singles:
        return None
    return (f"cone(s) {', '.join(singles)}: one px/m from [camera.scale], which assumes "
            f"every cone is at the scale object's distance from a level camera; give "
            f"[[cones]] scale, distance_m or [camera.gcp] for a scale per cone")


def measure_row(scale: geometry.ConeScale, top_px, left_px, right_px, ref_left_px,
                ref_right_px, *, fb_errors_px=(math.nan,) * 3, residual_px: float = 0.0,
                static_points_px=None, cache: dict | None = None,
                point_sigmas_px=(math.nan,) * 3) -> geometry.Measurement:
    """One cone's H, z_ice and their errors on one frame, from its tracked points
    [reference px], their forward-backward errors (top, left, right) [px] (the points'
    precision, :func:`~dirtcone.timelapse.geometry.point_sigma_px`), the frame's
    stabilisation residual [px] with the static points it was measured on
    (:func:`~dirtcone.timelapse.geometry.stabilization_sigma_px`, at the cone's base),
    and the scale's own uncertainty. The reference points get the default precision.
    ``point_sigmas_px`` (top, left, right) [px]: a point's own precision where its
    method measures one (the outline's top), used instead of its forward-backward error.
    (The track job passes the stabiliser's patch centres as ``static_points_px``, and
    one ``cache`` dict per cone: see :func:`~dirtcone.timelapse.geometry.propagate`.)"""
    sig_pt = [max(geometry.DEFAULT_POINT_SIGMA_PX, own) if math.isfinite(own)
              else geometry.point_sigma_px(e)
              for e, own in zip(fb_errors_px, point_sigmas_px, strict=True)]
    sig_ref = geometry.DEFAULT_POINT_SIGMA_PX
    at = 0.5 * (np.asarray(left_px, float) + np.asarray(right_px, float))
    stab = (geometry.stabilization_sigma_px(residual_px, static_points_px=static_points_px,
                                            at_px=at) if np.all(np.isfinite(at)) else 0.0)
    pts = [*top_px, *left_px, *right_px, *ref_left_px, *ref_right_px]
    sigmas = np.repeat([*sig_pt, sig_ref, sig_ref], 2)
    return geometry.propagate(scale, pts, sigmas, stab_sigma_px=stab, cache=cache)
