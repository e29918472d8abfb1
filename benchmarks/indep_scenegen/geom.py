"""Pinhole camera, ice plane, and the exact perspective silhouette of a (truncated) cone.

World frame: x right, y forward (the camera's nominal heading), z up; the camera centre is
at (0, 0, cam_h), cam_h above the initial ice at the camera's foot.  Pixel frame: x right,
y down, origin at the centre of the top-left pixel, principal point at the image centre.

Camera orientation: heading yaw (about z), tilt (optical axis below horizontal, positive
down) and roll (positive: the image of a world-horizontal line descends to the right,
"right side down").  The camera only rotates (its centre is fixed): every frame-to-frame
motion is a homography K R2 R1^T K^-1.
"""
from __future__ import annotations

import math

import numpy as np


class Camera:
    def __init__(self, W, H, f, cam_h, tilt_rad, roll_rad=0.0, yaw_rad=0.0):
        self.W, self.H, self.f = int(W), int(H), float(f)
        self.cx, self.cy = (W - 1) / 2.0, (H - 1) / 2.0
        self.C = np.array([0.0, 0.0, cam_h])
        self.tilt, self.roll, self.yaw = tilt_rad, roll_rad, yaw_rad
        t, p, r = tilt_rad, yaw_rad, roll_rad
        fwd = np.array([math.sin(p) * math.cos(t), math.cos(p) * math.cos(t), -math.sin(t)])
        right = np.array([math.cos(p), -math.sin(p), 0.0])
        down = np.cross(fwd, right)
        r2 = math.cos(r) * right - math.sin(r) * down
        d2 = math.sin(r) * right + math.cos(r) * down
        self.R = np.stack([r2, d2, fwd])          # world -> camera (rows: x, y, z axes)
        self.K = np.array([[f, 0, self.cx], [0, f, self.cy], [0, 0, 1.0]])
        self.Kinv = np.linalg.inv(self.K)

    def project(self, P):
        """World points (..., 3) -> pixels (..., 2) and depth along the optical axis."""
        P = np.asarray(P, float)
        Q = (P - self.C) @ self.R.T
        z = Q[..., 2]
        return np.stack([self.cx + self.f * Q[..., 0] / z, self.cy + self.f * Q[..., 1] / z], -1), z

    def rays(self, u, v):
        """Unit world ray directions for pixel coordinates u, v (same shapes)."""
        dc = np.stack([(u - self.cx) / self.f, (v - self.cy) / self.f, np.ones_like(u)], -1)
        d = dc @ self.R          # = R^T dc for row vectors
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def homography_to(self, other: Camera):
        """3x3 H with p_other ~ H p_self (pure rotation, same centre and K)."""
        return other.K @ other.R @ self.R.T @ self.Kinv


class IcePlane:
    """z = -zi + gx x + gy y  (gx, gy: the glacier's surface slope; zi: bare-ice lowering)."""

    def __init__(self, gx, gy):
        self.gx, self.gy = gx, gy
        self.n = np.array([-gx, -gy, 1.0])

    def z(self, x, y, zi):
        return -zi + self.gx * x + self.gy * y

    def intersect(self, O, d, zi):  # noqa: E741 (O: the rays' origin)
        """Ray parameter t of the hit with the plane (inf where none)."""
        nd = d @ self.n
        no = (O @ self.n) if np.ndim(O) > 1 else float(np.dot(O, self.n))
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (-zi - no) / nd
        t = np.where((nd < -1e-9) & (t > 0), t, np.inf)
        return t


class ConeGeom:
    """Axisymmetric gravel surface z = z0 + H - max(r - a, 0) tan(phi) above the ice plane.

    Centre (xc, yc); z0 = ice height at the centre; the solid is {above the ice plane and
    below that surface}: convex, so its silhouette is the convex hull of the projections of
    the top circle (r = a, z = z0 + H) and of the base curve (flank ∩ ice plane).
    """

    def __init__(self, xc, yc, z0, H, a, phi, plane: IcePlane):
        self.xc, self.yc, self.z0, self.H, self.a, self.phi = xc, yc, z0, H, a, phi
        self.k = math.tan(phi)
        self.zA = z0 + H + a * self.k       # virtual apex of the flank cone
        self.plane = plane
        self.Rb = a + H / self.k

    def apex(self):
        return np.array([self.xc, self.yc, self.z0 + self.H])

    def base_curve(self, n=4096):
        psi = np.linspace(0, 2 * math.pi, n, endpoint=False)
        ux, uy = np.cos(psi), np.sin(psi)
        g = self.plane.gx * ux + self.plane.gy * uy
        r = (self.H + self.a * self.k) / (self.k + g)
        return np.stack([self.xc + r * ux, self.yc + r * uy, self.z0 + g * r], -1)

    def top_circle(self, n=1024):
        if self.a < 1e-4:
            return self.apex()[None]
        psi = np.linspace(0, 2 * math.pi, n, endpoint=False)
        return np.stack([self.xc + self.a * np.cos(psi), self.yc + self.a * np.sin(psi),
                         np.full(n, self.z0 + self.H)], -1)

    def intersect(self, O, d):  # noqa: E741 (O: the rays' origin)
        """First ray parameter t where rays O + t d (O: (3,) or (N,3); d: (N,3)) enter the solid."""
        O = np.broadcast_to(O, d.shape)  # noqa: E741
        o = O - np.array([self.xc, self.yc, self.zA])
        k2 = self.k ** 2
        A = d[:, 2] ** 2 - k2 * (d[:, 0] ** 2 + d[:, 1] ** 2)
        B = 2 * (o[:, 2] * d[:, 2] - k2 * (o[:, 0] * d[:, 0] + o[:, 1] * d[:, 1]))
        Cq = o[:, 2] ** 2 - k2 * (o[:, 0] ** 2 + o[:, 1] ** 2)
        disc = B * B - 4 * A * Cq
        ok = disc >= 0
        sq = np.sqrt(np.where(ok, disc, 0))
        best = np.full(d.shape[0], np.inf)
        ztop = self.z0 + self.H
        with np.errstate(divide="ignore", invalid="ignore"):
            for s in (-1.0, 1.0):
                t = (-B + s * sq) / (2 * A)
                P = O + t[:, None] * d
                zz = P[:, 2]
                valid = ok & (t > 1e-9) & (zz <= ztop + 1e-12) & (zz <= self.zA) & \
                    (zz >= self.plane.z(P[:, 0], P[:, 1], 0) + (self.z0 - self.plane.z(self.xc, self.yc, 0)) - 1e-12)
                best = np.where(valid & (t < best), t, best)
            if self.a > 1e-5:
                t = (ztop - O[:, 2]) / d[:, 2]
                P = O + t[:, None] * d
                rr = np.hypot(P[:, 0] - self.xc, P[:, 1] - self.yc)
                valid = (t > 1e-9) & (rr <= self.a)
                best = np.where(valid & (t < best), t, best)
        return best

    def normals(self, P):
        dx, dy = P[:, 0] - self.xc, P[:, 1] - self.yc
        r = np.hypot(dx, dy) + 1e-12
        s, c = math.sin(self.phi), math.cos(self.phi)
        n = np.stack([dx / r * s, dy / r * s, np.full_like(r, c)], -1)
        top = (P[:, 2] >= self.z0 + self.H - 1e-7) & (r <= self.a + 1e-6)
        n[top] = (0.0, 0.0, 1.0)
        return n

    def silhouette(self, cam: Camera):
        """Truth points of the silhouette in cam's image.

        Returns dict with top (projected apex / plateau centre), left/right (where the
        silhouette's flank edges meet the ice: the hull's base-curve vertices next to the
        top vertices), their 3D points, hull polygon and the topmost hull point.
        """
        T = self.top_circle()
        Bc = self.base_curve()
        pts3 = np.concatenate([T, Bc])
        px, _ = cam.project(pts3)
        lab = np.r_[np.ones(len(T), bool), np.zeros(len(Bc), bool)]
        import cv2
        hull = cv2.convexHull(px.astype(np.float64).reshape(-1, 1, 2).astype(np.float32),
                              returnPoints=False).ravel()
        L = lab[hull]
        n = len(hull)
        cand = []
        for i in range(n):
            if L[i] and not L[(i + 1) % n]:
                cand.append(hull[(i + 1) % n])
            if L[i] and not L[(i - 1) % n]:
                cand.append(hull[(i - 1) % n])
        if len(cand) < 2:
            # apex inside the hull (looking down steeper than the flank): extreme base points
            xs = px[len(T):, 0]
            cand = [len(T) + int(np.argmin(xs)), len(T) + int(np.argmax(xs))]
        cand = sorted(set(int(c) for c in cand), key=lambda j: px[j, 0])
        il, ir = cand[0], cand[-1]
        apx, _ = cam.project(self.apex())
        hp = px[hull]
        it = int(np.argmin(hp[:, 1]))
        zbase = 0.5 * (pts3[il, 2] + pts3[ir, 2])
        return dict(top=apx, left=px[il], right=px[ir], left3=pts3[il], right3=pts3[ir],
                    hull=hp, sil_top=hp[it], H_true=self.z0 + self.H - zbase,
                    apex_on_hull=bool(L.any()))
