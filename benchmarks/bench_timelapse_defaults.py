"""Time-lapse defaults: speed against accuracy over the stabilisation patches
(``n_patches``, ``patch_half_px``) and the tracking template (``max_template_half_px``).

    python benchmarks/bench_timelapse_defaults.py [--repeats 3] [--work benchmarks/out/timelapse]

One family at a time from the old defaults (80 patches, 41x41, templates <= 65x65), then
the chosen combination. For each setting: at 4608x3456 (bench_timelapse's cached scene, 7
frames in sequence, single-threaded) the stabilisation time (``Context.process`` less the
tool's own decode of the same frame, best of ``--repeats`` per frame, median over frames),
the tracking time of the 3 cones, the registration error and the tracked points' error
against the truth; on the 960x720 accuracy scenes (48 frames, seed 11, constant light and
daylight) the stabilisation RMS, H and z_ice RMS, values accepted and flag
precision/recall; and the failure envelope (shake, light, occlusion, blur: the first value
flagged and the worst accepted error, ECC from features and from the previous frame).
Prints a table and draws the Pareto chart docs/figures/timelapse_defaults_pareto.png.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import shutil
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_timelapse as bt

from dirtcone.timelapse.evaluate import (
    flag_scores,
    read_csv,
    stabilization_errors,
    static_grid,
    track_errors,
)
from dirtcone.timelapse.frames import discover_frames, read_gray
from dirtcone.timelapse.process import Context, ProcessOptions, run_track
from dirtcone.timelapse.scenes import synth_scene
from dirtcone.timelapse.site import load_timelapse_site
from dirtcone.timelapse.stabilize import (
    StabilizationOptions,
    Stabilizer,
    apply_matrix,
    polygon_mask,
)
from dirtcone.timelapse.track import ConeTracker, TrackingOptions

OLD = {"n_patches": 80, "patch_half_px": 20, "max_template_half_px": 32}
NEW = {"n_patches": 80, "patch_half_px": 20, "max_template_half_px": 16}
TARGETS = {"stab_const_px": 0.05, "stab_day_px": 0.15, "H_cm": 0.25, "z_cm": 0.5,
           "flags": 0.95}


def settings(chosen: list[dict]) -> list[dict]:
    rows = [dict(OLD)]
    rows += [dict(OLD, n_patches=n) for n in (24, 32, 40, 56)]
    rows += [dict(OLD, patch_half_px=h) for h in (12, 16)]
    rows += [dict(OLD, max_template_half_px=t) for t in (16, 24)]
    return rows + [c for c in chosen if c not in rows]


def options(s: dict) -> ProcessOptions:
    return ProcessOptions(
        stabilization=StabilizationOptions(n_patches=s["n_patches"],
                                           patch_half_px=s["patch_half_px"]),
        tracking=TrackingOptions(max_template_half_px=s["max_template_half_px"]))


def full_resolution(scene: Path, opts: ProcessOptions, repeats: int) -> dict:
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        return _full_resolution(scene, opts, repeats)
    finally:
        cv2.setNumThreads(threads)


def _full_resolution(scene: Path, opts: ProcessOptions, repeats: int) -> dict:
    site = load_timelapse_site(scene / "site.toml")
    frames = discover_frames(site.frames_dir, timezone=site.camera.timezone)
    ctx = Context(site, frames, opts)
    truth = read_csv(scene / "truth.csv")
    mats = bt._truth_matrices(scene)
    grid = static_grid(4608, 3456)
    px_per_m = site.camera.scale.px_per_m
    trackers = [ConeTracker(c.name, ctx.reference, c.points(), opts.tracking)
                for c in site.cones]
    initial, rows = None, []
    for frame in frames.frames[1:]:
        best = dict.fromkeys(("decode", "process", "track"), math.inf)
        states = trackers
        for _ in range(repeats):
            t0 = time.perf_counter()
            read_gray(frame.path)
            best["decode"] = min(best["decode"], time.perf_counter() - t0)
            t0 = time.perf_counter()
            gray, outcome = ctx.process(frame, initial)
            best["process"] = min(best["process"], time.perf_counter() - t0)
            reg = outcome.registration
            trial = [copy.deepcopy(s_) for s_ in states]
            t0 = time.perf_counter()
            results = [tr.update(gray, reg.matrix) for tr in trial]
            best["track"] = min(best["track"], time.perf_counter() - t0)
        trackers = trial
        d = apply_matrix(reg.matrix, grid) - apply_matrix(mats[frame.name], grid)
        row = {"stab_ms": 1000 * (best["process"] - best["decode"]),
               "decode_ms": 1000 * best["decode"], "track_ms": 1000 * best["track"],
               "stab_err_px": float(np.sqrt((d**2).sum(axis=1).mean())) if reg.ok else math.nan,
               "point_errs_px": [], "H_errs_cm": []}
        t = truth[truth["frame"] == frame.name].set_index("cone")
        for cone, res in zip(site.cones, results, strict=True):
            tc = t.loc[cone.name]
            for p, key in (("top", "top"), ("left_base", "left"), ("right_base", "right")):
                r = res[p]
                if r.flag == "ok":
                    row["point_errs_px"].append(math.hypot(r.x_px - tc[f"{key}_x_px"],
                                                           r.y_px - tc[f"{key}_y_px"]))
            if all(res[p].flag == "ok" for p in ("top", "left_base", "right_base")):
                h = (0.5 * (res["left_base"].y_px + res["right_base"].y_px) - res["top"].y_px)
                row["H_errs_cm"].append(100 * (h / px_per_m - tc["H_m"]))
        rows.append(row)
        if reg.ok:
            initial = reg.matrix
    pts = [e for r in rows for e in r["point_errs_px"]]
    hs = [e for r in rows for e in r["H_errs_cm"]]
    return {"stab_ms": statistics.median(r["stab_ms"] for r in rows),
            "decode_ms": statistics.median(r["decode_ms"] for r in rows),
            "track_ms": statistics.median(r["track_ms"] for r in rows),
            "n_patches_found": len(ctx.stabilizer.patches),
            "full_stab_rms_px": math.sqrt(np.nanmean(np.square([r["stab_err_px"]
                                                                for r in rows]))),
            "full_point_rms_px": math.sqrt(np.mean(np.square(pts))) if pts else math.nan,
            "full_points_ok": f"{len(pts)}/{9 * len(rows)}",
            "full_H_rms_cm": math.sqrt(np.mean(np.square(hs))) if hs else math.nan}


def accuracy(work: Path, opts: ProcessOptions) -> dict:
    out = {}
    for key in ("const", "day"):
        scene = work / f"sweep_{key}"
        if not (scene / "truth.csv").is_file():
            synth_scene(scene, n_frames=48, size=(960, 720), seed=11, daylight=key == "day")
        res = scene / "out"
        if res.exists():
            shutil.rmtree(res)
        site = load_timelapse_site(scene / "site.toml")
        run_track(site, res, options=opts)
        truth = read_csv(scene / "truth.csv")
        stab = read_csv(res / "stabilization.csv")
        errs = stabilization_errors(truth, stab, static_grid(960, 720))
        precision, recall = flag_scores(truth, stab)
        tr = track_errors(truth, read_csv(res / "tracks.csv"))
        out[f"stab_{key}_px"] = math.sqrt(np.mean(np.square(list(errs.values()))))
        out[f"H_{key}_cm"] = 100 * tr["H_rms_m"]
        out[f"z_{key}_cm"] = 100 * tr["z_rms_m"]
        out[f"values_{key}"] = f"{tr['n_ok']}/{tr['n_good_frames_rows']}"
        out[f"flags_{key}"] = (precision, recall)
        out[f"patches_{key}"] = None
    return out


#: The static mountains of the real Columbia Glacier frames (as tests/test_timelapse_real.py).
COLUMBIA_MASK = [[[0, 0], [1900, 0], [1900, 380], [1200, 390], [0, 360]],
                 [[2900, 190], [3872, 190], [3872, 470], [2900, 440]],
                 [[1800, 270], [3200, 270], [3200, 370], [1800, 370]]]


def real_frames(opts: ProcessOptions) -> dict:
    """Real frames (../shared Columbia AK10, 3872x2592, no truth): each good frame is
    registered, then again after a known rigid warp; the two registrations must agree
    (RMS over the static points; the check of tests/test_timelapse_real.py: median
    < 0.1 px, max < 0.3 px). Frames that fail either registration are counted."""
    folder = bt.REPO.parent / "shared" / "data" / "timelapse" / "columbia_AK10_2009"
    files = sorted(folder.glob("*.JPG"))
    if not files:
        return {"real_median_px": math.nan, "real_max_px": math.nan, "real_failed": -1}
    ref = read_gray(files[0])
    st = Stabilizer(ref, polygon_mask(ref.shape, COLUMBIA_MASK), opts.stabilization)
    pts = np.array([(x, y) for x, y, _ in st.patches])
    rms, failed = [], 0
    for k in (1, 3, 5, 6, 7):
        frame = read_gray(files[k])
        base = st.register(frame)
        for a, tx, ty in ((0.06, 3.3, -2.7), (-0.1, -5.2, 1.9)):
            c, s_ = math.cos(math.radians(a)), math.sin(math.radians(a))
            warp = np.array([[c, -s_, tx], [s_, c, ty], [0, 0, 1.0]])
            warped = cv2.warpAffine(frame, warp[:2], frame.shape[::-1],
                                    flags=cv2.INTER_LANCZOS4)
            again = st.register(warped)
            if not (base.ok and again.ok):
                failed += 1
                continue
            d = np.linalg.norm(apply_matrix(again.matrix, apply_matrix(warp, pts))
                               - apply_matrix(base.matrix, pts), axis=1)
            rms.append(math.sqrt((d**2).mean()))
    return {"real_median_px": float(np.median(rms)) if rms else math.nan,
            "real_max_px": max(rms, default=math.nan), "real_failed": failed,
            "real_patches": len(st.patches)}


def envelope(opts: ProcessOptions) -> dict:
    env = bt.failure_envelope(opts.stabilization, methods=("ecc", "ecc+prev"), plot=False)
    first = {}
    for k, v in env["sweeps"].items():
        name = k.split(" / ")[0]
        first.setdefault(name.split(" ")[0], []).append(v["first_flagged"])
    return {"env_worst_px": env["worst_accepted_ecc_px"], "env_first_flagged": first,
            "env_sweeps": env["sweeps"]}


def passes(r: dict) -> bool:
    return (r["stab_const_px"] <= TARGETS["stab_const_px"]
            and r["stab_day_px"] <= TARGETS["stab_day_px"]
            and max(r["H_const_cm"], r["H_day_cm"]) <= TARGETS["H_cm"]
            and max(r["z_const_cm"], r["z_day_cm"]) <= TARGETS["z_cm"]
            and min(min(r["flags_const"]), min(r["flags_day"])) >= TARGETS["flags"]
            and r["env_worst_px"] <= 0.15
            and (r["real_failed"] == -1 or (r["real_failed"] == 0 and r["real_median_px"] < 0.1
                                            and r["real_max_px"] < 0.3)))


def label(s: dict) -> str:
    return f"{s['n_patches']}p/{2 * s['patch_half_px'] + 1}px/T{s['max_template_half_px']}"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", default=str(bt.REPO / "benchmarks" / "out" / "timelapse"))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--chosen", default="", help="n_patches,patch_half_px,template[;...]: "
                        "more settings to measure (combinations, the chosen one)")
    parser.add_argument("--plot-only", action="store_true",
                        help="redraw the chart from the last run's defaults_report.json")
    parser.add_argument("--only-chosen", action="store_true",
                        help="measure the old defaults and --chosen only")
    args = parser.parse_args(argv)
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    if args.plot_only:
        _plot(json.loads((work / "defaults_report.json").read_text()))
        return 0
    chosen = [dict(zip(OLD, (int(v) for v in c.split(",")), strict=True))
              for c in args.chosen.split(";") if c]
    todo = settings(chosen)
    if args.only_chosen:
        todo = [dict(OLD)] + [c for c in chosen if c != OLD]
    scene = bt.full_resolution_scene(work)
    rows = []
    for s in todo:
        opts = options(s)
        r = dict(s, label=label(s))
        r.update(full_resolution(scene, opts, args.repeats))
        r.update(accuracy(work, opts))
        r.update(envelope(opts))
        r.update(real_frames(opts))
        r["passes"] = passes(r)
        rows.append(r)
        print(f"measured {r['label']}: stab {r['stab_ms']:.1f} ms, track {r['track_ms']:.1f} ms",
              flush=True)
    print("\n== Time-lapse defaults: speed vs accuracy (stab/track ms at 4608x3456, one "
          f"thread, best of {args.repeats}, median of 7 frames; accuracy on 960x720, 48 "
          "frames; envelope: first flagged value, ECC from features / previous) ==")
    head = (f"{'setting':16s} {'pat':>4s} {'stab':>6s} {'track':>6s} {'work/dec':>8s} "
            f"{'stabC':>6s} {'stabD':>6s} {'H C/D cm':>11s} {'z C/D cm':>11s} "
            f"{'P/R C':>9s} {'P/R D':>9s} {'vals C/D':>11s} {'full stab':>9s} "
            f"{'full pts':>8s} {'full H':>7s} {'env worst':>9s} {'real med/max/fail':>17s}  "
            "first flagged  ok")
    print(head)
    for r in rows:
        work_ms = r["decode_ms"] + r["stab_ms"] + r["track_ms"]
        r["work_over_decode"] = work_ms / r["decode_ms"]
        ff = " ".join(f"{k}:{'/'.join(str(v) for v in vs)}"
                      for k, vs in r["env_first_flagged"].items())
        print(f"{r['label']:16s} {r['n_patches_found']:4d} {r['stab_ms']:6.1f} "
              f"{r['track_ms']:6.1f} {r['work_over_decode']:8.2f} "
              f"{r['stab_const_px']:6.3f} {r['stab_day_px']:6.3f} "
              f"{r['H_const_cm']:5.3f}/{r['H_day_cm']:5.3f} "
              f"{r['z_const_cm']:5.3f}/{r['z_day_cm']:5.3f} "
              f"{r['flags_const'][0]:.2f}/{r['flags_const'][1]:.2f} "
              f"{r['flags_day'][0]:.2f}/{r['flags_day'][1]:.2f} "
              f"{r['values_const']:>5s}/{r['values_day']:>5s} "
              f"{r['full_stab_rms_px']:9.3f} {r['full_point_rms_px']:8.3f} "
              f"{r['full_H_rms_cm']:7.3f} {r['env_worst_px']:9.3f} "
              f"{r['real_median_px']:6.3f}/{r['real_max_px']:5.3f}/{r['real_failed']:2d}   "
              f"{ff}  "
              f"{'yes' if r['passes'] else 'NO'}")
    print("ok = targets with 2x margin: stabilisation <= 0.05 / 0.15 px, H <= 0.25 cm, "
          "z_ice <= 0.5 cm, flags P/R >= 0.95, worst accepted envelope error <= 0.15 px, "
          "real frames: none failed, agreement median < 0.1, max < 0.3 px; decode (the tool's own) median "
          f"{statistics.median(r['decode_ms'] for r in rows):.1f} ms")
    (work / "defaults_report.json").write_text(json.dumps(rows, indent=2, default=str))
    if not args.only_chosen:
        _plot(rows)
    return 0


def _plot(rows: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def stab_y(r):  # the worse of the synthetic scenes, each over its 2x-margin target
        return max(r["stab_const_px"] / TARGETS["stab_const_px"],
                   r["stab_day_px"] / TARGETS["stab_day_px"])

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.4))
    families = (("n_patches", "o"), ("patch_half_px", "s"))
    for ax, yof, ylabel in (
            (axes[0], stab_y, "synthetic stabilisation RMS / its 2x-margin target"),
            (axes[1], lambda r: r["real_median_px"],
             "real frames: two registrations' agreement,\nmedian RMS [px]")):
        for key, marker in families:
            sel = sorted((r for r in rows if all(r[k] == OLD[k] for k in OLD if k != key)
                          and r["max_template_half_px"] == OLD["max_template_half_px"]),
                         key=lambda r: r[key])
            ax.plot([r["stab_ms"] for r in sel], [yof(r) for r in sel], marker + "-",
                    label=key)
            for r in sel:
                ax.annotate(f"{r[key]}", (r["stab_ms"], yof(r)), fontsize=7, xytext=(3, 3),
                            textcoords="offset points")
        for r in rows:
            if sum(r[k] != OLD[k] for k in ("n_patches", "patch_half_px")) == 2:
                ax.plot(r["stab_ms"], yof(r), "kx", ms=7)
                ax.annotate(r["label"].rsplit("/", 1)[0], (r["stab_ms"], yof(r)), fontsize=6,
                            xytext=(3, -8), textcoords="offset points")
            if not r["passes"]:
                ax.plot(r["stab_ms"], yof(r), "o", mfc="none", mec="red", ms=11)
        ax.set_xlabel("stabilisation per 4608x3456 frame [ms], one thread, excl. decode")
        ax.set_ylabel(ylabel)
    axes[0].axhline(1.0, color="grey", ls="--", lw=0.8)
    axes[1].axhline(0.1, color="grey", ls="--", lw=0.8)
    axes[0].set_title("Synthetic 960x720 scenes (labels: the value; x: combinations;\n"
                      "red circle: fails a target)", fontsize=9)
    axes[1].set_title("Real Columbia frames (dashed: the test's 0.1 px; the old default\n"
                      "80 patches of 41x41 is the only stabilisation setting that passes)",
                      fontsize=9)
    sel = sorted((r for r in rows if r["n_patches"] == OLD["n_patches"]
                  and r["patch_half_px"] == OLD["patch_half_px"]),
                 key=lambda r: r["max_template_half_px"])
    axes[2].plot([r["track_ms"] for r in sel], [r["full_point_rms_px"] for r in sel], "^-",
                 label="max_template_half_px")
    for r in sel:
        axes[2].annotate(f"{r['max_template_half_px']}", (r["track_ms"], r["full_point_rms_px"]),
                         fontsize=7, xytext=(3, 3), textcoords="offset points")
        if all(r[k] == NEW[k] for k in NEW):
            axes[2].plot(r["track_ms"], r["full_point_rms_px"], "r*", ms=13,
                         label="new default")
    axes[2].set_xlabel("tracking 3 cones per 4608x3456 frame [ms], one thread")
    axes[2].set_ylabel("tracked points vs truth at 4608x3456, RMS [px]")
    axes[2].set_title("Tracking template half-size cap (labels: px)", fontsize=9)
    for ax in axes:
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(bt.FIGURES / "timelapse_defaults_pareto.png", dpi=100)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
