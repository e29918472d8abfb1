"""``dirtcone pick``: one self-contained HTML page to click a site's pixel coordinates.

The page shows the reference frame (embedded in the page: no server, no network). The user
clicks the static-mask polygons, the two scale points and each cone's top and base points
(zoom at the pointer with the wheel, pan with the right button or Shift + drag, name each
cone), sees them drawn, and copies or downloads the site file's tables (``[camera]
static_mask``, ``[camera.scale]``, ``[[cones]]``). From a site file, what it already gives
is drawn and can be edited.
"""

from __future__ import annotations

import base64
import os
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

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise InputDataError("not an image that can be decoded", path=path)
    h, w = img.shape[:2]
    if path.suffix.lower() in (".jpg", ".jpeg"):
        return "image/jpeg", base64.b64encode(path.read_bytes()).decode("ascii"), w, h
    ok, png = cv2.imencode(".png", img)
    if not ok:  # pragma: no cover - OpenCV encodes any image it decoded
        raise InputDataError("cannot re-encode the frame as PNG", path=path)
    return "image/png", base64.b64encode(png.tobytes()).decode("ascii"), w, h


def pick_page(source: str | os.PathLike) -> tuple[str, Path]:
    """The page's HTML and the frame it shows, for a site file or an image file."""
    import jinja2

    source = Path(source)
    if not source.is_file():
        raise InputNotFoundError("site file or frame", source)
    mask, scale_points, scale_length, cones = [], [], 1.0, []
    if source.suffix.lower() in IMAGE_SUFFIXES:
        frame = source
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
        scale_points=scale_points, scale_length=scale_length, cones=cones)
    return html, frame


def write_pick_page(source: str | os.PathLike, out: str | os.PathLike) -> Path:
    """Write the pick page of ``source`` to ``out`` (atomically; never over the source)."""
    from dirtcone.io import atomic_write

    out = Path(out)
    if out.resolve() == Path(source).resolve():
        raise ConfigError(f"--out {out} is the input: name another file")
    if out.suffix.lower() not in (".html", ".htm"):
        raise ConfigError(f"--out {out}: give an .html file name")
    html, _ = pick_page(source)
    with atomic_write(out, "w", encoding="utf-8") as fh:
        fh.write(html)
    return out
