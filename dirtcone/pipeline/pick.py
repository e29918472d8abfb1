"""``dirtcone pick``: one self-contained HTML page to click a site's pixel coordinates.

The page shows the reference frame (embedded in the page: no server, no network). The user
clicks the static-mask polygons, the two scale points and each cone's top and base points
(zoom at the pointer with the wheel, pan with the right button or Shift + drag, name each
cone), sees them drawn, and copies or downloads the site file's tables (``[camera]
static_mask``, ``[camera.scale]``, ``[[cones]]``). From a site file, what it already gives
is drawn and can be edited, and ``dirtcone pick SITE.toml --merge picks.toml`` puts the
downloaded tables into it (:mod:`dirtcone.pipeline.site_merge`). From a frame, the page
also gives a whole site file to start from (:func:`skeleton_parts`): the frames folder, the
timestamp pattern guessed from the file names (or ``"exif"``), the time zone from EXIF
OffsetTime (else ``"UTC"``, marked CHECK), and every other required key marked CHECK.
"""

from __future__ import annotations

import base64
import datetime as dt
import os
import re
from pathlib import Path

from dirtcone.errors import ConfigError, InputDataError, InputNotFoundError

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp")


def _reference_frame(tl_site) -> Path:
    """The site's reference frame, or else its first frame that decodes and is not dark."""
    import numpy as np

    from dirtcone.timelapse.frames import FrameUnusable, discover_frames, read_gray

    frames = discover_frames(tl_site.frames_dir, timestamp=tl_site.camera.timestamp,
                             timezone=tl_site.camera.timezone)
    wanted = tl_site.camera.reference_frame
    for f in frames.frames:
        if wanted is not None and f.name != wanted:
            continue
        try:
            gray = read_gray(f.path)
        except FrameUnusable:
            continue
        if wanted is not None or float(np.median(gray)) > 40:
            return f.path
    if wanted is not None:
        raise InputDataError(f"[camera] reference_frame {wanted!r} is not a readable frame of "
                             f"{tl_site.frames_dir}", path=tl_site.source)
    raise InputDataError("no frame decodes with light enough to pick on",
                         path=tl_site.frames_dir)


def _image_payload(path: Path) -> tuple[str, str, int, int]:
    """(mime type, base64 data, width, height) of a frame as the browser will show it."""
    import cv2

    from dirtcone.timelapse.frames import FrameUnusable, check_frame_size

    try:
        check_frame_size(path)
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    except FrameUnusable as exc:
        raise InputDataError(f"cannot be shown: {exc}", path=path) from None
    except cv2.error as exc:
        text = str(exc).strip().splitlines()[-1][:200] if str(exc).strip() else ""
        raise InputDataError(f"not an image that can be decoded ({text})", path=path) from None
    if img is None:
        raise InputDataError("not an image that can be decoded", path=path)
    h, w = img.shape[:2]
    if path.suffix.lower() in (".jpg", ".jpeg"):
        return "image/jpeg", base64.b64encode(path.read_bytes()).decode("ascii"), w, h
    ok, png = cv2.imencode(".png", img)
    if not ok:  # pragma: no cover - OpenCV encodes any image it decoded
        raise InputDataError("cannot re-encode the frame as PNG", path=path)
    return "image/png", base64.b64encode(png.tobytes()).decode("ascii"), w, h


#: date-time runs in frame names, most specific first: (regex, strptime codes); a regex's
#: groups are the separators, put back as written
_NAME_TIMES = [
    (r"(\d{4})-(\d{2})-(\d{2})([_T ])(\d{2})([-_.:]?)(\d{2})\6(\d{2})",
     lambda m: f"%Y-%m-%d{m[4]}%H{m[6]}%M{m[6]}%S"),
    (r"(\d{8})([_T-]?)(\d{6})", lambda m: f"%Y%m%d{m[2]}%H%M%S"),
    (r"(\d{8})([_T-]?)(\d{4})", lambda m: f"%Y%m%d{m[2]}%H%M"),
]


def guess_timestamp(names: list[str]) -> str | None:
    """A ``[camera] timestamp`` strptime pattern (of the names without their suffix) that
    reads every name of ``names``, from the first name's date-time run, or None."""
    stems = [os.path.splitext(n)[0] for n in names]
    if not stems:
        return None
    for regex, codes in _NAME_TIMES:
        m = re.search(regex, stems[0])
        if m is None:
            continue
        pattern = (stems[0][:m.start()].replace("%", "%%") + codes(m)
                   + stems[0][m.end():].replace("%", "%%"))
        try:
            for stem in stems:
                dt.datetime.strptime(stem, pattern)
        except ValueError:
            continue
        return pattern
    return None


def exif_utc_offset(path: Path) -> str | None:
    """The frame's EXIF OffsetTimeOriginal (or OffsetTime), e.g. ``"+02:00"``, or None."""
    from PIL import Image

    try:
        with Image.open(path) as img:
            ifd = img.getexif().get_ifd(0x8769)
    except (OSError, ValueError, SyntaxError):
        return None
    value = str(ifd.get(0x9011) or ifd.get(0x9010) or "").strip("\x00 ")
    return value if re.fullmatch(r"[+-]\d{2}:\d{2}", value) else None


def _toml_str(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def skeleton_parts(frame: Path, page_dir: Path) -> tuple[str, str]:
    """The site file the page gives for a new site, less what is clicked: its head (up to
    the ``[camera]`` keys that are not clicked) and its tail (``[model]``). The page puts
    the clicked ``[camera]`` keys, ``[camera.scale]`` and ``[[cones]]`` between them.
    Paths are relative to ``page_dir`` (the site file is saved beside the page)."""
    from dirtcone.pipeline.timezone_check import zone_name
    from dirtcone.timelapse.frames import exif_datetime_original

    frames_dir = frame.parent.resolve()
    folder = (frames_dir.relative_to(page_dir.resolve()).as_posix()
              if frames_dir.is_relative_to(page_dir.resolve()) else frames_dir.as_posix())
    names = sorted(p.name for p in frames_dir.iterdir()
                   if p.suffix.lower() in IMAGE_SUFFIXES)
    pattern = guess_timestamp(names)
    if pattern is not None:
        stamp = f"timestamp = {_toml_str(pattern)}    # read from the file names"
    else:
        try:
            has_exif = exif_datetime_original(frame) is not None
        except Exception:                               # (a frame the page shows anyway)
            has_exif = False
        stamp = ('timestamp = "exif"    # EXIF DateTimeOriginal' if has_exif else
                 'timestamp = "exif"    # CHECK: the frame has no EXIF time; give a strptime '
                 'pattern of the file names (e.g. "IMG_%Y%m%d_%H%M%S")')
    offset = exif_utc_offset(frame)
    hours = None if offset is None else int(offset[1:3]) * (1 if offset[0] == "+" else -1)
    if offset is not None and offset[4:] == "00":
        zone = (f"timezone = {_toml_str(zone_name(hours))}    # from EXIF OffsetTime "
                f"{offset} (Etc signs are inverted: Etc/GMT-2 is UTC+2)")
    else:
        why = (f"EXIF OffsetTime {offset} is no whole hour: give its IANA zone" if offset
               else "no EXIF OffsetTime in the frame")
        zone = f'timezone = "UTC"    # CHECK: the camera clock\'s zone ({why})'
    named = frames_dir.parent if frames_dir.name.lower() in ("frames", "images", "photos",
                                                            "dcim") else frames_dir
    name = re.sub(r"[^A-Za-z0-9_-]+", "_", named.name).strip("_") or "site"
    head = f"""# A site file for the frames in {folder}, written by dirtcone pick from {frame.name}.
# Fill in each line marked CHECK and click the points in the page, then check it with
#   dirtcone run SITE.toml --check
# Paths are relative to this file's folder: save it beside the pick page, or correct them.

[site]
name = {_toml_str(name)}
altitude_m = 0.0               # CHECK: the cones' altitude [m a.s.l.]
latitude_deg = 0.0             # CHECK [deg, north positive]
longitude_deg = 0.0            # CHECK [deg, east positive]; the clocks are checked against the sun

[weather]
file = "aws/station.dat"       # CHECK: the station's log
format = "toa5"                # CHECK: toa5, csv (then [weather.columns]) or netcdf
station_altitude_m = 0.0       # CHECK: the temperature sensor's altitude [m a.s.l.]
timezone = "UTC"               # CHECK: the logger clock's zone (a fixed offset: Etc/GMT-1 is UTC+1)

[camera]
frames = {_toml_str(folder)}
{stamp}
{zone}
"""
    tail = """
[model]
lambda_W_mK = 0.73             # CHECK: the dirt's thermal conductivity [W m-1 K-1]
"""
    return head, tail


def pick_page(source: str | os.PathLike, page_dir: str | os.PathLike | None = None
              ) -> tuple[str, Path]:
    """The page's HTML and the frame it shows, for a site file or an image file
    (``page_dir``: where the page is written, for the site-file skeleton's paths)."""
    import jinja2

    source = Path(source)
    if not source.is_file():
        raise InputNotFoundError("site file or frame", source)
    mask, scale_points, scale_length, cones = [], [], 1.0, []
    skeleton = None
    if source.suffix.lower() in IMAGE_SUFFIXES:
        from dirtcone.timelapse.frames import FrameUnusable, check_frame_size

        frame = source
        if frame.is_file():
            try:                    # (a damaged header: before anything decodes it)
                check_frame_size(frame)
            except FrameUnusable as exc:
                raise InputDataError(f"cannot be shown: {exc}", path=frame) from None
        skeleton = skeleton_parts(frame, Path(page_dir or "."))
    elif source.suffix.lower() == ".toml":
        from dirtcone.timelapse.site import load_timelapse_site

        tl = load_timelapse_site(source, require_cones=False)
        frame = _reference_frame(tl)
        mask = [[list(p) for p in poly] for poly in tl.camera.static_mask]
        if tl.camera.scale is not None:
            scale_points = [list(p) for p in tl.camera.scale.points_px]
            scale_length = tl.camera.scale.length_m
        cones = [{"name": c.name, "top": list(c.top_px), "left_base": list(c.left_base_px),
                  "right_base": list(c.right_base_px)} for c in tl.cones]
    else:
        raise ConfigError(f"{source}: give a site file (.toml) or a frame "
                          f"({', '.join(IMAGE_SUFFIXES)})")
    mime, data, w, h = _image_payload(frame)
    env = jinja2.Environment(loader=jinja2.PackageLoader("dirtcone.pipeline", "templates"),
                             autoescape=jinja2.select_autoescape(["html", "j2"]),
                             undefined=jinja2.StrictUndefined)
    html = env.get_template("pick.html.j2").render(
        frame_name=frame.name, width=w, height=h, mime=mime, image_base64=data, mask=mask,
        scale_points=scale_points, scale_length=scale_length, cones=cones,
        skeleton=skeleton, from_site=source.suffix.lower() == ".toml",
        site_file=source.name)
    return html, frame


def write_pick_page(source: str | os.PathLike, out: str | os.PathLike) -> Path:
    """Write the pick page of ``source`` to ``out`` (atomically; never over the source)."""
    from dirtcone.io import atomic_write

    out = Path(out)
    if out.resolve() == Path(source).resolve():
        raise ConfigError(f"--out {out} is the input: name another file")
    if out.suffix.lower() not in (".html", ".htm"):
        raise ConfigError(f"--out {out}: give an .html file name")
    html, _ = pick_page(source, out.parent)
    with atomic_write(out, "w", encoding="utf-8") as fh:
        fh.write(html)
    return out


def write_merged_site(site: str | os.PathLike, picks: str | os.PathLike,
                      out: str | os.PathLike) -> Path:
    """Write ``site`` with the tables of ``picks`` (the page's download) merged in, to
    ``out`` (atomically; never over either input): each key given replaces the site
    file's, nothing is declared twice (:func:`dirtcone.pipeline.site_merge.merge_site_text`)."""
    from dirtcone.io import atomic_write
    from dirtcone.pipeline.site_merge import merge_site_text

    site, picks, out = Path(site), Path(picks), Path(out)
    for given, what in ((site, "site file"), (picks, "--merge picks file")):
        if not given.is_file():
            raise InputNotFoundError(what, given)
        if out.resolve() == given.resolve():
            raise ConfigError(f"--out {out} is the {what}: name another file (inputs are "
                              f"never overwritten)")
    if out.suffix.lower() != ".toml":
        raise ConfigError(f"--out {out}: give a .toml file name")
    text = merge_site_text(site.read_text(encoding="utf-8"),
                           picks.read_text(encoding="utf-8"),
                           site_name=str(site), picks_name=str(picks))
    with atomic_write(out, "w", encoding="utf-8") as fh:
        fh.write(text)
    return out
