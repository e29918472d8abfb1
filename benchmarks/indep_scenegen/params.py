"""random_params(seed, **overrides): every randomised choice of a scene, as a plain dict.

Overrides (CLI flags): tilt_deg, n_cones, frames, size=(W, H).  They are applied before the
dependent draws (placement is redone so that the overridden scene is still valid).
"""
from __future__ import annotations

import glob
import math
import os

import numpy as np

from .geom import Camera, ConeGeom, IcePlane
from .model import ConeHistory

DATA = "/work/shared/data/timelapse"
HOURS = (5, 8, 11, 14, 17, 20)


def photo_sources():
    col = sorted(glob.glob(os.path.join(DATA, "columbia_AK10_2009", "*.JPG")))
    ind = sorted(glob.glob(os.path.join(DATA, "independent_scene", "frames", "*.jpg")))
    return col, (ind[0] if ind else None)


def _cone_physics(rng):
    while True:
        th0 = rng.uniform(35, 55)
        R0 = rng.uniform(0.15, 0.35)
        et0 = rng.uniform(0.05, 0.12)
        if et0 > 0.75 * R0 * math.tan(math.radians(th0)):
            continue
        c = dict(R0_m=R0, et0_m=et0, theta0_deg=th0, theta_deg=th0 - rng.uniform(5, 10),
                 delta_m=rng.uniform(0.035, 0.065), A=rng.uniform(0.5, 0.7), f=rng.uniform(1.0, 1.6),
                 phi_tilde=rng.uniform(1.8, 3.0), alpha_dirt=rng.uniform(0.15, 0.25),
                 alpha_ice=rng.uniform(0.28, 0.36))
        return c


def _gravel_look(rng):
    kind = rng.choice(["grey", "brown", "black", "lightgrey"], p=[0.3, 0.3, 0.2, 0.2])
    base = {"grey": (0.15, 0.15, 0.15), "brown": (0.17, 0.12, 0.08),
            "black": (0.06, 0.055, 0.05), "lightgrey": (0.36, 0.36, 0.35)}[kind]
    k = rng.uniform(0.8, 1.2)
    s_min = rng.uniform(0.01, 0.02)
    return dict(kind=str(kind), albedo_rgb=[b * k for b in base], stone_min_m=s_min,
                stone_max_m=rng.uniform(max(s_min + 0.005, 0.02), 0.04),
                stone_contrast=rng.uniform(0.15, 0.5) if kind != "lightgrey" else rng.uniform(0.1, 0.25),
                bump=rng.uniform(0.2, 0.6), tex_seed=int(rng.integers(1 << 30)))


def _window(cam, geo_list):
    """Image window of a cone over the scene: union bbox of its first/last silhouettes,
    enlarged by 1.5x the final size on each axis (the 2.5x window of the brief)."""
    boxes = []
    for g in geo_list:
        s = g.silhouette(cam)
        h = s["hull"]
        boxes.append((h[:, 0].min(), h[:, 1].min(), h[:, 0].max(), h[:, 1].max()))
    b = np.array(boxes)
    x0, y0, x1, y1 = b[:, 0].min(), b[:, 1].min(), b[:, 2].max(), b[:, 3].max()
    fw, fh = b[-1, 2] - b[-1, 0], b[-1, 3] - b[-1, 1]
    return np.array([x0 - 0.75 * fw, y0 - 0.75 * fh, x1 + 0.75 * fw, y1 + 0.75 * fh]), fh


def _overlap(a, b):
    return not (a[2] < b[0] or b[2] < a[0] or a[3] < b[1] or b[3] < a[1])


def random_params(seed: int, tilt_deg=None, n_cones=None, frames=None, size=None) -> dict:
    rng = np.random.default_rng(seed)
    W, H = size if size else (1152, 864)
    n_frames = int(frames) if frames else 72
    n_cones = int(n_cones) if n_cones else int(rng.integers(1, 4))
    col, ind = photo_sources()
    bg_choices = col + ([ind] if ind else [])
    p = dict(seed=int(seed), W=int(W), H=int(H), n_frames=n_frames, n_cones=n_cones,
             hours_utc=list(HOURS),
             start_date=str(np.datetime64("2019-06-01") + int(rng.integers(0, 80))),
             bg_photo=str(bg_choices[int(rng.integers(len(bg_choices)))]),
             bg_flip=bool(rng.random() < 0.5), bg_x_frac=float(rng.random()),
             ice_photo=str(col[int(rng.integers(len(col)))]), ice_flip=bool(rng.random() < 0.5),
             ice_texel_m=float(rng.uniform(0.005, 0.012)), ice_contrast=float(rng.uniform(0.08, 0.22)),
             ice_albedo=float(rng.uniform(0.5, 0.7)), ice_lowfreq=float(rng.uniform(0.03, 0.1)),
             ice_tex_seed=int(rng.integers(1 << 30)),
             z_total_m=float(rng.uniform(0.6, 1.2)), melt_const_frac=float(rng.uniform(0.25, 0.5)),
             sun_elev_max_deg=float(rng.uniform(45, 65)), solar_offset_h=float(rng.uniform(-0.5, 1.0)),
             day_length_h=float(rng.uniform(14.5, 16.0)), cam_azimuth_deg=float(rng.uniform(0, 360)),
             shadow_strength=float(rng.uniform(0.0, 0.6)),
             dusk_floor=float(rng.uniform(0.15, 0.3)),
             clouds=[float(c) for c in rng.uniform(0, 0.9, 1 + n_frames // len(HOURS) + 1)],
             wb=[float(w) for w in 1 + rng.normal(0, 0.04, 3)],
             vignette=float(rng.uniform(0.0, 0.25)), psf_sigma_px=float(rng.uniform(0.45, 0.8)),
             noise_dn=float(rng.uniform(1, 6)), jpeg_quality=int(rng.integers(70, 96)),
             jitter_px=float(rng.uniform(0.5, 2.0)), drift_deg=float(rng.uniform(-1, 1)),
             step_px=float(rng.uniform(2, 8)), step_angle_deg=float(rng.uniform(0, 360)),
             slope_deg=float(rng.uniform(0, 5)), slope_dir_deg=float(rng.uniform(0, 360)),
             motion_seed=int(rng.integers(1 << 30)), light_seed=int(rng.integers(1 << 30)),
             noise_seed=int(rng.integers(1 << 30)))
    math.ceil(n_frames / len(HOURS))
    p["step_frame"] = int(rng.integers(len(HOURS), max(len(HOURS) + 1, n_frames - 2)))  # a day >= 2
    p["step_day"] = p["step_frame"] // len(HOURS) + 1
    # bad frames (never the reference frame: day 1, 11:00 or 14:00)
    p["ref_index"] = int(rng.choice([2, 3])) if n_frames > 3 else 0
    n_bad = round(rng.uniform(0.06, 0.10) * n_frames)
    pool = [i for i in range(n_frames) if i != p["ref_index"]]
    bad = sorted(rng.choice(pool, size=min(n_bad, len(pool)), replace=False).tolist()) if n_bad else []
    p["bad"] = {str(i): str(rng.choice(["dark", "rain", "blur"])) for i in bad}
    p["bad_seed"] = int(rng.integers(1 << 30))
    gs = math.tan(math.radians(p["slope_deg"]))
    p["gx"] = gs * math.sin(math.radians(p["slope_dir_deg"]))
    p["gy"] = gs * math.cos(math.radians(p["slope_dir_deg"]))
    plane = IcePlane(p["gx"], p["gy"])
    zt = p["z_total_m"]

    for attempt in range(4000):
        hfov = rng.uniform(45, 75)
        f = (W / 2) / math.tan(math.radians(hfov / 2))
        cam_h = rng.uniform(1.2, 2.0)
        tilt = tilt_deg if tilt_deg is not None else rng.uniform(0, 25)
        roll = rng.uniform(-5, 5)
        cam = Camera(W, H, f, cam_h, math.radians(tilt), math.radians(roll))
        margin = abs(p["drift_deg"]) * math.pi / 180 * f + p["step_px"] + 3 * p["jitter_px"] + 4
        # static background: rows above yb(x); at least 15 % of the frame, below the horizon
        yb0 = rng.uniform(0.17, 0.35) * H
        amp1, amp2 = rng.uniform(0, 10), rng.uniform(0, 5)
        ph1, ph2 = rng.uniform(0, 2 * math.pi, 2)
        xs = np.arange(W, dtype=float)
        yb = yb0 + amp1 * np.sin(2 * math.pi * xs / W * 1.3 + ph1) + amp2 * np.sin(2 * math.pi * xs / W * 4.1 + ph2)
        # rays of each column must point >= 2 deg below the horizon below the boundary
        vv = np.arange(H, dtype=float)
        U, V = np.meshgrid(xs[::8], vv)
        dz = cam.rays(U, V)[..., 2]
        ok = dz < -math.sin(math.radians(2.0))
        first = np.where(ok.any(0), ok.argmax(0), H)
        ymin = np.interp(xs, xs[::8], first.astype(float))
        yb = np.maximum(yb, ymin + 2)
        if yb.max() > 0.62 * H:
            continue
        ice_top = yb.max() + margin + 3
        # cones
        wins, cones = [], []
        for ci in range(n_cones):
            placed = False
            for _ in range(60):
                phys = _cone_physics(rng)
                hist = ConeHistory(phys, zt * 1.05, dz=2e-3)
                d = 3 + 12 * rng.random() ** 1.4
                side = rng.choice([-1, 1])
                xim = cam.cx + side * rng.uniform(0.08, 0.42) * W
                alpha = math.atan((xim - cam.cx) / f)
                xc, yc = d * math.sin(alpha), d * math.cos(alpha)
                geos = []
                for zi in (0.0, zt):
                    Hc, a, phi = hist.state(zi)
                    geos.append(ConeGeom(xc, yc, plane.z(xc, yc, zi), Hc, a, phi, plane))
                # the flank must stay steeper than the line of sight (apex on the silhouette)
                dep = math.atan2(cam_h - geos[-1].z0 - geos[-1].H, d)
                if dep > geos[-1].phi - math.radians(6) or dep > math.radians(40):
                    continue
                win, fh = _window(cam, geos)
                if fh < 12:
                    continue
                if win[0] < margin or win[2] > W - 1 - margin or win[1] < ice_top or win[3] > H - 1 - margin:
                    continue
                if any(_overlap(win, w) for w in wins):
                    continue
                wins.append(win)
                cones.append(dict(name=f"cone-{ci + 1}", x_m=xc, y_m=yc, **phys,
                                  look=_gravel_look(rng), window_px=[float(v) for v in win]))
                placed = True
                break
            if not placed:
                break
        if len(cones) < n_cones:
            continue
        # the scale stake: 3-8 m, the 1.0 m segment between two bands fully on the ice
        stake = None
        for _ in range(300):
            d = rng.uniform(3, 8)
            xim = rng.uniform(0.05, 0.95) * W
            alpha = math.atan((xim - cam.cx) / f)
            xs_, ys_ = d * math.sin(alpha), d * math.cos(alpha)
            z_b = plane.z(xs_, ys_, 0) + 0.05
            pts, _ = cam.project(np.array([[xs_, ys_, z_b + 1.1], [xs_, ys_, plane.z(xs_, ys_, zt)]]))
            wpx = 0.05 * f / d
            box = np.array([pts[:, 0].min() - 3 * wpx, pts[:, 1].min() - 3, pts[:, 0].max() + 3 * wpx, pts[:, 1].max() + 3])
            if box[0] < margin or box[2] > W - 1 - margin or box[1] < ice_top or box[3] > H - 1 - margin:
                continue
            if any(_overlap(box, w) for w in wins):
                continue
            stake = dict(x_m=xs_, y_m=ys_, z_band_bottom=z_b, radius_m=float(rng.uniform(0.015, 0.025)),
                         **[dict(color=[0.05, 0.05, 0.05], band_color=[0.85, 0.3, 0.05]),
                            dict(color=[0.55, 0.12, 0.04], band_color=[0.03, 0.03, 0.03]),
                            dict(color=[0.04, 0.1, 0.4], band_color=[0.8, 0.8, 0.75])][int(rng.integers(3))])
            break
        if stake is None:
            continue
        p.update(hfov_deg=hfov, focal_px=f, cam_h_m=cam_h, tilt_deg=float(tilt), roll_deg=roll,
                 boundary_y=[float(v) for v in yb], motion_margin_px=margin, cones=cones, stake=stake,
                 placement_attempts=attempt + 1)
        return p
    raise RuntimeError("could not place the scene; try another seed")
