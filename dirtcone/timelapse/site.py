"""The time-lapse part of a site file: ``[camera]``, ``[camera.scale]`` and ``[[cones]]``.

The same site file also holds the tables of other parts of dirtcone (``[site]``,
``[weather]``, ``[model]`` ...); :func:`load_timelapse_site` reads only the three tables
named here and validates them strictly (unknown keys, types, ranges).

Coordinates are pixels of the reference frame, ``x`` to the right and ``y`` down, with
the origin at the top-left corner of the top-left pixel's centre (OpenCV's convention).
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import os
from pathlib import Path

import numpy as np

from dirtcone.config import check_timezone, from_mapping, load_toml, require
from dirtcone.errors import ConfigError, InputNotFoundError
from dirtcone.timelapse.options import ProcessOptions
from dirtcone.timelapse.scales import ConeScaleObject, GcpConfig

Point = tuple[float, float]

#: the distances from the lens to a cone accepted [m]
DISTANCE_RANGE_M = (0.5, 100.0)
#: the largest camera tilt accepted [deg, either way from the horizontal]
MAX_TILT_DEG = 60.0

#: Names of the three tracked points of a cone, in the order the CSV files use.
POINT_NAMES: tuple[str, ...] = ("top", "left_base", "right_base")


@dataclasses.dataclass(frozen=True)
class ScaleConfig:
    """A known length in the scene: two points [px] on the reference frame and their
    distance [m] (e.g. the two ends of a 1.5 m rod).

    ``check_static = true`` says the scale object stands still (on rock, or a stake
    fixed deep in the ice body): both points are then tracked after stabilisation, and
    their apparent motion, which only a camera translation can cause, is reported; a
    frame where it exceeds ``max_near_field_shift_m`` gets z_ice = NaN and a flag.
    """

    points_px: tuple[Point, Point]
    length_m: float
    check_static: bool = False
    max_near_field_shift_m: float = 0.01
    #: the points' precision [px, each coordinate] and the length's [m] (1 sigma)
    sigma_px: float = 0.3
    length_sigma_m: float = 0.005

    def __post_init__(self):
        require(self.length_m > 0.0, "length_m", f"must be positive, got {self.length_m}")
        require(self.sigma_px >= 0 and self.length_sigma_m >= 0, "sigma_px",
                "sigma_px and length_sigma_m must not be negative")
        require(self.distance_px > 1.0, "points_px",
                f"the two points must be more than 1 px apart, got {self.points_px}")
        require(self.max_near_field_shift_m > 0, "max_near_field_shift_m",
                f"must be positive, got {self.max_near_field_shift_m}")

    @property
    def distance_px(self) -> float:
        (x0, y0), (x1, y1) = self.points_px
        return math.hypot(x1 - x0, y1 - y0)

    @property
    def px_per_m(self) -> float:
        """Image scale at the scale object [px/m]."""
        return self.distance_px / self.length_m


@dataclasses.dataclass(frozen=True)
class CameraConfig:
    """``[camera]``: where the frames are and how to read their times.

    ``timestamp`` is ``"exif"`` (EXIF DateTimeOriginal, local time in ``timezone``) or a
    :func:`time.strptime` pattern applied to the file name without its suffix, e.g.
    ``"IMG_%Y%m%d_%H%M%S"``, or to the whole name when the pattern ends in an extension
    (``"CONE_%Y%m%d_%H%M%S.jpg"``). ``static_mask`` is a list of polygons [px] on the reference
    frame that cover only the static scene (rock, mountains); when empty, the part of the
    frame above the highest cone is used (see :func:`default_static_mask`). ``picks``: a
    CSV of manual picks (``frame,cone,point,x_px,y_px``, relative to the site file) that
    seed, override (``picks_mode = "override"``) or validate (``"validate"``) the tracker.
    """

    frames: str
    #: ``[camera.scale]``; tracking needs it (H and z_ice in metres), stabilisation does not
    scale: ScaleConfig | None = None
    timestamp: str = "exif"
    timezone: str = "UTC"
    reference_frame: str | None = None
    static_mask: tuple[tuple[Point, ...], ...] = ()
    expected_interval_s: float | None = None
    picks: str | None = None
    picks_mode: str = "override"
    #: ``[camera.processing]``: the stabilisation, tracking and frame-check options
    processing: ProcessOptions = dataclasses.field(default_factory=ProcessOptions)
    #: the camera's geometry (dirtcone.timelapse.scales): focal length [px] (else EXIF,
    #: with ``sensor_width_mm``), its 1-sigma fraction, tilt below the horizontal and
    #: roll [deg] with their 1 sigma, and ``[camera.gcp]`` ground-control points
    focal_px: float | None = None
    sensor_width_mm: float | None = None
    focal_sigma_fraction: float = 0.01
    tilt_deg: float | None = None
    tilt_sigma_deg: float = 1.0
    roll_deg: float = 0.0
    roll_sigma_deg: float = 1.0
    gcp: GcpConfig | None = None

    def __post_init__(self):
        require(self.picks_mode in ("override", "validate"), "picks_mode",
                f"must be 'override' or 'validate', got {self.picks_mode!r}")
        check_timezone(self.timezone)
        require(self.timestamp == "exif" or "%" in self.timestamp, "timestamp",
                f"must be 'exif' or a strptime pattern with % fields, got {self.timestamp!r}")
        for i, polygon in enumerate(self.static_mask):
            require(len(polygon) >= 3, f"static_mask[{i}]",
                    f"a polygon needs at least 3 points, got {len(polygon)}")
        require(self.expected_interval_s is None or self.expected_interval_s > 0,
                "expected_interval_s", f"must be positive, got {self.expected_interval_s}")
        for key in ("focal_px", "sensor_width_mm"):
            value = getattr(self, key)
            require(value is None or value > 0, key, f"must be positive, got {value}")
        require(self.tilt_deg is None or abs(self.tilt_deg) <= MAX_TILT_DEG, "tilt_deg",
                f"must lie between -{MAX_TILT_DEG:g} and {MAX_TILT_DEG:g} degrees (below "
                f"the horizontal; a camera that looks steeper than that sees no cone's "
                f"profile), got {self.tilt_deg}")
        require(min(self.focal_sigma_fraction, self.tilt_sigma_deg, self.roll_sigma_deg) >= 0,
                "focal_sigma_fraction", "the sigmas must not be negative")


@dataclasses.dataclass(frozen=True)
class ConeConfig:
    """``[[cones]]``: a cone's name and its three points [px] on the reference frame;
    optionally its own scale (dirtcone.timelapse.scales): ``scale`` (a vertical rod
    beside it), ``distance_m`` from the lens [m] with its 1 sigma, and, with
    ``[camera.gcp]``, the ice surface's height at the cone in the GCPs' frame [m]; or,
    simplest, ``px_per_m``: the image scale at this cone when it differs from
    ``[camera.scale]``'s (a cone nearer or farther than the scale object) [px/m]."""

    name: str
    top_px: Point
    left_base_px: Point
    right_base_px: Point
    scale: ConeScaleObject | None = None
    distance_m: float | None = None
    distance_sigma_m: float = 0.05
    ground_z_m: float = 0.0
    ground_z_sigma_m: float = 0.05
    px_per_m: float | None = None

    def __post_init__(self):
        lo, hi = DISTANCE_RANGE_M
        require(self.distance_m is None or lo <= self.distance_m <= hi, "distance_m",
                f"must lie between {lo:g} and {hi:g} m (the distance from the lens to the "
                f"cone's base, in metres; a time-lapse camera sees a dirt cone from a few "
                f"metres), got {self.distance_m}")
        require(self.distance_m is None or self.distance_sigma_m <= self.distance_m / 2,
                "distance_sigma_m", f"must be at most half of distance_m "
                f"({self.distance_m} m; a 1-sigma in metres), got {self.distance_sigma_m}")
        require(self.distance_sigma_m >= 0 and self.ground_z_sigma_m >= 0, "distance_sigma_m",
                "distance_sigma_m and ground_z_sigma_m must not be negative")
        require(bool(self.name.strip()), "name", "must not be empty")
        require(self.px_per_m is None or self.px_per_m > 0, "px_per_m",
                f"must be a positive scale [px/m], got {self.px_per_m}")
        require(self.px_per_m is None or (self.scale is None and self.distance_m is None),
                "px_per_m", "give one scale source for a cone: px_per_m, or scale / "
                "distance_m (the camera model), not both")
        require(self.left_base_px[0] < self.right_base_px[0], "left_base_px",
                "the left base point must lie left of the right base point (smaller x)")
        # the base line may slope (perspective, a sloping glacier, a camera with roll):
        # the top must lie above it where the top is
        (x0, y0), (x1, y1) = self.left_base_px, self.right_base_px
        base_at_top = y0 + (y1 - y0) * (self.top_px[0] - x0) / (x1 - x0)
        require(self.top_px[1] < base_at_top, "top_px",
                f"the top must lie above the base line (smaller y than the line through "
                f"the two base points at the top's x), got top y = {self.top_px[1]}, the "
                f"base line there at y = {base_at_top:.2f} (base y = {self.left_base_px[1]}, "
                f"{self.right_base_px[1]})")

    def points(self) -> dict[str, Point]:
        return {"top": self.top_px, "left_base": self.left_base_px,
                "right_base": self.right_base_px}


@dataclasses.dataclass(frozen=True)
class TimelapseSite:
    """The time-lapse tables of a site file, with the folder the paths are relative to."""

    camera: CameraConfig
    cones: tuple[ConeConfig, ...]
    base_dir: Path
    source: Path | None = None

    @property
    def frames_dir(self) -> Path:
        # realpath, not resolve(): a link loop is reported by the reader, not raised here
        return Path(os.path.realpath(self.base_dir / self.camera.frames))

    @property
    def picks_path(self) -> Path | None:
        """The ``[camera] picks`` file, resolved against the site file's folder."""
        return None if self.camera.picks is None else \
            Path(os.path.realpath(self.base_dir / self.camera.picks))


#: sub-tables of a ``[[cones]]`` entry that other parts of dirtcone read (not validated here)
OTHER_AREAS_CONE_KEYS = ("model",)


def _did_you_mean(data, name: str, spelled: str) -> str:
    """``"; did you mean [camera] instead of [cameras]?"`` when a top-level table of the
    file is a near miss of ``name``, else ``""``."""
    close = difflib.get_close_matches(name, [k for k in data if k != name], n=1, cutoff=0.75)
    return f"; did you mean {spelled} instead of [{close[0]}]?" if close else ""


def load_timelapse_site(path: str | os.PathLike, *, require_cones: bool = True
                        ) -> TimelapseSite:
    """Read ``[camera]``, ``[camera.scale]`` and ``[[cones]]`` from a site file
    (``require_cones=False`` for stabilisation alone, which needs no cone)."""
    path = Path(path)
    data = load_toml(path)
    return timelapse_site_from_mapping(data, base_dir=path.parent, where=path.name,
                                       source=path, require_cones=require_cones)


def timelapse_site_from_mapping(data, *, base_dir: str | os.PathLike = ".",
                                where: str = "site.toml", source=None,
                                require_cones: bool = True) -> TimelapseSite:
    """Build a :class:`TimelapseSite` from a parsed site file (other tables ignored)."""
    hint = _did_you_mean(data, "camera", "[camera]")
    if "camera" not in data:
        raise ConfigError(f"{where}: missing table [camera] (with frames, timestamp, "
                          f"[camera.scale]){hint}")
    if hint and "frames" not in data["camera"]:  # e.g. [cameras] beside [camera.scale]
        raise ConfigError(f"{where} [camera]: missing required key 'frames'{hint}")
    camera = from_mapping(CameraConfig, data["camera"], where=f"{where} [camera]")
    if require_cones and camera.scale is None:
        raise ConfigError(f"{where}: missing table [camera.scale] (points_px, the two ends "
                          f"of an object of known length on the reference frame, and "
                          f"length_m): tracking needs it for H and z_ice in metres "
                          f"(stabilisation alone does not)")
    cones_data = data.get("cones", [])
    if not isinstance(cones_data, list) or (require_cones and not cones_data):
        raise ConfigError(f"{where}: needs at least one [[cones]] table with name, top_px, "
                          f"left_base_px and right_base_px"
                          f"{_did_you_mean(data, 'cones', '[[cones]]')}")
    # a combined site file (docs/pipeline.md) keeps each cone's model inputs in a
    # [cones.model] sub-table: not the tracker's, and checked by the pipeline's loader
    cones = tuple(from_mapping(ConeConfig, {k: v for k, v in c.items() if k not in
                                            OTHER_AREAS_CONE_KEYS},
                               where=f"{where} [[cones]] #{i + 1}")
                  for i, c in enumerate(cones_data))
    names = [c.name for c in cones]
    duplicated = sorted({n for n in names if names.count(n) > 1})
    if duplicated:
        raise ConfigError(f"{where} [[cones]]: cone names must be unique, repeated: "
                          f"{', '.join(duplicated)}")
    check_windows_apart(cones, where=f"{where} [[cones]]")
    site = TimelapseSite(camera=camera, cones=cones, base_dir=Path(base_dir),
                         source=None if source is None else Path(source))
    if not site.frames_dir.is_dir():
        raise InputNotFoundError(f"{where} [camera] frames folder", site.frames_dir)
    return site


def measuring_window(cone: ConeConfig) -> tuple[float, float, float, float]:
    """The part of the reference frame [px] (x0, y0, x1, y1) where a cone is measured: its
    three points' box grown by half its base width on every side (the outline's and the
    silhouette's windows lie within it on the reference frame)."""
    pts = np.array([cone.top_px, cone.left_base_px, cone.right_base_px], float)
    grow = 0.5 * abs(cone.right_base_px[0] - cone.left_base_px[0])
    (x0, y0), (x1, y1) = pts.min(axis=0) - grow, pts.max(axis=0) + grow
    return float(x0), float(y0), float(x1), float(y1)


def check_windows_apart(cones, *, where: str = "[[cones]]") -> None:
    """Refuse cones whose measuring windows (:func:`measuring_window`) overlap: each
    cone would see the other's pile in its own window, and neither outline could be
    told apart; the message names both."""
    boxes = [(c.name, measuring_window(c)) for c in cones]
    for i, (a, (ax0, ay0, ax1, ay1)) in enumerate(boxes):
        for b, (bx0, by0, bx1, by1) in boxes[i + 1:]:
            if ax0 < bx1 and bx0 < ax1 and ay0 < by1 and by0 < ay1:
                raise ConfigError(
                    f"{where}: the cones {a!r} and {b!r} are too close to be measured "
                    f"apart: their windows (each cone's points grown by half its base "
                    f"width) overlap on the reference frame ({a!r}: x {ax0:.0f}-{ax1:.0f}, "
                    f"y {ay0:.0f}-{ay1:.0f} px; {b!r}: x {bx0:.0f}-{bx1:.0f}, y "
                    f"{by0:.0f}-{by1:.0f} px); check their points, or track one of them "
                    f"from another camera")
