"""Self-check of a rendered scene: does the image agree with truth.csv?

For a few 'ok' frames and every cone:
1. segment the gravel in the JPEG (Otsu on luminance in a window around the cone, the
   dark connected component through a point just below the apex);
2. the projected apex (top_px) and base points must lie within TOL_PX of that mask;
3. the mask's topmost pixel is back-projected onto the vertical plane through the cone's
   far plateau edge (its axis when the cone is pointed), giving a measured apex height;
   H_meas = that minus the mean height of the two 3D base points must match truth H_m
   within the height that 2.5 px spans at that distance;
4. truth H_m must equal the apex height of the geometry rebuilt from params.json.

python -m benchmarks.indep_scenegen.check DIR [DIR ...]
"""
from __future__ import annotations

import json
import math
import os
import sys

import cv2
import numpy as np
import pandas as pd

TOL_PX = 2.0


def _dist_to_mask(mask, xy):
    dt = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 5)
    x, y = xy
    xi, yi = round(x), round(y)
    if not (0 <= yi < mask.shape[0] and 0 <= xi < mask.shape[1]):
        return float("inf")
    return float(dt[yi, xi])


def check_scene(out_dir, n_frames=4, verbose=True):
    from .scene import Scene
    p = json.load(open(os.path.join(out_dir, "params.json")))
    tr = pd.read_csv(os.path.join(out_dir, "truth.csv"))
    sc = Scene(p)
    frames = list(dict.fromkeys(tr["frame"]))
    ok = [i for i, fr in enumerate(frames) if tr[tr.frame == fr].flag.iloc[0] == "ok"]
    pick = sorted(set([p["ref_index"], ok[0], ok[len(ok) // 2], ok[-1]]))[:max(n_frames, 4)]
    results, all_ok = [], True
    for i in pick:
        img = cv2.imread(os.path.join(out_dir, "frames", frames[i]))
        lum = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        cam = sc.camera(i)
        geos = sc.cone_geoms(i)
        rows = tr[tr.frame == frames[i]]
        for (_, r), g in zip(rows.iterrows(), geos, strict=False):
            sil = g.silhouette(cam)
            top = np.array([r.top_x_px, r.top_y_px])
            L = np.array([r.left_x_px, r.left_y_px])
            R = np.array([r.right_x_px, r.right_y_px])
            wpx = R[0] - L[0]
            hpx = max(L[1], R[1]) - top[1]
            x0, x1 = int(max(0, L[0] - 0.8 * wpx)), int(min(img.shape[1], R[0] + 0.8 * wpx))
            y0, y1 = int(max(0, top[1] - 1.0 * hpx - 5)), int(min(img.shape[0], max(L[1], R[1]) + 0.8 * hpx + 5))
            win = lum[y0:y1, x0:x1]
            thr, _ = cv2.threshold(win, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
            dark = (win < thr).astype(np.uint8)
            seed = top + 0.35 * ((L + R) / 2 - top)
            _n, lab = cv2.connectedComponents(dark, connectivity=8)
            sx, sy = round(seed[0] - x0), round(seed[1] - y0)
            mask = lab == lab[sy, sx] if dark[sy, sx] else np.zeros_like(dark, bool)
            d_top = _dist_to_mask(mask, top - [x0, y0])
            d_l = _dist_to_mask(mask, L - [x0, y0])
            d_r = _dist_to_mask(mask, R - [x0, y0])
            # measured apex height from the mask's topmost pixel
            ys, xs = np.nonzero(mask)
            if ys.size:
                ymin = ys.min()
                xm = xs[ys == ymin].mean()
                ray = cam.rays(np.array([xm + x0], float), np.array([ymin + y0 + 0.0], float))[0]
                hvec = np.array([g.xc, g.yc]) / math.hypot(g.xc, g.yc)
                D = math.hypot(g.xc, g.yc) + g.a
                t = D / (ray[:2] @ hvec)
                z_meas = cam.C[2] + t * ray[2]
                zbase = 0.5 * (sil["left3"][2] + sil["right3"][2])
                H_meas = z_meas - zbase
            else:
                H_meas = float("nan")
            tolH = 2.5 * r.distance_m / p["focal_px"]
            okp = d_top <= TOL_PX and d_l <= TOL_PX and d_r <= TOL_PX
            okH = abs(H_meas - r.H_m) <= tolH
            okG = abs(sil["H_true"] - r.H_m) < 1e-4
            res = dict(frame=frames[i], cone=r.cone, look=p["cones"][[c["name"] for c in p["cones"]].index(r.cone)]["look"]["kind"],
                       d_top_px=round(d_top, 2), d_left_px=round(d_l, 2), d_right_px=round(d_r, 2),
                       H_truth=round(r.H_m, 4), H_meas=round(float(H_meas), 4), tol_H=round(tolH, 4),
                       points_ok=okp, H_ok=bool(okH), geom_ok=bool(okG))
            all_ok &= okp and okH and okG
            results.append(res)
    df = pd.DataFrame(results)
    if verbose:
        print(f"== {out_dir}")
        print(df.to_string(index=False))
        print("ALL OK" if all_ok else "SOME CHECKS FAILED")
    return all_ok, df


def contact_sheet(out_dir, png, n=8, crop=True):
    """Frames (1/3 size, labelled with time and flag) and, below, full-resolution crops
    around each cone in the reference and last frames."""
    tr = pd.read_csv(os.path.join(out_dir, "truth.csv"))
    p = json.load(open(os.path.join(out_dir, "params.json")))
    frames = list(dict.fromkeys(tr["frame"]))
    flags = {fr: tr[tr.frame == fr].flag.iloc[0] for fr in frames}
    bad = [f for f in frames if flags[f] != "ok"][:3]
    chosen = [frames[0], frames[p["ref_index"]], frames[len(frames) // 2], frames[-1], frames[5], *bad]
    chosen = list(dict.fromkeys(chosen))[:n]
    tiles = []
    for fr in chosen:
        im = cv2.imread(os.path.join(out_dir, "frames", fr))
        im = cv2.resize(im, (im.shape[1] // 3, im.shape[0] // 3), interpolation=cv2.INTER_AREA)
        cv2.putText(im, f"{fr[5:-4]} {flags[fr]}", (5, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 255, 255), 1)
        tiles.append(im)
    while len(tiles) % 4:
        tiles.append(np.zeros_like(tiles[0]))
    grid = np.vstack([np.hstack(tiles[k:k + 4]) for k in range(0, len(tiles), 4)])
    if crop:
        crops = []
        for fr in (frames[p["ref_index"]], frames[-1]):
            im = cv2.imread(os.path.join(out_dir, "frames", fr))
            for _, r in tr[tr.frame == fr].iterrows():
                cx, cy = int(r.top_x_px), int((r.top_y_px + r.left_y_px) / 2)
                h = 72
                c = im[max(0, cy - h):cy + h, max(0, cx - h):cx + h]
                c = cv2.resize(c, (2 * h * 2 // 2 * 1, 2 * h), interpolation=cv2.INTER_NEAREST) if c.size else np.zeros((2 * h, 2 * h, 3), np.uint8)
                c = cv2.copyMakeBorder(c, 0, 2 * h - c.shape[0], 0, 2 * h - c.shape[1], cv2.BORDER_CONSTANT)
                for (x, y) in ((r.top_x_px, r.top_y_px), (r.left_x_px, r.left_y_px), (r.right_x_px, r.right_y_px)):
                    cv2.circle(c, (round(x - cx + h), round(y - cy + h)), 2, (0, 0, 255), -1)
                crops.append(c)
        row = np.hstack(crops)
        if row.shape[1] < grid.shape[1]:
            row = cv2.copyMakeBorder(row, 0, 0, 0, grid.shape[1] - row.shape[1], cv2.BORDER_CONSTANT)
        else:
            row = row[:, :grid.shape[1]]
        grid = np.vstack([grid, row])
    cv2.imwrite(png, grid)
    return png


if __name__ == "__main__":
    ok = True
    for d in sys.argv[1:]:
        ok &= check_scene(d)[0]
        contact_sheet(d, os.path.join(d, "contact.png"))
    sys.exit(0 if ok else 1)
