"""Tracking accuracy on the bundled sample site (sample_data/mer_de_glace) against its truth.

    python benchmarks/bench_sample_site_tracking.py [--out DIR] [--tracks TRACKS.csv]

Runs ``dirtcone.timelapse.process.run_track`` on the sample site (216 frames 800x750,
125 px/m, three cones that sharpen from a flat pile into a tall cone) unless ``--tracks``
gives an existing ``tracks.csv``, and prints per cone: the H error RMS and bias, the
z_ice error RMS, the good (daylight, defect-free) frames with a value and those lost,
and the flag reasons tallied (per point, the reason's name without its numbers); then
the coverage of the error bars (the share of good frames whose 1-sigma and 2-sigma bars
of H_sigma_m and z_ice_sigma_m hold the true value; z_ice on the frames other than the
reference) and what H_sigma_m is made of: the scale's share (the same on every frame of
a cone: the site file's distance, focal length and tilt with their stated precisions),
the points' share at the 0.1 px floor, and the rest (the points' fb errors above the
floor, the base's repeatability), each a median over the frames [mm], against the
error's bias and its frame-to-frame scatter (the RMS of consecutive differences over
sqrt 2).
"""

from __future__ import annotations

import argparse
import collections
import re
import sys
import time
from pathlib import Path

import numpy as np

from dirtcone.pipeline.site import load_site_file
from dirtcone.timelapse.evaluate import read_csv
from dirtcone.timelapse.process import run_track
from dirtcone.timelapse.site import timelapse_site_from_mapping

REPO = Path(__file__).resolve().parents[1]
SITE = REPO / "sample_data" / "mer_de_glace" / "site.toml"
TRUTH = REPO / "sample_data" / "mer_de_glace" / "truth" / "scene_truth.csv"


def track_sample_site(out: Path) -> Path:
    site = load_site_file(SITE)
    tl = timelapse_site_from_mapping(site.timelapse_tables(), base_dir=site.base_dir,
                                     where=site.path.name, source=site.path)
    return run_track(tl, out, command="benchmarks/bench_sample_site_tracking.py")["tracks"]


def reason_names(flag: str) -> list[str]:
    """'top: ambiguous_peak (ratio 0.95); forward_backward (0.7 px); left_base: window_edge'
    -> ['top: ambiguous_peak', 'top: forward_backward', 'left_base: window_edge']."""
    if flag in ("ok", "manual"):
        return []
    out, point = [], ""
    for part in flag.split("; "):
        name = re.sub(r"\s*\(.*?\)", "", part).strip()
        if ":" in name:
            point, name = (s.strip() for s in name.split(":", 1))
        out.append(f"{point}: {name}" if point else name)
    return out


def reference_frame() -> str:
    import tomllib

    return tomllib.loads(SITE.read_text())["camera"]["reference_frame"]


def scores(tracks, truth) -> dict[str, dict]:
    """Per cone: H and z_ice errors [m] over accepted values, counts, flag tallies."""
    j = tracks.merge(truth, on=["frame", "cone"], suffixes=("", "_t"))
    good = j[j["expected_flag"] == "ok"]
    out = {}
    for cone, g in good.groupby("cone"):
        has_h = np.isfinite(g["H_m"])
        has_z = np.isfinite(g["z_ice_m"])
        dh = (g["H_m"] - g["H_m_t"])[has_h]
        dz = (g["z_ice_m"] - g["z_ice_m_t"])[has_z]
        tally = collections.Counter(r for f in g["flag"] for r in reason_names(str(f)))
        hs, zs = g["H_sigma_m"][has_h], g["z_ice_sigma_m"][has_z]
        moved = g["frame"][has_z] != reference_frame()
        cover = {f"H_{k}s": float(np.mean(dh.abs() <= k * hs)) if len(dh) else np.nan
                 for k in (1, 2)}
        cover.update({f"z_{k}s": float(np.mean(dz[moved].abs() <= k * zs[moved]))
                      if moved.any() else np.nan for k in (1, 2)})
        out[cone] = {"H_rms_m": float(np.sqrt(np.mean(dh**2))) if len(dh) else np.nan,
                     "cover": cover,
                     "H_bias_m": float(dh.mean()) if len(dh) else np.nan,
                     "H_max_m": float(dh.abs().max()) if len(dh) else np.nan,
                     "z_rms_m": float(np.sqrt(np.mean(dz**2))) if len(dz) else np.nan,
                     "n_good": len(g), "n_H": int(has_h.sum()), "n_z": int(has_z.sum()),
                     "flags": dict(tally.most_common())}
    return out


def h_sigma_terms(tracks, truth) -> dict[str, dict]:
    """Per cone, medians over the good frames with H [m]: H_sigma_m, its scale share,
    its points' share at the 0.1 px floor, the rest; and the H error's bias and
    frame-to-frame scatter."""
    from dirtcone.timelapse import geometry
    from dirtcone.timelapse.frames import read_gray
    from dirtcone.timelapse.scales import cone_scales

    site = load_site_file(SITE)
    tl = timelapse_site_from_mapping(site.timelapse_tables(), base_dir=site.base_dir,
                                     where=site.path.name, source=site.path)
    ref_path = SITE.parent / "frames" / tl.camera.reference_frame
    shape = read_gray(ref_path).shape
    scales = cone_scales(tl, (shape[1], shape[0]), ref_path)
    j = tracks.merge(truth, on=["frame", "cone"], suffixes=("", "_t"))
    good = j[(j["expected_flag"] == "ok") & np.isfinite(j["H_m"])]
    out = {}
    for cone, g in good.groupby("cone"):
        scale = scales.by_cone[cone]
        ref = g[g["frame"] == tl.camera.reference_frame].iloc[0]
        ref_base = [ref["left_x_px"], ref["left_y_px"], ref["right_x_px"], ref["right_y_px"]]
        by_scale, by_points = [], []
        for _, r in g.iterrows():
            pts = [r["top_x_px"], r["top_y_px"], r["left_x_px"], r["left_y_px"],
                   r["right_x_px"], r["right_y_px"], *ref_base]
            by_scale.append(geometry.propagate(scale, pts, 0.0).H_sigma_m)
            by_points.append(geometry.propagate(scale, pts, geometry.DEFAULT_POINT_SIGMA_PX,
                                                include_scale=False).H_sigma_m)
        hs = g["H_sigma_m"].to_numpy()
        by_scale, by_points = np.array(by_scale), np.array(by_points)
        rest = np.sqrt(np.maximum(hs ** 2 - by_scale ** 2 - by_points ** 2, 0.0))
        dh = (g["H_m"] - g["H_m_t"]).to_numpy()
        out[cone] = {"H_sigma": float(np.median(hs)), "scale": float(np.median(by_scale)),
                     "points": float(np.median(by_points)), "rest": float(np.median(rest)),
                     "bias": float(dh.mean()),
                     "scatter": float(np.std(np.diff(dh)) / np.sqrt(2.0)),
                     "without_scale_1s": float(np.mean(np.abs(dh) <= np.sqrt(
                         np.maximum(hs ** 2 - by_scale ** 2, 0.0))))}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "out" / "sample_track")
    ap.add_argument("--tracks", type=Path, help="score this tracks.csv instead of tracking")
    args = ap.parse_args(argv)
    if not SITE.is_file():
        print(f"no sample site at {SITE}", file=sys.stderr)
        return 1
    if args.tracks is None:
        t0 = time.perf_counter()
        tracks_path = track_sample_site(args.out)
        print(f"tracked the sample site in {time.perf_counter() - t0:.1f} s -> {tracks_path}")
    else:
        tracks_path = args.tracks
    res = scores(read_csv(tracks_path), read_csv(TRUTH))
    print(f"{'cone':8s} {'H RMS':>8s} {'H bias':>8s} {'H max':>8s} {'z RMS':>8s} "
          f"{'H kept':>8s} {'H lost':>7s} {'z kept':>7s}")
    for cone, r in res.items():
        print(f"{cone:8s} {100 * r['H_rms_m']:6.2f}cm {100 * r['H_bias_m']:6.2f}cm "
              f"{100 * r['H_max_m']:6.2f}cm {100 * r['z_rms_m']:6.2f}cm "
              f"{r['n_H']:4d}/{r['n_good']:3d} {r['n_good'] - r['n_H']:7d} "
              f"{r['n_z']:3d}/{r['n_good']:3d}")
    for cone, r in res.items():
        tally = ", ".join(f"{k} x{v}" for k, v in r["flags"].items()) or "none"
        print(f"{cone} flags on good frames: {tally}")
    print("coverage of the error bars (target 1 sigma 60-75 %, 2 sigma >= 90 %)")
    for cone, r in res.items():
        c = r["cover"]
        print(f"{cone}: H {100 * c['H_1s']:5.1f} % / {100 * c['H_2s']:5.1f} %, z_ice "
              f"{100 * c['z_1s']:5.1f} % / {100 * c['z_2s']:5.1f} % (1 / 2 sigma)")
    print("H_sigma_m's terms (medians) against the H error [mm]")
    print(f"{'cone':8s} {'H_sigma':>8s} {'scale':>7s} {'points':>7s} {'rest':>6s} "
          f"{'bias':>6s} {'scatter':>8s} {'1s without scale':>17s}")
    for cone, r in h_sigma_terms(read_csv(tracks_path), read_csv(TRUTH)).items():
        print(f"{cone:8s} {1000 * r['H_sigma']:8.2f} {1000 * r['scale']:7.2f} "
              f"{1000 * r['points']:7.2f} {1000 * r['rest']:6.2f} {1000 * r['bias']:+6.2f} "
              f"{1000 * r['scatter']:8.2f} {100 * r['without_scale_1s']:16.1f}%")
    return 0


if __name__ == "__main__":
    sys.exit(main())
