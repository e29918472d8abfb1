"""Frame discovery (times from EXIF or the file name) and per-frame quality checks.

A frame that cannot be used is never an exception in the middle of a run: it gets a
``flag`` that says why (``dark``, ``over_exposed``, ``blurred``, ``low_contrast``,
``unreadable``, ``truncated``, ``too_large``, ``size_changed``) and is skipped by what follows.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import itertools
import logging
import math
import os
import threading
import zoneinfo
from pathlib import Path

import cv2
import numpy as np

from dirtcone.errors import InputDataError
from dirtcone.io import unreadable_reason

log = logging.getLogger(__name__)

FRAME_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff")


@dataclasses.dataclass(frozen=True)
class Frame:
    """One image file and its time (timezone-aware, UTC)."""

    path: Path
    time: dt.datetime

    @property
    def name(self) -> str:
        return self.path.name


@dataclasses.dataclass(frozen=True)
class FrameList:
    """Frames sorted by time, with what discovery noticed."""

    frames: tuple[Frame, ...]
    duplicates: tuple[tuple[str, str], ...]  # (kept, dropped) file names with the same time
    gaps: tuple[tuple[str, str, float], ...]  # (before, after, seconds) longer than expected
    unusable: tuple[tuple[Path, str], ...] = ()  # files whose time cannot be read: (path, why)

    def report(self) -> list[str]:
        lines = [f"{len(self.frames)} frames from {self.frames[0].time.isoformat()} to "
                 f"{self.frames[-1].time.isoformat()}"] if self.frames else ["no frames"]
        lines += [f"duplicate time: {b} has the same time as {a} (skipped)"
                  for a, b in self.duplicates]
        lines += [f"gap of {s / 3600:.2f} h between {a} and {b}" for a, b, s in self.gaps]
        lines += [f"{p.name}: {why} (skipped)" for p, why in self.unusable]
        return lines


#: the largest frame accepted: file size [MB] and pixels [megapixels], each raisable by
#: the environment variable named (a frame larger than this is a damaged header, or a
#: "decompression bomb", far more likely than a camera's image)
MAX_FRAME_MB_ENV, MAX_FRAME_MB = "DIRTCONE_MAX_FRAME_MB", 200.0
MAX_FRAME_MPIX_ENV, MAX_FRAME_MPIX = "DIRTCONE_MAX_FRAME_MPIX", 150.0
#: the years a frame's time may lie in; outside, its clock (or EXIF) is wrong
FRAME_YEARS = (1900, 2200)


_PIL_LIMIT_LOCK = threading.Lock()


def _limit(env: str, default: float) -> float:
    try:
        value = float(os.environ.get(env, default))
    except ValueError:
        return default
    return value if math.isfinite(value) and value > 0 else default


def check_frame_size(path: str | os.PathLike) -> tuple[int, int] | None:
    """The frame's (width, height) from its header when it is within the limits
    (:data:`MAX_FRAME_MB`, :data:`MAX_FRAME_MPIX`; None when the header gives no size);
    else :class:`FrameUnusable` (``too_large``) naming the limit and its override. Reads
    the header only."""
    import warnings

    from PIL import Image

    path = Path(path)
    mb = os.path.getsize(path) / 1e6
    limit_mb = _limit(MAX_FRAME_MB_ENV, MAX_FRAME_MB)
    if mb > limit_mb:
        raise FrameUnusable("too_large", f"{path.name}: {mb:.0f} MB, over the "
                            f"{limit_mb:g} MB a frame may have (set {MAX_FRAME_MB_ENV} to "
                            f"raise it)")
    limit_mpix = _limit(MAX_FRAME_MPIX_ENV, MAX_FRAME_MPIX)
    try:
        # the size is judged here, not by Pillow's own limit (a global: changed and put
        # back under a lock, so that threads reading frames never leave it off)
        with _PIL_LIMIT_LOCK, warnings.catch_warnings():
            warnings.simplefilter("ignore")
            saved = Image.MAX_IMAGE_PIXELS
            Image.MAX_IMAGE_PIXELS = None
            try:
                with Image.open(path) as img:
                    w, h = img.size
            finally:
                Image.MAX_IMAGE_PIXELS = saved
    except Exception:           # not an image Pillow reads: left to the decoder's check
        return None
    if w * h / 1e6 > limit_mpix:
        raise FrameUnusable("too_large", f"{path.name}: its header claims {w}x{h} px "
                            f"({w * h / 1e6:.0f} megapixels), over the {limit_mpix:g} a "
                            f"frame may have (a damaged header? set {MAX_FRAME_MPIX_ENV} "
                            f"to raise it)")
    return w, h


class FrameUnusable(Exception):
    """Raised by :func:`read_gray` for a file that cannot be used; ``flag`` says why."""

    def __init__(self, flag: str, detail: str):
        self.flag = flag
        super().__init__(f"{flag}: {detail}")


def exif_datetime_original(path: str | os.PathLike) -> dt.datetime | None:
    """EXIF DateTimeOriginal (tag 36867, else DateTime 306) as a naive datetime, or None
    when the image has none. Raises :class:`FrameUnusable` when it is not an image, and
    (``no_timestamp``) when its EXIF is too damaged to give the time: Pillow's warnings on
    damaged tags ("Tag data larger than file", "Truncated File Read") become that flag's
    reason instead of raw Python warnings."""
    import warnings

    from PIL import Image, UnidentifiedImageError

    check_frame_size(path)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            with Image.open(path) as img:
                exif = img.getexif()
                value = exif.get_ifd(0x8769).get(36867) or exif.get(306)
    except (OSError, SyntaxError, ValueError, UnidentifiedImageError,
            Image.DecompressionBombError) as exc:
        # Flags carry the file's name, not where the folder happens to be.
        detail = str(exc).replace(str(path), Path(path).name)
        raise FrameUnusable("unreadable", f"{Path(path).name}: not an image ({detail})"
                            ) from None
    if not value and caught:
        raise FrameUnusable("no_timestamp", f"{Path(path).name}: its EXIF is damaged "
                            f"({caught[0].message}), no DateTimeOriginal read from it; "
                            f"set [camera] timestamp to a strptime pattern of the file "
                            f"names (e.g. 'IMG_%Y%m%d_%H%M%S') if they hold the time")
    if not value:
        return None
    try:
        return dt.datetime.strptime(str(value).strip("\x00 "), "%Y:%m:%d %H:%M:%S")
    except ValueError:
        return None


def frame_time(path: Path, timestamp: str, tz: zoneinfo.ZoneInfo) -> dt.datetime:
    """The UTC time of one frame, from EXIF (``timestamp="exif"``) or the file name.
    Raises :class:`FrameUnusable` (``no_timestamp``, or ``unreadable`` for a file that
    is not an image) when it has none."""
    if timestamp == "exif":
        local = exif_datetime_original(path)
        if local is None:
            raise FrameUnusable("no_timestamp", f"{path.name}: no EXIF DateTimeOriginal in "
                                "this image; set [camera] timestamp to a strptime pattern "
                                "of the file names (e.g. 'IMG_%Y%m%d_%H%M%S')")
    else:
        try:
            # a pattern that ends in the file's extension (CONE_%Y%m%d.jpg) reads the
            # whole name (strptime matches literals without regard to case)
            suffix = os.path.splitext(timestamp)[1]
            with_suffix = bool(suffix) and "%" not in suffix
            local = dt.datetime.strptime(path.name if with_suffix else path.stem, timestamp)
        except ValueError as exc:
            raise FrameUnusable("no_timestamp", f"{path.name}: file name does not match "
                                f"[camera] timestamp pattern {timestamp!r} ({exc}); rename "
                                "the file, move it out of the frames folder or fix the "
                                "pattern") from None
    lo, hi = FRAME_YEARS
    if not lo <= local.year <= hi:
        raise FrameUnusable("no_timestamp", f"{path.name}: its time {local.isoformat()} "
                            f"lies outside the years {lo}-{hi} (a camera clock not set?); "
                            f"correct the time or move the file out of the frames folder")
    if local.tzinfo is None:
        local = local.replace(tzinfo=tz)
    return local.astimezone(dt.UTC)


def discover_frames(folder: str | os.PathLike, *, timestamp: str = "exif",
                    timezone: str = "UTC",
                    expected_interval_s: float | None = None) -> FrameList:
    """All JPEG/PNG/TIFF files of ``folder``, with times, sorted; duplicates dropped.

    A gap is an interval longer than 1.5 x ``expected_interval_s`` (default: the median
    interval). Files whose time cannot be read (``no_timestamp``) or that are not images
    (``unreadable``) are listed in ``unusable`` with the reason; only when no file has a
    time is it an :class:`InputDataError`.
    """
    folder = Path(folder)
    tz = zoneinfo.ZoneInfo(timezone)
    why = unreadable_reason(folder, folder=True)
    if why is not None:
        raise InputDataError(f"the frames folder {why}", path=folder)
    paths, unusable = [], []
    for p in sorted(p for p in folder.iterdir() if p.suffix.lower() in FRAME_SUFFIXES):
        why = unreadable_reason(p)
        if why is None:
            paths.append(p)
        elif why != "is a folder":       # a link loop, a dangling link, a socket: listed
            unusable.append((p, f"unreadable: {p.name}: {why}"))
    if not paths:
        raise InputDataError(f"no JPEG, PNG or TIFF frames in this folder "
                             f"(suffixes {', '.join(FRAME_SUFFIXES)})", path=folder)
    timed = []
    for p in paths:
        try:
            timed.append((frame_time(p, timestamp, tz), p))
        except FrameUnusable as exc:
            unusable.append((p, str(exc)))
    if not timed:
        reasons = sorted({why.split(":", 1)[0] for _, why in unusable})
        raise InputDataError(f"none of the {len(paths)} frames in this folder has a readable "
                             f"time ({', '.join(reasons)}); the first: {unusable[0][1]}",
                             path=folder)
    timed.sort(key=lambda tp: (tp[0], tp[1].name))
    frames: list[Frame] = []
    duplicates = []
    for time, path in timed:
        if frames and frames[-1].time == time:
            duplicates.append((frames[-1].name, path.name))
            continue
        frames.append(Frame(path=path, time=time))
    gaps = []
    if len(frames) > 2:
        steps = np.array([(b.time - a.time).total_seconds()
                          for a, b in itertools.pairwise(frames)])
        interval = expected_interval_s or float(np.median(steps))
        gaps = [(a.name, b.name, float(s))
                for a, b, s in zip(frames[:-1], frames[1:], steps, strict=True)
                if s > 1.5 * interval]
    return FrameList(frames=tuple(frames), duplicates=tuple(duplicates), gaps=tuple(gaps),
                     unusable=tuple(unusable))


# --------------------------------------------------------------------------- reading


def _decode_jpeg_gray(path: Path) -> np.ndarray | None:
    """Decode a JPEG strictly as 8-bit grey with libjpeg-turbo (simplejpeg): a warning
    of the decoder (a file cut short, a corrupt or prematurely ended data segment, which
    OpenCV would decode as grey filler) raises :class:`FrameUnusable`. Returns None when
    the header is not one libjpeg-turbo's simple API reads (the caller falls back)."""
    import simplejpeg

    data = path.read_bytes()
    try:
        return simplejpeg.decode_jpeg(data, colorspace="GRAY", strict=True)[..., 0]
    except ValueError as exc:
        message = str(exc)
        if "tjDecompressHeader" in message:
            return None
        if "premature end" in message.lower():
            raise FrameUnusable("truncated", f"{path.name}: {message}") from None
        raise FrameUnusable("unreadable", f"{path.name}: corrupt JPEG data ({message})"
                            ) from None


def read_gray(path: str | os.PathLike) -> np.ndarray:
    """Decode a frame as 8-bit grey (luma only, which is what every later step uses).

    JPEGs are decoded strictly (any decoder warning makes the frame unusable: a file
    cut short decodes with grey filler otherwise); other formats by OpenCV.
    Raises :class:`FrameUnusable` (``unreadable`` or ``truncated``) for a bad file.
    """
    path = Path(path)
    img = None
    check_frame_size(path)
    if path.suffix.lower() in (".jpg", ".jpeg"):
        img = _decode_jpeg_gray(path)
    if img is None:
        try:
            img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE | cv2.IMREAD_IGNORE_ORIENTATION)
        except cv2.error as exc:          # (OpenCV's own size limit, a damaged header)
            text = str(exc).strip().splitlines()[-1][:200] if str(exc).strip() else ""
            raise FrameUnusable("unreadable", f"{path.name}: OpenCV cannot decode this "
                                f"file ({text})") from None
    if img is None:
        raise FrameUnusable("unreadable", f"{path.name}: OpenCV cannot decode this file")
    if img.dtype != np.uint8:
        img = cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return np.ascontiguousarray(img)


# --------------------------------------------------------------------------- quality


@dataclasses.dataclass(frozen=True)
class QualityThresholds:
    """Limits of the frame checks; the relative ones compare with the reference frame.

    A dim frame is **dark** only when its static points can no longer be measured: its
    median grey is below ``dark_median`` [0-255] AND the static region's spread of grey
    levels (p95 - p5) is below ``dark_min_spread`` [grey levels] or below
    ``dark_min_snr`` times the sensor noise (Immerkaer's estimate). A dusk frame in
    which the scene still stands out (median 28, spread 25, noise 1) stays usable; the
    cones are then judged by their own contrast and signal to noise
    (:mod:`dirtcone.timelapse.apex`). ``saturated_fraction``: fraction of pixels at
    >= 250 above which it is over-exposed. ``sharpness_ratio``: high-frequency energy
    (relative to the reference) below which it is blurred. ``contrast_ratio``:
    Michelson contrast of the static region (relative to the reference; a gain, such as
    dusk, leaves it unchanged, air light lowers it) below which it is foggy.
    """

    dark_median: float = 30.0
    dark_min_spread: float = 12.0
    dark_min_snr: float = 8.0
    saturated_fraction: float = 0.25
    sharpness_ratio: float = 0.25
    contrast_ratio: float = 0.35


@dataclasses.dataclass(frozen=True)
class FrameStats:
    median: float
    saturated_fraction: float
    sharpness: float
    contrast: float
    spread: float = math.nan   #: p95 - p5 of the static region [grey levels]
    noise: float = math.nan    #: sensor noise there (Immerkaer) [grey levels]


def frame_stats(small: np.ndarray, mask: np.ndarray | None = None) -> FrameStats:
    """Exposure, sharpness and contrast of a (downscaled) 8-bit grey frame; the median,
    sharpness and contrast on the static region ``mask``, saturation on the whole frame.

    Sharpness is var(Laplacian) / var(image) on the static region: a ratio, so a change
    of exposure (gain) leaves it unchanged while blur lowers it. Contrast is the
    Michelson contrast (p95 - p5) / (p95 + p5): haze adds air light to both and lowers it.
    """
    saturated = float(cv2.calcHist([small], [0], None, [256], [0, 256]).ravel()[250:].sum())
    if mask is not None:
        # Only the static region's bounding box (and a pixel around it, for the
        # Laplacian) is read: the same statistics, a fraction of the work.
        x, y, w, h = cv2.boundingRect((mask > 0).astype(np.uint8))
        w, h = max(w, 1), max(h, 1)  # an empty mask: as before, statistics of nothing
        x0, y0 = max(0, x - 1), max(0, y - 1)
        x1, y1 = min(small.shape[1], x + w + 1), min(small.shape[0], y + h + 1)
        region = small[y0:y1, x0:x1]
        region_mask = (mask[y0:y1, x0:x1] > 0).astype(np.uint8)
    else:
        region, region_mask = small, None
    # Percentiles from the 256-bin histogram (exact for 8-bit grey, and fast).
    hist = cv2.calcHist([region], [0], region_mask, [256], [0, 256]).ravel()
    cdf = np.cumsum(hist) / max(1.0, hist.sum())
    p5, p50, p95 = (float(np.searchsorted(cdf, q)) for q in (0.05, 0.5, 0.95))
    _, std = cv2.meanStdDev(region, mask=region_mask)
    lap = cv2.Laplacian(region, cv2.CV_32F, ksize=3)
    _, lap_std = cv2.meanStdDev(lap, mask=region_mask)
    var = float(std[0, 0]) ** 2
    return FrameStats(median=p50, saturated_fraction=saturated / small.size,
                      sharpness=float(lap_std[0, 0]) ** 2 / var if var > 1e-6 else 0.0,
                      contrast=(p95 - p5) / (p95 + p5) if p95 + p5 > 0 else 0.0,
                      spread=p95 - p5, noise=_noise(region, region_mask))


def _noise(region: np.ndarray, mask: np.ndarray | None) -> float:
    """Sensor noise [grey levels] of a grey region (Immerkaer 1996: the median absolute
    response to the difference of two Laplacians, which cancels smooth structure)."""
    kernel = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)
    r = np.abs(cv2.filter2D(region.astype(np.float32), cv2.CV_32F, kernel))
    values = r[mask > 0] if mask is not None else r.ravel()
    if values.size == 0:
        return math.nan
    return float(np.median(values)) / 0.6745 / 6.0


def check_quality(stats: FrameStats, reference: FrameStats | None,
                  thresholds: QualityThresholds = QualityThresholds()) -> str | None:
    """The reason a frame is unusable (``dark``, ``over_exposed``, ``blurred``,
    ``low_contrast``), or None when it passes."""
    if stats.median < thresholds.dark_median:
        snr = stats.spread / max(stats.noise, 0.5) if math.isfinite(stats.noise) else math.inf
        if not (stats.spread >= thresholds.dark_min_spread and snr >= thresholds.dark_min_snr):
            return (f"dark (median grey {stats.median:.0f} < {thresholds.dark_median:.0f}, "
                    f"static spread {stats.spread:.0f} grey levels, signal to noise "
                    f"{snr:.1f}: too dim to measure)")
    if stats.saturated_fraction > thresholds.saturated_fraction:
        return f"over_exposed ({100 * stats.saturated_fraction:.0f}% saturated pixels)"
    if reference is not None:
        if stats.contrast < thresholds.contrast_ratio * reference.contrast:
            return (f"low_contrast (fog or haze: contrast {stats.contrast:.2f} vs "
                    f"{reference.contrast:.2f} on the reference)")
        if stats.sharpness < thresholds.sharpness_ratio * reference.sharpness:
            return (f"blurred (sharpness {stats.sharpness:.3f} vs {reference.sharpness:.3f} "
                    f"on the reference)")
    return None
