"""Tracking accuracy on the bundled sample site (sample_data/mer_de_glace) against its truth.

    python benchmarks/bench_sample_site_tracking.py [--out DIR] [--tracks TRACKS.csv]

Runs ``dirtcone.timelapse.process.run_track`` on the sample site (216 frames 800x750,
125 px/m, three cones that sharpen from a flat pile into a tall cone) unless ``--tracks``
gives an existing ``tracks.csv``, and prints per cone: the H error RMS and bias, the
z_ice error RMS, the good (daylight, defect-free) frames with a value and those lost,
and the flag reasons tallied (per point, the reason's name without its numbers).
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
        out[cone] = {"H_rms_m": float(np.sqrt(np.mean(dh**2))) if len(dh) else np.nan,
                     "H_bias_m": float(dh.mean()) if len(dh) else np.nan,
                     "H_max_m": float(dh.abs().max()) if len(dh) else np.nan,
                     "z_rms_m": float(np.sqrt(np.mean(dz**2))) if len(dz) else np.nan,
                     "n_good": len(g), "n_H": int(has_h.sum()), "n_z": int(has_z.sum()),
                     "flags": dict(tally.most_common())}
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
    return 0


if __name__ == "__main__":
    sys.exit(main())
