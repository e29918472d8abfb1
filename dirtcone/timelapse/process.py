"""The time-lapse jobs: ``stabilize`` and ``track`` over a site's frames, streaming.

Frames are decoded one at a time and forgotten (memory stays flat in the number of
frames); each output row is written as soon as its frame is done, into temporary files
renamed onto the outputs at the end (an interrupted run leaves no partial output).
Stabilisation alone is independent frame by frame and runs in batches through
:func:`dirtcone.executors.make_executor`; tracking follows the sequence in order.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import logging
import math
import os
from pathlib import Path

import numpy as np

from dirtcone.errors import InputDataError
from dirtcone.executors import make_executor
from dirtcone.provenance import csv_header_lines, provenance
from dirtcone.timelapse import geometry, qa
from dirtcone.timelapse.frames import (
    Frame,
    FrameList,
    FrameStats,
    FrameUnusable,
    QualityThresholds,
    check_quality,
    discover_frames,
    frame_stats,
    read_gray,
)
from dirtcone.timelapse.options import ProcessOptions
from dirtcone.timelapse.picks import PICK_COLUMNS, Picks, read_picks, write_picks_rows
from dirtcone.timelapse.scales import assumption_note, cone_scales, measure_row
from dirtcone.timelapse.site import POINT_NAMES, TimelapseSite
from dirtcone.timelapse.stabilize import (
    MATRIX_COLUMNS,
    Registration,
    Stabilizer,
    apply_matrix,
    default_static_mask,
    failed_registration,
    polygon_mask,
    pyramid_down,
    pyramid_levels,
)
from dirtcone.timelapse.track import (
    ConeTracker,
    PointTracker,
    TrackingOptions,
    height_m,
    ice_lowering_m,
    window_sizes_px,
)

log = logging.getLogger(__name__)

STABILIZATION_COLUMNS = ("time", "frame", "model", *MATRIX_COLUMNS, "residual_px", "inliers",
                         "flag")
#: What tracks.csv's z_ice_m means; its ``# z_ice_m:`` header line tells the file apart from
#: the old form (ice-surface level, up positive), which readers negate with a warning.
Z_ICE_MEANING = "bare-ice lowering since the reference frame, positive downward [m]"
TRACK_COLUMNS = ("time", "frame", "cone", "top_x_px", "top_y_px", "left_x_px", "left_y_px",
                 "right_x_px", "right_y_px", "H_m", "z_ice_m", "quality", "flag",
                 "H_sigma_m", "z_ice_sigma_m", "scale_method", "H_scale_sigma_m", "H_smooth_m",
                 "H_smooth_sigma_m", "z_ice_smooth_m", "z_ice_smooth_sigma_m", "smooth_flag")
#: The columns that :func:`add_smoothed` appends (the series smoothed over time).
SMOOTH_COLUMNS = TRACK_COLUMNS[-5:]
SCALE_CHECK_COLUMNS = ("time", "frame", "p0_x_px", "p0_y_px", "p1_x_px", "p1_y_px",
                       "near_field_shift_m", "flag")
POINT_QUALITY_COLUMNS = ("time", "frame", "cone", "point", "x_px", "y_px", "peak",
                         "peak_ratio", "fb_error_px", "flag")


@dataclasses.dataclass(frozen=True)
class FrameOutcome:
    frame: Frame
    registration: Registration
    stats: FrameStats | None

    @property
    def flag(self) -> str:
        return self.registration.flag


class Context:
    """What every frame is compared with: the reference frame, its static mask, its
    statistics and the stabiliser built on it."""

    def __init__(self, site: TimelapseSite, frames: FrameList, options: ProcessOptions):
        self.site = site
        self.options = options
        self.reference_frame, self.reference = self._find_reference(frames)
        self.mask = mask = self._static_mask(self.reference.shape)
        self.stabilizer = Stabilizer(self.reference, mask, options.stabilization)
        if len(self.stabilizer.patches) < options.stabilization.min_inliers:
            raise InputDataError(
                f"the static region of the reference frame {self.reference_frame.name} has "
                f"only {len(self.stabilizer.patches)} textured patches (at least "
                f"{options.stabilization.min_inliers} needed): widen [camera] static_mask "
                f"to cover more rock or mountain", path=site.source)
        self.stats_mask = self.stabilizer.coarse_mask
        self.reference_stats = frame_stats(self.stabilizer.coarse(self.reference),
                                           self.stats_mask)

    def _static_mask(self, shape: tuple[int, ...]) -> np.ndarray:
        site = self.site
        if not site.camera.static_mask:
            return default_static_mask(shape, [c.top_px[1] for c in site.cones])
        mask = polygon_mask(shape, site.camera.static_mask)
        if not mask.any():
            raise InputDataError("[camera] static_mask covers no pixel of the reference "
                                 f"frame ({shape[1]}x{shape[0]} px)", path=site.source)
        return mask

    def _reference_check(self, gray: np.ndarray) -> str | None:
        """The absolute frame checks (dark, over-exposed) of a candidate reference, made
        as every frame's are: on the stabiliser's pyramid level and static region."""
        levels = pyramid_levels(gray.shape, self.options.stabilization.coarse_size_px)
        small_mask = pyramid_down(self._static_mask(gray.shape), levels)
        return check_quality(frame_stats(pyramid_down(gray, levels), small_mask >= 128), None,
                             self.options.quality)

    def _find_reference(self, frames: FrameList) -> tuple[Frame, np.ndarray]:
        wanted = self.site.camera.reference_frame
        candidates = [f for f in frames.frames if wanted is None or f.name == wanted]
        if wanted is not None and not candidates:
            raise InputDataError(f"[camera] reference_frame {wanted!r} is not among the "
                                 f"frames of {self.site.frames_dir}", path=self.site.source)
        for frame in candidates:
            try:
                gray = read_gray(frame.path)
            except FrameUnusable as exc:
                if wanted is not None:
                    raise InputDataError(f"[camera] reference_frame cannot be used: {exc}",
                                         path=self.site.source) from None
                continue
            reason = self._reference_check(gray)
            if reason is None:
                return frame, gray
            if wanted is not None:
                raise InputDataError(f"[camera] reference_frame cannot be used: {reason}",
                                     path=self.site.source)
        raise InputDataError("no frame can serve as the reference (all unreadable, dark or "
                             "over-exposed)", path=self.site.frames_dir)

    def process(self, frame: Frame, initial: np.ndarray | None
                ) -> tuple[np.ndarray | None, FrameOutcome]:
        """Decode, check and register one frame; the image is returned for tracking."""
        try:
            gray = read_gray(frame.path)
        except FrameUnusable as exc:
            return None, FrameOutcome(frame, failed_registration(str(exc)), None)
        if gray.shape != self.reference.shape:
            reg = failed_registration(
                f"size_changed ({gray.shape[1]}x{gray.shape[0]} px, reference "
                f"{self.reference.shape[1]}x{self.reference.shape[0]} px)")
            return None, FrameOutcome(frame, reg, None)
        is_reference = frame.path == self.reference_frame.path
        reason, stats, reg = check_and_register(self.stabilizer, gray, self.reference_stats,
                                                self.options.quality, initial=initial,
                                                is_reference=is_reference)
        if reason is not None:
            return None, FrameOutcome(frame, failed_registration(reason), stats)
        return gray, FrameOutcome(frame, reg, stats)


def check_and_register(stabilizer: Stabilizer, gray: np.ndarray, reference_stats: FrameStats,
                       thresholds: QualityThresholds, *, initial: np.ndarray | None = None,
                       is_reference: bool = False
                       ) -> tuple[str | None, FrameStats, Registration | None]:
    """The frame checks and the registration of one decoded full-resolution frame, as
    `track` and `stabilize` make them: (the reason it is flagged or None, its
    statistics, its registration, None when flagged by the checks).

    With a previous frame's matrix ``initial`` the refinement starts from it; when that
    holds, feature matching is skipped and the checks read the static region where the
    refined matrix puts it. Otherwise the checks run first (on the feature estimate)
    and the frame is registered from the features (else ``initial``, searched wider).
    """
    stab = stabilizer
    mid, small = stab.pyramid(gray)
    reg = None
    if (not is_reference and stab.options.predict and stab.options.refine != "none"
            and initial is not None and np.all(np.isfinite(initial))):
        reg = stab.refine(gray, initial, mid=mid)
        reg = dataclasses.replace(reg, start="previous") if reg.ok else None
    reason, stats, coarse_m = check_frame(
        stab, small, reference_stats, thresholds, initial=initial, is_reference=is_reference,
        estimate=None if reg is None else reg.matrix)
    if reason is not None:
        return reason, stats, None
    if is_reference:
        reg = Registration(matrix=np.eye(3), model="reference", residual_px=0.0,
                           inliers=len(stab.patches))
    elif reg is None:
        reg = stab.register(gray, initial, mid=mid, small=small, coarse_matrix=coarse_m,
                            predict=False)
    return None, stats, reg


def check_frame(stabilizer: Stabilizer, small: np.ndarray, reference_stats: FrameStats,
                thresholds: QualityThresholds, *, initial: np.ndarray | None = None,
                is_reference: bool = False, estimate: np.ndarray | None = None
                ) -> tuple[str | None, FrameStats, np.ndarray | None]:
    """The quality checks of one frame at its pyramid level ``small``: (reason or None,
    its statistics, the coarse frame-to-reference estimate or None).

    The checks look at the static region where this frame sees it, moved by
    ``estimate`` (the frame's registration, when it is already known), else by the
    coarse feature estimate, else by ``initial`` (the previous frame's matrix): after a
    large shake the reference's mask would cover sky or ice and fake a low contrast."""
    coarse_m = None
    if estimate is None and not is_reference:
        coarse_m = stabilizer.coarse_transform(small)
        estimate = coarse_m if coarse_m is not None else initial
    stats = frame_stats(small, stabilizer.coarse_mask_in_frame(estimate))
    return check_quality(stats, reference_stats, thresholds), stats, coarse_m


def _stabilization_row(outcome: FrameOutcome) -> list:
    reg = outcome.registration
    return [outcome.frame.time.isoformat(), outcome.frame.name, reg.model,
            *[f"{v:.10g}" for v in reg.matrix.ravel()],
            f"{reg.residual_px:.4f}", reg.inliers, reg.flag]


def _unusable_stabilization_rows(frames: FrameList) -> list[list]:
    """Rows for files whose time could not be read (no time; flag says why)."""
    return [["", path.name, "none", *["nan"] * 9, "nan", 0, why]
            for path, why in frames.unusable]


def _header(fh, record, columns) -> csv.writer:
    for line in csv_header_lines(record):
        fh.write(line + "\n")
    writer = csv.writer(fh)
    writer.writerow(columns)
    return writer


@contextlib.contextmanager
def _csv_out(path: Path, record, columns):
    from dirtcone.io import atomic_write

    with atomic_write(path, "w", newline="", encoding="utf-8") as fh:
        yield _header(fh, record, columns)


def _record(site: TimelapseSite, options: ProcessOptions, command: str | None,
            frames: FrameList, ref: Frame | None = None) -> dict:
    extra = {"frames": len(frames.frames), "frames_dir": str(site.frames_dir),
             "discovery": frames.report(), "z_ice_m": Z_ICE_MEANING}
    if ref is not None:
        extra["reference_frame"] = ref.name
    return provenance(config={"site": site, "options": options},
                      inputs=[site.source] if site.source else [], command=command,
                      extra=extra)


def _discover(site: TimelapseSite) -> FrameList:
    """The site's frames, with what discovery noticed logged."""
    frames = discover_frames(site.frames_dir, timestamp=site.camera.timestamp,
                             timezone=site.camera.timezone,
                             expected_interval_s=site.camera.expected_interval_s)
    for line in frames.report():
        log.info(line)
    return frames


def _stabilize_batch(site: TimelapseSite, options: ProcessOptions,
                     frames: FrameList, batch: tuple[Frame, ...],
                     progress: bool = False) -> list[list]:
    ctx = Context(site, frames, options)
    rows, initial = [], None
    if progress:
        from tqdm import tqdm

        batch = tqdm(batch, desc="frames", unit="frame", leave=False)
    for frame in batch:
        _, outcome = ctx.process(frame, initial)
        if outcome.registration.ok:
            initial = outcome.registration.matrix
        rows.append(_stabilization_row(outcome))
    return rows


def run_stabilize(site: TimelapseSite, out_dir: str | os.PathLike, *,
                  options: ProcessOptions | None = None, workers: int | None = None,
                  scheduler: str | None = None, command: str | None = None,
                  progress: bool = False) -> Path:
    """Register every frame to the reference; write ``OUT/stabilization.csv`` and the
    residual plot ``OUT/qa/stabilization_residuals.png``. ``options``: default the site
    file's ``[camera.processing]``; ``progress``: a bar on stderr (serial runs only)."""
    options = options or site.camera.processing
    out = Path(out_dir)
    frames = _discover(site)
    n_batches = max(1, workers or 1)
    size = math.ceil(len(frames.frames) / n_batches)
    batches = [frames.frames[i:i + size] for i in range(0, len(frames.frames), size)]
    record = _record(site, options, command, frames)
    path = out / "stabilization.csv"
    serial = (workers or 1) == 1 and scheduler is None
    with make_executor(workers=workers, scheduler=scheduler) as executor:
        futures = [executor.submit(_stabilize_batch, site, options, frames, b,
                                   progress and serial) for b in batches]
        with _csv_out(path, record, STABILIZATION_COLUMNS) as writer:
            for fut in futures:
                writer.writerows(fut.result())
            writer.writerows(_unusable_stabilization_rows(frames))
    qa.plot_stabilization(path, out / "qa" / "stabilization_residuals.png")
    return path


def run_track(site: TimelapseSite, out_dir: str | os.PathLike, *,
              options: ProcessOptions | None = None, picks: str | os.PathLike | None = None,
              picks_mode: str = "override", command: str | None = None,
              progress: bool = False) -> dict[str, Path]:
    """Stabilise and track every frame in one streaming pass (``progress``: a bar on stderr).

    Writes ``stabilization.csv``, ``tracks.csv``, ``point_quality.csv``,
    ``picks_export.csv`` (the tracked points in each frame's own pixels, for correction;
    flagged points left empty) and ``qa/`` (contact sheet, residual and H, z_ice plots).
    ``picks`` (``frame,cone,point,x_px,y_px``): picks on the reference frame seed the
    tracker; on other frames they replace the tracked value (``picks_mode="override"``,
    flag ``manual``) or are compared with it (``"validate"``, ``picks_validation.csv``).
    Picks that match no tracked frame are logged as a warning and listed with the
    reason in ``picks_unused.csv``. ``options``: default the site file's
    ``[camera.processing]``.
    """
    options = options or site.camera.processing
    if picks_mode not in ("override", "validate"):
        raise InputDataError(f"picks mode must be 'override' or 'validate', got {picks_mode!r}")
    out = Path(out_dir)
    frames = _discover(site)
    ctx = Context(site, frames, options)
    check_points_inside(site, ctx.reference.shape, ctx.reference_frame.name)
    # each cone's scale (docs/timelapse.md, "A scale for each cone"): refused before
    # anything is written when its keys are wrong or its sources disagree
    scales = cone_scales(site, ctx.reference.shape[1::-1], ctx.reference_frame.path)
    static_px = np.array([p[:2] for p in ctx.stabilizer.patches], float)
    error_cache: dict[str, dict] = {c.name: {} for c in site.cones}
    # each cone's px/m along the image's y axis (its own [[cones]] px_per_m, or the scale
    # object's), for the cones measured with a single scale
    single_px_per_m = {c.name: scales.by_cone[c.name].local_scale(c.left_base_px,
                                                                  c.right_base_px)[0]
                       if scales.by_cone[c.name].method == "single" else math.nan
                       for c in site.cones}
    cone_names = tuple(c.name for c in site.cones)
    manual: Picks = read_picks(picks, cones=cone_names) if picks is not None else {}
    ref_name = ctx.reference_frame.name
    used_picks = {k for k in manual if k[0] == ref_name}  # they seed the trackers
    frame_flags: dict[str, str] = {}
    trackers, ref_base_y = _cone_trackers(site, ctx, manual, options)
    px_per_m = site.camera.scale.px_per_m
    record = _record(site, options, command, frames, ctx.reference_frame)
    record["px_per_m"] = px_per_m
    record["cone_scales"] = scales.summary
    if (scale_note := assumption_note(scales)) is not None:
        record["scale_note"] = scale_note
        log.info(scale_note)
    n = len(frames.frames)
    sheet_at = set(np.linspace(0, n - 1, min(n, options.contact_sheet_frames)).round()
                   .astype(int).tolist())
    thumbs, validation = [], []
    paths = {k: out / f"{k}.csv" for k in ("stabilization", "tracks", "point_quality",
                                            "picks_export")}
    near = (NearFieldCheck(site, ctx.reference, options.tracking)
            if site.camera.scale.check_static else None)
    initial = None
    if near is not None:
        paths["scale_check"] = out / "scale_check.csv"
    with contextlib.ExitStack() as stack:
        w_stab, w_track, w_point, w_picks = (
            stack.enter_context(_csv_out(paths[k], record, columns)) for k, columns in (
                ("stabilization", STABILIZATION_COLUMNS), ("tracks", TRACK_COLUMNS),
                ("point_quality", POINT_QUALITY_COLUMNS), ("picks_export", PICK_COLUMNS)))
        w_scale = (stack.enter_context(_csv_out(paths["scale_check"], record,
                                                SCALE_CHECK_COLUMNS))
                   if near is not None else None)
        track_rows: list[list] = []  # written at the end, with the series' error term
        # per cone, the silhouette's base motion minus its templates' [px], per frame
        template_gap: dict[str, list[tuple[float, float]]] = {c.name: [] for c in site.cones}
        frame_iter = enumerate(frames.frames)
        if progress:
            from tqdm import tqdm

            frame_iter = tqdm(frame_iter, total=len(frames.frames), desc="frames",
                              unit="frame", leave=False)
        for index, frame in frame_iter:
            gray, outcome = ctx.process(frame, initial)
            reg = outcome.registration
            frame_flags[frame.name] = reg.flag
            w_stab.writerow(_stabilization_row(outcome))
            drawn = []
            near_flag = None
            if near is not None and reg.ok:
                scale_results, shift_m, near_flag = near.update(gray, reg.matrix)
                w_scale.writerow([frame.time.isoformat(), frame.name,
                                  *[f"{v:.4f}" for r in scale_results
                                    for v in (r.x_px, r.y_px)],
                                  f"{shift_m:.5f}", near_flag])
            for cone in site.cones:
                if not reg.ok:
                    track_rows.append([frame.time.isoformat(), frame.name, cone.name,
                                      *["nan"] * 9, reg.flag, "nan", "nan",
                                      scales.by_cone[cone.name].method, "nan"])
                    continue
                row, xy = _track_cone(
                    tracker=trackers[cone.name], gray=gray, reg=reg, frame_name=frame.name,
                    time_iso=frame.time.isoformat(), cone_name=cone.name,
                    scale=scales.by_cone[cone.name], manual=manual, ref_name=ref_name,
                    picks_mode=picks_mode, used_picks=used_picks, validation=validation,
                    near_flag=near_flag, single_px_per_m=single_px_per_m[cone.name],
                    ref_base_y=ref_base_y[cone.name], static_px=static_px,
                    cache=error_cache[cone.name], w_point=w_point, w_picks=w_picks)
                track_rows.append(row)
                drawn += [(p, *xy[p]) for p in POINT_NAMES]
                tracker = trackers[cone.name]
                if frame.name != ref_name and row[_Z] != "nan":
                    sil_dy = 0.5 * (xy["left_base"][1] + xy["right_base"][1]) \
                        - ref_base_y[cone.name]
                    tmpl_dy = tracker.template_base_y - tracker.template_reference_base_y
                    template_gap[cone.name].append((frame.time.timestamp(),
                                                    sil_dy - tmpl_dy))
            if reg.ok:
                initial = reg.matrix
            if index in sheet_at:
                image = gray if gray is not None else _safe_read(frame)
                if image is not None:
                    label = f"{frame.name} {'ok' if reg.ok else reg.flag}"
                    thumbs.append(qa.thumbnail(image, reg.matrix if reg.ok else None,
                                               options.thumbnail_width_px, drawn, label,
                                               reg.ok))
        w_stab.writerows(_unusable_stabilization_rows(frames))
        for path, why in frames.unusable:
            track_rows.extend(["", path.name, cone.name, *["nan"] * 9, why, "nan", "nan",
                               scales.by_cone[cone.name].method, "nan"]
                              for cone in site.cones)
        ref_time = ctx.reference_frame.time.timestamp()
        offsets = {c: reference_offset_px([t for t, _ in v], [g for _, g in v], ref_time)
                   for c, v in template_gap.items()}
        repeatability = add_base_repeatability(
            track_rows, {c.name: scales.by_cone[c.name].local_scale(
                c.left_base_px, c.right_base_px)[0] for c in site.cones}, ref_name,
            reference_offset_px=offsets)
        add_smoothed(track_rows, [c.name for c in site.cones])
        log.info("base-point repeatability from the series [px]: %s; the reference "
                 "frame's base offset (outline against base templates) [px]: %s",
                 {c: round(v, 4) for c, v in repeatability.items()},
                 {c: round(v, 4) for c, v in offsets.items()})
        w_track.writerows(track_rows)
    qa.contact_sheet(thumbs, out / "qa" / "contact_sheet.png")
    qa.write_plots(out)
    paths.update(_write_pick_reports(out, record, manual, used_picks, frame_flags, frames,
                                     validation))
    return paths


def _cone_trackers(site: TimelapseSite, ctx, manual: Picks, options: ProcessOptions):
    """Each cone's tracker, seeded by its reference-frame points (manual picks on the
    reference frame first), and its reference base level [px]: ({name: ConeTracker},
    {name: base y})."""
    ref_name = ctx.reference_frame.name
    trackers, ref_base_y = {}, {}
    for cone in site.cones:
        points = cone.points()
        for p in POINT_NAMES:
            points[p] = manual.get((ref_name, cone.name, p), points[p])
        trackers[cone.name] = ConeTracker(cone.name, ctx.reference, points, options.tracking)
        ref = trackers[cone.name].reference_points  # the silhouette's, where it is used
        ref_base_y[cone.name] = 0.5 * (ref["left_base"][1] + ref["right_base"][1])
    return trackers, ref_base_y


def _track_cone(*, tracker: ConeTracker, gray, reg, frame_name: str, time_iso: str,
                cone_name: str, scale, manual: Picks, ref_name: str, picks_mode: str,
                used_picks: set, validation: list, near_flag, single_px_per_m: float,
                ref_base_y: float, static_px, cache: dict, w_point, w_picks
                ) -> tuple[list, dict]:
    """One cone on one registered frame: its points tracked (manual picks applied or
    compared), its point_quality.csv and picks_export.csv rows written, and its
    tracks.csv row with H, z_ice and their errors. Returns (the row, the points
    [reference px])."""
    results = tracker.update(gray, reg.matrix)
    xy = {p: (r.x_px, r.y_px) for p, r in results.items()}
    flags = {p: r.flag for p, r in results.items()}
    manual_used = []
    for p in POINT_NAMES:
        pick = manual.get((frame_name, cone_name, p))
        if pick is None or frame_name == ref_name:
            continue
        pick_ref = tuple(apply_matrix(reg.matrix, np.array([pick]))[0])
        used_picks.add((frame_name, cone_name, p))
        if picks_mode == "override":
            xy[p], flags[p] = pick_ref, "ok"
            tracker.points[p].seed(gray, reg.matrix, *pick_ref)
            manual_used.append(p)
        else:
            validation.append([frame_name, cone_name, p, *pick_ref, *xy[p]])
    for p, r in results.items():
        w_point.writerow([time_iso, frame_name, cone_name, p,
                          f"{xy[p][0]:.4f}", f"{xy[p][1]:.4f}", f"{r.peak:.4f}",
                          f"{r.peak_ratio:.4f}", f"{r.fb_error_px:.4f}", flags[p]])
    top, left, right = xy["top"], xy["left_base"], xy["right_base"]
    ref_pts = tracker.reference_points
    scale = scale
    m = measure_row(scale, top, left, right, ref_pts["left_base"],
                    ref_pts["right_base"], residual_px=reg.residual_px,
                    fb_errors_px=[results[p].fb_error_px for p in POINT_NAMES],
                    static_points_px=static_px, cache=cache,
                    point_sigmas_px=(tracker.top_sigma_px, math.nan, math.nan))
    h = float(height_m(top[1], left[1], right[1], single_px_per_m))
    z = float(ice_lowering_m(left[1], right[1], ref_base_y,
                             single_px_per_m))
    h_sigma, z_sigma = m.H_sigma_m, m.z_ice_sigma_m
    if scale.method != "single":  # along the true vertical at the cone
        h, z = m.H_m, m.z_ice_m
    flag, z_ok = cone_row_flag(flags, near_flag, manual_used=bool(manual_used))
    if not z_ok:
        z = z_sigma = math.nan
    quality = min(r.peak for r in results.values())
    row = ([time_iso, frame_name, cone_name,
                      *[f"{v:.4f}" for v in (*top, *left, *right)],
                      f"{h:.5f}", f"{z:.5f}", f"{quality:.4f}", flag,
                      f"{h_sigma:.5f}", f"{z_sigma:.5f}", scale.method,
                      f"{m.H_scale_sigma_m:.5f}"])
    frame_xy = apply_matrix(np.linalg.inv(reg.matrix),
                            np.array([xy[p] for p in POINT_NAMES]))
    write_picks_rows(w_picks, frame_name, cone_name,
                     {p: tuple(frame_xy[i]) for i, p in enumerate(POINT_NAMES)})
    return list(row), xy


def _write_pick_reports(out: Path, record, manual: Picks, used_picks: set,
                        frame_flags: dict[str, str], frames: FrameList,
                        validation: list) -> dict[str, Path]:
    """picks_unused.csv (picks that matched no tracked frame, logged as a warning) and
    picks_validation.csv (``picks_mode="validate"``), where there are any."""
    paths = {}
    unused = _unused_picks(manual, used_picks, frame_flags, frames)
    if unused:
        log.warning("%d manual pick(s) matched no tracked frame and were not used (see "
                    "picks_unused.csv): %s", len(unused),
                    "; ".join(f"{f} {c} {p}: {why}" for f, c, p, _, _, why in unused[:5])
                    + (" ..." if len(unused) > 5 else ""))
        paths["picks_unused"] = out / "picks_unused.csv"
        with _csv_out(paths["picks_unused"], record, (*PICK_COLUMNS, "reason")) as w:
            w.writerows(unused)
    if validation:
        paths["picks_validation"] = out / "picks_validation.csv"
        with _csv_out(paths["picks_validation"], record,
                      ("frame", "cone", "point", "pick_x_px", "pick_y_px", "tracked_x_px",
                       "tracked_y_px")) as w:
            w.writerows(validation)
    return paths


#: Columns of a tracks.csv row (see TRACK_COLUMNS) that add_base_repeatability reads.
_LEFT_Y, _RIGHT_Y, _H, _Z, _FLAG, _H_SIGMA, _Z_SIGMA = 6, 8, 9, 10, 12, 13, 14


def base_repeatability_px(times_s, base_y_px) -> float:
    """A cone's base-level precision [px, the mean of its two base points] from its
    series: the scatter of each frame's base level about a quadratic through it and its
    two neighbours on each side (5 frames within 6 median intervals; the ice
    lowers smoothly over a few frames), robust (1.4826 MAD), divided by sqrt(1 - 17/35)
    (a centre point's own weight in that fit). It holds what the per-frame figures
    miss: the base moved by each frame's light (and so the reference frame's). NaN with
    fewer than 5 such windows."""
    t = np.asarray(times_s, float)
    y = np.asarray(base_y_px, float)
    keep = np.isfinite(t) & np.isfinite(y)
    t, y = t[keep], y[keep]
    if len(t) < 5:
        return math.nan
    step = float(np.median(np.diff(t)))
    res = []
    for i in range(2, len(t) - 2):
        tw = t[i - 2:i + 3] - t[i]
        if step <= 0 or tw[-1] - tw[0] > 6.0 * step:
            continue
        coef = np.polyfit(tw / step, y[i - 2:i + 3], 2)
        res.append(y[i] - coef[-1])
    if len(res) < 5:
        return math.nan
    res = np.asarray(res)
    return float(1.4826 * np.median(np.abs(res - np.median(res))) / math.sqrt(18.0 / 35.0))


#: The fewest frames with both a silhouette and a template base level that give the
#: reference frame's base offset (:func:`reference_offset_px`), and the time either side
#: of the reference frame [s] they are taken from.
MIN_OFFSET_FRAMES = 5
OFFSET_WINDOW_S = 36 * 3600.0


def reference_offset_px(times_s, gaps_px, reference_time_s: float, *,
                        window_s: float = OFFSET_WINDOW_S) -> float:
    """The reference frame's own base-level error relative to its neighbours [px],
    from two independent measurements of the base's motion on each frame: the
    silhouette's (its base level minus the silhouette's on the reference frame) and the
    base templates' (their level minus where they were cut on the reference frame,
    which is exact by construction).

    ``gaps_px``: the silhouette's motion minus the templates' on each frame other than
    the reference (at ``times_s``), ``g_t = e_s(t) - e_s(ref) - e_T(t) + d(t)``
    (``e_s`` the silhouette's base error on a frame, ``e_T`` the templates', ``d`` a
    slow drift between the two, ``d(ref) = 0``: a template cut across the pile's foot
    follows the dirt, which rises against the melting ice as the cone grows). A
    straight line fitted to the gaps within ``window_s`` of the reference frame gives at
    the reference time ``mean(e_s) - e_s(ref)`` up to the templates' errors: the offset,
    common to every z_ice of the series, that the series' scatter cannot show (a
    reference frame taken in other light than its neighbours). NaN with fewer than
    :data:`MIN_OFFSET_FRAMES` finite gaps in the window (the silhouette off: no gap)."""
    t = np.asarray(times_s, float) - reference_time_s
    g = np.asarray(gaps_px, float)
    keep = np.isfinite(t) & np.isfinite(g) & (np.abs(t) <= window_s)
    if keep.sum() < MIN_OFFSET_FRAMES:
        return math.nan
    t, g = t[keep], g[keep]
    if np.ptp(t) <= 0:
        return float(np.median(g))
    _slope, intercept = np.polyfit(t / window_s, g, 1)
    return float(intercept)


def add_base_repeatability(rows: list[list], px_per_m: dict[str, float], ref_name: str,
                           *, assumed_px: float | None = None,
                           reference_offset_px: dict[str, float] | None = None
                           ) -> dict[str, float]:
    """Widen each cone's ``H_sigma_m`` and ``z_ice_sigma_m`` in the tracks.csv ``rows``
    (lists of strings, changed in place) by its base level's repeatability
    (:func:`base_repeatability_px`, from the rows with z_ice) where it exceeds what the
    errors assumed for the mean of two base points (``assumed_px`` / sqrt(2), default
    :data:`~dirtcone.timelapse.geometry.DEFAULT_POINT_SIGMA_PX` per point): H uses this
    frame's base, its variance grows by (sigma^2 - assumed^2 / 2) / px_per_m^2. z_ice
    compares this frame's base level with the reference frame's, so it takes that term
    twice, once for this frame and once for the reference frame, whose own error is
    the larger of sigma and its measured offset (``reference_offset_px``, per cone,
    :func:`reference_offset_px`; NaN or absent: sigma alone): (max(sigma^2, offset^2)
    - assumed^2 / 2) / px_per_m^2. The reference frame's z_ice (0 by definition) keeps
    its error. ``px_per_m``: each cone's scale along the vertical [px/m]. Returns the
    repeatability per cone [px]."""
    import datetime as dt

    assumed = geometry.DEFAULT_POINT_SIGMA_PX if assumed_px is None else assumed_px
    offsets = reference_offset_px or {}
    out = {}
    for cone, k in px_per_m.items():
        mine = [r for r in rows if r[2] == cone and r[_Z] != "nan" and r[0]]
        times = [dt.datetime.fromisoformat(r[0]).timestamp() for r in mine]
        base = [0.5 * (float(r[_LEFT_Y]) + float(r[_RIGHT_Y])) for r in mine]
        sigma = base_repeatability_px(times, base)
        out[cone] = sigma
        offset = offsets.get(cone, math.nan)
        floor = 0.5 * assumed ** 2
        this = max(sigma ** 2 - floor, 0.0) if math.isfinite(sigma) else 0.0
        ref_var = max(sigma ** 2 if math.isfinite(sigma) else 0.0,
                      offset ** 2 if math.isfinite(offset) else 0.0)
        extra = {_H_SIGMA: this / k ** 2,
                 _Z_SIGMA: (this + max(ref_var - floor, 0.0)) / k ** 2}
        if not any(v > 0 for v in extra.values()):
            continue
        for r in rows:
            if r[2] != cone:
                continue
            for col, add in extra.items():
                v = float(r[col])
                if math.isfinite(v) and not (col == _Z_SIGMA and r[1] == ref_name):
                    r[col] = f"{math.sqrt(v * v + add):.5f}"
    return out


def add_smoothed(rows: list[list], cones) -> None:
    """Append to each tracks.csv row (lists of strings, in place) the cone's H and z_ice
    smoothed over time (:func:`dirtcone.timelapse.smooth.smooth_series`) with their
    1-sigma, and ``smooth_flag``: ``ok``, or for each quantity ``smoothed`` (the frame
    gave no value: the estimate is the smoother's from the frames around it) or
    ``outlier`` (the frame's value, kept in H_m / z_ice_m, disagrees with its neighbours
    beyond 4 sigma and was left out), e.g. ``H: smoothed; z_ice: outlier``. Frames
    without a time get NaN."""
    import datetime as dt

    from dirtcone.timelapse.smooth import smooth_series

    width = len(TRACK_COLUMNS) - len(SMOOTH_COLUMNS)
    for r in rows:
        del r[width:]
        r.extend(["nan"] * 4 + [""])
    for cone in cones:
        mine = [r for r in rows if r[2] == cone and r[0]]
        if not mine:
            continue
        t = np.array([dt.datetime.fromisoformat(r[0]).timestamp() for r in mine])
        order = np.argsort(t, kind="stable")
        mine = [mine[i] for i in order]
        t = t[order]
        notes = [[] for _ in mine]
        for col, sig, name, at in ((_H, _H_SIGMA, "H", width), (_Z, _Z_SIGMA, "z_ice",
                                                                 width + 2)):
            y = np.array([float(r[col]) for r in mine])
            s = np.array([float(r[sig]) for r in mine])
            res = smooth_series(t, y, s)
            for i, r in enumerate(mine):
                if np.isfinite(res.value[i]):
                    r[at], r[at + 1] = f"{res.value[i]:.5f}", f"{res.sigma[i]:.5f}"
                    if not np.isfinite(y[i]):
                        notes[i].append(f"{name}: smoothed")
                if res.outlier[i]:
                    notes[i].append(f"{name}: outlier")
        for r, note in zip(mine, notes, strict=True):
            r[-1] = "; ".join(note) if note else "ok"


def _unused_picks(manual: Picks, used: set, frame_flags: dict[str, str],
                  frames: FrameList) -> list[list]:
    """Picks that matched no tracked frame, each with the reason (a misspelt frame
    name, a frame that was flagged and not tracked)."""
    unusable = {path.name: why for path, why in frames.unusable}
    rows = []
    for key in sorted(set(manual) - used):
        name = key[0]
        if name in unusable:
            why = f"frame not used ({unusable[name]})"
        elif name in frame_flags:
            why = f"frame not tracked ({frame_flags[name]})"
        else:
            why = "no frame of that name"
        rows.append([*key, *manual[key], why])
    return rows


def check_points_inside(site: TimelapseSite, shape: tuple[int, ...], frame_name: str) -> None:
    """Refuse cone points (and, with ``check_static``, scale points) that lie outside
    the reference frame: they cannot be tracked, and would give rows of NaN with
    misleading reasons."""
    h, w = shape[:2]
    where = [(f"[[cones]] {c.name!r} {p}_px", xy) for c in site.cones
             for p, xy in (("top", c.top_px), ("left_base", c.left_base_px),
                           ("right_base", c.right_base_px))]
    if site.camera.scale.check_static:
        where += [(f"[camera.scale] points_px[{i}]", xy)
                  for i, xy in enumerate(site.camera.scale.points_px)]
    for what, (x, y) in where:
        if not (0 <= x <= w - 1 and 0 <= y <= h - 1):
            raise InputDataError(
                f"{what} = [{x}, {y}] lies outside the reference frame {frame_name} "
                f"({w}x{h} px: x in [0, {w - 1}], y in [0, {h - 1}]); give the point in "
                f"the reference frame's pixels", path=site.source)


def cone_row_flag(point_flags: dict[str, str], near_flag: str | None, *,
                  manual_used: bool = False) -> tuple[str, bool]:
    """The flag of one cone's row of ``tracks.csv`` and whether its z_ice may be kept.

    The rule (per value): a flagged point (``top: ...``, ``left_base: ...``) is NaN, and
    so is every value computed from it (H from all three points, z_ice from the two base
    points); a value-level flag ``z_ice: ...`` makes z_ice NaN. So a row flagged only
    ``top: ...`` keeps its z_ice. z_ice is flagged ``z_ice: near_field_shift`` when the
    static scale object shows a camera translation over the limit, and
    ``z_ice: near_field_unchecked`` when that check could not be made on this frame
    (``near_flag`` is not ``ok``), whatever the points' own flags are: H is a
    difference within the near field and a translation leaves it (to first order),
    z_ice takes the whole shift. ``near_flag`` is None when no check is configured.
    """
    parts = [f"{p}: {f}" for p, f in point_flags.items() if f != "ok"]
    z_ok = all(point_flags.get(p, "ok") == "ok" for p in ("left_base", "right_base"))
    if near_flag is not None and near_flag != "ok":
        z_ok = False
        parts.append("z_ice: " + (near_flag if near_flag.startswith("near_field_shift")
                                  else f"near_field_unchecked ({near_flag})"))
    flag = "; ".join(parts) if parts else ("manual" if manual_used else "ok")
    return flag, z_ok


class NearFieldCheck:
    """Tracks the two scale points, which ``[camera.scale] check_static`` says stand
    still, in stabilised coordinates. Stabilisation on the far static scene removes
    camera rotation; a camera translation is left, and moves near objects by about its
    own size in metres at their scale: the scale points' mean apparent vertical motion
    [m] is that shift (positive: the near field appears to rise, as when the camera
    sinks), and z_ice would be biased by as much."""

    def __init__(self, site: TimelapseSite, reference: np.ndarray, options: TrackingOptions):
        scale = site.camera.scale
        # A thin rod: a template of a small fraction of its length, searched as far.
        half, search = window_sizes_px(scale.distance_px, options, template_fraction=0.04,
                                       search_fraction=None)
        self.start = scale.points_px
        self.limit_m = scale.max_near_field_shift_m
        self.px_per_m = scale.px_per_m
        self.trackers = [PointTracker(reference, x, y, template_half_px=half, search_px=search,
                                      options=options) for x, y in scale.points_px]

    def update(self, gray: np.ndarray, matrix: np.ndarray) -> tuple[list, float, str]:
        results = [t.update(gray, matrix) for t in self.trackers]
        bad = [f"p{i}: {r.flag}" for i, r in enumerate(results) if not r.ok]
        if bad:
            return results, math.nan, "; ".join(bad)
        dy = np.mean([r.y_px - y0 for r, (_, y0) in zip(results, self.start, strict=True)])
        shift_m = float(-dy / self.px_per_m)
        flag = "ok" if abs(shift_m) <= self.limit_m else (
            f"near_field_shift ({100 * shift_m:+.1f} cm: camera translation?)")
        return results, shift_m, flag


def _safe_read(frame: Frame) -> np.ndarray | None:
    try:
        return read_gray(frame.path)
    except FrameUnusable:
        return None
