"""Score ``dirtcone track`` on a scene folder that carries its own ``truth.csv``.

The scenes: ``../shared/data/timelapse/independent_scene`` (one cone, no ``cone`` column)
and those of ``benchmarks/indep_scenegen`` (a ``cone`` column). Both give per frame the
true cone height ``H_m``, the ice lowering since the reference frame ``z_ice_rel_m``
(positive down) and the frame's expected flag (``ok``, ``dark``, ``rain``, ``blur``).

    python benchmarks/score_scene.py SCENE_DIR [--tracks TRACKS.csv] [--out DIR]

Without ``--tracks`` it runs the tracker on ``SCENE_DIR/site.toml`` first. Prints, per
cone: the good frames with H (per frame, and with the smoothed series), H's RMSE and bias,
z_ice's RMSE, the bad-frame recall and false flags, and the 1- and 2-sigma coverage of the
error bars.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd


def read_truth(scene: Path) -> pd.DataFrame:
    """The scene's truth with the columns ``cone``, ``H_m``, ``z_ice_rel_m`` and ``flag``
    (the project's own renderer writes ``cone_flag`` and ``z_ice_m``, relative to the
    reference frame)."""
    truth = pd.read_csv(scene / "truth.csv", comment="#")
    if "cone_flag" in truth.columns:
        truth = truth.rename(columns={"z_ice_m": "z_ice_rel_m"})
        truth["flag"] = truth["cone_flag"]
    if "cone" not in truth.columns:
        import tomllib

        site = tomllib.loads((scene / "site.toml").read_text())
        truth["cone"] = site["cones"][0]["name"]
    return truth


def _coverage(err: np.ndarray, sigma: np.ndarray, k: float) -> float:
    ok = np.isfinite(err) & np.isfinite(sigma) & (sigma > 0)
    return float(np.mean(np.abs(err[ok]) <= k * sigma[ok])) if ok.any() else math.nan


def score(truth: pd.DataFrame, tracks: pd.DataFrame) -> dict[str, dict]:
    """Per cone: the figures of the module docstring (fractions in 0..1, lengths in m)."""
    out = {}
    for cone, t in truth.groupby("cone"):
        tr = tracks[tracks["cone"] == cone]
        j = t.merge(tr, on="frame", suffixes=("_t", ""), how="left")
        good = j["flag_t"] == "ok"
        bad = ~good
        got_h = np.isfinite(j["H_m"].to_numpy(float))
        err = (j["H_m"] - j["H_m_t"]).to_numpy(float)
        zerr = (j["z_ice_m"] - j["z_ice_rel_m"]).to_numpy(float)
        frame_flagged = j["flag"].fillna("missing").astype(str).map(
            lambda f: f.split(" ")[0] in {"dark", "over_exposed", "blurred", "low_contrast",
                                          "truncated", "unreadable", "size_changed",
                                          "stabilization_failed", "local_blur", "missing"}
            or "local_blur" in f)
        # a bad frame is caught when it gives no H (flagged frame or flagged top)
        caught = ~got_h
        g = good.to_numpy()
        e = err[g & got_h]
        row = {
            "good_frames": int(g.sum()),
            "H_frames": int((g & got_h).sum()),
            "H_fraction": float((g & got_h).sum() / max(1, g.sum())),
            "H_rmse_m": float(np.sqrt(np.mean(e**2))) if e.size else math.nan,
            "H_bias_m": float(np.mean(e)) if e.size else math.nan,
            "H_max_abs_m": float(np.max(np.abs(e))) if e.size else math.nan,
            "z_rmse_m": float(np.sqrt(np.nanmean(zerr[g] ** 2))) if g.any() else math.nan,
            "bad_frames": int(bad.sum()),
            "bad_recall": float(caught[bad.to_numpy()].mean()) if bad.any() else math.nan,
            "false_flags": float(frame_flagged[g].mean()) if g.any() else math.nan,
        }
        if "H_sigma_m" in j:
            s = j["H_sigma_m"].to_numpy(float)
            row["H_cov1"] = _coverage(err[g], s[g], 1.0)
            row["H_cov2"] = _coverage(err[g], s[g], 2.0)
        if "H_scale_sigma_m" in j:
            # the frame-to-frame part: the errors less their series mean (the scale's
            # error is one draw per series), against the sigma less the scale's part
            s = j["H_sigma_m"].to_numpy(float)
            sc = j["H_scale_sigma_m"].to_numpy(float)
            frame_sigma = np.sqrt(np.maximum(s**2 - np.nan_to_num(sc) ** 2, 0.0))
            dev = err - np.nanmean(err[g & got_h]) if e.size else err
            row["H_frame_cov1"] = _coverage(dev[g], frame_sigma[g], 1.0)
            row["H_scale_sigma_m"] = float(np.nanmedian(sc[g])) if g.any() else math.nan
        if "H_smooth_m" in j:
            hs = j["H_smooth_m"].to_numpy(float)
            es = hs - j["H_m_t"].to_numpy(float)
            ok = g & np.isfinite(hs)
            row["Hs_fraction"] = float(ok.sum() / max(1, g.sum()))
            row["Hs_rmse_m"] = float(np.sqrt(np.mean(es[ok] ** 2))) if ok.any() else math.nan
            row["Hs_bias_m"] = float(np.mean(es[ok])) if ok.any() else math.nan
            if "H_smooth_sigma_m" in j:
                ss = j["H_smooth_sigma_m"].to_numpy(float)
                row["Hs_cov2"] = _coverage(es[g], ss[g], 2.0)
        out[str(cone)] = row
    return out


def track(scene: Path, out: Path, site_name: str = "site.toml") -> tuple[Path, float]:
    from dirtcone.timelapse.process import run_track
    from dirtcone.timelapse.site import load_timelapse_site

    site = load_timelapse_site(scene / site_name)
    t0 = time.perf_counter()
    paths = run_track(site, out)
    return paths["tracks"], time.perf_counter() - t0


def format_row(name: str, r: dict) -> str:
    def cm(v):
        return "   -  " if not np.isfinite(v) else f"{100 * v:6.2f}"

    def pc(v):
        return "  - " if v is None or not np.isfinite(v) else f"{100 * v:4.0f}"

    return (f"{name:28s} H {r['H_frames']:3d}/{r['good_frames']:3d} ({pc(r['H_fraction'])}%)"
            f" rmse {cm(r['H_rmse_m'])} bias {cm(r['H_bias_m'])} cm | z rmse "
            f"{cm(r['z_rmse_m'])} | bad recall {pc(r['bad_recall'])}% false "
            f"{pc(r['false_flags'])}% | cov1 {pc(r.get('H_cov1'))} cov2 "
            f"{pc(r.get('H_cov2'))} fcov1 {pc(r.get('H_frame_cov1'))}"
            + (f" | smoothed {pc(r['Hs_fraction'])}% rmse {cm(r['Hs_rmse_m'])} bias "
               f"{cm(r['Hs_bias_m'])} cov2 {pc(r.get('Hs_cov2'))}"
               if "Hs_fraction" in r else ""))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene", type=Path)
    ap.add_argument("--tracks", type=Path)
    ap.add_argument("--out", type=Path)
    ap.add_argument("--site", default="site.toml")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    seconds = math.nan
    if a.tracks is None:
        out = a.out or Path(tempfile.mkdtemp(prefix="score_"))
        a.tracks, seconds = track(a.scene, out, a.site)
    tracks = pd.read_csv(a.tracks, comment="#")
    res = score(read_truth(a.scene), tracks)
    if a.json:
        print(json.dumps(res, indent=1))
    for cone, r in res.items():
        print(format_row(f"{a.scene.name}/{cone}", r))
    if np.isfinite(seconds):
        print(f"tracked in {seconds:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
