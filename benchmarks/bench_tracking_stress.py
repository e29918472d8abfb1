"""Stress matrix of the cone tracker on field-like scenes (timelapse/synthetic.py FieldOptions).

Rows: scene variants (each switch of FieldOptions alone, and all together); columns: the
method of the top point (silhouette, template, both = silhouette with the template as a
flagged fallback). Each cell prints the fraction of good cone-frames with H, the RMSE and
bias of H and z_ice [cm], ms per frame, and the flag precision and recall (cone-frames
expected bad vs cone-frames without H).

    python benchmarks/bench_tracking_stress.py --quick     # 3 days, 2 variants
    python benchmarks/bench_tracking_stress.py             # 12 days, every variant

The pile is Table I's cone 2 (R0 0.26 m, e_t0 0.10 m, flat top) growing under the field
model (dirtcone.model.outline.pile_outline), at 3.1 mm/px, over the real Columbia ice when
../shared is present (else the procedural ice).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from dirtcone.model.cone import ConeParameters
from dirtcone.model.outline import pile_outline
from dirtcone.timelapse.evaluate import read_csv
from dirtcone.timelapse.options import ProcessOptions
from dirtcone.timelapse.process import run_track
from dirtcone.timelapse.site import load_timelapse_site
from dirtcone.timelapse.synthetic import FieldOptions, SceneSpec, frame_times, render_scene
from dirtcone.timelapse.track import TrackingOptions

PHOTO = Path(__file__).resolve().parents[2] / "shared" / "data" / "timelapse" / \
    "columbia_AK10_2009" / "AK10_20090803_055410.JPG"
PILE = ConeParameters(geometry="3d", e_t0_m=0.10, theta_deg=49, A=0.6, delta_m=0.73 / 14.8,
                      R0_m=0.26, theta0_deg=55, V0_m3=0.019, alpha_ice=0.32, alpha_dirt=0.2,
                      phi_tilde=1.2, f=1.4)
METHODS = {"silhouette": TrackingOptions(silhouette="on"),
           "template": TrackingOptions(silhouette="off"),
           "both": TrackingOptions(silhouette="on", top_fallback="template")}


def variants(n: int) -> dict[str, FieldOptions]:
    bg = str(PHOTO) if PHOTO.is_file() else "procedural"
    plain = FieldOptions(background=bg, cone_x=(0.5,), cone_base_y=(0.6,), gravel=False,
                         sun_shading=False, cast_shadows=False, dawn_dusk=False)
    rows = {"plain": plain,
            "gravel+shading+shadows": dataclasses.replace(plain, gravel=True,
                                                          sun_shading=True,
                                                          cast_shadows=True),
            "dawn/dusk": dataclasses.replace(plain, dawn_dusk=True),
            "drops": dataclasses.replace(plain, drops=((n // 4, 0), (2 * n // 3, 0))),
            "fog": dataclasses.replace(plain, fog=((n // 3, 0.4), (n // 2 + 3, 0.8))),
            "snow": dataclasses.replace(plain, snow=((0, n // 2 - 8, n // 2 - 1),)),
            "occluder": dataclasses.replace(plain, occluders=((n // 5, 0),))}
    rows["worst (all)"] = dataclasses.replace(
        rows["gravel+shading+shadows"], dawn_dusk=True, drops=rows["drops"].drops,
        fog=rows["fog"].fog, snow=rows["snow"].snow, occluders=rows["occluder"].occluders)
    return rows


def scene(folder: Path, days: float, field: FieldOptions) -> Path:
    n = int(days * 17)
    spec = SceneSpec(width=720, height=540, n_frames=n, seed=5, start="2019-06-07T06:00:00",
                     first_hour=6, last_hour=22, night_hours=(), n_cones=1,
                     px_per_m=1 / 0.0031, focal_px=700, step_frame=n // 2,
                     bad_frames=((n // 6, "blurred"),), field=field, jpeg_quality=90,
                     rod_length_m=0.5)
    times = frame_times(spec)
    hours = np.array([(t - times[0]).total_seconds() / 3600 for t in times])
    lowering = 0.04 * hours / 24
    o = pile_outline(PILE, lowering)
    return render_scene(folder, spec, z_ice_m=-lowering, height_m=o.H_m,
                        base_half_width_m=o.base_half_width_m,
                        top_half_width_m=o.top_half_width_m)


def score(folder: Path, tracks_path: Path) -> dict:
    truth = read_csv(folder / "truth.csv")
    j = read_csv(tracks_path).merge(truth, on=["frame", "cone"], suffixes=("", "_t"))
    good = j["cone_flag"] == "ok"
    has_h = np.isfinite(j["H_m"])
    dh = (j["H_m"] - j["H_m_t"])[good & has_h]
    dz = (j["z_ice_m"] - j["z_ice_m_t"])[good & np.isfinite(j["z_ice_m"])]
    flagged = ~has_h
    tp = float((flagged & ~good).sum())
    nan = math.nan
    return {"with_H": float(has_h[good].mean()),
            "H_rmse_cm": 100 * float(np.sqrt(np.mean(dh**2))) if len(dh) else nan,
            "H_bias_cm": 100 * float(dh.mean()) if len(dh) else nan,
            "z_rmse_cm": 100 * float(np.sqrt(np.mean(dz**2))) if len(dz) else nan,
            "precision": tp / max(1.0, float(flagged.sum())),
            "recall": tp / max(1.0, float((~good).sum()))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="3 days and two variants")
    ap.add_argument("--days", type=float, default=None, help="days per scene (default 12)")
    ap.add_argument("--chart", default=None, help="write the accuracy-cost chart here")
    ap.add_argument("--variants", default=None,
                    help="comma-separated variant names (default: all)")
    args = ap.parse_args()
    days = args.days or (3 if args.quick else 12)
    rows = variants(int(days * 17))
    if args.quick:
        rows = {k: rows[k] for k in ("plain", "worst (all)")}
    if args.variants:
        rows = {k: rows[k] for k in args.variants.split(",")}
    results = []
    print(f"{'variant':24s} {'method':10s} {'with H':>7s} {'H rmse':>7s} {'H bias':>7s} "
          f"{'z rmse':>7s} {'prec':>5s} {'recall':>6s} {'ms/frame':>9s}")
    with tempfile.TemporaryDirectory() as tmp:
        for name, field in rows.items():
            folder = Path(tmp) / name.replace("/", "_").replace(" ", "_")
            site = load_timelapse_site(scene(folder, days, field))
            n = len(list((folder / "frames").iterdir()))
            for method, tracking in METHODS.items():
                t0 = time.perf_counter()
                out = run_track(site, folder / method,
                                options=ProcessOptions(tracking=tracking))
                ms = 1000 * (time.perf_counter() - t0) / n
                s = score(folder, out["tracks"])
                print(f"{name:24s} {method:10s} {s['with_H']:7.3f} {s['H_rmse_cm']:7.3f} "
                      f"{s['H_bias_cm']:+7.3f} {s['z_rmse_cm']:7.3f} {s['precision']:5.2f} "
                      f"{s['recall']:6.2f} {ms:9.1f}", flush=True)
                results.append((name, method, ms, s))
    if args.chart:
        chart(results, args.chart, days)


def chart(results, path, days) -> None:
    """Accuracy (H RMSE) against cost (ms per frame), one point per variant and method;
    hollow where the method misses a target (< 95 % of good frames with H, RMSE > 0.5 cm
    or |bias| > 0.2 cm), at the bottom where it measures no H at all."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dirtcone.io import save_figure

    colours = {"silhouette": "tab:blue", "template": "tab:red", "both": "tab:green"}
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for name, method, ms, s in results:
        rmse = s["H_rmse_cm"] if math.isfinite(s["H_rmse_cm"]) else 0.02
        ok = s["with_H"] >= 0.95 and rmse <= 0.5 and abs(s["H_bias_cm"]) <= 0.2
        ax.scatter(ms, rmse, s=40, edgecolors=colours[method],
                   facecolors=colours[method] if ok else "none", label=method)
        ax.annotate(name, (ms, rmse), fontsize=6, xytext=(3, 2), textcoords="offset points")
    handles, labels = ax.get_legend_handles_labels()
    unique = dict(zip(labels, handles, strict=True))
    ax.legend(unique.values(), unique.keys(), fontsize=8)
    ax.axhline(0.5, color="grey", ls="--", lw=0.8)
    ax.set_yscale("log")
    ax.set_xlabel("ms per frame (stabilise + track, whole run / frames)")
    ax.set_ylabel("H RMSE over good frames with H [cm]")
    ax.set_title(f"Tracking stress matrix ({days:g}-day scenes, 3.1 mm/px); hollow: a "
                 "target missed", fontsize=9)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)


if __name__ == "__main__":
    main()
