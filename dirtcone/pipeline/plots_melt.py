"""Figures of the melt fit and of the debris-covered melt ratio (matplotlib, Agg)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from dirtcone.io import check_plot_path, plot_formats, save_figure
from dirtcone.model.insulation import critical_thickness_m, vt0_over_vice_solar

__all__ = ["check_plot_path", "plot_formats", "plot_melt_fit", "plot_melt_ratio"]


def plot_melt_fit(data: dict, path: str | os.PathLike, *, title: str = "") -> Path:
    """Observed z_ice(t) with each candidate model's fit, and the chosen fit's residuals.

    ``data``: ``times`` (datetime64), ``z_obs`` [m], ``fits`` (model name -> fitted z [m]),
    ``chosen`` (a name in ``fits``).
    """
    from dirtcone.plotting import figures

    plt = figures()   # (no pyplot: the backend is left alone)

    times = np.asarray(data["times"])
    fig, (ax, axr) = plt.subplots(2, 1, figsize=(8, 6), sharex=True,
                                  gridspec_kw={"height_ratios": [3, 1]})
    ax.plot(times, data["z_obs"], ".", color="0.3", ms=3, label="observed")
    for name, fitted in data["fits"].items():
        lw = 2.0 if name == data["chosen"] else 1.0
        ax.plot(times, fitted, lw=lw, label=name + (" (chosen)" if name == data["chosen"]
                                                     else ""))
    ax.set_ylabel("z_ice: lowering [m]")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(title)
    resid = np.asarray(data["z_obs"]) - np.asarray(data["fits"][data["chosen"]])
    axr.plot(times, resid * 1e3, ".", ms=3, color="C3")
    axr.axhline(0.0, color="0.5", lw=0.8)
    axr.set_ylabel("residual [mm]")
    fig.autofmt_xdate()
    fig.tight_layout()
    return save_figure(fig, path, dpi=120)


def melt_ratio_curve(e_m, *, delta_m: float, alpha_dirt: float, alpha_ice: float,
                     phi_tilde: float) -> np.ndarray:
    """<v_t0/v_ice>(e), Eq. (7): insulation times albedo correction. [-]"""
    return vt0_over_vice_solar(np.asarray(e_m, float), delta_m, alpha_dirt, alpha_ice,
                               phi_tilde)


def plot_melt_ratio(path: str | os.PathLike, *, delta_m: float = 4.9e-2,
                    alpha_dirt: float | tuple[float, ...] = (0.15, 0.20, 0.25),
                    alpha_ice: float = 0.32, phi_tilde: float = 2.4,
                    e_max_m: float | None = None) -> Path:
    """The debris-covered melt ratio <v_t0/v_ice> against thickness, Eq. (7).

    One curve per ``alpha_dirt``; the line ratio = 1 separates enhanced melt (thin, dark
    debris: no cone) from insulation, and each curve's critical thickness is marked.
    Defaults are the paper's field values (delta = 4.9 cm, alpha_ice = 0.32,
    <Phi~> = 2.4, alpha_dirt = 0.20 +- 0.05).
    """
    from dirtcone.plotting import figures

    plt = figures()   # (no pyplot: the backend is left alone)

    alphas = (alpha_dirt,) if np.isscalar(alpha_dirt) else tuple(alpha_dirt)
    e_max = e_max_m or 5.0 * delta_m
    e = np.linspace(0.0, e_max, 400)
    fig, ax = plt.subplots(figsize=(6, 4))
    for a in alphas:
        ratio = melt_ratio_curve(e, delta_m=delta_m, alpha_dirt=a, alpha_ice=alpha_ice,
                                 phi_tilde=phi_tilde)
        line, = ax.plot(e * 100, ratio, label=f"alpha_dirt = {a:.2f}")
        e_c = float(critical_thickness_m(delta_m, a, alpha_ice, phi_tilde))
        if e_c > 0:
            ax.plot([e_c * 100], [1.0], "o", color=line.get_color())
    ax.axhline(1.0, color="0.5", lw=0.8, ls="--")
    ax.set_xlabel("debris thickness e [cm]")
    ax.set_ylabel("<v_t0 / v_ice>")
    ax.set_title(f"Eq. (7): delta = {delta_m * 100:.1f} cm, alpha_ice = {alpha_ice}, "
                 f"<Phi~> = {phi_tilde}", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path, dpi=120)
