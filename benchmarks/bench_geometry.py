"""H error of each scale method, and the coverage of the error bars (issue #12).

Part 1 (synthetic point projections, no rendering): a 4608x3456 px camera (focal
length 2400 px, 1.2 m above the ice) tilted 0, 10 and 25 deg down; a 1.0 m cone at 3,
6 and 12 m from the lens, off the image centre (to the side by 0.3 x its distance); the
ice lowered 0.3 m since the reference frame (H = 1.3 m on the measured frame). Each trial draws every measured input with realistic
noise and gives the tool the *measured* values with their stated 1-sigma precision:

- tracked points: 0.15 px per coordinate; the frame's stabilisation error at the cone,
  a shift common to the three points: 0.1 px per coordinate;
- ``single``: one 1.5 m rod at 6 m, 1 m left (today's default), picks 0.3 px, tape
  0.5 cm;
- (a) ``scale``: a 1.5 m vertical rod 0.5 m beside each cone, same precisions, alone
  (first order), and ``scale+cam`` with the tilt, roll and focal length of (b);
- (b) ``distance``: the lens-to-cone distance by tape or rangefinder, 5 cm; the tilt by
  inclinometer, 1 deg; the roll, 1 deg; the focal length (EXIF), 1 %;
- (c) ``pose``: 8 GCPs (stakes' feet and tops, 3 to 16 m away), picks 0.5 px, survey
  1 cm; the ice surface's height at the cone, 2 cm; ``pose+rod``: the pose's camera
  with the rod of (a) for the ice level.

It prints, per distance and tilt, each method's H error (RMS and mean, cm) and, per
method, the fraction of trials whose 1-sigma and 2-sigma bars cover the true H and z_ice.

Part 2 (``--rendered``): the track job on rendered scenes (dirtcone synth-scene,
single scale), the coverage of H_sigma_m and z_ice_sigma_m in tracks.csv against the
truth.

Part 3 (``--pinhole``): the track job on frames RENDERED through a pinhole camera
(timelapse/scenes.py ``pinhole_scene``: Table I's cone 2 pile, 16 frames of 640x480 from
the flat trapezoid to a cone, 3 m from the lens, 0.2 x the frame's width off its centre,
the camera tilted 0, 10 and 20 deg down at the height that puts the pile's foot at 0.72
of the frame's height): H error (RMS and mean) per method, the site file's picks for
(a), (b), (c) being the exact projections; and the coverage of the error bars.

    PYTHONPATH=. python benchmarks/bench_geometry.py [--trials 200] [--rendered] [--pinhole]
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from dirtcone.timelapse import geometry as g

SIZE = (4608, 3456)
CENTRE = ((SIZE[0] - 1) / 2, (SIZE[1] - 1) / 2)
FOCAL = 2400.0
CAMERA_HEIGHT_M = 1.2
H_TRUE, HALF_WIDTH, LOWERING = 1.0, 0.4, 0.3
SIG = {"pt": 0.15, "stab": 0.1, "rod_px": 0.3, "rod_m": 0.005, "dist_m": 0.05,
       "tilt_deg": 1.0, "roll_deg": 1.0, "focal": 0.01, "gcp_px": 0.5, "gcp_m": 0.01,
       "ground_m": 0.02}
METHODS = ("single", "scale", "scale+cam", "distance", "pose", "pose+rod")


def _gcp_local(cam):
    """Stakes' feet and tops on a grid, those the camera sees (8 at most)."""
    grid = np.array([(x, y, z) for y in (3.0, 5.0, 8.0, 12.0, 16.0)
                     for x in (-0.5 * y, 0.0, 0.4 * y) for z in (0.0, 1.5)])
    px = cam.project(grid)
    inside = ((px[:, 0] > 50) & (px[:, 0] < SIZE[0] - 50) & (px[:, 1] > 50)
              & (px[:, 1] < SIZE[1] - 50))
    keep = grid[inside]
    return keep[np.linspace(0, len(keep) - 1, min(8, len(keep))).round().astype(int)]


def _row(cam, foot, ref_foot):
    now = g.cone_points_px(cam, foot, H_TRUE + LOWERING, HALF_WIDTH)
    ref = g.cone_points_px(cam, ref_foot, H_TRUE, HALF_WIDTH)
    return np.concatenate([now.ravel(), ref[1], ref[2]])


def trial(rng, tilt_deg, distance_m):
    """One draw of every input; returns {method: (H error, H sigma, z error, z sigma)}."""
    cam = g.PinholeCamera.from_angles(FOCAL, CENTRE, tilt_deg=tilt_deg,
                                      center_m=(0.0, 0.0, CAMERA_HEIGHT_M))
    # the cone's foot on the reference frame: at distance_m from the lens, to the side
    side = 0.3 * distance_m
    ground = math.sqrt(max(distance_m ** 2 - CAMERA_HEIGHT_M ** 2 - side ** 2, 0.1))
    ground_err = rng.normal(0, SIG["ground_m"])  # true ice height there vs the stated 0
    ref_foot = np.array([side, ground, ground_err])
    foot = ref_foot - np.array([0.0, 0.0, LOWERING])
    row = _row(cam, foot, ref_foot)
    if not np.all(np.isfinite(row)) or np.any(row[0::2] < 0) or np.any(row[0::2] > SIZE[0] - 1) \
            or np.any(row[1::2] < 0) or np.any(row[1::2] > SIZE[1] - 1):
        return None
    row = row + rng.normal(0, SIG["pt"], 10)
    row[:6] += np.tile(rng.normal(0, SIG["stab"], 2), 3)
    scales = {}
    rod_err = lambda: rng.normal(0, SIG["rod_px"], (2, 2))  # noqa: E731
    # what the inclinometer and EXIF say
    f_meas = FOCAL * (1 + rng.normal(0, SIG["focal"]))
    tilt_meas, roll_meas = tilt_deg + rng.normal(0, SIG["tilt_deg"]), rng.normal(0, SIG["roll_deg"])
    angles = {"focal_px": f_meas, "principal_px": CENTRE, "tilt_deg": tilt_meas,
              "roll_deg": roll_meas, "focal_sigma_px": SIG["focal"] * f_meas,
              "tilt_sigma_deg": SIG["tilt_deg"], "roll_sigma_deg": SIG["roll_deg"]}
    for name, base in (("single", np.array([-1.0, 6.0, 0.0])),
                       ("scale", ref_foot + np.array([0.5, 0.0, 0.0]))):
        length = 1.5 + rng.normal(0, SIG["rod_m"])  # what the tape said was 1.5 m
        rod = cam.project(np.array([base, base + np.array([0, 0, length])])) + rod_err()
        scales[name] = g.rod_scale(rod, 1.5, sigma_px=SIG["rod_px"],
                                   length_sigma_m=SIG["rod_m"], along_rod=name == "scale")
        if name == "scale":
            scales["scale+cam"] = g.rod_scale(rod, 1.5, sigma_px=SIG["rod_px"],
                                              length_sigma_m=SIG["rod_m"], along_rod=True,
                                              camera=angles)
    d_true = float(np.linalg.norm(ref_foot - cam.center_m))
    scales["distance"] = g.distance_scale(
        focal_px=f_meas, principal_px=CENTRE, tilt_deg=tilt_meas, roll_deg=roll_meas,
        distance_m=d_true + rng.normal(0, SIG["dist_m"]),
        focal_sigma_px=SIG["focal"] * f_meas, tilt_sigma_deg=SIG["tilt_deg"],
        roll_sigma_deg=SIG["roll_deg"], distance_sigma_m=SIG["dist_m"])
    local = _gcp_local(cam)
    true_local = local + rng.normal(0, SIG["gcp_m"], local.shape)
    img = cam.project(true_local) + rng.normal(0, SIG["gcp_px"], (len(local), 2))
    pose = g.fit_pose(img, local, focal_px=FOCAL, principal_px=CENTRE, size_px=SIZE,
                      sigma_px=SIG["gcp_px"], sigma_m=SIG["gcp_m"], max_residual_px=20.0,
                      distortion=False)
    scales["pose"] = g.pose_scale(pose, ground_z_m=0.0, ground_z_sigma_m=SIG["ground_m"])
    scales["pose+rod"] = g.rod_scale(scales["scale"].values[:4].reshape(2, 2), 1.5,
                                     sigma_px=SIG["rod_px"], length_sigma_m=SIG["rod_m"],
                                     along_rod=True, pose=pose)
    out = {}
    for name, scale in scales.items():
        m = g.propagate(scale, row, SIG["pt"], stab_sigma_px=SIG["stab"])
        out[name] = (m.H_m - (H_TRUE + LOWERING), m.H_sigma_m, m.z_ice_m - LOWERING,
                     m.z_ice_sigma_m)
    return out


def part1(n_trials: int, seed: int = 1) -> None:
    rng = np.random.default_rng(seed)
    print(f"Part 1: synthetic projections, {n_trials} trials per case, H = "
          f"{H_TRUE + LOWERING:.1f} m (1.0 m on the reference frame, ice lowered "
          f"{LOWERING} m)")
    print("H error [cm], RMS (mean) per method")
    print(f"{'distance':>9} {'tilt':>5} " + " ".join(f"{m:>17}" for m in METHODS))
    pooled = {m: [] for m in METHODS}
    t0 = time.perf_counter()
    for distance in (3.0, 6.0, 12.0):
        for tilt in (0.0, 10.0, 25.0):
            res = [r for r in (trial(rng, tilt, distance) for _ in range(n_trials))
                   if r is not None]
            if not res:
                print(f"{distance:>8.0f}m {tilt:>4.0f}d   (cone outside the frame)")
                continue
            cells = []
            for m in METHODS:
                e = np.array([r[m] for r in res])
                pooled[m].append(e)
                cells.append(f"{100 * np.sqrt(np.mean(e[:, 0] ** 2)):7.2f} "
                             f"({100 * np.mean(e[:, 0]):+6.2f})")
            print(f"{distance:>8.0f}m {tilt:>4.0f}d " + " ".join(f"{c:>17}" for c in cells)
                  + f"   n={len(res)}")
    print(f"({time.perf_counter() - t0:.1f} s)")
    print("\nCoverage of the error bars (all cases pooled; target 1 sigma 60-75 %, "
          "2 sigma >= 90 %)")
    print(f"{'method':>9} {'H 1s':>6} {'H 2s':>6} {'z 1s':>6} {'z 2s':>6} "
          f"{'median H_sigma cm':>18} {'median z_sigma cm':>18}")
    for m in METHODS:
        e = np.concatenate(pooled[m])
        cov = [np.mean(np.abs(e[:, i]) <= k * e[:, i + 1]) for i in (0, 2) for k in (1, 2)]
        print(f"{m:>9} " + " ".join(f"{100 * c:5.1f}%" for c in cov)
              + f" {100 * np.median(e[:, 1]):18.3f} {100 * np.median(e[:, 3]):18.3f}")


def part2() -> None:
    """The track job on rendered scenes: coverage of tracks.csv's error bars."""
    from dirtcone.cli import main as cli_main
    from dirtcone.timelapse.evaluate import read_csv
    from dirtcone.timelapse.scenes import synth_scene

    print("\nPart 2: rendered scenes (single scale, stated exact), tracks.csv against truth "
          "(z: frames other than the reference)")
    print(f"{'scene':>22} {'values':>6} {'H rms cm':>8} {'H 1s':>6} {'H 2s':>6} "
          f"{'z rms cm':>8} {'z 1s':>6} {'z 2s':>6}")
    for size, n, seed in (((640, 480), 30, 5), ((960, 720), 48, 11)):
        with tempfile.TemporaryDirectory() as tmp:
            site = synth_scene(Path(tmp) / "s", n_frames=n, size=size, seed=seed)
            # the rendered scale rod is exact: its stated precision says so
            site.write_text(site.read_text().replace(
                "length_m = 1.5\n", "length_m = 1.5\nsigma_px = 0.0\nlength_sigma_m = 0.0\n", 1))
            assert cli_main(["track", str(site), "--out", str(Path(tmp) / "t")]) == 0
            tr = read_csv(Path(tmp) / "t" / "tracks.csv")
            truth = read_csv(Path(tmp) / "s" / "truth.csv")
        j = tr.merge(truth, on=["frame", "cone"], suffixes=("", "_t"))
        ok = j[j["flag"] == "ok"]
        eh = (ok["H_m"] - ok["H_m_t"]).abs()
        ez = (ok["z_ice_m"] - ok["z_ice_m_t"]).abs()
        moved = ok["z_ice_sigma_m"] > 0
        cells = [np.sqrt(np.mean(eh ** 2)) * 100, np.mean(eh <= ok["H_sigma_m"]),
                 np.mean(eh <= 2 * ok["H_sigma_m"]), np.sqrt(np.mean(ez ** 2)) * 100,
                 np.mean(ez[moved] <= ok.loc[moved, "z_ice_sigma_m"]),
                 np.mean(ez[moved] <= 2 * ok.loc[moved, "z_ice_sigma_m"])]
        label = f"{size[0]}x{size[1]} {n} fr seed {seed}"
        print(f"{label:>22} {len(ok):>6} {cells[0]:8.3f} {100 * cells[1]:5.1f}% "
              f"{100 * cells[2]:5.1f}% {cells[3]:8.3f} {100 * cells[4]:5.1f}% "
              f"{100 * cells[5]:5.1f}%")


def part3(tilts=(0.0, 10.0, 20.0), distance_m: float = 3.0, n_frames: int = 16) -> None:
    """Rendered frames through the pinhole camera: H error per method and tilt."""
    from dirtcone.pipeline.scenes import pinhole_field_scene
    from dirtcone.timelapse.evaluate import read_csv
    from dirtcone.timelapse.process import run_track
    from dirtcone.timelapse.site import load_timelapse_site

    methods = ("single", "scale", "distance", "pose")
    print(f"\nPart 3: frames rendered through a pinhole camera ({n_frames} frames, 640x480, "
          f"f = 704 px, the pile {distance_m:g} m away at x = 0.3 w); H error [cm], RMS "
          f"(mean), and coverage of H_sigma / z_ice_sigma at 1 and 2 sigma")
    print(f"{'tilt':>5} {'px/m':>6} " + " ".join(f"{m:>15}" for m in methods))
    pooled = {m: [] for m in methods}
    for tilt in tilts:
        beta = math.radians(tilt) + math.atan((0.72 * 480 - 239.5) / 704.0)
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            sites = pinhole_field_scene(Path(tmp) / "s", n_frames=n_frames, tilt_deg=tilt,
                                        distance_m=distance_m,
                                        camera_height_m=distance_m * math.sin(beta))
            truth = read_csv(Path(tmp) / "s" / "truth.csv")
            cells, k = [], math.nan
            for m in methods:
                tr = read_csv(run_track(load_timelapse_site(sites[m]),
                                        Path(tmp) / m)["tracks"])
                j = tr.merge(truth, on=["frame", "cone"], suffixes=("", "_t"))
                ok = j[(j["cone_flag"] == "ok") & np.isfinite(j["H_m"])]
                dh = ok["H_m"] - ok["H_m_t"]
                dz = ok["z_ice_m"] - ok["z_ice_m_t"]
                moved = ok["z_ice_sigma_m"] > 0
                pooled[m].append(np.column_stack([
                    np.abs(dh) / ok["H_sigma_m"],
                    np.where(moved, np.abs(dz) / ok["z_ice_sigma_m"].where(moved, 1), np.nan)]))
                cells.append(f"{100 * np.sqrt(np.mean(dh ** 2)):6.2f} ({100 * dh.mean():+5.2f})")
                if m == "distance":
                    k = float((0.5 * (ok["left_y_px_t"] + ok["right_y_px_t"])
                               - ok["top_y_px_t"]).sum() / ok["H_m_t"].sum())
            print(f"{tilt:>4.0f}d {k:6.0f} " + " ".join(f"{c:>15}" for c in cells)
                  + f"   ({time.perf_counter() - t0:.0f} s)")
    print(f"{'method':>9} {'H 1s':>6} {'H 2s':>6} {'z 1s':>6} {'z 2s':>6}")
    for m in methods:
        r = np.concatenate(pooled[m])
        z = r[:, 1][np.isfinite(r[:, 1])]
        print(f"{m:>9} {100 * np.mean(r[:, 0] <= 1):5.1f}% {100 * np.mean(r[:, 0] <= 2):5.1f}% "
              f"{100 * np.mean(z <= 1):5.1f}% {100 * np.mean(z <= 2):5.1f}%")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=200)
    parser.add_argument("--rendered", action="store_true", help="also part 2")
    parser.add_argument("--rendered-only", action="store_true", help="part 2 alone")
    parser.add_argument("--pinhole", action="store_true",
                        help="part 3 (frames rendered through a tilted pinhole camera)")
    parser.add_argument("--pinhole-only", action="store_true", help="part 3 alone")
    args = parser.parse_args()
    if not (args.rendered_only or args.pinhole_only):
        part1(args.trials)
    if args.rendered or args.rendered_only:
        part2()
    if args.pinhole or args.pinhole_only:
        part3()


if __name__ == "__main__":
    main()
