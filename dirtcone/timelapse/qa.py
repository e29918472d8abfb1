"""QA pictures: a contact sheet of stabilised frames with the tracked points and flags,
and plots of the stabilisation residuals and of H(t), z_ice(t) (matplotlib, Agg)."""

from __future__ import annotations

import math
import os
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from dirtcone.io import atomic_path, save_figure

POINT_COLOURS = {"top": (0, 0, 255), "left_base": (0, 200, 0), "right_base": (255, 128, 0)}


def thumbnail(frame: np.ndarray, matrix: np.ndarray | None, width_px: int,
              points: list[tuple[str, float, float]], label: str, ok: bool) -> np.ndarray:
    """A stabilised, downscaled colour thumbnail with points and a label drawn."""
    h, w = frame.shape[:2]
    s = width_px / w
    scale = np.diag([s, s, 1.0])
    if matrix is not None and np.all(np.isfinite(matrix)):
        small = cv2.warpPerspective(frame, scale @ matrix,
                                    (width_px, round(h * s)), flags=cv2.INTER_LINEAR)
    else:
        small = cv2.resize(frame, (width_px, round(h * s)), interpolation=cv2.INTER_AREA)
    img = cv2.cvtColor(small, cv2.COLOR_GRAY2BGR) if small.ndim == 2 else small
    for name, x, y in points:
        if math.isfinite(x) and math.isfinite(y):
            cv2.drawMarker(img, (round(x * s), round(y * s)), POINT_COLOURS[name],
                           cv2.MARKER_CROSS, 9, 1)
    colour = (255, 255, 255) if ok else (0, 0, 255)
    text = label[:60]
    (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.4, 1)
    cv2.rectangle(img, (0, 0), (tw + 8, th + 8), (0, 0, 0), -1)
    cv2.putText(img, text, (4, th + 3), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, 1, cv2.LINE_AA)
    return img


def contact_sheet(thumbs: list[np.ndarray], path: str | os.PathLike, columns: int = 4) -> None:
    """Tile thumbnails (same size) into one PNG."""
    if not thumbs:
        return
    h, w = thumbs[0].shape[:2]
    rows = math.ceil(len(thumbs) / columns)
    sheet = np.zeros((rows * h, columns * w, 3), np.uint8)
    for i, t in enumerate(thumbs):
        r, c = divmod(i, columns)
        sheet[r * h:(r + 1) * h, c * w:(c + 1) * w] = cv2.resize(t, (w, h))
    with atomic_path(path) as tmp:
        cv2.imwrite(str(tmp), sheet)


def plot_stabilization(csv_path: str | os.PathLike, png_path: str | os.PathLike) -> None:
    """Residual [px] and inlier count per frame; flagged frames marked."""
    from dirtcone.plotting import figures

    plt = figures()   # (no pyplot: the backend is left alone)

    df = pd.read_csv(csv_path, comment="#", parse_dates=["time"]).dropna(subset=["time"])
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
    ok = df["flag"] == "ok"
    a1.plot(df["time"][ok], df["residual_px"][ok], "o-", ms=3, label="residual (ok)")
    bad = df[~ok]
    a1.plot(bad["time"], np.zeros(len(bad)), "rx", label="flagged frame")
    a1.set_ylabel("RMS residual [px]")
    a1.legend(loc="upper right", fontsize=8)
    a2.plot(df["time"][ok], df["inliers"][ok], "o-", ms=3)
    a2.set_ylabel("inlier static points")
    fig.autofmt_xdate()
    fig.tight_layout()
    save_figure(fig, png_path, dpi=100)


def plot_tracks(csv_path: str | os.PathLike, png_path: str | os.PathLike) -> None:
    """H(t) and z_ice(t) per cone: each frame's value, and the smoothed series with its
    2-sigma band (where tracks.csv has it)."""
    from dirtcone.plotting import figures

    plt = figures()   # (no pyplot: the backend is left alone)

    df = pd.read_csv(csv_path, comment="#", parse_dates=["time"]).dropna(subset=["time"])
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
    for cone, g in df.groupby("cone"):
        for ax, col in ((a1, "H"), (a2, "z_ice")):
            line, = ax.plot(g["time"], 100 * g[f"{col}_m"], "o", ms=3, label=str(cone))
            if f"{col}_smooth_m" in g:  # the series smoothed over time, with 2 sigma
                m, s = 100 * g[f"{col}_smooth_m"], 100 * g[f"{col}_smooth_sigma_m"]
                ax.plot(g["time"], m, "-", lw=1, color=line.get_color())
                ax.fill_between(g["time"], m - 2 * s, m + 2 * s, color=line.get_color(),
                                alpha=0.2, lw=0)
    a1.set_title("dots: each frame; line and band: smoothed over time, 2 sigma", fontsize=8)
    a1.set_ylabel("H [cm]")
    a2.set_ylabel("z_ice: lowering since ref. [cm]")
    a1.legend(fontsize=8)
    fig.autofmt_xdate()
    fig.tight_layout()
    save_figure(fig, png_path, dpi=100)


def write_plots(out_dir: Path) -> None:
    qa = out_dir / "qa"
    if (out_dir / "stabilization.csv").is_file():
        plot_stabilization(out_dir / "stabilization.csv", qa / "stabilization_residuals.png")
    if (out_dir / "tracks.csv").is_file():
        plot_tracks(out_dir / "tracks.csv", qa / "H_z_ice.png")
