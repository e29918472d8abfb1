"""The ``dirtcone fit-cone`` job: fit the cone model's adjustable parameter to observations.

Observations are a CSV with the columns ``z_ice_m,H_m`` and, optionally, ``h_m,e_t_m``
(the lab's and simulations' e_t(h), as in the paper's Figs. 6-7) and ``H_sigma_m,
z_ice_sigma_m`` (1-sigma per row: the fit then weighs each point, errors in both variables;
:func:`dirtcone.model.fitting.fit_parameter`). The result JSON holds
the fitted parameter with its standard error, the RMSE, warnings, the cone summary at the
fitted value, and provenance; the figure overlays the fitted model on the data.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from dirtcone.config import to_mapping
from dirtcone.errors import InputDataError, InputNotFoundError
from dirtcone.io import OutputSet, check_output_path, check_plot_path, write_json
from dirtcone.model.analysis import ConeObservations, ConeSpec, analyse_cone
from dirtcone.model.fitting import ParameterFit
from dirtcone.provenance import provenance

REQUIRED = ("z_ice_m", "H_m")
#: optional 1-sigma per observation (as in tracks.csv): they weigh the fit
SIGMA_COLUMNS = ("H_sigma_m", "z_ice_sigma_m")


def read_cone_observations(path: str | os.PathLike) -> dict[str, np.ndarray | None]:
    """Read ``z_ice_m,H_m[,h_m,e_t_m]``; errors name the file, line and column."""
    import pandas as pd

    path = Path(path)
    if not path.is_file():
        raise InputNotFoundError("observation file", path)
    try:
        df = pd.read_csv(path, comment="#", skipinitialspace=True)
    except pd.errors.EmptyDataError:
        raise InputDataError("the file is empty; it needs a header line z_ice_m,H_m and "
                             "data rows", path=path) from None
    for col in REQUIRED:
        if col not in df.columns:
            raise InputDataError(f"missing column {col!r} (found: {', '.join(df.columns)}); "
                                 f"the file needs z_ice_m,H_m[,h_m,e_t_m]", path=path,
                                 column=col)
    out: dict[str, np.ndarray | None] = {}
    for col in ("z_ice_m", "H_m", "h_m", "e_t_m", *SIGMA_COLUMNS):
        if col not in df.columns:
            out[col] = None
            continue
        values = pd.to_numeric(df[col], errors="coerce")
        bad = values.isna() & df[col].notna()
        if bad.any():
            i = int(np.flatnonzero(bad.to_numpy())[0])
            raise InputDataError(f"cannot read {df[col].iloc[i]!r} as a number", path=path,
                                 line=_line_of_row(path, i), column=col)
        out[col] = values.to_numpy(dtype=float)
    if len(df) < 2:
        raise InputDataError("at least two observations are needed", path=path)
    if (out["h_m"] is None) != (out["e_t_m"] is None):
        raise InputDataError("give both h_m and e_t_m, or neither", path=path)
    return out


def _line_of_row(path: Path, row: int) -> int:
    """1-based line number of data row ``row`` (after comments and the header)."""
    n_data = -1
    with open(path, encoding="utf-8", errors="replace") as fh:
        for lineno, line in enumerate(fh, start=1):
            if not line.strip() or line.lstrip().startswith("#"):
                continue
            if n_data == row:
                return lineno
            n_data += 1
    return -1


def run_fit_job(entry: ConeSpec, observations: str | os.PathLike, name: str,
                out_json: str | os.PathLike, *, plot_png: str | os.PathLike | None = None,
                bounds: tuple[float, float] | None = None,
                command: str | None = None, inputs=()) -> ParameterFit:
    check_output_path(out_json)
    if plot_png is not None:
        check_plot_path(plot_png)
    obs = read_cone_observations(observations)
    analysis = analyse_cone(entry.params(), name=entry.name, obs=ConeObservations(**obs),
                            fit=name, fit_bounds=bounds, n_points=entry.n_points,
                            band_samples=0)
    fit, curve = analysis.fit, analysis.curve
    doc = {"fit": fit.as_dict(), "cone": curve.summary(), "params": to_mapping(fit.params),
           "provenance": provenance(config=to_mapping(entry), command=command,
                                    inputs=[*inputs, observations])}
    with OutputSet() as outputs:
        write_json(outputs.path(out_json), doc)
        if plot_png is not None:
            _plot_fit(obs, curve, fit, outputs.path(plot_png))
    return fit


def _plot_fit(obs, curve, fit, path):
    from dirtcone.plotting import figures

    plt = figures()   # (no pyplot: the backend is left alone)

    with_e = obs["h_m"] is not None
    fig, axes = plt.subplots(1, 2 if with_e else 1, figsize=(10 if with_e else 5.5, 4.2),
                             constrained_layout=True, squeeze=False)
    ax = axes[0, 0]
    ax.plot(obs["z_ice_m"], obs["H_m"], "k.", label="observed")
    ax.plot(curve.z_ice_m, curve.H_m, "C0-",
            label=f"model, {fit.name} = {fit.value:.4g} ± {fit.stderr:.2g}")
    ax.set(xlabel="$z_{ice}$ (m)", ylabel="H (m)", title=f"fit of {fit.name}: "
           f"RMSE {fit.rmse_m * 100:.2g} cm")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    if with_e:
        ax2 = axes[0, 1]
        ax2.plot(obs["h_m"], obs["e_t_m"], "k.", label="observed")
        ax2.plot(curve.h_m, curve.e_t_m, "C0-", label="model")
        ax2.set(xlabel="h (m)", ylabel="$e_t$ (m)")
        ax2.grid(alpha=0.3)
    try:
        fig.savefig(path, dpi=120)
    finally:
        plt.close(fig)
