"""The top-point figure of docs/timelapse.md: one field-like scene (synth-scene --field)
tracked by `dirtcone track`, and crops of the frames that show each case (a flat top,
a narrow top, the sharp cone, dusk, a drop on the lens, fog, snow, a person), with the
tracked points (red: top, green/orange: base) and the row's flag, as measured.

    python benchmarks/fig_top_point_cases.py [--out docs/figures/timelapse_top_point_cases.png]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import tempfile
from pathlib import Path

import cv2
import numpy as np

from dirtcone.pipeline.scenes import field_scene
from dirtcone.timelapse.evaluate import read_csv
from dirtcone.timelapse.process import run_track
from dirtcone.timelapse.site import load_timelapse_site
from dirtcone.timelapse.synthetic import FieldOptions

N = 34
CASES = {0: "flat top (trapezoid)", 22: "narrow flat top", 33: "sharp cone",
         16: "dusk (22:00, dim)", 9: "drop on the lens", 20: "fog",
         25: "fresh snow", 6: "a person"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/figures/timelapse_top_point_cases.png")
    args = ap.parse_args()
    field = dataclasses.replace(FieldOptions(cone_x=(0.5,), cone_base_y=(0.72,)),
                                drops=((9, 0),), fog=((20, 0.8),), snow=((0, 24, 25),),
                                occluders=((6, 0),))
    with tempfile.TemporaryDirectory() as tmp:
        site = field_scene(Path(tmp) / "scene", n_frames=N, field=field)
        tracks = read_csv(run_track(load_timelapse_site(site), Path(tmp) / "out")["tracks"])
        truth = read_csv(Path(tmp) / "scene" / "truth.csv")
        tiles = []
        for i, title in CASES.items():
            row, t = tracks.iloc[i], truth.iloc[i]
            img = cv2.imread(str(Path(tmp) / "scene" / "frames" / row["frame"]))
            # crop around the true pile, in the frame's pixels (the drift is small)
            cx, by, top = t["top_x_px"], t["left_y_px"], t["top_y_px"]
            half = 0.75 * (t["right_x_px"] - t["left_x_px"])
            y0, y1 = int(top - 0.35 * half), int(by + 0.35 * half)
            x0, x1 = int(cx - half), int(cx + half)
            crop = cv2.resize(img[max(0, y0):y1, max(0, x0):x1], (300, 220))
            sx, sy = 300 / (x1 - x0), 220 / (y1 - y0)
            for name, colour in (("top", (0, 0, 255)), ("left", (0, 200, 0)),
                                 ("right", (0, 140, 255))):
                x, y = row[f"{name}_x_px"], row[f"{name}_y_px"]
                if math.isfinite(x) and math.isfinite(y):
                    cv2.drawMarker(crop, (round((x - x0) * sx), round((y - y0) * sy)),
                                   colour, cv2.MARKER_CROSS, 14, 2)
            dh = 100 * (row["H_m"] - t["H_m"])
            label = f"{title}: " + (f"H err {dh:+.2f} cm" if math.isfinite(dh) else "no H")
            flag = str(row["flag"])[:46]
            for k, text in enumerate((label, flag)):
                cv2.rectangle(crop, (0, 16 * k), (300, 16 * k + 16), (0, 0, 0), -1)
                cv2.putText(crop, text, (3, 16 * k + 12), cv2.FONT_HERSHEY_SIMPLEX, 0.38,
                            (255, 255, 255), 1, cv2.LINE_AA)
            tiles.append(crop)
    rows = [np.hstack(tiles[k:k + 4]) for k in range(0, len(tiles), 4)]
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), np.vstack(rows))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
