"""Time-lapse benchmark: accuracy on synthetic truth, speed at 4608x3456 beside the JPEG
decode time, memory against the number of frames, speed against accuracy over methods
and pyramid levels, and the failure envelope (shake, light, occlusion, blur).

    python benchmarks/bench_timelapse.py [--quick] [--speed-only] [--work benchmarks/out/timelapse]

Prints every figure it measures and writes PNG charts to docs/figures/. The full-
resolution frames take about a minute to render and are cached under --work.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import math
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from dirtcone.timelapse.evaluate import (
    MATRIX_COLUMNS,
    flag_scores,
    read_csv,
    stabilization_errors,
    static_grid,
    track_errors,
)
from dirtcone.timelapse.frames import (
    QualityThresholds,
    check_quality,
    discover_frames,
    frame_stats,
    read_gray,
)
from dirtcone.timelapse.process import (
    Context,
    ProcessOptions,
    check_and_register,
    run_track,
)
from dirtcone.timelapse.scenes import synth_scene
from dirtcone.timelapse.site import load_timelapse_site
from dirtcone.timelapse.stabilize import (
    StabilizationOptions,
    Stabilizer,
    apply_matrix,
    polygon_mask,
)
from dirtcone.timelapse.synthetic import SceneRenderer, SceneSpec, render_scene
from dirtcone.timelapse.track import ConeTracker

REPO = Path(__file__).resolve().parents[1]
FIGURES = REPO / "docs" / "figures"


def accuracy(work: Path, n_frames: int) -> dict:
    """Constant light and the daylight cycle, 960x720 (the sample site's scale)."""
    results = {}
    for label, daylight in (("constant light", False), ("daylight cycle", True)):
        scene = work / f"scene_{'day' if daylight else 'const'}"
        if scene.exists():
            shutil.rmtree(scene)
        synth_scene(scene, n_frames=n_frames, size=(960, 720), seed=11, daylight=daylight)
        out = scene / "out"
        t0 = time.perf_counter()
        run_track(load_timelapse_site(scene / "site.toml"), out)
        wall = time.perf_counter() - t0
        truth = read_csv(scene / "truth.csv")
        stab = read_csv(out / "stabilization.csv")
        errs = stabilization_errors(truth, stab, static_grid(960, 720))
        # Where the cones are: below the static band, so the model is extrapolated.
        cone_grid = np.array([(x, y) for x in np.linspace(48, 912, 10)
                              for y in np.linspace(0.55 * 720, 0.9 * 720, 5)])
        cone_errs = stabilization_errors(truth, stab, cone_grid)
        ok = stab[(stab["flag"] == "ok") & (stab["model"] != "reference")]
        precision, recall = flag_scores(truth, stab)
        tr = track_errors(truth, read_csv(out / "tracks.csv"))
        results[label] = {
            "frames": len(stab), "accepted_frames": len(errs),
            "stab_error_rms_px": math.sqrt(np.mean(np.square(list(errs.values())))),
            "stab_error_max_px": max(errs.values()),
            "stab_error_at_cones_rms_px": math.sqrt(np.mean(np.square(list(
                cone_errs.values())))),
            "reported_residual_median_px": float(ok["residual_px"].median()),
            "models": ok["model"].value_counts().to_dict(),
            "flag_precision": precision, "flag_recall": recall,
            "H_rms_cm": 100 * tr["H_rms_m"], "z_ice_rms_cm": 100 * tr["z_rms_m"],
            "values_accepted": f"{tr['n_ok']}/{tr['n_good_frames_rows']}",
            "px_per_m": load_timelapse_site(scene / "site.toml").camera.scale.px_per_m,
            "track_wall_s": wall}
    _plot_accuracy(work / "scene_day")
    print("\n== Accuracy on synthetic truth (960x720, seed 11) ==")
    for label, r in results.items():
        print(f"{label:15s}: stabilisation error vs truth RMS {r['stab_error_rms_px']:.3f} px "
              f"(max {r['stab_error_max_px']:.3f}; extrapolated to the cones' region "
              f"{r['stab_error_at_cones_rms_px']:.3f}), reported residual median "
              f"{r['reported_residual_median_px']:.3f} px, models {r['models']}")
        print(f"{'':15s}  H RMS {r['H_rms_cm']:.3f} cm, z_ice RMS {r['z_ice_rms_cm']:.3f} cm "
              f"at {r['px_per_m']:.0f} px/m, values accepted {r['values_accepted']}, "
              f"bad-frame flags precision {r['flag_precision']:.2f} recall "
              f"{r['flag_recall']:.2f}, {r['frames']} frames in {r['track_wall_s']:.1f} s")
    return results


def demo(work: Path) -> dict:
    """The bundled demo site (sample_data/timelapse_demo), tracked against its truth."""
    source = REPO / "sample_data" / "timelapse_demo"
    out = work / "demo_out"
    run_track(load_timelapse_site(source / "site.toml"), out)
    truth = read_csv(source / "truth.csv")
    stab = read_csv(out / "stabilization.csv")
    errs = stabilization_errors(truth, stab, static_grid(960, 720))
    tr = track_errors(truth, read_csv(out / "tracks.csv"))
    precision, recall = flag_scores(truth, stab)
    r = {"frames": len(stab), "accepted_frames": len(errs),
         "stab_error_rms_px": math.sqrt(np.mean(np.square(list(errs.values())))),
         "stab_error_max_px": max(errs.values()), "H_rms_cm": 100 * tr["H_rms_m"],
         "z_ice_rms_cm": 100 * tr["z_rms_m"], "flag_precision": precision,
         "flag_recall": recall,
         "defects": sorted(set(truth["expected_flag"]) - {"ok"})}
    print("\n== Demo site (sample_data/timelapse_demo, 960x720) ==")
    print(f"{r['frames']} frames, {r['accepted_frames']} accepted; stabilisation error vs "
          f"truth RMS {r['stab_error_rms_px']:.4f} px (max {r['stab_error_max_px']:.3f}); "
          f"H RMS {r['H_rms_cm']:.3f} cm, z_ice RMS {r['z_ice_rms_cm']:.3f} cm; flags "
          f"precision {precision:.2f} recall {recall:.2f}; defects {', '.join(r['defects'])}")
    return r


def _plot_accuracy(scene: Path) -> None:
    """H(t) and z_ice(t): tracked against truth, daylight scene."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pandas as pd

    truth = read_csv(scene / "truth.csv")
    tracks = read_csv(scene / "out" / "tracks.csv").merge(truth, on=["frame", "cone"],
                                                          suffixes=("", "_t"))
    tracks["t"] = pd.to_datetime(tracks["time_t"])
    fig, axes = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    for cone, g in tracks.groupby("cone"):
        for ax, col in zip(axes, ("H_m", "z_ice_m"), strict=True):
            line, = ax.plot(g["t"], 100 * g[col + "_t"], "-", lw=1, label=f"{cone} truth")
            ax.plot(g["t"], 100 * g[col], "o", ms=3, color=line.get_color(),
                    label=f"{cone} tracked")
    axes[0].set_ylabel("H [cm]")
    axes[1].set_ylabel("z_ice - z_ice(ref) [cm]")
    axes[0].legend(fontsize=7, ncol=2)
    axes[0].set_title("Tracked vs true H and z_ice (synthetic daylight cycle, 960x720; gaps: "
                      "night and flagged frames)", fontsize=9)
    fig.autofmt_xdate()
    fig.tight_layout()
    fig.savefig(FIGURES / "timelapse_accuracy.png", dpi=100)
    plt.close(fig)


def full_resolution_scene(work: Path, n: int = 8) -> Path:
    scene = work / "full_4608"
    if (scene / "truth.csv").is_file() and len(list((scene / "frames").glob("*.jpg"))) == n:
        return scene
    if scene.exists():
        shutil.rmtree(scene)
    spec = SceneSpec(width=4608, height=3456, n_frames=n, n_cones=3, seed=2,
                     start="2019-06-07T09:00:00", step_frame=n // 2)
    render_scene(scene, spec, z_ice_m=-0.002 * np.arange(n),
                 height_m=0.2 + 0.001 * np.arange(n))
    return scene


def _best_ms(fn, repeats: int) -> tuple[float, object]:
    best, out = math.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return 1000 * best, out


def speed(scene: Path, repeats: int, options: ProcessOptions | None = None) -> dict:
    """The whole per-frame work at 4608x3456 (decode, checks, stabilisation, three cones)
    beside the JPEG decode, single-threaded (OpenCV limited to one thread, like the
    decoders), frames in sequence as `track` runs them (each starts from the previous
    frame's transform); best of ``repeats`` per frame (the machine is shared), then the
    median over frames. Then where the time goes, stage by stage. ``options``: default
    the tool's defaults (another setting for an A/B comparison)."""
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        return _speed(scene, repeats, options or ProcessOptions())
    finally:
        cv2.setNumThreads(threads)


def _speed(scene: Path, repeats: int, options: ProcessOptions) -> dict:
    site = load_timelapse_site(scene / "site.toml")
    frames = discover_frames(site.frames_dir, timezone=site.camera.timezone)
    ctx = Context(site, frames, options)
    st = ctx.stabilizer
    trackers = [ConeTracker(c.name, ctx.reference, c.points(), options.tracking)
                for c in site.cones]
    start_trackers = copy.deepcopy(trackers)
    rows = []
    initial = None
    for frame in frames.frames[1:]:
        # Interleaved (decodes, the work, the decodes again ...), best of the repeats
        # each: a busy spell of the shared machine slows both alike.
        states = [copy.deepcopy(tr) for tr in trackers]
        best = dict.fromkeys(("grey", "strict", "colour", "stab", "track"), math.inf)
        for _ in range(repeats):
            for key, fn in (("grey", lambda f=frame: cv2.imread(str(f.path),
                                                                 cv2.IMREAD_GRAYSCALE)),
                            ("strict", lambda f=frame: read_gray(f.path)),
                            ("colour", lambda f=frame: cv2.imread(str(f.path)))):
                ms, _ = _best_ms(fn, 1)
                best[key] = min(best[key], ms)
            ms, (gray, outcome) = _best_ms(lambda f=frame, i=initial: ctx.process(f, i), 1)
            best["stab"] = min(best["stab"], ms)
            reg = outcome.registration
            trial = [copy.deepcopy(s_) for s_ in states]  # the trackers carry state
            t0 = time.perf_counter()
            for tr in trial:
                tr.update(gray, reg.matrix)
            best["track"] = min(best["track"], 1000 * (time.perf_counter() - t0))
        trackers = trial
        t_grey, t_strict, t_colour = best["grey"], best["strict"], best["colour"]
        t_stab, t_track = best["stab"], best["track"]
        # Stage by stage, on the same frame and start.
        t_dec, g = _best_ms(lambda f=frame: read_gray(f.path), repeats)
        t_pyr, (mid, small) = _best_ms(lambda g=g: st.pyramid(g), repeats)
        t_feat, coarse_m = _best_ms(lambda s_=small: st.coarse_transform(s_), repeats)
        start = initial if reg.start == "previous" else coarse_m
        t_mid, _ = _best_ms(lambda m=mid, s_=start: st._mid_pass(m, s_, st.options.search_px),
                            repeats)
        t_refine, _ = _best_ms(lambda g=g, m=mid, s_=start: st.refine(g, s_, mid=m), repeats)
        est = reg.matrix if reg.ok else coarse_m
        t_checks, _ = _best_ms(lambda s_=small, e=est: check_quality(
            frame_stats(s_, st.coarse_mask_in_frame(e)), ctx.reference_stats), repeats)
        rows.append({"frame": frame.name, "start": reg.start, "flag": reg.flag,
                     "decode_grey_ms": t_grey, "decode_strict_ms": t_strict,
                     "decode_colour_ms": t_colour, "decode_checks_stabilise_ms": t_stab,
                     "track_3_cones_ms": t_track, "work_ms": t_stab + t_track,
                     "stage_decode_ms": t_dec, "stage_pyramid_ms": t_pyr,
                     "stage_features_ms": t_feat, "stage_mid_ncc_ms": t_mid,
                     "stage_full_res_ncc_ecc_fits_ms": t_refine - t_mid,
                     "stage_checks_ms": t_checks})
        if reg.ok:
            initial = reg.matrix
    med = {k: statistics.median(r[k] for r in rows) for k in rows[0] if k.endswith("_ms")}
    held = [r for r in rows if r["start"] == "previous"]
    other = [r for r in rows if r["start"] != "previous"]
    med["ratio_to_grey_decode"] = med["work_ms"] / med["decode_grey_ms"]
    med["ratio_to_strict_decode"] = med["work_ms"] / med["decode_strict_ms"]
    med["ratio_to_colour_decode"] = med["work_ms"] / med["decode_colour_ms"]
    med["frames"] = [(r["frame"], r["start"], r["flag"], round(r["work_ms"], 1)) for r in rows]
    print(f"\n== Speed at 4608x3456, single-threaded ({len(rows)} frames in sequence, 3 "
          f"cones; best of {repeats} per frame, median over frames) ==")
    print(f"JPEG decode, grey (OpenCV, luma only)      : {med['decode_grey_ms']:6.1f} ms")
    print(f"JPEG decode, grey, strict (the tool's read_gray, simplejpeg): "
          f"{med['decode_strict_ms']:6.1f} ms")
    print(f"JPEG decode, colour (OpenCV, BGR)          : {med['decode_colour_ms']:6.1f} ms")
    print(f"decode+checks+stabilise (Context.process)  : "
          f"{med['decode_checks_stabilise_ms']:6.1f} ms")
    print(f"track 3 cones (9 points)                   : {med['track_3_cones_ms']:6.1f} ms")
    print(f"whole per-frame work                       : {med['work_ms']:6.1f} ms = "
          f"{med['ratio_to_grey_decode']:.2f}x the grey decode "
          f"({med['ratio_to_strict_decode']:.2f}x the strict one, "
          f"{med['ratio_to_colour_decode']:.2f}x the colour one); target <= 2x the decode")
    for label, sel in (("previous transform held", held),
                       ("feature matching (first frame, the step)", other)):
        if sel:
            print(f"  frames whose start was {label}: {len(sel)}, whole work "
                  + ", ".join(f"{r['work_ms']:.1f}" for r in sel) + " ms")
    print("where the time goes (median over frames; features: what a frame pays when the "
          "previous transform does not hold):")
    for k in ("stage_decode_ms", "stage_pyramid_ms", "stage_checks_ms", "stage_mid_ncc_ms",
              "stage_full_res_ncc_ecc_fits_ms", "track_3_cones_ms", "stage_features_ms"):
        print(f"  {k[:-3].removeprefix('stage_'):28s} {med[k]:6.1f} ms")
    serial, pipelined = (_end_to_end_ms(ctx, start_trackers, frames.frames[1:], repeats,
                                        threads=n) for n in (1, 2))
    med["end_to_end_serial_ms"], med["end_to_end_pipelined_ms"] = serial, pipelined
    print(f"end to end over the {len(rows)} frames (mean per frame, best of {repeats}; the "
          f"first frame and the step included):\n"
          f"  single thread                                    : {serial:6.1f} ms\n"
          f"  2 threads, frame n+1 decoded while n is processed: {pipelined:6.1f} ms "
          f"(not the headline: a second core)")
    return med


def _end_to_end_ms(ctx: Context, trackers: list, frames: list, repeats: int, *,
                   threads: int) -> float:
    """Decode, check, register and track ``frames`` in sequence [ms per frame, best of
    ``repeats``]; with ``threads=2`` the next frame is decoded in a second thread while
    this one is processed (OpenCV itself single-threaded in both)."""
    from concurrent.futures import ThreadPoolExecutor

    best = math.inf
    for _ in range(repeats):
        trial, initial = copy.deepcopy(trackers), None
        with ThreadPoolExecutor(max_workers=1) as pool:
            t0 = time.perf_counter()
            ahead = pool.submit(read_gray, frames[0].path) if threads == 2 else None
            for i, frame in enumerate(frames):
                if ahead is None:
                    gray = read_gray(frame.path)
                else:
                    gray = ahead.result()
                    if i + 1 < len(frames):
                        ahead = pool.submit(read_gray, frames[i + 1].path)
                reason, _, reg = check_and_register(ctx.stabilizer, gray, ctx.reference_stats,
                                                    ctx.options.quality, initial=initial)
                if reason is None and reg.ok:
                    for tr in trial:
                        tr.update(gray, reg.matrix)
                    initial = reg.matrix
            best = min(best, time.perf_counter() - t0)
    return 1000 * best / len(frames)


def memory(work: Path, source: Path) -> dict:
    """Peak RSS of `track` on the first 12 and on all frames of a scene (child process)."""
    frames = sorted((source / "frames").iterdir())
    out = {}
    for n in (12, len(frames)):
        scene = work / f"mem_{n}"
        if scene.exists():
            shutil.rmtree(scene)
        (scene / "frames").mkdir(parents=True)
        for p in frames[:n]:
            shutil.copy(p, scene / "frames" / p.name)
        shutil.copy(source / "site.toml", scene / "site.toml")
        code = ("import resource, sys; from dirtcone.timelapse.process import run_track; "
                "from dirtcone.timelapse.site import load_timelapse_site; "
                f"run_track(load_timelapse_site('{scene}/site.toml'), '{scene}/out'); "
                "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)")
        rss = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                             text=True).stdout.split()[-1]
        out[n] = int(rss) / 1024
    print("\n== Memory (peak RSS of `track`, 960x720 frames) ==")
    for n, mb in out.items():
        print(f"{n:3d} frames: {mb:.0f} MiB")
    return out


def _truth_matrices(scene: Path) -> dict:
    truth = read_csv(scene / "truth.csv").drop_duplicates("frame").set_index("frame")
    return {f: truth.loc[f, list(MATRIX_COLUMNS)].to_numpy(float).reshape(3, 3) for f in truth.index}


def speed_vs_accuracy(scene: Path, repeats: int) -> list[dict]:
    """Registration time (single-threaded, decode excluded) against the error vs truth,
    over the refinement methods, the pyramid level of feature matching, and the start:
    features on every frame, or the previous frame's transform (as `track` runs)."""
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        return _speed_vs_accuracy(scene, repeats)
    finally:
        cv2.setNumThreads(threads)


def _speed_vs_accuracy(scene: Path, repeats: int) -> list[dict]:
    site = load_timelapse_site(scene / "site.toml")
    frames = discover_frames(site.frames_dir, timezone=site.camera.timezone)
    truth = _truth_matrices(scene)
    ref = cv2.imread(str(frames.frames[0].path), cv2.IMREAD_GRAYSCALE)
    mask = polygon_mask(ref.shape, site.camera.static_mask)
    images = [(f.name, cv2.imread(str(f.path), cv2.IMREAD_GRAYSCALE)) for f in frames.frames[1:]]
    grid = static_grid(4608, 3456)
    configs = [(refine, coarse, "features") for refine in ("none", "ncc", "ecc")
               for coarse in (640, 1280, 2560)]
    configs += [(refine, 1280, "previous") for refine in ("ncc", "ecc")]
    rows = []
    for refine, coarse, start in configs:
        st = Stabilizer(ref, mask, StabilizationOptions(refine=refine, coarse_size_px=coarse))
        times, errs, initial = [], [], np.eye(3)
        for name, img in images:
            prev = initial if start == "previous" else None
            ms, reg = _best_ms(lambda st=st, img=img, prev=prev: st.register(img, prev),
                               repeats)
            times.append(ms)
            d = apply_matrix(reg.matrix, grid) - apply_matrix(truth[name], grid)
            errs.append(float(np.sqrt((d**2).sum(axis=1).mean())) if reg.ok else math.nan)
            if reg.ok:
                initial = reg.matrix
        rows.append({"refine": refine, "coarse_px": max(st.coarse(ref).shape), "start": start,
                     "ms": statistics.median(times), "error_px": math.sqrt(np.nanmean(
                         np.square(errs))), "failed": int(np.isnan(errs).sum())})
    print(f"\n== Stabilisation speed vs accuracy at 4608x3456 ({len(images)} frames, "
          f"single-threaded, median of best-of-{repeats} times, error vs truth) ==")
    for r in rows:
        print(f"refine={r['refine']:4s} features at {r['coarse_px']:4d} px, start "
              f"{r['start']:8s}: {r['ms']:6.1f} ms/frame, error RMS {r['error_px']:.3f} px"
              + (f" ({r['failed']} frames failed)" if r["failed"] else ""))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for (refine, start), marker in ((("none", "features"), "s"), (("ncc", "features"), "^"),
                                    (("ecc", "features"), "o"), (("ncc", "previous"), "v"),
                                    (("ecc", "previous"), "D")):
        sel = [r for r in rows if r["refine"] == refine and r["start"] == start]
        ax.plot([r["ms"] for r in sel], [r["error_px"] for r in sel], marker + "-",
                label=f"refine={refine}, start: {start}")
        for r in sel:
            ax.annotate(f"{r['coarse_px']}", (r["ms"], r["error_px"]), fontsize=7,
                        xytext=(3, 3), textcoords="offset points")
    ax.set_xlabel("registration time per 4608x3456 frame [ms], one thread (excl. decode)")
    ax.set_ylabel("error vs truth at static points, RMS [px]")
    ax.set_yscale("log")
    ax.set_title("Stabilisation: speed vs accuracy (labels: feature level, px)", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(FIGURES / "timelapse_speed_accuracy.png", dpi=110)
    plt.close(fig)
    return rows


def failure_envelope(options: StabilizationOptions | None = None, *,
                     methods: tuple[str, ...] = ("none", "ncc", "ecc", "ecc+prev"),
                     plot: bool = True) -> dict:
    """Sweep one nuisance at a time on a 960x720 frame; a frame is either flagged or its
    registration error vs truth is recorded. ``options``: the stabilisation options
    (default the tool's; ``refine`` is set per method)."""
    options = options or StabilizationOptions()
    w, h = 960, 720
    spec = SceneSpec(width=w, height=h, daylight=False, seed=4)
    renderer = SceneRenderer(spec)
    canvas = renderer.scene(12.0, [0.2, 0.2], 0.0, 0.5)
    mask = polygon_mask((h, w), [[(0, 0), (w, 0), (w, 0.46 * h), (0, 0.46 * h)]])
    grid = static_grid(w, h)
    rng = np.random.default_rng(0)

    def shoot(m, post=None):
        img = renderer.camera_image(canvas, m).mean(axis=2)
        if post is not None:
            img = post(img)
        img = img + rng.normal(0, 2.0, img.shape)
        return np.clip(img, 0, 255).astype(np.uint8)

    ref = shoot(np.eye(3))
    ref_stats = None
    sweeps = {
        "shake [px]": [(a, lambda a=a: (np.array([[math.cos(math.radians(a / 40)),
                                                    -math.sin(math.radians(a / 40)), 0.8 * a],
                                                   [math.sin(math.radians(a / 40)),
                                                    math.cos(math.radians(a / 40)), -0.6 * a],
                                                   [0, 0, 1.0]]), None))
                       for a in (0.5, 2, 5, 10, 20, 40, 80, 160, 320, 640)],
        "light gain": [(g, lambda g=g: (np.array([[1, 0, 1.3], [0, 1, -0.7], [0, 0, 1.0]]),
                                        lambda im: 255 * (np.clip(im, 0, 255) / 255) ** (1 / max(g, 0.3)) * g))
                       for g in (1.0, 0.7, 0.5, 0.35, 0.25, 0.15, 0.08)],
        "occluded fraction": [(f, lambda f=f: (np.array([[1, 0, 1.3], [0, 1, -0.7], [0, 0, 1]]),
                                               lambda im: _occlude(im, f, 0.46 * h)))
                              for f in (0.0, 0.2, 0.4, 0.6, 0.8, 0.9, 0.97)],
        "blur sigma [px]": [(s, lambda s=s: (np.array([[1, 0, 1.3], [0, 1, -0.7], [0, 0, 1]]),
                                             lambda im: cv2.GaussianBlur(im, (0, 0), s)
                                             if s > 0 else im))
                            for s in (0.0, 0.7, 1.5, 2.5, 4.0, 6.0)],
    }
    results = {}
    stabilizers = {r: Stabilizer(ref, mask, dataclasses.replace(options, refine=r))
                   for r in ("none", "ncc", "ecc")}
    ref_stats = frame_stats(stabilizers["ecc"].coarse(ref), stabilizers["ecc"].coarse_mask)
    # "ecc+prev": as `track` runs, the previous (unshaken) frame's transform as the start.
    methods = {k: v for k, v in {"none": ("none", None), "ncc": ("ncc", None),
                                 "ecc": ("ecc", None), "ecc+prev": ("ecc", np.eye(3))}.items()
               if k in methods}
    for name, cases in sweeps.items():
        for label, (refine, initial) in methods.items():
            st = stabilizers[refine]
            rows = []
            for value, make in cases:
                m, post = make()
                img = shoot(m, post)
                reason, _, reg = check_and_register(st, img, ref_stats, QualityThresholds(),
                                                    initial=initial)
                if reg is None:  # flagged by the checks: what it would have given
                    reg = st.register(img, initial)
                err = math.nan
                if reg.ok:
                    d = apply_matrix(reg.matrix, grid) - apply_matrix(m, grid)
                    err = float(np.sqrt((d**2).sum(axis=1).mean()))
                rows.append((value, err, reason or (None if reg.ok else reg.flag)))
            results[(name, label)] = rows
    print("\n== Failure envelope (960x720; flagged frames show the flag, else the error) ==")
    worst_accepted = 0.0
    for (name, refine), rows in results.items():
        cells = [f"{v:g}: " + (f"{e:.3f}px" if r is None else
                               f"FLAG({r.split()[0]}; unchecked {e:.2f}px)")
                 for v, e, r in rows]
        print(f"{name:18s} {refine:8s} " + "  ".join(cells))
        if refine.startswith("ecc"):
            worst_accepted = max([worst_accepted] + [e for _, e, r in rows if r is None])
    print(f"worst accepted error with ECC refinement (either start) over all sweeps: "
          f"{worst_accepted:.3f} px")
    if plot:
        _plot_envelope(results)
    # Per sweep and method: the first value flagged, and the worst accepted error.
    summary = {f"{name} / {label}": {
        "first_flagged": next((v for v, _, r in rows if r is not None), None),
        "worst_accepted_px": max([e for _, e, r in rows if r is None], default=math.nan),
        "flags": [r.split()[0] if r else "ok" for _, _, r in rows]}
        for (name, label), rows in results.items()}
    return {"worst_accepted_ecc_px": worst_accepted, "sweeps": summary}


def _occlude(img, fraction, band_bottom):
    out = img.copy()
    out[: int(band_bottom), : int(fraction * img.shape[1])] = 200.0
    return out


def _plot_envelope(results):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = sorted({k[0] for k in results})
    fig, axes = plt.subplots(1, len(names), figsize=(4 * len(names), 3.6))
    for ax, name in zip(axes, names, strict=True):
        for refine, marker in (("none", "s"), ("ncc", "^"), ("ecc", "o"), ("ecc+prev", "D")):
            rows = results[(name, refine)]
            x = [v for v, e, r in rows if r is None]
            y = [e for v, e, r in rows if r is None]
            ax.plot(x, y, marker + "-", label=f"{refine}: accepted")
            xf = [v for v, e, r in rows if r is not None]
            ax.plot(xf, [2.0] * len(xf), "rx", ms=9)
            ax.plot(xf, [min(e, 2.5) if math.isfinite(e) else 2.5
                         for v, e, r in rows if r is not None], marker, mfc="none",
                    color="grey", ls="none")
        ax.set_yscale("log")
        ax.set_ylim(0.0005, 3)
        ax.axhline(0.3, color="grey", lw=0.8, ls="--")
        ax.set_title(name + "\n(x: flagged; hollow: its error unflagged)", fontsize=9)
        ax.set_xlabel(name)
        if "shake" in name:
            ax.set_xscale("log")
    axes[0].set_ylabel("error vs truth of accepted frames [px]")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(FIGURES / "timelapse_failure_envelope.png", dpi=100)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", default=str(REPO / "benchmarks" / "out" / "timelapse"))
    parser.add_argument("--quick", action="store_true", help="fewer frames and repeats")
    parser.add_argument("--speed-only", action="store_true",
                        help="only the per-frame speed at 4608x3456 against the decode "
                             "(speed(), best of 3), with the load average before and after")
    args = parser.parse_args(argv)
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    if args.speed_only:
        import os

        full = full_resolution_scene(work)
        print(f"load average before: {os.getloadavg()[0]:.2f}")
        t0 = time.perf_counter()
        speed(full, 3)
        print(f"speed() took {time.perf_counter() - t0:.0f} s; load average after: "
              f"{os.getloadavg()[0]:.2f}")
        return 0
    FIGURES.mkdir(parents=True, exist_ok=True)
    report = {"demo": demo(work), "accuracy": accuracy(work, 24 if args.quick else 48)}
    report["memory_MiB"] = memory(work, work / "scene_day")
    report["failure_envelope"] = failure_envelope()
    full = full_resolution_scene(work)
    report["speed"] = speed(full, 1 if args.quick else 3)
    report["speed_vs_accuracy"] = speed_vs_accuracy(full, 1 if args.quick else 3)
    (work / "report.json").write_text(json.dumps(report, indent=2, default=str))
    print(f"\nwrote {work / 'report.json'} and PNGs in {FIGURES}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
