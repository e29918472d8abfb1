"""The field report's figures: what a field scientist checks, readable at 800 px.

One sign and one unit per quantity in every figure: the ice lowering since the first
tracked frame, positive, in cm; heights H in cm; times in local time of the camera where
frames are drawn, UTC on time axes (said on the axis). Each file's own ``z_ice_m``
convention is turned into the lowering by :func:`lowering_cm` alone, so that a change of
a file's convention is one edit.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from dirtcone.pipeline.setup_check import POINT_COLOURS, POINT_LABELS

#: font size of tick labels and legends (the figures are drawn about 900 px wide)
SMALL = 9


#: the figures' style, applied while each is drawn (matplotlib's global settings untouched)
STYLE = {"font.size": 10, "axes.titlesize": 10, "axes.labelsize": 10,
         "xtick.labelsize": SMALL, "ytick.labelsize": SMALL, "legend.fontsize": SMALL}


def _plt():
    from dirtcone.plotting import figures

    plt = figures()   # (no pyplot: the backend is left alone)

    return plt


def _styled(func):
    """Draw ``func``'s figure inside ``rc_context(STYLE)``."""
    import functools

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        with _plt().rc_context(STYLE):
            return func(*args, **kwargs)

    return wrapper


def lowering_cm(z_ice_m, *, convention: str = "lowering") -> np.ndarray:
    """The ice lowering [cm, positive down] from a file's ``z_ice_m`` [m]:

    - ``"lowering"``: already the lowering since the start (every file dirtcone writes:
      tracks.csv, ablation files, cones.csv, cones_summary.json, melt_fit.json);
    - ``"level"``: an ice-surface level, up positive (old files): the lowering is the drop
      from the first finite value.
    """
    z = np.asarray(z_ice_m, dtype=float)
    if convention == "lowering":
        return 100.0 * z
    finite = z[np.isfinite(z)]
    z0 = finite[0] if finite.size else 0.0
    return 100.0 * (z0 - z)


# ----------------------------------------------------------------------------- crops

def pick_frames(tracks_cone) -> dict[str, int]:
    """Rows (positions in ``tracks_cone``, one cone's rows of tracks.csv in time order)
    to show: the first, middle and last frame with H, and the one of lowest quality."""
    ok = np.flatnonzero(np.isfinite(tracks_cone["H_m"].to_numpy(dtype=float)))
    if ok.size == 0:
        return {}
    chosen = {"first": int(ok[0]), "middle": int(ok[ok.size // 2]), "last": int(ok[-1])}
    q = tracks_cone["quality"].to_numpy(dtype=float)[ok]
    worst = int(ok[int(np.nanargmin(q))]) if np.isfinite(q).any() else None
    if worst is not None:
        same = [k for k, v in chosen.items() if v == worst]
        if same:        # one frame is both: say so rather than draw it twice
            chosen = {(f"{k} = worst" if k == same[0] else k): v for k, v in chosen.items()}
        else:
            chosen["worst"] = worst
    return chosen


@_styled
def silhouette_outline(img_bgr: np.ndarray, pts: dict) -> np.ndarray | None:
    """The pile's outline [frame px] as the tracker's silhouette measurement
    (:func:`~dirtcone.timelapse.apex.measure_silhouette`) finds it around the tracked
    points ``pts`` (top, left_base, right_base [frame px]) in a BGR frame, closed; None
    when no clean silhouette is found there (the window leaves the frame, or a flag)."""
    import cv2

    from dirtcone.timelapse.apex import SilhouetteOptions, measure_silhouette, window_box

    options = SilhouetteOptions()
    x0, y0, w, h = window_box(pts["top"], pts["left_base"], pts["right_base"], options)
    if x0 < 0 or y0 < 0 or x0 + w > img_bgr.shape[1] or y0 + h > img_bgr.shape[0]:
        return None
    grey = cv2.cvtColor(img_bgr[y0:y0 + h, x0:x0 + w], cv2.COLOR_BGR2GRAY)
    local = [(pts[p][0] - x0, pts[p][1] - y0) for p in ("top", "left_base", "right_base")]
    sil = measure_silhouette(grey.astype(np.float32), *local, options)
    if not sil.ok or len(sil.outline_px) < 3:
        return None
    xy = np.asarray(sil.outline_px, float) + np.array([x0, y0], float)
    return np.vstack([xy, xy[:1]])


def crop_strips(tracks, picks, frames_dir: Path, *, zone: str = "UTC", min_half_px=40,
                display_px: int = 210):
    """Per cone a row of crops at native resolution (enlarged by whole pixels, never
    resampled) of the first, middle, last and lowest-quality frame, with the three tracked
    points (in the frame's own pixels, from picks_export.csv) and the pile's silhouette
    outline where the silhouette is clean there (:func:`silhouette_outline`; else a dashed
    line from the top to the base points).
    ``tracks``, ``picks``: DataFrames of tracks.csv and picks_export.csv. None when no cone
    has a value."""
    import zoneinfo

    import cv2
    import pandas as pd
    from matplotlib.lines import Line2D

    plt = _plt()
    tz = zoneinfo.ZoneInfo(zone)
    cones = list(dict.fromkeys(tracks["cone"]))
    plans = {}
    for cone in cones:
        rows = tracks[tracks["cone"] == cone].reset_index(drop=True)
        chosen = pick_frames(rows)
        if chosen:
            plans[cone] = (rows, chosen)
    if not plans:
        return None
    n_cols = max(len(c) for _, c in plans.values())
    cell_in = display_px / 100
    fig, axes = plt.subplots(len(plans), n_cols, figsize=(cell_in * n_cols,
                                                          cell_in * len(plans) * 1.12 + 0.5),
                             squeeze=False, dpi=100)
    pk = picks.set_index(["frame", "cone", "point"]) if len(picks) else None
    drew_outline = drew_flanks = False
    for r, (cone, (rows, chosen)) in enumerate(plans.items()):
        for c in range(n_cols):
            axes[r, c].set_axis_off()
        for c, (label, i) in enumerate(chosen.items()):
            ax = axes[r, c]
            row = rows.iloc[i]
            pts = {}
            for p, (xc, yc) in (("top", ("top_x_px", "top_y_px")),
                                ("left_base", ("left_x_px", "left_y_px")),
                                ("right_base", ("right_x_px", "right_y_px"))):
                key = (row["frame"], cone, p)
                if pk is not None and key in pk.index:
                    v = pk.loc[key]
                    pts[p] = (float(v["x_px"]), float(v["y_px"]))
                else:
                    pts[p] = (float(row[xc]), float(row[yc]))
            img = cv2.imread(str(frames_dir / row["frame"]), cv2.IMREAD_COLOR)
            if img is None or not all(np.isfinite(v).all() for v in pts.values()):
                ax.text(0.5, 0.5, f"{row['frame']}\nnot readable", ha="center",
                        transform=ax.transAxes, fontsize=SMALL)
                continue
            xs = np.array([v[0] for v in pts.values()])
            ys = np.array([v[1] for v in pts.values()])
            half = max(min_half_px, 1.2 * (xs.max() - xs.min()), 1.8 * (ys.max() - ys.min()))
            cx, cy = xs.mean(), ys.mean()
            x0, x1 = int(max(0, cx - half)), int(min(img.shape[1], cx + half))
            y0, y1 = int(max(0, cy - half)), int(min(img.shape[0], cy + half))
            crop = img[y0:y1, x0:x1, ::-1]
            ax.set_axis_on()
            ax.imshow(crop, interpolation="nearest",
                      extent=(x0 - 0.5, x1 - 0.5, y1 - 0.5, y0 - 0.5))
            outline = silhouette_outline(img, pts)
            if outline is not None:
                drew_outline = True
                ax.plot(outline[:, 0], outline[:, 1], "-", color="white", lw=0.9, alpha=0.9)
            else:
                drew_flanks = True
                ax.plot([pts["left_base"][0], pts["top"][0], pts["right_base"][0]],
                        [pts["left_base"][1], pts["top"][1], pts["right_base"][1]], "--",
                        color="white", lw=0.8, alpha=0.8)
            for p, (x, y) in pts.items():
                ax.plot(x, y, "+", color=POINT_COLOURS[p], ms=11, mew=1.8)
            t = pd.Timestamp(row["time"])
            t = (t.tz_localize("UTC") if t.tzinfo is None else t).tz_convert(tz)
            ax.set_title(f"{label}: {t:%d %b %H:%M}\nH {100 * float(row['H_m']):.1f} cm, "
                         f"quality {float(row['quality']):.2f}", fontsize=SMALL)
            ax.set_xticks([])
            ax.set_yticks([])
            if c == 0:
                ax.set_ylabel(cone, fontsize=11, fontweight="bold")
    handles = [Line2D([], [], ls="none", marker="+", ms=10, mew=2, color=col,
                      label=POINT_LABELS[k]) for k, col in POINT_COLOURS.items()]
    if drew_outline:
        handles.append(Line2D([], [], color="0.4", lw=1, label="silhouette outline"))
    if drew_flanks:
        handles.append(Line2D([], [], color="0.4", lw=1, ls="--",
                              label="top to base (no clean silhouette)"))
    fig.legend(handles=handles, loc="lower center", ncols=len(handles), frameon=False)
    fig.subplots_adjust(left=0.04, right=0.99, top=0.93, bottom=0.5 / (
        cell_in * len(plans) * 1.12 + 0.5) + 0.02, wspace=0.05, hspace=0.3)
    return fig


# ----------------------------------------------------------------------------- cones

@_styled
def cones_figure(cones: dict, curves, *, truth_curves: dict | None = None, lab: bool = False):
    """Per cone (one row each): H against the lowering with the model, its band, the truth
    (synthetic sites), and the residuals H - model below; the right column H against time
    with the model evaluated at each observation's lowering."""
    plt = _plt()
    names = list(cones)
    n = len(names)
    fig, axes = plt.subplots(2 * n, 2, figsize=(9, 3.6 * n), squeeze=False,
                             gridspec_kw={"height_ratios": [3, 1.2] * n},
                             constrained_layout=True)
    for i in range(n):
        for col in (0, 1):
            axes[2 * i, col].sharex(axes[2 * i + 1, col])
            axes[2 * i, col].tick_params(labelbottom=False)
    for i, name in enumerate(names):
        c = cones[name]
        ax, axr = axes[2 * i, 0], axes[2 * i + 1, 0]
        axt, axtr = axes[2 * i, 1], axes[2 * i + 1, 1]
        d = curves[curves["cone"] == name] if "cone" in curves.columns else curves
        zc = lowering_cm(d["z_ice_m"], convention="lowering")
        Hc = 100 * d["H_m"].to_numpy(dtype=float)
        if "H_lower_m" in d.columns and d["H_lower_m"].notna().any():
            ax.fill_between(zc, 100 * d["H_lower_m"], 100 * d["H_upper_m"], color="C0",
                            alpha=0.2, lw=0, label="model 16-84 % band")
        obs = c.get("observed", {})
        z_obs = lowering_cm(obs.get("z_ice_m") or [], convention="lowering")
        H_obs = 100 * np.asarray(obs.get("H_m") or [], dtype=float)
        if z_obs.size:
            ax.plot(z_obs, H_obs, ".", color="0.25", ms=3,
                    label="measured" if lab else "tracked")
        ax.plot(zc, Hc, "C0-", lw=1.6, label="model")
        if truth_curves and name in truth_curves:
            tz, tH = truth_curves[name]
            ax.plot(tz, tH, "--", color="C3", lw=1.2, label="truth")
        fit = c.get("fit") or {}
        title = name
        if fit:
            title += f": {fit['name']} = {fit['value']:.3g} ± {fit.get('stderr') or 0:.2g}"
        ax.set_title(title)
        ax.set_ylabel("H (cm)")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left" if i == 0 else "lower right", fontsize=SMALL - 1,
                  framealpha=0.7)
        if z_obs.size:
            ax.set_xlim(0, max(zc.max() if zc.size else 0, z_obs.max()) * 1.02)
            model_at = np.interp(z_obs, zc, Hc)
            resid = H_obs - model_at
            axr.plot(z_obs, resid * 10, ".", color="C3", ms=3)
            axr.axhline(0, color="0.5", lw=0.8)
            rms = float(np.sqrt(np.mean(resid ** 2))) * 10
            axr.set_ylabel("H - model\n(mm)")
            axr.set_title(f"residual RMS {rms:.1f} mm", fontsize=SMALL, loc="left")
            axr.set_xlim(ax.get_xlim())
        axr.set_xlabel("ice lowering since the first frame (cm)")
        axr.grid(alpha=0.3)
        # against time
        times = obs.get("time_utc")
        if times and z_obs.size:
            t = np.asarray(times, dtype="datetime64[s]")
            axt.plot(t, H_obs, ".", color="0.25", ms=3, label="tracked")
            axt.plot(t, np.interp(z_obs, zc, Hc), "C0-", lw=1.2,
                     label="model at the lowering")
            axt.legend(loc="upper left", fontsize=SMALL - 1, framealpha=0.7)
            axtr.plot(t, (H_obs - np.interp(z_obs, zc, Hc)) * 10, ".", color="C3", ms=3)
            axtr.axhline(0, color="0.5", lw=0.8)
            axtr.set_ylabel("H - model\n(mm)")
            axt.set_title(f"{name}: H in time")
            axtr.set_xlabel("time (UTC)")
            axt.grid(alpha=0.3)
            axtr.grid(alpha=0.3)
            axtr.tick_params(axis="x", labelrotation=30)
            import matplotlib.dates as mdates

            axtr.xaxis.set_major_formatter(mdates.DateFormatter("%d %b"))
        else:
            axt.set_axis_off()
            axtr.set_axis_off()
    return fig


@_styled
def melt_figure(times, lowering_obs_cm, fits_cm: dict, chosen: str):
    """The observed lowering with the chosen model (top), and every candidate's residual
    (observed - model) below, so that the candidates can be told apart."""
    plt = _plt()
    fig, (ax, axr) = plt.subplots(2, 1, figsize=(9, 5.4), sharex=True,
                                  gridspec_kw={"height_ratios": [2, 1.3]},
                                  constrained_layout=True)
    t = np.asarray(times)
    ax.plot(t, fits_cm[chosen], "-", color="C0", lw=1.5, label=f"{chosen} (chosen)",
            zorder=1)
    ax.plot(t, lowering_obs_cm, ".", color="0.15", ms=3.5, label="observed", zorder=2)
    ax.set_ylabel("ice lowering (cm)")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left")
    for i, (name, fit) in enumerate(fits_cm.items()):
        resid_mm = 10 * (np.asarray(lowering_obs_cm) - np.asarray(fit))
        rms = float(np.sqrt(np.nanmean(resid_mm ** 2)))
        axr.plot(t, resid_mm, ".-" if name == chosen else ".", ms=2.5, lw=0.5,
                 color=f"C{i}", label=f"{name}: RMS {rms:.1f} mm", alpha=0.9)
    axr.axhline(0, color="0.5", lw=0.8)
    axr.set_ylabel("observed - model\n(mm)")
    axr.set_xlabel("time (UTC)")
    axr.grid(alpha=0.3)
    axr.legend(loc="upper left", ncols=3)
    axr.tick_params(axis="x", labelrotation=30)
    return fig


@_styled
def tracking_qc_figure(tracks):
    """Each cone's lowering minus the mean of the cones' (the QC view: a cone whose base
    drifts stands out), and H in time, per cone."""
    import pandas as pd

    plt = _plt()
    t = tracks.copy()
    t = t[t["time"].notna()]
    t["t"] = pd.to_datetime(t["time"], utc=True).dt.tz_localize(None)
    z = t.pivot_table(index="t", columns="cone", values="z_ice_m")
    H = t.pivot_table(index="t", columns="cone", values="H_m")
    if z.empty:
        return None
    low = pd.DataFrame({c: lowering_cm(z[c].to_numpy()) for c in z.columns}, index=z.index)
    mean = low.mean(axis=1)
    fig, (a1, a2, a3) = plt.subplots(3, 1, figsize=(9, 7), sharex=True,
                                     constrained_layout=True)
    a1.plot(mean.index, mean, "k-", lw=1.2, label="mean of the cones")
    a1.set_ylabel("ice lowering (cm)")
    for i, c in enumerate(low.columns):
        a2.plot(low.index, 10 * (low[c] - mean), ".-", ms=2, lw=0.5, color=f"C{i}", label=c)
        a3.plot(H.index, 100 * H[c], ".-", ms=2, lw=0.5, color=f"C{i}", label=c)
    a2.axhline(0, color="0.5", lw=0.8)
    a2.set_ylabel("cone - mean\nlowering (mm)")
    a3.set_ylabel("H (cm)")
    a3.set_xlabel("time (UTC)")
    for a in (a1, a2, a3):
        a.grid(alpha=0.3)
    a1.legend(loc="upper left")
    a2.legend(loc="lower left", bbox_to_anchor=(0, 1.0), ncols=4, frameon=False,
              borderaxespad=0.1)
    a3.tick_params(axis="x", labelrotation=30)
    return fig


@_styled
def stabilization_figure(stab):
    """Registration residual and inliers per frame; the reference marked on its own and
    flagged frames as ticks on a strip of their own (never as a residual of 0)."""
    import pandas as pd

    plt = _plt()
    s = stab[stab["time"].notna()].copy()
    s["t"] = pd.to_datetime(s["time"], utc=True).dt.tz_localize(None)
    s = s.sort_values("t")
    is_ref = s["model"].astype(str) == "reference"
    ok = (s["flag"].astype(str) == "ok") & ~is_ref
    bad = s["flag"].astype(str) != "ok"
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 4.4), sharex=True,
                                 gridspec_kw={"height_ratios": [3, 1]},
                                 constrained_layout=True)
    a1.plot(s["t"][ok], s["residual_px"][ok], ".", ms=4, color="C0",
            label="registered frames")
    if is_ref.any():
        for tr in s["t"][is_ref]:
            a1.axvline(tr, color="C2", lw=1, ls=":")
        a1.plot([], [], color="C2", ls=":", label="reference frame")
    a1.set_ylabel("RMS residual (px)")
    a1.set_ylim(bottom=0)
    a1.grid(alpha=0.3)
    a1.legend(loc="upper left", ncols=2)
    from dirtcone.pipeline.tracking_summary import frame_reason

    reasons = sorted({frame_reason(f) for f in s["flag"][bad].astype(str)})
    for k, r in enumerate(reasons):
        m = bad & (s["flag"].astype(str).map(frame_reason) == r)
        a2.plot(s["t"][m], np.full(int(m.sum()), k), "|", ms=9, mew=1.5,
                label=f"{r} ({int(m.sum())})")
    a2.set_yticks(range(len(reasons)), reasons, fontsize=SMALL - 1)
    a2.set_ylim(-0.7, max(len(reasons), 1) - 0.3)
    a2.set_title("flagged frames (not registered)", fontsize=SMALL)
    a2.set_xlabel("time (UTC)")
    a2.grid(alpha=0.3, axis="x")
    a2.tick_params(axis="x", labelrotation=30)
    return fig


def H_inf_uncertainty(params: dict, sigmas: dict) -> tuple[float | None, float | None]:
    """1-sigma of H_inf and e_t,inf [m]: each uncertain input (``sigmas``: the fitted
    parameter's error given the inputs, and the inputs' own) moved by its sigma on its
    own, the closed-form steady state recomputed, the changes added in quadrature."""
    import dataclasses

    from dirtcone.errors import DirtconeError
    from dirtcone.model.cone import ConeParameters, cone_state

    names = {f.name for f in dataclasses.fields(ConeParameters)}
    try:
        p = ConeParameters(**{k: v for k, v in params.items() if k in names})
        st = cone_state(p)
    except (DirtconeError, TypeError, ValueError):
        return None, None
    if st.H_inf_m is None:
        return None, None
    dH, de = [], []
    for k, s in sigmas.items():
        if k not in names or not s or getattr(p, k, None) is None:
            continue
        try:
            moved = cone_state(dataclasses.replace(p, **{k: getattr(p, k) + s}))
        except (DirtconeError, ValueError):
            continue
        if moved.H_inf_m is None or moved.e_t_inf_m is None:
            continue
        dH.append(moved.H_inf_m - st.H_inf_m)
        de.append(moved.e_t_inf_m - st.e_t_inf_m)
    if not dH:
        return None, None
    return math.sqrt(sum(x * x for x in dH)), math.sqrt(sum(x * x for x in de))


@_styled
def melt_ridge_figure(params: dict, correlation: dict, *, truth: dict | None = None):
    """The alpha_ice / h-coefficient ridge of the chosen melt fit: its 1- and 2-sigma
    ellipses from the fit's standard errors and correlation (melt_fit.json), with the
    truth where the site has one. The two parameters trade off along the ridge (their
    correlation is typically above 0.99 in the field), so each one's error bar alone
    overstates what is unknown about their combination. None when the fit has no
    alpha_ice or no second parameter with a standard error."""
    names = list(correlation.get("names") or [])
    other = next((n for n in ("h_eff_W_m2K", "h0_W_m2K") if n in names), None)
    if "alpha_ice" not in names or other is None:
        return None
    i, j = names.index("alpha_ice"), names.index(other)
    a, h = params.get("alpha_ice", {}), params.get(other, {})
    sa, sh = a.get("stderr"), h.get("stderr")
    if not (sa and sh and np.isfinite(sa) and np.isfinite(sh)):
        return None
    r = float(np.asarray(correlation["matrix"], dtype=float)[i, j])
    cov = np.array([[sa ** 2, r * sa * sh], [r * sa * sh, sh ** 2]])
    vals, vecs = np.linalg.eigh(cov)
    ang = np.linspace(0, 2 * np.pi, 200)
    circle = np.vstack((np.cos(ang), np.sin(ang)))
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.6, 4.2), constrained_layout=True)
    for n_sig, style in ((1, "-"), (2, "--")):
        pts = vecs @ (n_sig * np.sqrt(np.clip(vals, 0, None))[:, None] * circle)
        ax.plot(a["value"] + pts[0], h["value"] + pts[1], style, color="C0", lw=1.2,
                label=f"{n_sig}-sigma")
    ax.plot(a["value"], h["value"], "o", color="C0", ms=5, label="fitted")
    if truth and truth.get("alpha_ice") is not None and truth.get(other) is not None:
        ax.plot(truth["alpha_ice"], truth[other], "r*", ms=11, label="truth")
    ax.set_xlabel("alpha_ice")
    ax.set_ylabel(other.replace("_W_m2K", " (W m-2 K-1)"))
    ax.set_title(f"correlation {r:+.3f}", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return fig
