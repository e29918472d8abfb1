"""The tracker's stress matrix per scene generator, cell by cell (issue #21, item 7).

Three generators, so that no figure comes only from the scenes the tracker was tuned on:

- ``own``: the project's renderer (``dirtcone.timelapse.synthetic``, the field-like
  variants of ``benchmarks/bench_tracking_stress.py``);
- ``independent``: ``../shared/data/timelapse/independent_scene`` (a generator that shares
  no code with dirtcone);
- ``indep``: ``benchmarks/indep_scenegen``, written from the paper and the photographs in
  ../shared by someone who had not read ``dirtcone/timelapse/``, over random seeds (1-3
  cones at 3-15 m, tilt 0-25 deg, roll, JPEG 70-95, noise, shadows, bad frames).

Each scene is tracked with each method (``auto``: the default; ``outline``: the outline as
measured) and scored against its truth by ``benchmarks/score_scene.py``. One row per cone:
good frames with H, H's RMSE and bias, z_ice's RMSE, bad-frame recall, false flags, the
error bars' coverage, and the smoothed series. Then, per generator and method, the
medians and the worst cone.

    python benchmarks/bench_tracking_generators.py --gen-seeds 0-19 --scenes DIR
    python benchmarks/bench_tracking_generators.py --generators independent,own --days 3

Rendered scenes are kept in ``--scenes`` (default ``runs/generator_scenes``, ignored by
git) and reused.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.score_scene import format_row, read_truth, score  # noqa: E402

SHARED = ROOT.parent / "shared" / "data" / "timelapse" / "independent_scene"


def _seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        if "-" in part:
            a, b = part.split("-")
            out += list(range(int(a), int(b) + 1))
        elif part:
            out.append(int(part))
    return out


def own_scenes(folder: Path, days: float) -> list[Path]:
    from benchmarks.bench_tracking_stress import scene, variants

    out = []
    for name in ("plain", "gravel+shading+shadows", "worst (all)"):
        field = variants(int(days * 17))[name]
        d = folder / f"own_{name.replace('/', '_').replace(' ', '_').replace('+', '_')}"
        if not (d / "site.toml").is_file():
            scene(d, days, field)
        out.append(d)
    return out


def indep_scenes(folder: Path, seeds: list[int], tilt: float | None) -> list[Path]:
    from benchmarks.indep_scenegen import make_scene, random_params

    out = []
    for seed in seeds:
        d = folder / (f"indep_{seed}" + ("" if tilt is None else f"_tilt{tilt:g}"))
        if not (d / "site.toml").is_file():
            t0 = time.perf_counter()
            kw = {} if tilt is None else {"tilt_deg": tilt, "n_cones": 2}
            make_scene(d, random_params(seed, **kw))
            print(f"# rendered {d.name} in {time.perf_counter() - t0:.0f} s", flush=True)
        out.append(d)
    return out


def track_scene(scene: Path, method: str, out: Path):
    from dirtcone.errors import DirtconeError
    from dirtcone.timelapse.process import run_track
    from dirtcone.timelapse.site import load_timelapse_site

    try:
        site = load_timelapse_site(scene / "site.toml")
        po = site.camera.processing
        options = dataclasses.replace(po, tracking=dataclasses.replace(
            po.tracking, silhouette=method))
        t0 = time.perf_counter()
        paths = run_track(site, out, options=options)
        return pd.read_csv(paths["tracks"], comment="#"), time.perf_counter() - t0, None
    except DirtconeError as exc:
        return None, math.nan, str(exc).splitlines()[0][:160]


def summary(rows: list[dict]) -> str:
    if not rows:
        return "no cone measured"
    f = np.array([r["H_fraction"] for r in rows])
    rm = np.array([r["H_rmse_m"] for r in rows])
    bi = np.array([r["H_bias_m"] for r in rows])
    hs = np.array([r.get("Hs_fraction", math.nan) for r in rows])
    hsr = np.array([r.get("Hs_rmse_m", math.nan) for r in rows])
    return (f"{len(rows)} cones: H in {100 * np.median(f):.0f} % of good frames (median; "
            f"worst {100 * f.min():.0f} %), RMSE {100 * np.nanmedian(rm):.2f} cm, |bias| "
            f"{100 * np.nanmedian(np.abs(bi)):.2f} cm (medians); smoothed: "
            f"{100 * np.nanmedian(hs):.0f} % of frames, RMSE {100 * np.nanmedian(hsr):.2f} cm")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--generators", default="own,independent,indep")
    ap.add_argument("--methods", default="auto,outline")
    ap.add_argument("--gen-seeds", default="0-4", help="indep_scenegen seeds, e.g. 0-19")
    ap.add_argument("--tilt", type=float, default=None,
                    help="also indep scenes with this camera tilt and two cones")
    ap.add_argument("--days", type=float, default=12.0, help="days of the own scenes")
    ap.add_argument("--scenes", type=Path, default=ROOT / "runs" / "generator_scenes")
    a = ap.parse_args(argv)
    a.scenes.mkdir(parents=True, exist_ok=True)
    gens = a.generators.split(",")
    scenes: dict[str, list[Path]] = {}
    if "own" in gens:
        scenes["own"] = own_scenes(a.scenes, a.days)
    if "independent" in gens and SHARED.is_dir():
        scenes["independent"] = [SHARED]
    if "indep" in gens:
        scenes["indep"] = indep_scenes(a.scenes, _seeds(a.gen_seeds), None)
        if a.tilt is not None:
            scenes["indep"] += indep_scenes(a.scenes, _seeds(a.gen_seeds)[:3], a.tilt)
    table: dict[tuple[str, str], list[dict]] = {}
    for gen, folders in scenes.items():
        for folder in folders:
            truth = read_truth(folder)
            for method in a.methods.split(","):
                out = a.scenes / "tracks" / f"{folder.name}_{method}"
                tracks, seconds, error = track_scene(folder, method, out)
                if tracks is None:
                    print(f"{gen:11s} {method:8s} {folder.name}: refused: {error}", flush=True)
                    continue
                for cone, r in score(truth, tracks).items():
                    table.setdefault((gen, method), []).append(r)
                    print(f"{gen:11s} {method:8s} " + format_row(f"{folder.name}/{cone}", r)
                          + f" | {seconds:.0f} s", flush=True)
    print("\nper generator and method:")
    for (gen, method), rows in table.items():
        print(f"  {gen:11s} {method:8s} {summary(rows)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
