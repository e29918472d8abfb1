"""The site's setup on its reference frame, before any long stage: is it what I meant?

One picture (``qa/setup.png``): the reference frame the tracker will use, with the static
mask shaded (the stabiliser's textured patches in it marked), the scale object's two
points and its length, and each cone's top and base points with its name. It is drawn by
``dirtcone run --check`` (which then stops) and at the start of every track stage, and
the report shows it. :func:`check_setup` also returns the facts a user checks against
the field notes (frame count and period, reference frame, image scale), with the camera
clock's time-zone check against the sun.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

#: colours of the three points (the same in every figure of the report)
POINT_COLOURS = {"top": "#d62728", "left_base": "#2ca02c", "right_base": "#1f77b4"}
POINT_LABELS = {"top": "top", "left_base": "left base", "right_base": "right base"}


@dataclass
class SetupFacts:
    n_frames: int
    first_utc: str
    last_utc: str
    reference_frame: str
    size_px: tuple[int, int]
    px_per_m: float | None
    n_static_patches: int
    picture: Path | None
    warnings: list[str] = field(default_factory=list)
    #: what could not be checked, and why (daily frames: the camera clock)
    notes: list[str] = field(default_factory=list)

    def line(self) -> str:
        scale = f"scale {self.px_per_m:.1f} px/m; " if self.px_per_m else ""
        return (f"{self.n_frames} frames {self.first_utc} to {self.last_utc} UTC; reference "
                f"{self.reference_frame} ({self.size_px[0]}x{self.size_px[1]} px); {scale}"
                f"{self.n_static_patches} textured patches in the static mask")


def _colour_frame(path: Path, grey: np.ndarray) -> np.ndarray:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None or img.shape[:2] != grey.shape[:2]:
        return np.dstack([grey] * 3)
    return img[:, :, ::-1]


def draw_setup(tl_site, ctx, path: str | os.PathLike, *, max_width_px: int = 1600) -> Path:
    """Draw the setup picture of a time-lapse site (``ctx``: its
    :class:`dirtcone.timelapse.process.Context`) to ``path``."""
    from dirtcone.plotting import figures

    plt = figures()   # (no pyplot: the backend is left alone)
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    from dirtcone.io import save_figure

    img = _colour_frame(ctx.reference_frame.path, ctx.reference)
    h, w = img.shape[:2]
    width_px = min(w, max_width_px)
    dpi = 100
    fig = plt.figure(figsize=(width_px / dpi, width_px / dpi * h / w + 0.45), dpi=dpi)
    ax = fig.add_axes((0, 0.45 / (width_px / dpi * h / w + 0.45), 1, 1 - 0.45 / (
        width_px / dpi * h / w + 0.45)))
    ax.imshow(img, interpolation="lanczos" if w > width_px else "nearest")
    mask = ctx.mask > 0
    overlay = np.zeros((h, w, 4))
    overlay[mask] = (0.0, 0.8, 1.0, 0.25)
    ax.imshow(overlay)
    ax.contour(mask.astype(float), levels=[0.5], colors=["#00ccff"], linewidths=1.2)
    for patch in getattr(ctx.stabilizer, "patches", [])[:400]:
        xy = _patch_xy(patch)
        if xy is not None:
            ax.plot(*xy, "s", ms=3, mfc="none", mec="#00ccff", mew=0.6)
    scale = tl_site.camera.scale
    fs = max(8, min(12, w / 100))
    if scale is not None:
        (x0, y0), (x1, y1) = scale.points_px
        ax.plot([x0, x1], [y0, y1], "-", color="#ffdd00", lw=2)
        ax.plot([x0, x1], [y0, y1], "o", ms=6, mfc="none", mec="#ffdd00", mew=2)
        right = max(x0, x1) > 0.7 * w
        ax.annotate(f"scale {scale.length_m:g} m = {scale.distance_px:.0f} px",
                    (min(x0, x1) if right else max(x0, x1), 0.5 * (y0 + y1)),
                    xytext=(-8 if right else 8, 0), textcoords="offset points",
                    ha="right" if right else "left", va="center", color="#ffdd00",
                    fontsize=fs, fontweight="bold", bbox={"fc": "black", "alpha": 0.5, "lw": 0})
    for cone in tl_site.cones:
        pts = cone.points()
        for name, (x, y) in pts.items():
            ax.plot(x, y, "+", ms=12, mew=2, color=POINT_COLOURS[name])
        ax.plot([pts["left_base"][0], pts["top"][0], pts["right_base"][0]],
                [pts["left_base"][1], pts["top"][1], pts["right_base"][1]], "-", lw=0.8,
                color="white", alpha=0.7)
        ax.annotate(cone.name, pts["top"], xytext=(0, 14), textcoords="offset points",
                    ha="center", color="white", fontsize=fs, fontweight="bold",
                    bbox={"fc": "black", "alpha": 0.5, "lw": 0})
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.set_axis_off()
    handles = [Patch(fc=(0, 0.8, 1, 0.25), ec="#00ccff", label="static mask"),
               Line2D([], [], ls="none", marker="s", mfc="none", mec="#00ccff",
                      label="textured patches"),
               Line2D([], [], color="#ffdd00", marker="o", mfc="none", label="scale points")]
    handles += [Line2D([], [], ls="none", marker="+", ms=10, mew=2, color=c,
                       label=POINT_LABELS[k]) for k, c in POINT_COLOURS.items()]
    fig.legend(handles=handles, loc="lower center", ncols=len(handles), fontsize=9,
               frameon=False, borderaxespad=0.2)
    return save_figure(fig, path, dpi=dpi)


def _patch_xy(patch):
    for names in (("x", "y"), ("cx", "cy"), ("x_px", "y_px")):
        if all(hasattr(patch, n) for n in names):
            return tuple(float(getattr(patch, n)) for n in names)
    try:
        x, y = patch[:2]
        return float(x), float(y)
    except (TypeError, ValueError, IndexError):
        return None


def check_setup(tl_site, picture: str | os.PathLike | None, *,
                longitude_deg: float | None = None) -> SetupFacts:
    """Find the frames and the reference, check the points lie inside it, draw the setup
    picture (when ``picture`` is given), and check the camera clock against the sun."""
    from dirtcone.pipeline.timezone_check import camera_clock_check
    from dirtcone.timelapse.process import Context, _discover, check_points_inside

    frames = _discover(tl_site)
    ctx = Context(tl_site, frames, tl_site.camera.processing)
    if tl_site.cones:
        check_points_inside(tl_site, ctx.reference.shape, ctx.reference_frame.name)
    drawn = draw_setup(tl_site, ctx, picture) if picture is not None else None
    times = [f.time for f in frames.frames]
    warnings = []
    clock = camera_clock_check(frames.frames, longitude_deg=longitude_deg,
                               declared_zone=tl_site.camera.timezone)
    if clock.warning:
        warnings.append(clock.warning)
    scale = tl_site.camera.scale
    return SetupFacts(
        n_frames=len(frames.frames),
        first_utc=min(times).strftime("%Y-%m-%d %H:%M") if times else "–",
        last_utc=max(times).strftime("%Y-%m-%d %H:%M") if times else "–",
        reference_frame=ctx.reference_frame.name,
        size_px=(int(ctx.reference.shape[1]), int(ctx.reference.shape[0])),
        px_per_m=None if scale is None else scale.px_per_m,
        n_static_patches=len(getattr(ctx.stabilizer, "patches", [])),
        picture=drawn, warnings=warnings, notes=[clock.note] if clock.note else [])


@dataclass
class SiteCheck:
    site: str
    lines: list[str]
    warnings: list[str]
    picture: Path | None


def check_sites(site_paths, out_dir: str | os.PathLike) -> list[SiteCheck]:
    """``dirtcone run --check``: every site file read and checked as ``run`` does, each
    field site's setup picture drawn (``OUT/qa/setup.png``, or ``OUT/SITE/qa/setup.png``
    for several sites) and its station series read and checked; no stage runs."""
    import xarray as xr  # noqa: F401 (the weather reader's dependency, imported early)

    from dirtcone.pipeline.plots_station import summary_line
    from dirtcone.pipeline.preflight import (
        check_out_dir,
        load_sites,
        refuse_overwriting_inputs,
    )
    from dirtcone.pipeline.site import timelapse_site, weather_site
    from dirtcone.pipeline.timezone_check import station_timezone_warning
    from dirtcone.weather.station import load_weather

    out_dir = Path(out_dir)
    check_out_dir(out_dir)
    sites = load_sites(site_paths)
    multi = len(sites) > 1
    out_of = {s.name: (out_dir / s.name if multi else out_dir) for s in sites}
    refuse_overwriting_inputs(sites, out_of, out_dir)
    checks = []
    for s in sites:
        lines, warnings, picture = [], [], None
        if s.kind == "field":
            lon = s.data.get("site", {}).get("longitude_deg")
            facts = check_setup(timelapse_site(s), out_of[s.name] / "qa" / "setup.png",
                                longitude_deg=lon)
            picture = facts.picture
            lines.append("camera: " + facts.line())
            lines += [f"camera: {note}" for note in facts.notes]
            warnings += facts.warnings
            wsite = weather_site(s)
            ds = load_weather(wsite)
            lines.append("station: " + summary_line(ds, wsite.weather_file).removeprefix(
                "wrote "))
            tz = station_timezone_warning(ds, wsite)
            if tz:
                warnings.append(tz)
            n_models = len(s.cone_models)
            lines.append(f"cones: {len(timelapse_site(s).cones)} tracked, {n_models} with "
                         f"[cones.model]" + ("" if n_models else
                                             " (run: track, weather and melt only)"))
        else:
            lines.append(f"lab site: {s.lab.observations}")
        checks.append(SiteCheck(s.name, lines, warnings, picture))
    return checks
