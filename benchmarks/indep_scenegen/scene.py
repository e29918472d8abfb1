"""make_scene(out_dir, params): render the frames and write site.toml, truth.csv, params.json.

Rendering is per-pixel ray casting with the frame's own (rotated) camera:
ice plane (perspective texture sampling with a mip pyramid), the cones (exact
intersection with the truncated-cone solid, so the outline is the true perspective
silhouette), cast shadows (rays from the ice towards the sun tested against the cones),
the stake, and the static background (a real photo at infinity, warped by the frame's
rotation homography).  Then optics and sensor: vignetting, PSF, colour cast, gamma,
bad-frame effects, noise, JPEG.
"""
from __future__ import annotations

import datetime as dt
import json
import math
import os
import time

import cv2
import numpy as np

from . import textures
from .geom import Camera, ConeGeom, IcePlane
from .model import ConeHistory


def _smooth(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _mirror(u, n):
    m = np.mod(u, 2 * n)
    return np.where(m < n, m, 2 * n - 1 - m).astype(np.float32)


def _remap_flat(src, su, sv):
    """cv2.remap for flat coordinate arrays (remap wants < 32767 rows)."""
    n = su.size
    w = 1024
    rows = -(-n // w)
    pad = rows * w - n
    mx = np.pad(su.astype(np.float32), (0, pad)).reshape(rows, w)
    my = np.pad(sv.astype(np.float32), (0, pad)).reshape(rows, w)
    out = cv2.remap(src, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    out = out.reshape(rows * w, -1)[:n]
    return out[:, 0] if src.ndim == 2 else out


class Scene:
    def __init__(self, p: dict):
        self.p = p
        self.W, self.H = p["W"], p["H"]
        self.plane = IcePlane(p["gx"], p["gy"])
        hours = p["hours_utc"]
        start = dt.datetime.fromisoformat(p["start_date"]).replace(tzinfo=dt.UTC)
        self.t0 = start
        self.times = [start + dt.timedelta(days=i // len(hours), hours=hours[i % len(hours)])
                      for i in range(p["n_frames"])]
        self.hist = [ConeHistory(c, p["z_total_m"] * 1.05) for c in p["cones"]]
        self._melt()
        self._motion()
        self.ref = p["ref_index"]
        self.cam_ref = self.camera(self.ref)

    # ---- time: sun, clouds, melt -------------------------------------------------
    def sun(self, t: dt.datetime):
        """Sun elevation (deg) and world direction (towards the sun)."""
        p = self.p
        hrs = (t - self.t0).total_seconds() / 3600.0
        ts = (hrs % 24) + p["solar_offset_h"]
        L = p["day_length_h"]
        e = p["sun_elev_max_deg"] * math.sin(math.pi * (ts - (12 - L / 2)) / L)
        az = 180 + float(np.clip(115 * (ts - 12) / (L / 2), -125, 125))
        rel = math.radians(az - p["cam_azimuth_deg"])
        er = math.radians(max(e, 0.5))
        s = np.array([math.sin(rel) * math.cos(er), math.cos(rel) * math.cos(er), math.sin(er)])
        return e, s

    def cloud(self, t: dt.datetime, jitter=0.0):
        day = (t - self.t0).days
        c = self.p["clouds"][min(day, len(self.p["clouds"]) - 1)]
        return float(np.clip(c + jitter, 0, 0.95))

    def _melt(self):
        """z_ice(t): eq. eq_Qice_field, Q = (1-alpha_ice) Phi(t) + h_eff(<T>-T_ice): a constant
        part plus a solar part following the sun and the day's clouds, integrated from
        00:00 UTC of day 1 and scaled to z_total at the last frame."""
        p = self.p
        T = (self.times[-1] - self.t0).total_seconds()
        ts = np.arange(0, T + 600, 600.0)
        sol = []
        for s in ts:
            t = self.t0 + dt.timedelta(seconds=float(s))
            e, _ = self.sun(t)
            sol.append(max(0.0, math.sin(math.radians(e))) * (1 - 0.7 * self.cloud(t)))
        sol = np.array(sol)
        sol /= sol.mean() + 1e-9
        rate = p["melt_const_frac"] + (1 - p["melt_const_frac"]) * sol
        cum = np.concatenate([[0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * 600)])
        cum *= p["z_total_m"] / np.interp(T, ts, cum)
        self.zi = np.array([np.interp((t - self.t0).total_seconds(), ts, cum) for t in self.times])

    def _motion(self):
        """Per-frame (tilt, yaw, roll): slow linear tilt drift, a step (pole settling) from
        step_frame on, and per-frame jitter; the camera centre never moves."""
        p = self.p
        rng = np.random.default_rng(p["motion_seed"])
        f = p["focal_px"]
        p["n_frames"]
        T = (self.times[-1] - self.times[0]).total_seconds() or 1.0
        a = math.radians(p["step_angle_deg"])
        self.motion = []
        for i, t in enumerate(self.times):
            fr = (t - self.times[0]).total_seconds() / T
            tilt = math.radians(p["tilt_deg"] + p["drift_deg"] * fr)
            yaw = 0.0
            roll = math.radians(p["roll_deg"])
            if i >= p["step_frame"]:
                tilt += p["step_px"] * math.sin(a) / f
                yaw += p["step_px"] * math.cos(a) / f
            j = p["jitter_px"] / f
            tilt += rng.normal(0, j)
            yaw += rng.normal(0, j)
            roll += rng.normal(0, 0.3 * p["jitter_px"] / (self.W / 2))
            self.motion.append((tilt, yaw, roll))

    def camera(self, i):
        tilt, yaw, roll = self.motion[i]
        return Camera(self.W, self.H, self.p["focal_px"], self.p["cam_h_m"], tilt, roll, yaw)

    def cone_geoms(self, i):
        out = []
        for c, h in zip(self.p["cones"], self.hist, strict=False):
            Hc, a, phi = h.state(self.zi[i])
            out.append(ConeGeom(c["x_m"], c["y_m"], self.plane.z(c["x_m"], c["y_m"], self.zi[i]), Hc, a, phi, self.plane))
        return out

    def light(self, i):
        """Per-frame light: direct and diffuse weights, exposure, colour gains."""
        p = self.p
        t = self.times[i]
        rng = np.random.default_rng(p["light_seed"] + i)
        e, s = self.sun(t)
        c = self.cloud(t, rng.normal(0, 0.08))
        sun_up = float(_smooth(e / 10.0))
        direct = (1 - c) * sun_up
        diffuse = 0.28 + 0.35 * c
        bright = p["dusk_floor"] + (1 - p["dusk_floor"]) * float(_smooth((e + 4) / 26.0))
        bright *= 1 - 0.15 * c
        E_ice = p["ice_albedo"] * (diffuse + direct * max(0.0, s[2]))
        expo = 0.66 * bright / E_ice
        warm = 1 - float(_smooth((e - 2) / 20.0))
        gains = np.array([1 + 0.08 * warm - 0.03 * c, 1 + 0.01 * warm, 1 - 0.07 * warm + 0.05 * c]) * np.array(p["wb"])
        return dict(e=e, s=s, cloud=c, direct=direct, diffuse=diffuse, expo=expo, gains=gains.astype(np.float32),
                    bright=bright)


class Renderer:
    """Renders each frame in a fixed *nominal* camera (the scene's base tilt/roll, no
    motion) on a canvas with a margin, then warps it to the frame's camera with the exact
    pure-rotation homography K R_frame R_nom^T K^-1 (the camera centre never moves, so this
    is exact at every depth).  Truth points are projected with the frame's own camera."""

    def __init__(self, scene: Scene):
        self.sc = scene
        p = scene.p
        self.ice = textures.ice_tiles(p)
        self.gravel = [textures.gravel_tile(c["look"], c["look"]["tex_seed"]) for c in p["cones"]]
        W, H = scene.W, scene.H
        m = math.ceil(p["motion_margin_px"]) + 4
        self.m = m
        Wn, Hn = W + 2 * m, H + 2 * m
        cn = Camera(Wn, Hn, p["focal_px"], p["cam_h_m"], math.radians(p["tilt_deg"]), math.radians(p["roll_deg"]))
        self.cam_nom = cn
        self.Wn, self.Hn = Wn, Hn
        u, v = np.meshgrid(np.arange(Wn, dtype=np.float64), np.arange(Hn, dtype=np.float64))
        d = cn.rays(u, v).reshape(-1, 3)
        t0 = scene.plane.intersect(cn.C, d, 0.0)
        # background: nominal pixel -> reference-frame pixel; static boundary yb(x_ref)
        Hm = cn.homography_to(scene.cam_ref)
        q = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], -1) @ Hm.T
        qx, qy = q[:, 0] / q[:, 2], q[:, 1] / q[:, 2]
        yb = np.array(p["boundary_y"])
        is_bg = (qy < np.interp(qx, np.arange(W), yb)) | ~np.isfinite(t0)
        bg_ref = textures.background(p)
        self.bg = cv2.remap(bg_ref, qx.reshape(Hn, Wn).astype(np.float32), qy.reshape(Hn, Wn).astype(np.float32),
                            cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        self.is_bg = is_bg.reshape(Hn, Wn)
        ice = ~is_bg
        self.ice_flat = np.nonzero(ice)[0]
        P0 = cn.C[None] + t0[ice][:, None] * d[ice]
        self.X0 = P0[:, 0].astype(np.float32)
        self.Y0 = P0[:, 1].astype(np.float32)
        nn = scene.plane.n / np.linalg.norm(scene.plane.n)
        cosi = np.abs(d[ice] @ nn)
        self.foot0 = (t0[ice] / p["focal_px"] / np.sqrt(np.maximum(cosi, 0.02))).astype(np.float32)
        self.t0 = t0[ice]
        self.idx2 = np.full(Hn * Wn, -1, np.int64)
        self.idx2[self.ice_flat] = np.arange(self.ice_flat.size)
        self.idx2 = self.idx2.reshape(Hn, Wn)
        self.nz_plane = nn
        yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
        r2 = ((xx - (W - 1) / 2) ** 2 + (yy - (H - 1) / 2) ** 2) / (((W - 1) / 2) ** 2 + ((H - 1) / 2) ** 2)
        self.vig = (1 - p["vignette"] * r2).astype(np.float32)
        self.gamma_lut = (255.0 * np.linspace(0, 1, 4096) ** (1 / 2.2)).astype(np.float32)
        self.u, self.v = np.meshgrid(np.arange(W, dtype=np.float32), np.arange(H, dtype=np.float32))

    def _sample_ice(self, k, wfade):
        """Ice detail at the ice pixels; ground coords scale by k = (cam_h+zi)/cam_h as the
        plane lowers (exact for a plane through the camera's vertical: P_xy ∝ n·C + zi)."""
        p = self.sc.p
        texel = p["ice_texel_m"]
        nlev = len(self.ice[0])
        lev = np.clip(np.log2(np.maximum(self.foot0 * (k / texel), 1e-6)), 0, nlev - 1)
        lo = np.floor(lev).astype(np.int32)
        fr = (lev - lo).astype(np.float32)
        out = np.zeros(lev.shape, np.float32)
        for L in range(int(lo.min()), min(int(lo.max()) + 2, nlev)):
            w = np.where(lo == L, 1 - fr, 0) + np.where(lo == L - 1, fr, 0)
            sel = np.nonzero(w > 0)[0]
            if sel.size == 0:
                continue
            sc_ = k / (texel * 2 ** L)
            su, sv = self.X0[sel] * sc_, self.Y0[sel] * sc_
            val = (1 - wfade) * _remap_flat(self.ice[0][L], su, sv) + wfade * _remap_flat(self.ice[1][L], su, sv)
            out[sel] += w[sel] * val
        return out

    def render(self, i, flag="ok"):
        sc, p = self.sc, self.sc.p
        cn = self.cam_nom
        Wn, Hn = self.Wn, self.Hn
        zi = sc.zi[i]
        lt = sc.light(i)
        s = lt["s"]
        k = (p["cam_h_m"] + zi) / p["cam_h_m"]
        tex = self._sample_ice(k, float(i) / max(1, p["n_frames"] - 1))
        nz = float(max(0.0, s @ self.nz_plane))
        shade = np.full(tex.shape, lt["diffuse"] + lt["direct"] * nz, np.float32)
        geos = sc.cone_geoms(i)
        for g in geos:   # cast shadows: rays from the ice towards the sun hitting a cone
            if lt["direct"] < 0.01:
                break
            el = math.radians(max(lt["e"], 6.0))
            tip = np.array([g.xc, g.yc, g.z0 + g.H]) - s * (g.H / max(s[2], math.sin(el)))
            ring = g.base_curve(64)
            px, _ = cn.project(np.vstack([ring, tip[None], g.apex()[None]]))
            x0, y0 = int(max(0, px[:, 0].min() - 3)), int(max(0, px[:, 1].min() - 3))
            x1, y1 = int(min(Wn, px[:, 0].max() + 4)), int(min(Hn, px[:, 1].max() + 4))
            if x1 <= x0 or y1 <= y0:
                continue
            ids = self.idx2[y0:y1, x0:x1].ravel()
            ids = ids[ids >= 0]
            if ids.size == 0:
                continue
            P = np.stack([self.X0[ids] * k, self.Y0[ids] * k, sc.plane.z(self.X0[ids] * k, self.Y0[ids] * k, zi)], -1).astype(np.float64)
            ts_ = g.intersect(P + 1e-6 * s[None], np.broadcast_to(s, P.shape).copy())
            hit = ids[np.isfinite(ts_)]
            # shadow_strength: the fraction of the direct light that the shadow removes
            shade[hit] -= p["shadow_strength"] * lt["direct"] * nz
        img = self.bg * (lt["bright"] * (0.85 + 0.15 * (1 - lt["cloud"])) / 0.66 / lt["expo"])
        img = img.reshape(-1, 3)
        alb = (p["ice_albedo"] * tex * shade)[:, None] * np.array([0.97, 1.0, 1.05], np.float32)[None]
        img[self.ice_flat] = alb
        img = img.reshape(Hn, Wn, 3)
        t_img = np.full(Hn * Wn, np.inf)
        t_img[self.ice_flat] = self.t0 * k
        t_img = t_img.reshape(Hn, Wn)
        for ci, (g, c) in enumerate(zip(geos, p["cones"], strict=False)):
            self._draw_cone(img, t_img, cn, g, c, ci, lt, i)
        self._draw_stake(img, cn, zi, lt)
        cam = sc.camera(i)
        M = cam.K @ cam.R @ cn.R.T @ cn.Kinv
        out = cv2.warpPerspective(img, M, (sc.W, sc.H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        truth = [g.silhouette(cam) for g in geos]
        return out, truth, cam, lt

    def _draw_cone(self, img, t_img, cam, g, c, ci, lt, i):
        _sc, p = self.sc, self.sc.p
        W, H = self.Wn, self.Hn
        hull = g.silhouette(cam)["hull"]
        x0, y0 = int(max(0, np.floor(hull[:, 0].min()) - 6)), int(max(0, np.floor(hull[:, 1].min()) - 6))
        x1, y1 = int(min(W, np.ceil(hull[:, 0].max()) + 7)), int(min(H, np.ceil(hull[:, 1].max()) + 7))
        uu, vv = np.meshgrid(np.arange(x0, x1, dtype=np.float64), np.arange(y0, y1, dtype=np.float64))
        d = cam.rays(uu, vv).reshape(-1, 3)
        tc = g.intersect(cam.C, d)
        ti = t_img[y0:y1, x0:x1].ravel()
        m = np.isfinite(tc) & (tc < ti)
        if not m.any():
            return
        P = cam.C[None] + tc[m][:, None] * d[m]
        n = g.normals(P)
        dist = float(np.linalg.norm(g.apex() - cam.C))
        texel_px = textures.GRAVEL_TEXEL_M * p["focal_px"] / dist
        L = int(np.clip(math.ceil(math.log2(max(0.6 / texel_px, 1.0))), 0, len(self.gravel[ci]) - 1))
        tile = self.gravel[ci][L]
        nT = tile.shape[0]
        sz = textures.GRAVEL_TEXEL_M * 2 ** L
        su = (P[:, 0] - g.xc) / sz + 0.37 * nT
        sv = (P[:, 1] - g.yc + 0.7 * (P[:, 2] - g.z0)) / sz + 0.41 * nT
        smp = np.concatenate([_remap_flat(np.ascontiguousarray(tile[..., :3]), su, sv).reshape(-1, 3),
                              _remap_flat(np.ascontiguousarray(tile[..., 3:]), su, sv).reshape(-1, 2)], 1)
        alb = smp[:, :3]
        bump = c["look"]["bump"]
        ex = np.array([1.0, 0, 0])
        ey = np.array([0, 1.0, 0.7]) / math.sqrt(1.49)
        n2 = n - bump * (smp[:, 3:4] * ex[None] + smp[:, 4:5] * ey[None]) / (2 ** L)
        n2 /= np.linalg.norm(n2, axis=1, keepdims=True)
        s = lt["s"]
        rad = lt["diffuse"] * (0.55 + 0.45 * n2[:, 2:3]) + lt["direct"] * np.maximum(0, n2 @ s)[:, None]
        col = (alb * rad).astype(np.float32)
        bh, bw = y1 - y0, x1 - x0
        M = m.reshape(bh, bw)
        C = np.zeros((bh, bw, 3), np.float32)
        C[M] = col
        # rough outline at the stone scale: perturb the signed distance to the silhouette
        stone_px = 0.5 * (c["look"]["stone_min_m"] + c["look"]["stone_max_m"]) * p["focal_px"] / dist
        amp = float(np.clip(0.4 * stone_px, 0.3, 1.5))
        rng = np.random.default_rng(p["noise_seed"] + 7919 * i + ci)
        Mu = M.astype(np.uint8)
        sd = np.where(M, cv2.distanceTransform(Mu, cv2.DIST_L2, 3) - 0.5, -(cv2.distanceTransform(1 - Mu, cv2.DIST_L2, 3) - 0.5))
        nz = cv2.GaussianBlur(rng.normal(size=(bh, bw)).astype(np.float32), (0, 0), max(0.5, stone_px / 2))
        nz /= nz.std() + 1e-6
        nz = np.clip(nz, -1.5, 1.5)
        # taper the roughness near the apex so the truth apex stays on the rendered tip
        ap, _ = cam.project(g.apex())
        ra = np.hypot(uu - ap[0], vv - ap[1]).reshape(bh, bw)
        taper = np.clip((ra - 2.0) / (4.0 + 2 * stone_px), 0.15, 1.0)
        M2 = (sd + amp * taper * nz) > 0
        Mf = M.astype(np.float32)
        ext = cv2.GaussianBlur(C, (0, 0), 1.5) / (cv2.GaussianBlur(Mf, (0, 0), 1.5)[..., None] + 1e-6)
        C = np.where(M[..., None], C, ext * (1 + 0.2 * c["look"]["stone_contrast"] * nz[..., None]))
        win = img[y0:y1, x0:x1]
        win[M2] = C[M2]

    def _draw_stake(self, img, cam, zi, lt):
        p = self.sc.p
        st = p["stake"]
        xs, ys = st["x_m"], st["y_m"]
        zb = st["z_band_bottom"]
        zice = self.sc.plane.z(xs, ys, zi)
        lit = lt["diffuse"] * 0.8 + lt["direct"] * 0.6

        def quad(z0, z1, color):
            P = np.array([[xs, ys, z0], [xs, ys, z1]])
            px, depth = cam.project(P)
            w = st["radius_m"] * p["focal_px"] / depth
            poly = np.array([[px[0, 0] - w[0], px[0, 1]], [px[0, 0] + w[0], px[0, 1]],
                             [px[1, 0] + w[1], px[1, 1]], [px[1, 0] - w[1], px[1, 1]]])
            cv2.fillConvexPoly(img, np.round(poly * 16).astype(np.int32), tuple(float(v * lit) for v in color), cv2.LINE_AA, 4)

        quad(zice, zb + 1.1, st["color"])
        for zc in (zb, zb + 1.0):
            quad(zc - 0.02, zc + 0.02, st["band_color"])

    def stake_points(self, cam):
        st = self.sc.p["stake"]
        P = np.array([[st["x_m"], st["y_m"], st["z_band_bottom"] + 1.0], [st["x_m"], st["y_m"], st["z_band_bottom"]]])
        return cam.project(P)[0]

    def finish(self, img, i, lt, flag, truth):
        """Optics + sensor + bad-frame effects; returns uint8 RGB."""
        p = self.sc.p
        rng = np.random.default_rng(p["noise_seed"] + i)
        img = img * lt["expo"] * lt["gains"][None, None] * self.vig[..., None]
        img = cv2.GaussianBlur(img, (0, 0), p["psf_sigma_px"])
        brng = np.random.default_rng(p["bad_seed"] + i)
        if flag == "blur":
            if brng.random() < 0.5:
                img = cv2.GaussianBlur(img, (0, 0), brng.uniform(3, 7))
            else:
                Lk = int(brng.uniform(12, 28))
                k = np.zeros((Lk, Lk), np.float32)
                a = brng.uniform(0, math.pi)
                cx = (Lk - 1) / 2
                cv2.line(k, (int(cx - cx * math.cos(a)), int(cx - cx * math.sin(a))),
                         (int(cx + cx * math.cos(a)), int(cx + cx * math.sin(a))), 1.0, 1)
                img = cv2.filter2D(img, -1, k / k.sum())
        dn = self.gamma_lut[np.clip(img * 4095 + 0.5, 0, 4095).astype(np.int32)]
        if flag == "rain":
            dn = self._rain(dn, brng, truth)
        if flag == "dark":
            dn = dn * brng.uniform(0.01, 0.04) + 2.0
        dn = dn + (p["noise_dn"] * rng.standard_normal(dn.shape, dtype=np.float32)) * np.sqrt(np.clip(dn / 128.0, 0.25, 1.5))
        return np.clip(np.round(dn), 0, 255).astype(np.uint8)

    def _rain(self, dn, rng, truth):
        H, W = dn.shape[:2]
        n = int(rng.integers(5, 13))
        centres = [(rng.uniform(0, W), rng.uniform(0, H)) for _ in range(n)]
        for k, sil in enumerate(truth[:2]):
            centres[k] = (sil["top"][0] + rng.normal(0, 10), sil["top"][1] + rng.normal(0, 10))
        mapx, mapy = self.u.copy(), self.v.copy()
        alpha = np.zeros((H, W), np.float32)
        for (cx, cy) in centres:
            r = rng.uniform(15, 70) * W / 1152
            x0, x1 = int(max(0, cx - r - 2)), int(min(W, cx + r + 3))
            y0, y1 = int(max(0, cy - r - 2)), int(min(H, cy + r + 3))
            if x1 <= x0 or y1 <= y0:
                continue
            yy, xx = np.mgrid[y0:y1, x0:x1].astype(np.float32)
            rr = np.hypot(xx - cx, yy - cy) / r
            inside = rr < 1
            mag = rng.uniform(-0.8, -0.3)
            sx = cx + (xx - cx) * mag * (1 - 0.3 * rr ** 2)
            sy = cy + (yy - cy) * mag * (1 - 0.3 * rr ** 2)
            mapx[y0:y1, x0:x1] = np.where(inside, sx, mapx[y0:y1, x0:x1])
            mapy[y0:y1, x0:x1] = np.where(inside, sy, mapy[y0:y1, x0:x1])
            alpha[y0:y1, x0:x1] = np.maximum(alpha[y0:y1, x0:x1], np.clip((1 - rr) * 6, 0, 1))
        warped = cv2.remap(dn, mapx, mapy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        warped = cv2.GaussianBlur(warped, (0, 0), rng.uniform(2.5, 5)) * 1.08 + 6
        a = alpha[..., None]
        return dn * (1 - a) + warped * a


def _fmt(v):
    return f"{v:.3f}"


def make_scene(out_dir, params: dict, verbose=True):
    """Render the scene described by ``params`` (from random_params) into out_dir."""
    t_start = time.time()
    p = params
    os.makedirs(os.path.join(out_dir, "frames"), exist_ok=True)
    sc = Scene(p)
    rd = Renderer(sc)
    rng = np.random.default_rng(p["seed"] + 12345)
    names = [t.strftime("CONE_%Y%m%d_%H%M%S") + ".jpg" for t in sc.times]
    rows = []
    ref_truth = None
    for i, t in enumerate(sc.times):
        flag = p["bad"].get(str(i), "ok")
        img, truth, cam, lt = rd.render(i, flag)
        out = rd.finish(img, i, lt, flag, truth)
        cv2.imwrite(os.path.join(out_dir, "frames", names[i]), cv2.cvtColor(out, cv2.COLOR_RGB2BGR),
                    [cv2.IMWRITE_JPEG_QUALITY, int(p["jpeg_quality"])])
        geos = sc.cone_geoms(i)
        for c, sil, g, _h in zip(p["cones"], truth, geos, sc.hist, strict=False):
            dist = float(np.linalg.norm(np.array([g.xc, g.yc, g.z0]) - cam.C))
            rows.append(dict(time=t.strftime("%Y-%m-%dT%H:%M:%SZ"), frame=names[i], cone=c["name"],
                             H_m=float(sil["H_true"]), z_ice_m=float(sc.zi[i]),
                             z_ice_rel_m=float(sc.zi[i] - sc.zi[sc.ref]), flag=flag,
                             top_x_px=sil["top"][0], top_y_px=sil["top"][1],
                             left_x_px=sil["left"][0], left_y_px=sil["left"][1],
                             right_x_px=sil["right"][0], right_y_px=sil["right"][1], distance_m=dist,
                             H_model_m=g.H, r_top_m=g.a, R_base_m=g.Rb, flank_deg=math.degrees(g.phi),
                             sil_top_x_px=sil["sil_top"][0], sil_top_y_px=sil["sil_top"][1],
                             cam_tilt_deg=math.degrees(cam.tilt), cam_yaw_deg=math.degrees(cam.yaw),
                             cam_roll_deg=math.degrees(cam.roll)))
        if i == sc.ref:
            ref_truth = (truth, cam, [r for r in rows if r["frame"] == names[i]], rd.stake_points(cam))
        if verbose and i % 12 == 0:
            print(f"  frame {i + 1}/{len(sc.times)}  {time.time() - t_start:.1f}s", flush=True)
    import pandas as pd
    pd.DataFrame(rows).to_csv(os.path.join(out_dir, "truth.csv"), index=False, float_format="%.5f")
    truth, cam, rrows, stake_px = ref_truth

    def noisy(xy):
        return [round(float(xy[0] + rng.normal(0, 1.0)), 2), round(float(xy[1] + rng.normal(0, 1.0)), 2)]

    yb = np.array(p["boundary_y"]) - 3.0
    xs = np.r_[np.arange(0, p["W"], 32), p["W"] - 1].astype(float)
    poly = [[-0.5, -0.5], [p["W"] - 0.5, -0.5]]
    for x in xs[::-1]:
        xx = min(max(x, -0.5), p["W"] - 0.5)
        poly.append([round(float(xx if x < p["W"] - 1 else p["W"] - 0.5), 2), round(float(np.interp(x, np.arange(p["W"]), yb)), 2)])
    poly[-1][0] = -0.5
    L = []
    L.append(f"# Independent synthetic dirt-cone scene (benchmarks.indep_scenegen, seed {p['seed']}).")
    L.append("# focal_px, tilt_deg, roll_deg, distance_m are the exact truth of the reference frame;")
    L.append("# the picked points (cone top/base, scale points) carry Gaussian 1 px noise like a user's")
    L.append("# picks; the exact values are in truth.csv (reference-frame rows) and in the comments.")
    L.append("[camera]")
    L.append('frames = "frames"')
    L.append('timestamp = "CONE_%Y%m%d_%H%M%S"')
    L.append('timezone = "UTC"')
    L.append(f'reference_frame = "{names[sc.ref]}"')
    L.append("static_mask = [[" + ", ".join(f"[{a}, {b}]" for a, b in poly) + "]]")
    L.append(f"focal_px = {p['focal_px']:.3f}")
    L.append(f"tilt_deg = {math.degrees(cam.tilt):.4f}")
    L.append(f"roll_deg = {math.degrees(cam.roll):.4f}   # positive: horizontal lines descend to the right in the image")
    L.append("")
    L.append("[camera.scale]")
    L.append(f"# exact: [[{_fmt(stake_px[0][0])}, {_fmt(stake_px[0][1])}], [{_fmt(stake_px[1][0])}, {_fmt(stake_px[1][1])}]]"
             f" (band centres on a stake {np.hypot(p['stake']['x_m'], p['stake']['y_m']):.2f} m away)")
    L.append(f"points_px = [{noisy(stake_px[0])}, {noisy(stake_px[1])}]")
    L.append("length_m = 1.0")
    for c, sil, r in zip(p["cones"], truth, rrows, strict=False):
        L.append("")
        L.append("[[cones]]")
        L.append(f'name = "{c["name"]}"')
        L.append(f"# exact: top {sil['top'][0]:.3f},{sil['top'][1]:.3f}  left {sil['left'][0]:.3f},{sil['left'][1]:.3f}"
                 f"  right {sil['right'][0]:.3f},{sil['right'][1]:.3f}")
        L.append(f"top_px = {noisy(sil['top'])}")
        L.append(f"left_base_px = {noisy(sil['left'])}")
        L.append(f"right_base_px = {noisy(sil['right'])}")
        L.append(f"distance_m = {r['distance_m']:.4f}")
        L.append("distance_sigma_m = 0.05")
    with open(os.path.join(out_dir, "site.toml"), "w") as fh:
        fh.write("\n".join(L) + "\n")
    meta = dict(p)
    meta["render_seconds"] = round(time.time() - t_start, 2)
    meta["z_ice_frames_m"] = [float(z) for z in sc.zi]
    meta["cone_model"] = [dict(z1_m=h.z1, h1_m=h.h1, slope_insulation=h.s1, V_m3=h.V, a0_m=h.a0, et_inf_m=h.et_inf)
                          for h in sc.hist]
    with open(os.path.join(out_dir, "params.json"), "w") as fh:
        json.dump(meta, fh, indent=1)
    if verbose:
        print(f"wrote {out_dir} in {time.time() - t_start:.1f}s")
    return out_dir
