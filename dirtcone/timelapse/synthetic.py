"""A synthetic time-lapse camera with ground truth, for the sample site and the tests.

The scene, in the reference frame's pixel coordinates: sky, a textured mountain ridge
and rock band (static), ice that lowers by ``z_ice`` (its texture slides down), one or
more dirt cones whose top and base follow GIVEN arrays ``H_m[t, cone]`` and
``z_ice_m[t]`` (this module knows nothing of how a cone grows: the caller supplies the
arrays), and a static scale rod of known length. Each frame is the scene seen by a
camera that rotates a little (slow tilt drift, jitter, a sudden step when a pole
settles: ``frame = K R K^-1 scene``), under a daylight cycle (exposure, moving cloud
shadows, the cone's shadow and shading turning with the sun), with night frames, haze,
rain drops, sensor noise and JPEG compression, plus deliberately bad frames (blurred,
foggy, over-exposed, truncated, corrupt, a changed size) whose expected flag is in
the truth CSV.

A field scene (``SceneSpec(field=FieldOptions(...))``, :class:`FieldRenderer`) draws
instead piles whose outlines the caller gives per frame (a flat-topped trapezoid that
sharpens into a cone: ``height_m``, ``base_half_width_m``, ``top_half_width_m``), over
real or procedural ice, with gravel, sun-side shading, cast shadows, dusk light, drops
on the lens, fog, snow and an occluder as switches (see :class:`FieldOptions`). The
outlines come from the caller, not from the cone model: this module stays below
``model`` in the layering (``dirtcone.model.outline.pile_outline`` computes them, and
``dirtcone synth-scene --field`` and ``pipeline`` wire the two), so the renderer can
draw any outline, also one the model would not make.

Everything is drawn from one seed, so the output is deterministic.
"""

from __future__ import annotations

import csv
import dataclasses
import datetime as dt
import math
import os
from pathlib import Path

import cv2
import numpy as np

from dirtcone.config import require
from dirtcone.errors import ConfigError
from dirtcone.io import atomic_path, atomic_write
from dirtcone.provenance import csv_header_lines, provenance
from dirtcone.timelapse import geometry
from dirtcone.timelapse.stabilize import MATRIX_COLUMNS, apply_matrix

#: Image scale of the paper's field site at 4608 px width [px/m] (1.5 m rod ~ 1100 px).
SITE_PX_PER_M_AT_4608 = 733.0


@dataclasses.dataclass(frozen=True)
class SceneSpec:
    """What to render. Times are local (``timezone``); one frame every ``interval_h``
    hours from ``start``, except the hours outside ``[first_hour, last_hour]``.
    Frames at ``night_hours`` are taken but dark. ``bad_frames`` maps a frame index to
    a defect: ``blurred``, ``low_contrast``, ``over_exposed``, ``truncated``,
    ``unreadable``, ``size_changed``; ``rain_frames`` get drops (still good frames)."""

    width: int = 960
    height: int = 720
    n_frames: int = 48
    seed: int = 0
    start: str = "2019-06-07T04:00:00"
    timezone: str = "Europe/Paris"
    interval_h: float = 1.0
    first_hour: int = 4
    last_hour: int = 22
    night_hours: tuple[int, ...] = (4, 22)
    daylight: bool = True
    n_cones: int = 2
    cone_radius_m: float = 0.26
    px_per_m: float | None = None
    focal_px: float | None = None
    tilt_drift_deg_per_day: float = 0.06
    jitter_deg: float = 0.01
    step_frame: int | None = -1  # -1: the middle frame; None: no step
    step_deg: tuple[float, float, float] = (0.25, 0.15, 0.12)  # pitch, yaw, roll
    camera_sink_m_per_day: float = 0.0  # a camera TRANSLATION: the near field shifts
    rod_length_m: float = 1.5  # the static scale rod
    noise_sigma: float = 2.0
    jpeg_quality: int = 92
    haze_frames: tuple[int, ...] = ()
    rain_frames: tuple[int, ...] = ()
    bad_frames: tuple[tuple[int, str], ...] = ()
    field: FieldOptions | None = None  # a field-like scene (FieldRenderer)

    @property
    def scale_px_per_m(self) -> float:
        return self.px_per_m or SITE_PX_PER_M_AT_4608 * self.width / 4608.0

    @property
    def f_px(self) -> float:
        return self.focal_px or 1.1 * self.width


DEFECTS = ("blurred", "low_contrast", "over_exposed", "truncated", "unreadable",
           "size_changed")


def default_bad_frames(n_frames: int, night: list[bool] | None = None
                       ) -> tuple[tuple[int, str], ...]:
    """One of each defect, spread over the sequence: each on a day frame (``night[i]``
    false) after the first, moved to the nearest free day frame when its even spacing
    lands on a night frame or a taken one; a defect with no free frame is left out
    (short sequences)."""
    night = list(night) if night is not None else [False] * n_frames
    taken: set[int] = set()
    out = []
    for j, kind in enumerate(DEFECTS):
        want = round((j + 1.5) * n_frames / (len(DEFECTS) + 1))
        for step in range(n_frames):
            found = next((i for i in (want + step, want - step)
                          if 0 < i < n_frames and not night[i] and i not in taken), None)
            if found is not None:
                taken.add(found)
                out.append((found, kind))
                break
    return tuple(out)


def night_frames(spec: SceneSpec) -> list[bool]:
    """Which of the spec's frames are taken at night (rendered dark)."""
    return [t.hour in spec.night_hours and spec.daylight for t in frame_times(spec)]


def frame_times(spec: SceneSpec) -> list[dt.datetime]:
    """Local (naive) times of the frames: every interval, within the daily hours."""
    t = dt.datetime.fromisoformat(spec.start)
    out = []
    while len(out) < spec.n_frames:
        if spec.first_hour <= t.hour + t.minute / 60 <= spec.last_hour:
            out.append(t)
        t += dt.timedelta(hours=spec.interval_h)
    return out


def _noise_texture(rng, shape, octaves, base_px, persistence=0.55) -> np.ndarray:
    """Multi-octave value noise in [-1, 1] (smooth random fields resized and summed)."""
    h, w = shape
    acc = np.zeros((h, w), np.float32)
    amp, cell, norm = 1.0, float(base_px), 0.0
    for _ in range(octaves):
        gh, gw = max(2, int(h / cell) + 2), max(2, int(w / cell) + 2)
        grid = rng.standard_normal((gh, gw)).astype(np.float32)
        acc += amp * cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)
        norm += amp
        amp *= persistence
        cell /= 2.0
        if cell < 1.0:
            break
    acc /= norm
    return np.clip(acc / (3 * acc.std() + 1e-6), -1, 1)


def rotation_homography(pitch_deg, yaw_deg, roll_deg, f_px, cx, cy) -> np.ndarray:
    """K R K^-1 for a camera rotation [deg] (maps reference pixels to frame pixels)."""
    p, y, r = np.radians([pitch_deg, yaw_deg, roll_deg])
    rx = np.array([[1, 0, 0], [0, math.cos(p), -math.sin(p)], [0, math.sin(p), math.cos(p)]])
    ry = np.array([[math.cos(y), 0, math.sin(y)], [0, 1, 0], [-math.sin(y), 0, math.cos(y)]])
    rz = np.array([[math.cos(r), -math.sin(r), 0], [math.sin(r), math.cos(r), 0], [0, 0, 1]])
    k = np.array([[f_px, 0, cx], [0, f_px, cy], [0, 0, 1.0]])
    h = k @ rz @ ry @ rx @ np.linalg.inv(k)
    return h / h[2, 2]


@dataclasses.dataclass(frozen=True)
class ConeLayout:
    name: str
    cx_px: float
    base_y_px: float
    radius_px: float


class SceneRenderer:
    """Renders frames of one scene (built once; ``render`` is called per frame)."""

    def __init__(self, spec: SceneSpec):
        self.spec = spec
        w, h = spec.width, spec.height
        rng = np.random.default_rng(spec.seed)
        self.margin = m = int(0.06 * max(w, h)) + 8
        self.cw, self.ch = w + 2 * m, h + 2 * m
        yy, xx = np.mgrid[0:self.ch, 0:self.cw].astype(np.float32)
        xs = xx[0] - m
        ridge = (0.30 * h + 0.06 * h * _noise_texture(rng, (1, self.cw), 5, 0.25 * w)[0]
                 + 0.04 * h * np.sin(2 * np.pi * xs / w * 1.3))
        self.ice_top = 0.48 * h
        y_ref = yy - m
        sky = 200 - 40 * (y_ref / h) + 4 * _noise_texture(rng, (self.ch, self.cw), 3, 0.3 * w)
        rock = (105 + 55 * _noise_texture(rng, (self.ch, self.cw), 7, 0.08 * w)
                + 25 * _noise_texture(rng, (self.ch, self.cw), 4, 0.01 * w)
                + 14 * _noise_texture(rng, (self.ch, self.cw), 2, 3.0))
        snow = _noise_texture(rng, (self.ch, self.cw), 4, 0.05 * w) > 0.35
        rock = np.where(snow, 215 + 10 * _noise_texture(rng, (self.ch, self.cw), 3, 0.02 * w),
                        rock)
        is_sky = y_ref < ridge[None, :]
        self.background = np.where(is_sky, sky, rock).astype(np.float32)
        self.static = (y_ref < self.ice_top).astype(np.float32)
        # Ice: a tall texture, its own height plus room to slide down.
        self.ice_tex = (190 + 22 * _noise_texture(rng, (self.ch * 2, self.cw), 6, 0.04 * w)
                        + 10 * _noise_texture(rng, (self.ch * 2, self.cw), 3, 0.006 * w)
                        + 6 * _noise_texture(rng, (self.ch * 2, self.cw), 2, 3.0))
        self.ice_tex = self.ice_tex.astype(np.float32)
        self.gravel = (70 + 28 * _noise_texture(rng, (self.ch, self.cw), 6, 0.012 * w)
                       + 12 * _noise_texture(rng, (self.ch, self.cw), 2, 2.5)).astype(np.float32)
        self.cloud = _noise_texture(rng, (64, 256), 3, 16)
        self.tint = np.ones((self.ch, self.cw, 3), np.float32)
        self.tint[..., 0] = np.where(y_ref < self.ice_top, 1.0, 1.06)  # OpenCV order: BGR
        self.tint[..., 2] = np.where(y_ref < self.ice_top, 1.03, 0.95)
        s = spec.scale_px_per_m
        r = spec.cone_radius_m * s
        self.cones = tuple(
            ConeLayout(name=f"cone-{i + 1}", cx_px=w * (i + 1) / (spec.n_cones + 1),
                       base_y_px=0.80 * h - 0.03 * h * (i % 2), radius_px=r)
            for i in range(spec.n_cones))
        rod_x = 0.93 * w if spec.n_cones > 1 else 0.8 * w
        rod_bottom = 0.95 * h
        self.scale_points = ((rod_x, rod_bottom), (rod_x, rod_bottom - spec.rod_length_m * s))
        self.rod_width = max(3.0, 0.004 * w)

    def cone_points(self, layout: ConeLayout, height_m: float, lowering_m: float):
        """Top, left-base and right-base [reference px] for a height and ice lowering."""
        s = self.spec.scale_px_per_m
        base_y = layout.base_y_px + lowering_m * s
        return ((layout.cx_px, base_y - height_m * s), (layout.cx_px - layout.radius_px, base_y),
                (layout.cx_px + layout.radius_px, base_y))

    def _sun(self, hour: float) -> tuple[float, float]:
        """Sun height factor in [0, 1] and its side (-1 morning .. +1 evening)."""
        if not self.spec.daylight:
            return 0.8, 0.3
        elevation = max(0.0, math.sin(math.pi * (hour - 4.5) / 17.0))
        return elevation, math.cos(math.pi * (hour - 4.5) / 17.0) * -1.0

    def scene(self, hour: float, heights_m, lowering_m: float, day_phase: float,
              near_shift_px: float = 0.0) -> np.ndarray:
        """Grey scene (canvas, reference coordinates + margin) before the camera.

        ``near_shift_px``: apparent upward shift of the near field (ice, cones, rod) that
        a camera sinking by a small distance causes; the far static scene stays put."""
        spec, m = self.spec, self.margin
        s = spec.scale_px_per_m
        shift = lowering_m * s
        ice = cv2.warpAffine(self.ice_tex, np.float32([[1, 0, 0], [0, 1, spec.height - shift]]),
                             (self.cw, self.ch), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                             borderMode=cv2.BORDER_REFLECT)
        img = self.static * self.background + (1 - self.static) * ice
        sun, side = self._sun(hour)
        for layout, h_m in zip(self.cones, heights_m, strict=True):
            (tx, ty), (lx, by), (rx, _) = self.cone_points(layout, h_m, lowering_m)
            tx, ty, lx, rx, by = tx + m, ty + m, lx + m, rx + m, by + m
            if sun > 0.05:  # the cone's shadow on the ice, turning with the sun
                tip = (tx + side * 1.6 * h_m * s + 0.5 * layout.radius_px * side,
                       by - 0.35 * h_m * s)
                shadow = np.zeros((self.ch, self.cw), np.float32)
                pts = np.round(np.array([[lx, by], [rx, by], tip]) * 16).astype(np.int32)
                cv2.fillPoly(shadow, [pts], 1.0, lineType=cv2.LINE_AA, shift=4)
                shadow = cv2.GaussianBlur(shadow, (0, 0), 1.5)
                img *= 1 - 0.25 * sun * shadow
            x0, x1 = int(lx) - 2, int(rx) + 3
            y0, y1 = int(ty) - 2, int(by) + 3
            yy, xx = np.mgrid[y0:y1, x0:x1].astype(np.float32)
            hgt = max(by - ty, 1e-3)
            # Signed distances [px] to the two flanks and the base (positive inside).
            nl = np.array([hgt, tx - lx]) / math.hypot(hgt, tx - lx)
            d_left = (xx - lx) * nl[0] + (yy - by) * nl[1]
            nr = np.array([-hgt, rx - tx]) / math.hypot(hgt, rx - tx)
            d_right = (xx - rx) * nr[0] + (yy - by) * nr[1]
            d_base = by - yy
            cover = np.clip(0.5 + np.minimum(np.minimum(d_left, d_right), d_base), 0, 1)
            v = np.clip((yy - ty) / hgt, 0, 1)
            # The gravel texture is stretched with the cone: its top stays at the top.
            map_y = (layout.base_y_px + m - 0.5 * s) + v * (0.5 * s)
            gravel = cv2.remap(self.gravel, xx, map_y.astype(np.float32), cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_REFLECT)
            shade = 1.0 + 0.12 * sun * side * np.sign(xx - tx)
            region = img[y0:y1, x0:x1]
            img[y0:y1, x0:x1] = region * (1 - cover) + gravel * shade * cover
        img = self._draw_rod(img)
        if spec.daylight:  # moving cloud shadows over the whole scene
            img *= self._cloud_shade(day_phase, sun)
            light = 0.45 + 0.55 * sun
            img *= light ** 0.35  # auto-exposure compensates most of the change
        return self._shift_near_field(img, near_shift_px)

    def _cloud_shade(self, day_phase: float, sun: float) -> np.ndarray:
        """The drifting clouds' shading factor (canvas size): 1 under a clear sky."""
        cloud = cv2.resize(np.roll(self.cloud, int(day_phase * 40), axis=1),
                           (self.cw, self.ch), interpolation=cv2.INTER_CUBIC)
        return 1 - 0.18 * sun * np.clip(cloud, 0, 1)

    def _shift_near_field(self, img: np.ndarray, near_shift_px: float) -> np.ndarray:
        """``img`` with its near field (where ``self.static`` is 0) moved up by
        ``near_shift_px``: the poles' melt-out tilting the camera's view of the ice."""
        if not near_shift_px:
            return img
        shifted = cv2.warpAffine(img, np.float32([[1, 0, 0], [0, 1, -near_shift_px]]),
                                 (self.cw, self.ch), flags=cv2.INTER_CUBIC,
                                 borderMode=cv2.BORDER_REFLECT)
        return self.static * img + (1 - self.static) * shifted

    def _draw_rod(self, img: np.ndarray) -> np.ndarray:
        """The static scale rod with white end markers, drawn on the canvas ``img``."""
        m = self.margin
        (rx0, ry0), (_, ry1) = self.scale_points
        rod = np.zeros((self.ch, self.cw), np.float32)
        pts = np.round(np.array([[rx0 - self.rod_width / 2 + m, ry1 + m],
                                 [rx0 + self.rod_width / 2 + m, ry1 + m],
                                 [rx0 + self.rod_width / 2 + m, ry0 + m],
                                 [rx0 - self.rod_width / 2 + m, ry0 + m]]) * 16).astype(np.int32)
        cv2.fillPoly(rod, [pts], 1.0, lineType=cv2.LINE_AA, shift=4)
        img = img * (1 - rod) + 45 * rod
        for _x, y in self.scale_points:
            cv2.circle(img, (round((rx0 + m) * 16), round((y + m) * 16)),
                       round(self.rod_width * 16), 250, -1, cv2.LINE_AA, shift=4)
        return img

    def camera_image(self, scene: np.ndarray, frame_to_ref: np.ndarray) -> np.ndarray:
        """The frame the camera records (colour, float) of a scene, for a camera whose
        pixel coordinates map to the reference frame's by ``frame_to_ref``."""
        m = self.margin
        shift = np.array([[1, 0, m], [0, 1, m], [0, 0, 1.0]])
        to_canvas = shift @ frame_to_ref
        colour = scene[..., None] * self.tint
        # Lanczos: a sub-pixel shift should not blur the frame the way bilinear would.
        return cv2.warpPerspective(colour, to_canvas, (self.spec.width, self.spec.height),
                                   flags=cv2.INTER_LANCZOS4 | cv2.WARP_INVERSE_MAP,
                                   borderMode=cv2.BORDER_REPLICATE)


# --------------------------------------------------------------------------- field scenes


#: The scale keys a pinhole field scene's site file can carry (FieldOptions.scale_method).
PINHOLE_SCALE_METHODS = ("single", "distance", "scale", "pose")

#: Columns of a Columbia frame (fractions) whose glacier surface serves as the ice.
PHOTO_ICE_BOX = (0.0, 0.30, 0.80, 0.90)  # x0, y0, x1, y1


@dataclasses.dataclass(frozen=True)
class FieldOptions:
    """The switches of a field-like scene (:class:`FieldRenderer`); each defect is a
    tuple of where and when, empty for none.

    The piles' outlines are given per frame by the caller (``render_scene``'s
    ``height_m``, ``base_half_width_m`` and ``top_half_width_m``: a flat-topped
    trapezoid that sharpens into a cone; :func:`dirtcone.model.outline.pile_outline`
    gives them from the cone model). Options:

    * ``background``: ``"procedural"`` (noise ice with dirt streaks) or the path of a
      real photograph whose glacier surface (:data:`PHOTO_ICE_BOX`) becomes the ice.
    * ``cone_x``, ``cone_base_y``: each cone's centre and base line on the reference
      frame [fractions of the width and height]; ``cone_scales``: each cone's image
      scale relative to ``SceneSpec.scale_px_per_m`` (a farther cone is smaller).
    * ``gravel``: textured debris (else a flat grey); ``sun_shading``: the sun's side
      flank lit, the other in shade, more so when the sun is low; ``cast_shadows``: the
      pile's shadow on the ice, turning and lengthening with the hour.
    * ``dawn_dusk``: the exposure follows the sun down to ``dusk_light`` of the midday
      level (the camera's auto-exposure gives up): dim frames that stay usable.
    * ``tilt_deg``: draw through a pinhole camera
      (:class:`dirtcone.timelapse.geometry.PinholeCamera`, focal length
      ``SceneSpec.f_px``, principal point at the frame's centre) tilted ``tilt_deg``
      below the horizontal (and rolled ``roll_deg``), ``camera_height_m`` above the
      ice; each cone's foot then stands on the ice at ``cone_distance_m`` from the lens
      [m], at ``cone_x`` across the frame, its outline in the vertical plane through
      the foot along the image's x axis (:func:`across_m`; so the points and the heights are those a real camera
      records: foreshortened, leaning off the image centre, smaller with distance;
      ``cone_base_y`` and ``cone_scales`` follow from the geometry and must be empty).
      ``scale_method``: which scale keys the site file gets (``single``: only
      ``[camera.scale]``; ``distance``: ``[camera] focal_px``, ``tilt_deg`` and each
      cone's ``distance_m``; ``scale``: a 1 m vertical rod beside each cone, its exact
      projection as the picks (the rod is not drawn); ``pose``: ``[camera.gcp]`` from
      the feet and 0.6 m marks of stakes on a grid (up to 12 in the frame, not drawn),
      their exact projections as the picks, and each cone's ``ground_z_m``).
    * ``drops``: (frame, cone) a water drop on the lens over that cone (a local blur);
      ``fog``: (frame, density in [0, 1]) air light over the whole frame, expected to
      be flagged ``low_contrast`` above ``fog_flag_density``; ``snow``: (cone, first,
      last frame) fresh snow covering that cone; ``occluders``: (frame, cone) a person
      standing in front of that cone.
    """

    background: str = "procedural"
    cone_x: tuple[float, ...] = ()
    cone_base_y: tuple[float, ...] = ()
    cone_scales: tuple[float, ...] = ()
    gravel: bool = True
    sun_shading: bool = True
    cast_shadows: bool = True
    dawn_dusk: bool = True
    dusk_light: float = 0.15
    drops: tuple[tuple[int, int], ...] = ()
    fog: tuple[tuple[int, float], ...] = ()
    fog_flag_density: float = 0.6
    snow: tuple[tuple[int, int, int], ...] = ()
    occluders: tuple[tuple[int, int], ...] = ()
    tilt_deg: float | None = None
    roll_deg: float = 0.0
    camera_height_m: float = 1.5
    cone_distance_m: tuple[float, ...] = ()
    scale_method: str = "distance"

    def __post_init__(self):
        require(0.0 < self.dusk_light <= 1.0, "dusk_light", "must be in (0, 1]")
        require(self.scale_method in PINHOLE_SCALE_METHODS, "scale_method",
                f"one of {', '.join(PINHOLE_SCALE_METHODS)}, got {self.scale_method!r}")
        if self.tilt_deg is not None:
            require(-60.0 < self.tilt_deg < 60.0, "tilt_deg",
                    f"must lie between -60 and 60 degrees, got {self.tilt_deg}")
            require(self.camera_height_m > 0, "camera_height_m", "must be positive")
            require(len(self.cone_distance_m) == len(self.cone_x) > 0, "cone_distance_m",
                    "a pinhole scene needs one distance per cone_x")
            require(all(d > self.camera_height_m for d in self.cone_distance_m),
                    "cone_distance_m", "each distance must exceed camera_height_m")
            require(not self.cone_base_y and not self.cone_scales, "cone_base_y",
                    "a pinhole scene places the cones by cone_distance_m: leave "
                    "cone_base_y and cone_scales empty")
        else:
            require(not self.cone_distance_m, "cone_distance_m", "needs tilt_deg")
        for name in ("cone_x", "cone_base_y"):
            values = getattr(self, name)
            require(all(0.0 < v < 1.0 for v in values), name,
                    f"fractions of the frame in (0, 1), got {values}")
        require(all(v > 0 for v in self.cone_scales), "cone_scales", "must be positive")
        require(all(0.0 <= d <= 1.0 for _, d in self.fog), "fog",
                "densities must lie in [0, 1]")

    def cone_flag(self, frame: int, cone: int) -> str:
        """The flag expected on one cone in one frame from these defects ('' if none)."""
        if (frame, cone) in self.occluders:
            return "occluded"
        if any(c == cone and a <= frame <= b for c, a, b in self.snow):
            return "snow"
        if (frame, cone) in self.drops:
            return "drop"
        return ""


def load_photo_ice(path: str | os.PathLike, width: int, height: int) -> np.ndarray:
    """The glacier surface of a real photograph as an ice texture of ``width`` x
    ``height`` px (float grey, mean 185): the :data:`PHOTO_ICE_BOX` part of the image,
    scaled to the width (its aspect kept) and mirrored to the height. Raises
    :class:`ConfigError` naming the file when it cannot be read."""
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise ConfigError(f"background photograph {path}: cannot be read as an image; "
                          f"give a JPEG or PNG, or background = 'procedural'")
    h, w = img.shape
    x0, y0, x1, y1 = PHOTO_ICE_BOX
    crop = img[round(y0 * h):round(y1 * h), round(x0 * w):round(x1 * w)].astype(np.float32)
    scaled_h = max(2, round(crop.shape[0] * width / crop.shape[1]))
    crop = cv2.resize(crop, (width, scaled_h), interpolation=cv2.INTER_AREA)
    reps = -(-height // scaled_h)
    tiles = [crop if k % 2 == 0 else crop[::-1] for k in range(reps)]
    tex = np.concatenate(tiles, axis=0)[:height]
    return (185.0 + 1.1 * (tex - tex.mean())).astype(np.float32)


@dataclasses.dataclass(frozen=True)
class FieldCone:
    """Where one cone stands on the reference frame: centre x and base line [px] at the
    first frame, and its image scale [px/m]."""

    name: str
    cx_px: float
    base_y_px: float
    px_per_m: float
    foot_m: np.ndarray | None = None    #: pinhole scenes: the foot on the first frame [m]
    across_m: np.ndarray | None = None  #: and the horizontal unit vector to its left


def pinhole_camera(spec: SceneSpec) -> geometry.PinholeCamera | None:
    """The pinhole camera of a field scene with ``tilt_deg`` (local frame: the lens
    ``camera_height_m`` above the ice at the origin, looking along +y), else None."""
    f = spec.field
    if f is None or f.tilt_deg is None:
        return None
    return geometry.PinholeCamera.from_angles(
        spec.f_px, ((spec.width - 1) / 2.0, (spec.height - 1) / 2.0), tilt_deg=f.tilt_deg,
        roll_deg=f.roll_deg, center_m=(0.0, 0.0, f.camera_height_m))


def across_m(camera: geometry.PinholeCamera) -> np.ndarray:
    """The horizontal unit vector along the image's x axis, to its left [local m]: a
    pinhole scene's piles are drawn in the vertical plane through the foot that holds
    it, so their base and flat top stay level in the image (the silhouette's coarse
    outline needs a level base line). The measurement
    (:func:`dirtcone.timelapse.geometry.vertical_heights_m`) assumes the vertical plane
    facing the camera instead (the tangent points of a solid pile's base); the two
    differ for a cone off the image's centre, by about 1 mm in H for a 0.3 m base
    half-width at 2.5 m, 0.2 x the frame's width from its centre, under a 20 deg
    tilt (to second order in the half-width over the distance)."""
    right = camera.rotation[0] - (camera.rotation[0] @ geometry.UP) * geometry.UP
    return -right / np.linalg.norm(right)


def _foot_at(camera: geometry.PinholeCamera, x_px: float, distance_m: float,
             height_m: float) -> np.ndarray:
    """The point on the ice (z = 0) at ``distance_m`` from the lens whose image lies at
    column ``x_px`` [px] (solved along the bearing)."""
    from scipy.optimize import brentq

    ground = math.sqrt(distance_m ** 2 - height_m ** 2)

    def foot(bearing):
        return np.array([ground * math.sin(bearing), ground * math.cos(bearing), 0.0])

    def err(bearing):
        return float(camera.project(foot(bearing))[0, 0]) - x_px

    return foot(brentq(err, -1.3, 1.3, xtol=1e-12))


class FieldRenderer(SceneRenderer):
    """The static scene of :class:`SceneRenderer` with field-like piles on the ice
    (see :class:`FieldOptions`); points and heights as the outline arrays say."""

    def __init__(self, spec: SceneSpec):
        super().__init__(spec)
        f = spec.field
        w, h = spec.width, spec.height
        n = spec.n_cones
        rng = np.random.default_rng(spec.seed + 11)
        if f.background != "procedural":
            self.ice_tex = load_photo_ice(f.background, self.cw, 2 * self.ch)
        else:  # dirt streaks and crevasse shadows on the noise ice
            streak = _noise_texture(rng, (2 * self.ch, self.cw), 5, 0.03 * w)
            self.ice_tex = self.ice_tex - 55 * np.clip(streak - 0.45, 0, None) / 0.55
        xs = f.cone_x or tuple((i + 1) / (n + 1) for i in range(n))
        self.camera = pinhole_camera(spec)
        if self.camera is not None:
            if len(xs) != n:
                raise ConfigError(f"field: cone_x and cone_distance_m need one value per "
                                  f"cone ({n}), got {len(xs)}")
            cones = []
            for i in range(n):
                foot = _foot_at(self.camera, xs[i] * w, f.cone_distance_m[i],
                                f.camera_height_m)
                across = across_m(self.camera)
                (u, v), = self.camera.project(foot)
                k, _ = geometry.vertical_scale_at(self.camera, foot)
                cones.append(FieldCone(f"cone-{i + 1}", float(u), float(v), k, foot, across))
            self.field_cones = tuple(cones)
        else:
            ys = f.cone_base_y or tuple(0.80 - 0.03 * (i % 2) for i in range(n))
            sc = f.cone_scales or (1.0,) * n
            if not len(xs) == len(ys) == len(sc) == n:
                raise ConfigError(f"field: cone_x, cone_base_y and cone_scales need one "
                                  f"value per cone ({n}), got {len(xs)}, {len(ys)} and "
                                  f"{len(sc)}")
            self.field_cones = tuple(
                FieldCone(f"cone-{i + 1}", xs[i] * w, ys[i] * h, spec.scale_px_per_m * sc[i])
                for i in range(n))
        self.cones = tuple(ConeLayout(c.name, c.cx_px, c.base_y_px, 0.0)
                           for c in self.field_cones)
        # Debris: coarse stones over fine grit, in metres so that every cone's looks alike.
        self.gravel = (72 + 30 * _noise_texture(rng, (self.ch, self.cw), 6, 0.02 * w)
                       + 16 * _noise_texture(rng, (self.ch, self.cw), 2, 2.0)).astype(np.float32)

    def field_points(self, j: int, height_m: float, base_half_m: float, lowering_m: float):
        """Top, left-base and right-base [reference px] of cone ``j``."""
        c = self.field_cones[j]
        if self.camera is not None:
            foot = c.foot_m - lowering_m * geometry.UP
            p = self.camera.project(np.array([foot + height_m * geometry.UP,
                                              foot + base_half_m * c.across_m,
                                              foot - base_half_m * c.across_m]))
            return tuple((float(x), float(y)) for x, y in p)
        base_y = c.base_y_px + lowering_m * c.px_per_m
        r = base_half_m * c.px_per_m
        return ((c.cx_px, base_y - height_m * c.px_per_m), (c.cx_px - r, base_y),
                (c.cx_px + r, base_y))

    def outline_px(self, j: int, height_m: float, base_half_m: float, top_half_m: float,
                   lowering_m: float) -> np.ndarray:
        """The pile's outline (4, 2) [reference px]: left base, top left, top right,
        right base (through the pinhole camera in a pinhole scene)."""
        c = self.field_cones[j]
        if self.camera is not None:
            foot = c.foot_m - lowering_m * geometry.UP
            up, a = height_m * geometry.UP, c.across_m
            return self.camera.project(np.array([
                foot + base_half_m * a, foot + top_half_m * a + up,
                foot - top_half_m * a + up, foot - base_half_m * a]))
        k = c.px_per_m
        by = c.base_y_px + lowering_m * k
        return np.array([[c.cx_px - base_half_m * k, by],
                         [c.cx_px - top_half_m * k, by - height_m * k],
                         [c.cx_px + top_half_m * k, by - height_m * k],
                         [c.cx_px + base_half_m * k, by]])

    def light(self, hour: float) -> tuple[float, float, float]:
        """(sun height factor in [0, 1], its side -1 morning .. +1 evening, exposure)."""
        sun, side = self._sun(hour)
        if self.spec.field.dawn_dusk:
            d = self.spec.field.dusk_light
            exposure = d + (1 - d) * min(1.0, sun / 0.3) ** 0.7
        else:
            exposure = (0.45 + 0.55 * sun) ** 0.35
        return sun, side, exposure

    def field_scene(self, frame: int, hour: float, heights_m, base_half_m, top_half_m,
                    lowering_m: float, day_phase: float,
                    near_shift_px: float = 0.0) -> np.ndarray:
        """Grey canvas of one frame before the camera (see :class:`FieldOptions`)."""
        spec, f, m = self.spec, self.spec.field, self.margin
        s = spec.scale_px_per_m
        ice = cv2.warpAffine(self.ice_tex, np.float32([[1, 0, 0], [0, 1, spec.height
                                                                   - lowering_m * s]]),
                             (self.cw, self.ch), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                             borderMode=cv2.BORDER_REFLECT)
        img = self.static * self.background + (1 - self.static) * ice
        sun, side, exposure = self.light(hour)
        for j, c in enumerate(self.field_cones):
            hm, rm, am = float(heights_m[j]), float(base_half_m[j]), float(top_half_m[j])
            k = c.px_per_m
            outline = self.outline_px(j, hm, rm, am, lowering_m) + m
            by = float(outline[[0, 3], 1].mean())
            cx = float(outline[:, 0].mean())
            if f.cast_shadows and sun > 0.05:
                # On the ice beside the pile, away from the sun; longer when it is low.
                length = min(3.0, 0.6 / max(sun, 0.2)) * hm * k
                tips = outline[1:3] + np.array([-side * length, 0.7 * hm * k])
                hull = cv2.convexHull(np.concatenate([outline, tips]).astype(np.float32))
                shadow = polygon_cover(hull[:, 0], self.ch, self.cw)
                img *= 1 - 0.35 * min(1.0, 2 * sun) * shadow
            x0, x1 = int(outline[:, 0].min()) - 3, int(outline[:, 0].max()) + 4
            y0, y1 = int(outline[:, 1].min()) - 3, int(outline[:, 1].max()) + 4
            if x0 < 0 or y0 < 0 or x1 > self.cw or y1 > self.ch:
                raise ConfigError(f"field scene: {c.name} leaves the frame at frame {frame} "
                                  f"(base {by - m:.0f} px, {hm:.3f} m high): place it "
                                  f"higher (cone_base_y), or melt less")
            cover = polygon_cover(outline - (x0, y0), y1 - y0, x1 - x0, ss=8)
            yy, xx = np.mgrid[y0:y1, x0:x1].astype(np.float32)
            if any(cj == j and a <= frame <= b for cj, a, b in f.snow):
                pile = 222 + 6 * self.gravel[y0:y1, x0:x1] / 72 - 6
            elif f.gravel:
                # The texture moves with the pile (its base line) and scales with it.
                map_x = (cx + (xx - cx) * s / k).astype(np.float32)
                map_y = ((c.base_y_px + m) + (yy - by) * s / k).astype(np.float32)
                pile = cv2.remap(self.gravel, map_x, map_y, cv2.INTER_LINEAR,
                                 borderMode=cv2.BORDER_REFLECT)
            else:
                pile = np.full(cover.shape, 72.0, np.float32)
            if f.sun_shading:
                low = 1.0 - 0.6 * sun  # a low sun lights one flank and leaves the other
                shade = 1.0 + 0.35 * low * side * np.tanh((xx - cx) / max(2.0, 0.1 * rm * k))
                pile = pile * shade
            img[y0:y1, x0:x1] = img[y0:y1, x0:x1] * (1 - cover) + pile * cover
            if (frame, j) in f.occluders:
                img = _draw_person(img, cx, by, hm * k, rm * k)
        img = self._draw_rod(img)
        if spec.daylight:
            img *= self._cloud_shade(day_phase, sun)
            img *= exposure
        return self._shift_near_field(img, near_shift_px)


def polygon_cover(polygon: np.ndarray, height: int, width: int, ss: int = 4) -> np.ndarray:
    """Fraction of each pixel inside the CONVEX ``polygon`` [px, pixel centres at
    integers] (float32 of ``height`` x ``width``): the share of ``ss`` x ``ss`` sample
    points per pixel on the inner side of every edge, in the polygon's bounding box.
    (``cv2.fillPoly`` fills the pixels its edges touch as well: its polygons come out
    about half a sample wider on every side, which biased the drawn heights.)"""
    poly = np.asarray(polygon, float)
    out = np.zeros((height, width), np.float32)
    x0 = max(0, int(np.floor(poly[:, 0].min())) - 1)
    y0 = max(0, int(np.floor(poly[:, 1].min())) - 1)
    x1 = min(width, int(np.ceil(poly[:, 0].max())) + 2)
    y1 = min(height, int(np.ceil(poly[:, 1].max())) + 2)
    if x1 <= x0 or y1 <= y0:
        return out
    sub = (np.arange(ss) + 0.5) / ss - 0.5
    xs = (np.arange(x0, x1)[:, None] + sub[None, :]).ravel()[None, :]
    ys = (np.arange(y0, y1)[:, None] + sub[None, :]).ravel()[:, None]
    area2 = np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1])
    sign = 1.0 if area2 >= 0 else -1.0
    inside = np.ones((len(ys), xs.shape[1]), bool)
    for (ax, ay), (bx, by) in zip(poly, np.roll(poly, -1, axis=0), strict=True):
        if ax == bx and ay == by:
            continue
        inside &= sign * ((bx - ax) * (ys - ay) - (by - ay) * (xs - ax)) >= 0
    cover = inside.reshape(y1 - y0, ss, x1 - x0, ss).mean(axis=(1, 3))
    out[y0:y1, x0:x1] = cover
    return out


def _draw_person(img: np.ndarray, cx: float, base_y: float, cone_h_px: float,
                 cone_r_px: float) -> np.ndarray:
    """A person in front of a cone: a jacket over legs, hiding its top half."""
    h, w = img.shape
    body_h = max(2.0 * cone_h_px, 1.6 * cone_r_px)
    body = np.array([[cx - 0.35 * cone_r_px, base_y + 0.2 * cone_h_px],
                     [cx - 0.45 * cone_r_px, base_y - body_h],
                     [cx + 0.55 * cone_r_px, base_y - body_h],
                     [cx + 0.4 * cone_r_px, base_y + 0.2 * cone_h_px]])
    out = img * (1 - polygon_cover(body, h, w)) + 150 * polygon_cover(body, h, w)
    head = np.zeros((h, w), np.float32)
    cv2.circle(head, (round(cx * 16), round((base_y - body_h - 0.2 * cone_r_px) * 16)),
               round(0.22 * cone_r_px * 16), 1.0, -1, cv2.LINE_AA, shift=4)
    return out * (1 - head) + 90 * head


def _add_drop(img: np.ndarray, cx: float, cy: float, radius_px: float) -> np.ndarray:
    """A water drop on the lens over (cx, cy) [frame px]: a blurred, slightly
    brightened disc (the drop defocuses what lies behind it)."""
    h, w = img.shape[:2]
    r = max(3, int(radius_px))
    x0, x1 = max(0, int(cx) - 2 * r), min(w, int(cx) + 2 * r + 1)
    y0, y1 = max(0, int(cy) - 2 * r), min(h, int(cy) + 2 * r + 1)
    out = img.copy()
    patch = cv2.GaussianBlur(out[y0:y1, x0:x1], (0, 0), r / 2.5) * 1.06 + 5
    disc = np.zeros((y1 - y0, x1 - x0), np.float32)
    cv2.circle(disc, (round((cx - x0) * 16), round((cy - y0) * 16)), r * 16, 1.0, -1,
               cv2.LINE_AA, shift=4)
    disc = cv2.GaussianBlur(disc, (0, 0), 1.0)
    disc = disc[..., None] if out.ndim == 3 else disc
    out[y0:y1, x0:x1] = out[y0:y1, x0:x1] * (1 - disc) + patch * disc
    return out


def camera_motion(spec: SceneSpec, times: list[dt.datetime], ref_index: int) -> list[np.ndarray]:
    """Truth frame-to-reference matrices: tilt drift + jitter + one step (rotations)."""
    rng = np.random.default_rng(spec.seed + 1)
    t0 = times[0]
    days = np.array([(t - t0).total_seconds() / 86400 for t in times])
    pitch = spec.tilt_drift_deg_per_day * days + spec.jitter_deg * rng.standard_normal(len(days))
    yaw = 0.3 * spec.tilt_drift_deg_per_day * days + spec.jitter_deg * rng.standard_normal(
        len(days))
    roll = 0.02 * days + 0.5 * spec.jitter_deg * rng.standard_normal(len(days))
    step = spec.n_frames // 2 if spec.step_frame == -1 else spec.step_frame
    if step is not None:
        pitch[step:] += spec.step_deg[0]
        yaw[step:] += spec.step_deg[1]
        roll[step:] += spec.step_deg[2]
    pitch, yaw, roll = pitch - pitch[ref_index], yaw - yaw[ref_index], roll - roll[ref_index]
    cx, cy = (spec.width - 1) / 2, (spec.height - 1) / 2
    out = []
    for p, y, r in zip(pitch, yaw, roll, strict=True):
        ref_to_frame = rotation_homography(p, y, r, spec.f_px, cx, cy)
        inv = np.linalg.inv(ref_to_frame)
        out.append(inv / inv[2, 2])
    return out


def _add_rain(img: np.ndarray, rng) -> np.ndarray:
    """Rain drops on the lens: small bright blurred discs."""
    h, w = img.shape[:2]
    out = img.copy()
    for _ in range(8):
        r = int(rng.uniform(0.01, 0.025) * w)
        cx, cy = int(rng.uniform(r, w - r)), int(rng.uniform(r, h - r))
        y0, y1, x0, x1 = cy - r, cy + r + 1, cx - r, cx + r + 1
        patch = cv2.GaussianBlur(out[y0:y1, x0:x1], (0, 0), r / 2.5) * 1.08 + 6
        disc = np.zeros((y1 - y0, x1 - x0), np.float32)
        cv2.circle(disc, (r, r), r, 1.0, -1, cv2.LINE_AA)
        disc = disc[..., None] if out.ndim == 3 else disc
        out[y0:y1, x0:x1] = out[y0:y1, x0:x1] * (1 - disc) + patch * disc
    return out


def _write_jpeg(path: Path, img: np.ndarray, quality: int, exif_time: dt.datetime | None):
    from PIL import Image

    rgb = cv2.cvtColor(np.clip(img, 0, 255).astype(np.uint8), cv2.COLOR_BGR2RGB)
    pil = Image.fromarray(rgb)
    exif = Image.Exif()
    if exif_time is not None:
        exif.get_ifd(0x8769)[36867] = exif_time.strftime("%Y:%m:%d %H:%M:%S")
    with atomic_path(path) as tmp:
        pil.save(tmp, format="JPEG", quality=quality, exif=exif.tobytes())


FRAME_PATTERN = "IMG_%Y%m%d_%H%M%S"


def _expected(spec: SceneSpec) -> list[str]:
    """Each frame's expected flag ('' for a good frame)."""
    bad, night = dict(spec.bad_frames), night_frames(spec)
    expected = ["dark" if night[i] else bad.get(i, "") for i in range(spec.n_frames)]
    if spec.field is not None:
        for i, density in spec.field.fog:
            if not expected[i] and density >= spec.field.fog_flag_density:
                expected[i] = "low_contrast"
    return expected


def _reference_index(spec: SceneSpec) -> int:
    """The reference frame: the first good one."""
    return next(i for i, e in enumerate(_expected(spec)) if not e)


def render_scene(out_dir: str | os.PathLike, spec: SceneSpec, *, z_ice_m, height_m,
                 base_half_width_m=None, top_half_width_m=None,
                 site_extra: dict | None = None, command: str | None = None,
                 progress: bool = False) -> Path:
    """Write frames, ``site.toml`` and ``truth.csv`` of a synthetic scene to ``out_dir``.

    Parameters
    ----------
    z_ice_m
        Ice surface level per frame [m] (any origin; the truth is relative to the
        reference frame), shape (n_frames,).
    height_m
        Cone height per frame and cone [m], shape (n_frames, n_cones) or (n_frames,).
    base_half_width_m, top_half_width_m
        A field scene's (``spec.field``) pile outlines [m], of the shape of ``height_m``:
        where the flanks meet the ice, and the flat top's half-width (0: a cone);
        default ``spec.cone_radius_m`` and 0.
    progress
        Draw a bar on stderr (one step per frame).
    Returns the path of the site file. ``truth.csv`` gives, per frame and cone, the
    frame's expected flag and the cone's (``cone_flag``: ``ok`` or the frame's flag,
    or ``drop``, ``snow``, ``occluded`` from the field options).
    """
    out = Path(out_dir)
    frames_dir = out / "frames"
    n = spec.n_frames
    z_ice_m = np.asarray(z_ice_m, np.float64)
    heights = np.asarray(height_m, np.float64)
    def per_cone(values, default):
        a = np.full((n, spec.n_cones), default) if values is None else np.asarray(values, float)
        return np.repeat(a[:, None], spec.n_cones, axis=1) if a.ndim == 1 else a

    heights = per_cone(heights, 0.0)
    base_half = per_cone(base_half_width_m, spec.cone_radius_m)
    top_half = per_cone(top_half_width_m, 0.0)
    if z_ice_m.shape != (n,) or heights.shape != (n, spec.n_cones) \
            or base_half.shape != heights.shape or top_half.shape != heights.shape:
        raise ValueError(f"z_ice_m must have shape ({n},) and height_m, base_half_width_m, "
                         f"top_half_width_m ({n}, {spec.n_cones}), got {z_ice_m.shape}, "
                         f"{heights.shape}, {base_half.shape} and {top_half.shape}")
    field = spec.field
    if field is None and (base_half_width_m is not None or top_half_width_m is not None):
        raise ValueError("base_half_width_m and top_half_width_m need a field scene "
                         "(SceneSpec.field)")
    times = frame_times(spec)
    night = night_frames(spec)
    for i, defect in spec.bad_frames:
        if defect not in DEFECTS:
            raise ConfigError(f"bad_frames: unknown defect {defect!r} at index {i} "
                             f"(known: {', '.join(DEFECTS)})")
        if not 0 <= i < n:
            raise ConfigError(f"bad_frames: index {i} ({defect}) is outside the "
                             f"{n} frames")
        if night[i]:
            raise ConfigError(f"bad_frames: {defect} requested on frame {i} "
                             f"({times[i]:%Y-%m-%d %H:%M}), a night frame that is rendered "
                             f"dark: its defect would be lost; choose a day frame")
    fog = dict(field.fog) if field is not None else {}
    expected = _expected(spec)
    frames_dir.mkdir(parents=True, exist_ok=True)
    ref_index = _reference_index(spec)
    motions = camera_motion(spec, times, ref_index)
    renderer = FieldRenderer(spec) if field is not None else SceneRenderer(spec)
    rng = np.random.default_rng(spec.seed + 2)
    rows = []
    frame_iter = enumerate(times)
    if progress:
        from tqdm import tqdm

        frame_iter = tqdm(frame_iter, total=n, desc="frames", unit="frame", leave=False)
    for i, t in frame_iter:
        lowering = -(z_ice_m[i] - z_ice_m[0])
        hour = t.hour + t.minute / 60
        sink_m = spec.camera_sink_m_per_day * (t - times[ref_index]).total_seconds() / 86400
        near_shift = sink_m * spec.scale_px_per_m
        if field is not None:
            scene = renderer.field_scene(i, hour, heights[i], base_half[i], top_half[i],
                                         lowering, day_phase=i / max(1, n - 1),
                                         near_shift_px=near_shift)
        else:
            scene = renderer.scene(hour, heights[i], lowering, day_phase=i / max(1, n - 1),
                                   near_shift_px=near_shift)
        img = renderer.camera_image(scene, motions[i])
        points = [_cone_truth(renderer, j, heights[i, j], base_half[i, j], lowering)
                  for j in range(spec.n_cones)]
        if field is not None:
            for j in range(spec.n_cones):
                if (i, j) in field.drops:
                    (tx, ty), (lx, by), (rx, _) = points[j]
                    centre = apply_matrix(np.linalg.inv(motions[i]),
                                          np.array([[tx, 0.5 * (ty + by) - near_shift]]))[0]
                    img = _add_drop(img, *centre, 0.3 * max(rx - lx, by - ty))
            if i in fog:
                img = (1 - fog[i]) * img + fog[i] * 215
        defect = expected[i]
        if defect == "dark":
            img = img * 0.06
        elif defect == "blurred":
            img = cv2.GaussianBlur(img, (0, 0), 0.006 * spec.width + 1.5)
        elif defect == "low_contrast":
            img = 0.25 * img + 0.75 * 215
        elif defect == "over_exposed":
            img = img * 2.6
        if i in spec.haze_frames:
            img = 0.8 * img + 0.2 * 215
        if i in spec.rain_frames:
            img = _add_rain(img, rng)
        img = img + rng.normal(0, spec.noise_sigma, img.shape).astype(np.float32)
        name = t.strftime(FRAME_PATTERN) + ".jpg"
        path = frames_dir / name
        if defect == "size_changed":
            img = cv2.resize(img, (spec.width * 3 // 4, spec.height * 3 // 4))
        _write_jpeg(path, img, spec.jpeg_quality, t)
        if defect == "truncated":
            data = path.read_bytes()
            with atomic_write(path, "wb") as fh:
                fh.write(data[: len(data) * 2 // 3])
        elif defect == "unreadable":
            with atomic_write(path, "wb") as fh:
                fh.write(rng.integers(0, 256, 5000, dtype=np.uint8).tobytes())
        base_level = z_ice_m[ref_index]
        for j, (layout, h_m) in enumerate(zip(renderer.cones, heights[i], strict=True)):
            # Where the points appear (a camera translation moves them in the image).
            top, left, right = ((x, y - near_shift) for x, y in points[j])
            cone_flag = expected[i] or (field.cone_flag(i, j) if field is not None else "")
            rows.append([t.isoformat(), name, layout.name, expected[i] or "ok",
                         *np.round(motions[i].ravel(), 10),
                         *top, *left, *right, h_m, base_level - z_ice_m[i],
                         cone_flag or "ok"])
    ref_name = times[ref_index].strftime(FRAME_PATTERN) + ".jpg"
    lowering_ref = -(z_ice_m[ref_index] - z_ice_m[0])
    ref_points = [_cone_truth(renderer, j, heights[ref_index, j], base_half[ref_index, j],
                              lowering_ref) for j in range(spec.n_cones)]
    _write_site(out / "site.toml", spec, renderer, ref_points, ref_name, site_extra,
                lowering_ref)
    record = provenance(config=spec, seeds={"scene": spec.seed}, command=command)
    with atomic_write(out / "truth.csv", "w", newline="") as fh:
        for line in csv_header_lines(record):
            fh.write(line + "\n")
        writer = csv.writer(fh)
        writer.writerow(["time", "frame", "cone", "expected_flag",
                         *MATRIX_COLUMNS,
                         "top_x_px", "top_y_px", "left_x_px", "left_y_px", "right_x_px",
                         "right_y_px", "H_m", "z_ice_m", "cone_flag"])
        for row in rows:
            writer.writerow([f"{v:.10g}" if isinstance(v, float) else v for v in row])
    return out / "site.toml"


def _cone_truth(renderer: SceneRenderer, j: int, height_m: float, base_half_m: float,
               lowering_m: float):
    """Top, left-base and right-base [reference px] of cone ``j`` in the scene."""
    if isinstance(renderer, FieldRenderer):
        return renderer.field_points(j, height_m, base_half_m, lowering_m)
    return renderer.cone_points(renderer.cones[j], height_m, lowering_m)


#: The rod beside each cone of a pinhole scene (scale_method "scale"): its length [m]
#: and its foot's distance from the cone's axis, past the base [m].
SIDE_ROD_LENGTH_M, SIDE_ROD_OFFSET_M = 0.6, 0.35


def pinhole_scale_lines(spec: SceneSpec, renderer: FieldRenderer, lowering_ref_m: float,
                        method: str) -> tuple[list[str], list[str], list[list[str]]]:
    """The site file's scale keys of a pinhole scene for ``method``
    (:data:`PINHOLE_SCALE_METHODS`): the lines for ``[camera]``, those of a
    ``[camera.gcp]`` table, and per cone those for its ``[[cones]]`` table, from the exact geometry on the
    reference frame (ice lowered ``lowering_ref_m`` since the first frame)."""
    cam, f = renderer.camera, spec.field
    feet = [c.foot_m - lowering_ref_m * geometry.UP for c in renderer.field_cones]
    if method == "single":
        return [], [], [[] for _ in feet]
    gcp: list[str] = []
    head = [f"focal_px = {cam.focal_px:.6g}", f"tilt_deg = {f.tilt_deg:.6g}",
            f"roll_deg = {f.roll_deg:.6g}"]
    per_cone: list[list[str]] = []
    if method == "distance":
        per_cone = [[f"distance_m = {np.linalg.norm(ft - cam.center_m):.6f}"] for ft in feet]
    elif method == "scale":
        for c, ft in zip(renderer.field_cones, feet, strict=True):
            base = ft - (max(spec.cone_radius_m, 0.3) + SIDE_ROD_OFFSET_M) * c.across_m
            (x0, y0), (x1, y1) = cam.project(np.array([base, base + SIDE_ROD_LENGTH_M
                                                       * geometry.UP]))
            per_cone.append([f"scale = {{ points_px = [[{x0:.3f}, {y0:.3f}], [{x1:.3f}, "
                             f"{y1:.3f}]], length_m = {SIDE_ROD_LENGTH_M:g} }}"])
    elif method == "pose":
        grid = [(x, y, z) for y in (2.0, 3.0, 4.5, 6.5, 9.0, 13.0)
                for x in (-0.4 * y, -0.1 * y, 0.25 * y) for z in (0.0, 0.6)]
        px = cam.project(np.array(grid))
        w, h = spec.width, spec.height
        keep = [(g, q) for g, q in zip(grid, px, strict=True)
                if np.all(np.isfinite(q)) and 20 < q[0] < w - 20 and 20 < q[1] < h - 20]
        keep = [keep[i] for i in np.unique(np.linspace(0, len(keep) - 1, 12).round()
                                           .astype(int))] if len(keep) > 12 else keep
        if len(keep) < 6:
            raise ConfigError(f"pinhole scene: only {len(keep)} ground-control points fall "
                              f"in the frame; tilt the camera less")
        gcp = ["", "[camera.gcp]", 'distortion = "off"', "points = ["]
        gcp += [f'  {{ name = "stake-{i // 2 + 1} {"foot" if gz == 0 else "top"}", '
                 f"px = [{q[0]:.3f}, {q[1]:.3f}], m = [{gx:.4f}, {gy:.4f}, {gz:.4f}] }},"
                for i, ((gx, gy, gz), q) in enumerate(keep)]
        gcp.append("]")
        per_cone = [[f"ground_z_m = {ft[2]:.6f}"] for ft in feet]
    return head, gcp, per_cone


def write_scene_site(out_dir: str | os.PathLike, spec: SceneSpec, *, z_ice_m, height_m,
                     base_half_width_m=None, name: str = "site.toml",
                     site_extra: dict | None = None) -> Path:
    """Write (again) the site file of a scene :func:`render_scene` drew from the same
    arguments, as ``out_dir/name``: e.g. a pinhole scene's site file with another
    ``FieldOptions.scale_method``, for the same frames. Returns its path."""
    n = spec.n_frames
    z = np.asarray(z_ice_m, float)
    heights = np.asarray(height_m, float)
    heights = np.repeat(heights[:, None], spec.n_cones, 1) if heights.ndim == 1 else heights
    base = (np.full((n, spec.n_cones), spec.cone_radius_m) if base_half_width_m is None
            else np.asarray(base_half_width_m, float))
    base = np.repeat(base[:, None], spec.n_cones, 1) if base.ndim == 1 else base
    ref_index = _reference_index(spec)
    renderer = FieldRenderer(spec) if spec.field is not None else SceneRenderer(spec)
    lowering_ref = -(z[ref_index] - z[0])
    ref_points = [_cone_truth(renderer, j, heights[ref_index, j], base[ref_index, j],
                              lowering_ref) for j in range(spec.n_cones)]
    ref_name = frame_times(spec)[ref_index].strftime(FRAME_PATTERN) + ".jpg"
    path = Path(out_dir) / name
    _write_site(path, spec, renderer, ref_points, ref_name, site_extra, lowering_ref)
    return path


def _write_site(path: Path, spec: SceneSpec, renderer: SceneRenderer, ref_points,
                ref_name: str, extra: dict | None, lowering_ref_m: float = 0.0) -> None:
    w, h = spec.width, spec.height
    mask_y = renderer.ice_top - 0.02 * h
    (sx0, sy0), (sx1, sy1) = renderer.scale_points
    pinhole = isinstance(renderer, FieldRenderer) and renderer.camera is not None
    camera_keys, gcp, per_cone = (
        pinhole_scale_lines(spec, renderer, lowering_ref_m, spec.field.scale_method)
        if pinhole else ([], [], [[] for _ in ref_points]))
    lines = [
        "# Synthetic scene written by `dirtcone synth-scene` (see docs/timelapse.md).",
        f"# seed = {spec.seed}, {spec.n_frames} frames of {w}x{h} px",
        "",
        "[camera]",
        'frames = "frames"',
        'timestamp = "exif"',
        f'timezone = "{spec.timezone}"',
        f'reference_frame = "{ref_name}"',
        f"static_mask = [[[0, 0], [{w}, 0], [{w}, {mask_y:.1f}], [0, {mask_y:.1f}]]]",
        *camera_keys,
        "",
        "[camera.scale]",
        f"points_px = [[{sx0:.2f}, {sy0:.2f}], [{sx1:.2f}, {sy1:.2f}]]",
        f"length_m = {spec.rod_length_m:g}",
        "check_static = true  # the synthetic rod stands still",
        *gcp,
    ]
    for j, (layout, (top, left, right)) in enumerate(zip(renderer.cones, ref_points,
                                                          strict=True)):
        lines += ["", "[[cones]]", f'name = "{layout.name}"',
                  f"top_px = [{top[0]:.3f}, {top[1]:.3f}]",
                  f"left_base_px = [{left[0]:.3f}, {left[1]:.3f}]",
                  f"right_base_px = [{right[0]:.3f}, {right[1]:.3f}]", *per_cone[j]]
        if isinstance(renderer, FieldRenderer) and not pinhole \
                and renderer.field_cones[j].px_per_m != spec.scale_px_per_m:
            lines.append(f"px_per_m = {renderer.field_cones[j].px_per_m:.6g}")
    for table, values in (extra or {}).items():
        lines += ["", f"[{table}]"] + [f"{k} = {v!r}" for k, v in values.items()]
    with atomic_write(path, "w", encoding="utf-8") as fh:
        fh.write("\n".join(lines) + "\n")
