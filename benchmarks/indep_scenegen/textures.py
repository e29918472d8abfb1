"""Textures: real-photo ice tile, procedural gravel tiles, the static background band."""
from __future__ import annotations

import math

import cv2
import numpy as np

TILE = 1024
GTILE = 512
GRAVEL_TEXEL_M = 0.0025


def _lin(img_u8):
    return (img_u8.astype(np.float32) / 255.0) ** 2.2


def smooth_noise(rng, h, w, cells):
    """Zero-mean, unit-std smooth noise (bicubic upsampled from a coarse random grid)."""
    g = rng.normal(size=(cells + 3, cells + 3)).astype(np.float32)
    big = cv2.resize(g, (w + 3 * w // cells, h + 3 * h // cells), interpolation=cv2.INTER_CUBIC)
    o = w // cells
    n = big[o:o + h, o:o + w]
    return (n - n.mean()) / (n.std() + 1e-6)


def ice_tiles(p):
    """Two ice detail tiles (unit-mean relative albedo) from crops of a real Columbia photo:
    bright crevassed glacier rows, high-passed and normalised, plus procedural low-frequency
    undulation.  The two tiles are cross-faded over the scene (the surface changes as it melts).
    Returns a list of pyramids (each a list of float32 images)."""
    rng = np.random.default_rng(p["ice_tex_seed"])
    img = cv2.imread(p["ice_photo"], cv2.IMREAD_REDUCED_COLOR_2)
    if p["ice_flip"]:
        img = img[:, ::-1]
    g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32)
    Hs, Ws = g.shape
    pyrs = []
    for _k in range(2):
        side = int(rng.uniform(0.22, 0.32) * Hs)
        y0 = int(rng.uniform(0.27, 0.82) * Hs - side) if 0.82 * Hs - side > 0.27 * Hs else int(0.27 * Hs)
        y0 = max(int(0.27 * Hs), min(y0, int(0.82 * Hs) - side))
        x0 = int(rng.uniform(0.02, 0.72 - side / Ws) * Ws)
        c = g[y0:y0 + side, x0:x0 + side]
        c = cv2.resize(c, (TILE, TILE), interpolation=cv2.INTER_AREA)
        d = c - cv2.GaussianBlur(c, (0, 0), 60)
        d /= d.std() + 1e-6
        d = np.clip(d, -3, 3)
        lf = smooth_noise(rng, TILE, TILE, 6)
        t = 1 + p["ice_contrast"] * d + p["ice_lowfreq"] * lf
        pyr = [np.clip(t, 0.3, 2.0).astype(np.float32)]
        while pyr[-1].shape[0] > 8:
            pyr.append(cv2.pyrDown(pyr[-1]))
        pyrs.append(pyr)
    return pyrs


def gravel_tile(look, stone_seed):
    """Gravel albedo (RGB, linear) and stone-height gradient tiles, 2.5 mm texels.

    Stones: ellipses of diameter stone_min..stone_max, albedo varied by stone_contrast,
    with a dome height for bump shading; between them a finer matrix."""
    rng = np.random.default_rng(stone_seed)
    base = np.array(look["albedo_rgb"], np.float32)
    alb = np.ones((GTILE, GTILE), np.float32) * (1 + 0.15 * look["stone_contrast"] * rng.normal(size=(GTILE, GTILE)).astype(np.float32))
    alb = cv2.GaussianBlur(alb, (0, 0), 0.8)
    hgt = np.zeros((GTILE, GTILE), np.float32)
    hue = np.zeros((GTILE, GTILE, 3), np.float32)
    smin, smax = look["stone_min_m"] / GRAVEL_TEXEL_M, look["stone_max_m"] / GRAVEL_TEXEL_M
    mean_area = math.pi * ((smin + smax) / 4) ** 2
    n = int(1.3 * GTILE * GTILE / mean_area)
    D = np.exp(rng.uniform(math.log(smin), math.log(smax), n))
    xs, ys = rng.uniform(0, GTILE, n), rng.uniform(0, GTILE, n)
    ang = rng.uniform(0, 180, n)
    el = rng.uniform(0.55, 1.0, n)
    br = np.clip(1 + look["stone_contrast"] * rng.normal(size=n), 0.25, 2.5)
    tint = rng.normal(0, 0.06, (n, 3))
    sh = 4
    for i in range(n):
        ax = (int(D[i] / 2 * 16), int(D[i] / 2 * el[i] * 16))
        cen = (int(xs[i] * 16), int(ys[i] * 16))
        cv2.ellipse(alb, cen, ax, ang[i], 0, 360, float(br[i]), -1, cv2.LINE_8, sh)
        cv2.ellipse(hue, cen, ax, ang[i], 0, 360, tuple(float(t) for t in tint[i]), -1, cv2.LINE_8, sh)
        for lev, fr in ((0.35, 1.0), (0.65, 0.75), (0.9, 0.45)):
            axl = (max(1, int(ax[0] * fr)), max(1, int(ax[1] * fr)))
            cv2.ellipse(hgt, cen, axl, ang[i], 0, 360, float(lev * D[i] * 0.4), -1, cv2.LINE_8, sh)
    hgt = cv2.GaussianBlur(hgt, (0, 0), 1.2)
    gx = cv2.Sobel(hgt, cv2.CV_32F, 1, 0, ksize=3) / 8
    gy = cv2.Sobel(hgt, cv2.CV_32F, 0, 1, ksize=3) / 8
    # crevices between stones are darker (ambient occlusion)
    ao = np.clip(0.6 + 0.4 * hgt / (0.2 * smax), 0.6, 1.05)
    rgb = alb[..., None] * ao[..., None] * base[None, None, :] * (1 + hue)
    tex = np.concatenate([rgb, gx[..., None], gy[..., None]], -1).astype(np.float32)
    pyr = [tex]
    while pyr[-1].shape[0] > 8:
        lvl = pyr[-1]
        pyr.append(np.dstack([cv2.pyrDown(lvl[..., c]) for c in range(lvl.shape[2])]))
    return pyr


def background(p):
    """The static band: a crop of the upper part (mountains, rock, sky) of a real photo,
    resized to span the frame's width above the boundary; linear RGB, H x W x 3."""
    W, H = p["W"], p["H"]
    img = cv2.imread(p["bg_photo"])
    img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    if p["bg_flip"]:
        img = img[:, ::-1]
    Hs, Ws = img.shape[:2]
    frac = 0.30 if "independent_scene" in p["bg_photo"] else 0.22
    hs = int(frac * Hs)
    yb = int(max(p["boundary_y"])) + 40
    ws = min(Ws, int(hs * W / yb))
    x0 = int(p["bg_x_frac"] * (Ws - ws))
    crop = img[:hs, x0:x0 + ws]
    band = cv2.resize(crop, (W, yb), interpolation=cv2.INTER_AREA)
    lin = _lin(band)
    med = float(np.median(lin))
    lin *= min(3.0, (0.2 / max(med, 1e-3)) ** 0.7)  # bring dim photos to a plausible exposure
    full = np.empty((H + 0, W, 3), np.float32)
    full[:yb] = lin[:min(yb, H)] if yb <= H else lin[:H]
    if yb < H:
        full[yb:] = lin[-1][None]
    return full
