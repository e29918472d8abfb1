"""The ``dirtcone cone`` job: cone parameters in (TOML or arguments), curves out.

Outputs (written together, atomically):

- CSV with the columns ``z_ice_m,h_m,e_t_m,H_m,regime`` (then a ``cone`` column when the
  file describes several cones, and ``H_lower_m,H_upper_m`` when uncertainties are given
  and a band is computed);
- summary JSON with ``h1_m, z1_m, vt0_over_vice, e_t_inf_m, H_inf_m, z95_m, outcome, note``
  (per cone under ``"cones"`` for several), the resolved parameters and provenance;
- a PNG figure: H(z_ice) with the band and e_t(h), one colour per cone.

The files are written as a set (:class:`~dirtcone.io.OutputSet`): every path is checked
before anything is computed, and either all of them appear or none is touched.

Parameter files: a ``[cone]`` table (one cone) or ``[[cones]]`` entries (several, each with
a ``name``), with defaults for every cone in ``[model]``. Keys are the fields of
:class:`~dirtcone.model.cone.ConeParameters` (``geometry, e_t0_m, theta_deg, A, delta_m,
R0_m, theta0_deg, V0_m3, alpha_ice, alpha_dirt, phi_tilde, f``) plus ``zmax_m`` and
``n_points``; a ``sigma`` sub-table gives 1-sigma uncertainties for the band.
"""

from __future__ import annotations

import csv
import dataclasses
import logging
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

import numpy as np

from dirtcone.config import from_mapping, load_toml, require, to_mapping
from dirtcone.errors import ConfigError, DirtconeError
from dirtcone.io import OutputSet, check_output_path, check_plot_path, write_json
from dirtcone.model.cone import ConeCurve, ConeParameters, cone_curve
from dirtcone.model.fitting import PredictionBand, prediction_band
from dirtcone.provenance import provenance

log = logging.getLogger(__name__)

CSV_COLUMNS = ("z_ice_m", "h_m", "e_t_m", "H_m", "regime")
#: Largest number of points of a curve (the exact solution is vectorised over them).
MAX_POINTS = 1_000_000
SUMMARY_KEYS = ("h1_m", "z1_m", "vt0_over_vice", "e_t_inf_m", "H_inf_m", "z95_m")


@dataclass(frozen=True)
class ConeEntry:
    """One cone of a parameter file (the TOML keys, validated)."""

    geometry: str
    e_t0_m: float
    theta_deg: float
    A: float
    delta_m: float
    name: str = "cone"
    R0_m: float | None = None
    theta0_deg: float | None = None
    V0_m3: float | None = None
    alpha_ice: float | None = None
    alpha_dirt: float | None = None
    phi_tilde: float | None = None
    f: float = 1.0
    zmax_m: float | None = None
    n_points: int = 401
    sigma: Mapping[str, float] = field(default_factory=lambda: MappingProxyType({}))

    def __post_init__(self):
        require(2 <= self.n_points <= MAX_POINTS, "n_points",
                f"must lie between 2 and {MAX_POINTS}, got {self.n_points}")
        if self.zmax_m is not None:
            require(self.zmax_m > 0, "zmax_m", f"must be positive, got {self.zmax_m}")
        params = {f.name for f in dataclasses.fields(ConeParameters)}
        for key, value in self.sigma.items():
            require(key in params, f"sigma.{key}", f"not a cone parameter (one of "
                                                    f"{', '.join(sorted(params))})")
            require(value >= 0, f"sigma.{key}", f"must be >= 0, got {value}")
        self.params()  # validate the physics parameters now, naming the key

    def params(self) -> ConeParameters:
        names = {f.name for f in dataclasses.fields(ConeParameters)}
        return ConeParameters(**{k: getattr(self, k) for k in names})


def load_cone_file(path: str | os.PathLike, overrides: Mapping | None = None, *,
                   melt_fit: Mapping | None = None) -> list[ConeEntry]:
    """Read a cone parameter file, or a site file's cones (:func:`site_cone_entries`, with
    ``melt_fit``); ``overrides`` (from the command line) win over it."""
    path = Path(path)
    data = load_toml(path)
    if is_site_file(data):
        return site_cone_entries(path, data, overrides, melt_fit)
    unknown = set(data) - {"model", "cone", "cones"}
    if unknown:
        from dirtcone.config import nearest_key
        key = sorted(unknown)[0]
        hint = nearest_key(key, ["model", "cone", "cones"])
        raise ConfigError(f"{path}: unknown table [{key}]"
                          + (f"; did you mean [{hint}]?" if hint else "")
                          + " (valid: [model], [cone], [[cones]])")
    defaults = dict(data.get("model", {}))
    if "cone" in data and "cones" in data:
        raise ConfigError(f"{path}: give either [cone] or [[cones]], not both")
    tables = [data["cone"]] if "cone" in data else list(data.get("cones", [{}]))
    if not tables:
        raise ConfigError(f"{path}: [[cones]] is empty")
    entries = []
    for i, table in enumerate(tables):
        merged = {**defaults, **table, **(overrides or {})}
        if "sigma" in defaults and "sigma" in table:
            merged["sigma"] = {**defaults["sigma"], **table["sigma"]}
        where = f"{path} [cone]" if "cone" in data else f"{path} [[cones]] #{i + 1}"
        entries.append(from_mapping(ConeEntry, merged, where=where))
    names = [e.name for e in entries]
    if len(set(names)) != len(names):
        raise ConfigError(f"{path}: cone names must be unique, got {names}")
    return entries


#: tables that only a site file has (``dirtcone run``'s schema, docs/pipeline.md)
SITE_TABLES = ("camera", "site", "weather", "lab", "melt", "simulation", "report")


def is_site_file(data: Mapping) -> bool:
    """Whether a parsed TOML file is a site file (its piles in ``[cones.model]``) rather
    than a cone parameter file (``[cone]`` or ``[[cones]]`` with the keys at the top)."""
    cones = data.get("cones", [])
    return any(t in data for t in SITE_TABLES) or (
        isinstance(cones, list) and any(isinstance(c, Mapping) and "model" in c
                                        for c in cones))


def melt_fit_knowns(fit: Mapping, lambda_W_mK: float | None) -> dict[str, float]:
    """alpha_ice, <Phi~> and delta = lambda/h_eff from a ``fit-melt`` result (its JSON)."""
    known = {}
    alpha = fit.get("params", {}).get("alpha_ice")
    if alpha is not None:
        known["alpha_ice"] = alpha["value"]
    elif fit.get("effective_albedo") is not None:
        a = fit["effective_albedo"]
        known["alpha_ice"] = a["value"] if isinstance(a, Mapping) else a
    if fit.get("phi_tilde_mean") is not None:
        known["phi_tilde"] = fit["phi_tilde_mean"]
    h = (fit.get("h_eff_mean_W_m2K") or {}).get("value")
    if lambda_W_mK is not None and h:
        known["delta_m"] = lambda_W_mK / h
    return known


def site_cone_entries(path: Path, data: Mapping, overrides: Mapping | None = None,
                      melt_fit: Mapping | None = None) -> list[ConeEntry]:
    """The cones of a site file as cone-model entries: each ``[[cones]]``'s
    ``[cones.model]`` over the site's ``[model]``, then ``melt_fit`` (a fit-melt result:
    alpha_ice, <Phi~>, delta = lambda/h_eff), then ``overrides``."""
    model = dict(data.get("model", {}))
    names = {f.name for f in dataclasses.fields(ConeEntry)}
    defaults = {k: v for k, v in model.items() if k in names and k != "sigma"}
    known = melt_fit_knowns(melt_fit, model.get("lambda_W_mK")) if melt_fit else {}
    cones = [c for c in data.get("cones", []) if isinstance(c, Mapping) and "model" in c]
    if not cones:
        raise ConfigError(f"{path}: a site file, but no [[cones]] has a [cones.model] table "
                          f"with its initial pile (e_t0_m and V0_m3 or R0_m)")
    entries = []
    for i, cone in enumerate(cones):
        table = {k: v for k, v in cone["model"].items() if k != "sigma"}
        merged = {**defaults, **known, **table, "name": cone.get("name", f"cone-{i + 1}"),
                  **(overrides or {})}
        merged["sigma"] = {**model.get("sigma", {}), **cone["model"].get("sigma", {})}
        if merged.get("delta_m") is None:
            raise ConfigError(
                f"{path} [[cones]] {merged['name']!r}: the cone model needs delta_m; the site "
                f"file gives "
                + (f"lambda_W_mK = {model['lambda_W_mK']}, and delta = lambda/h_eff needs the "
                   f"melt fit's h_eff: add --melt-fit FIT.json (dirtcone fit-melt's output) "
                   if model.get("lambda_W_mK") else "none in [model]: ")
                + "or --delta M")
        where = f"{path} [[cones]] {merged['name']!r} [cones.model]"
        entries.append(from_mapping(ConeEntry, merged, where=where))
    return entries


def entry_from_mapping(values: Mapping, where: str = "command line") -> ConeEntry:
    """A ConeEntry from plain values (the command line's options)."""
    return from_mapping(ConeEntry, {k: v for k, v in values.items() if v is not None},
                        where=where)


@dataclass(frozen=True)
class ConeResult:
    name: str
    curve: ConeCurve
    band: PredictionBand | None


def compute_cones(entries: Sequence[ConeEntry], *, band_samples: int = 400,
                  seed: int = 0, progress: bool = False) -> list[ConeResult]:
    """Curves (and bands, where uncertainties are given) for each cone (``progress``: a
    bar on stderr, one step per cone)."""
    results = []
    if progress:
        from tqdm import tqdm

        entries = tqdm(entries, desc="cones", unit="cone", leave=False)
    for entry in entries:
        p = entry.params()
        curve = cone_curve(p, zmax_m=entry.zmax_m, n_points=entry.n_points)
        band = None
        if entry.sigma and any(v > 0 for v in entry.sigma.values()):
            sig = {k: v for k, v in entry.sigma.items() if v > 0}
            band = prediction_band(p, curve.z_ice_m, sig, n_samples=band_samples, seed=seed)
        log.debug("%s: %s", entry.name, curve.state.note)
        results.append(ConeResult(entry.name, curve, band))
    return results


def write_curves_csv(results: Sequence[ConeResult], path: str | os.PathLike, *,
                     header_lines: Sequence[str] = (), cone_column: bool | None = None
                     ) -> None:
    """Write the curves to ``path`` atomically (a temporary file renamed when complete).

    ``header_lines``: ``# ...`` provenance lines written first; ``cone_column``: always
    (True) or never (False) a ``cone`` column (None: only for several cones)."""
    from dirtcone.io import atomic_write

    multi = len(results) > 1 if cone_column is None else cone_column
    with_band = any(r.band is not None for r in results)
    header = list(CSV_COLUMNS) + (["cone"] if multi else [])
    if with_band:
        header += ["H_lower_m", "H_upper_m"]
    with atomic_write(path, newline="", encoding="utf-8") as fh:
        for line in header_lines:
            fh.write(line.rstrip("\n") + "\n")
        w = csv.writer(fh)
        w.writerow(header)
        for r in results:
            c = r.curve
            for i in range(c.z_ice_m.size):
                row = [_fmt(c.z_ice_m[i]), _fmt(c.h_m[i]), _fmt(c.e_t_m[i]), _fmt(c.H_m[i]),
                       c.regime[i]] + ([r.name] if multi else [])
                if with_band:
                    row += ([_fmt(r.band.H_lower_m[i]), _fmt(r.band.H_upper_m[i])]
                            if r.band is not None else ["", ""])
                w.writerow(row)


def _fmt(x: float) -> str:
    return f"{float(x):.10g}"


def summary_of(result: ConeResult) -> dict:
    s = result.curve.summary()
    s["params"] = to_mapping(result.curve.params)
    s["V0_m3"] = result.curve.state.V0_m3
    p = result.curve.params
    if p.V0_m3 is not None and p.R0_m is not None and p.theta0_deg is not None:
        from dirtcone.model.geometry import initial_volume
        try:
            v_geom = float(initial_volume(p.geometry, p.R0_m, p.e_t0_m,
                                          np.radians(p.theta0_deg)))
        except DirtconeError:
            v_geom = None
        s["V0_from_geometry_m3"] = v_geom
        if v_geom is not None and abs(v_geom / p.V0_m3 - 1) > 0.05:
            s["note"] += (f"; V0_m3 = {p.V0_m3:.4g} was given and used, while R0, e_t0 and "
                          f"theta0 give {v_geom:.4g} (Eq. 16/17)")
    if result.band is not None:
        s["band"] = {"method": result.band.method, "n_samples": result.band.n_samples,
                     "n_rejected": result.band.n_rejected,
                     "quantiles": list(result.band.quantiles),
                     "H_at_zmax_lower_m": float(result.band.H_lower_m[-1]),
                     "H_at_zmax_upper_m": float(result.band.H_upper_m[-1])}
    return s


def run_cone_job(entries: Sequence[ConeEntry], out_csv: str | os.PathLike, *,
                 summary_json: str | os.PathLike | None = None,
                 plot_png: str | os.PathLike | None = None, inputs: Sequence = (),
                 command: str | None = None, seed: int = 0,
                 progress: bool = False) -> list[ConeResult]:
    """Compute every cone and write the CSV, the summary JSON and the figure (as a set)."""
    check_output_path(out_csv)
    if summary_json is not None:
        check_output_path(summary_json)
    if plot_png is not None:
        check_plot_path(plot_png)
    results = compute_cones(entries, seed=seed, progress=progress)
    prov = provenance(config=[to_mapping(e) for e in entries], inputs=inputs,
                      seeds={"band": seed}, command=command)
    with OutputSet() as outputs:
        write_curves_csv(results, outputs.path(out_csv))
        if summary_json is not None:
            if len(results) == 1:
                doc = summary_of(results[0]) | {"name": results[0].name}
            else:
                doc = {"cones": {r.name: summary_of(r) for r in results}}
            doc["provenance"] = prov
            write_json(outputs.path(summary_json), doc)
        if plot_png is not None:
            plot_cones(results, outputs.path(plot_png))
    return results


def plot_cones(results: Sequence[ConeResult], path: str | os.PathLike) -> None:
    """H(z_ice) with bands and regime markers, and e_t(h), for each cone."""
    from dirtcone.plotting import figures

    plt = figures()   # (no pyplot: the backend is left alone)

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.4), constrained_layout=True)
    for i, r in enumerate(results):
        c, st = r.curve, r.curve.state
        color = f"C{i}"
        label = f"{r.name} ({st.outcome})"
        if r.band is not None:
            ax1.fill_between(c.z_ice_m, r.band.H_lower_m, r.band.H_upper_m, color=color,
                             alpha=0.2, lw=0)
        ax1.plot(c.z_ice_m, c.H_m, color=color, label=label)
        if st.z1_m is not None and st.z1_m <= c.z_ice_m[-1]:
            ax1.plot([st.z1_m], [st.h1_m + c.params.e_t0_m], "o", color=color, ms=4)
        if st.H_inf_m is not None:
            ax1.axhline(st.H_inf_m, color=color, ls=":", lw=1)
        if st.z95_m is not None and st.z95_m <= c.z_ice_m[-1]:
            ax1.axvline(st.z95_m, color=color, ls="--", lw=0.8)
        ax2.plot(c.h_m, c.e_t_m, color=color, label=r.name)
        if st.e_t_inf_m is not None:
            ax2.axhline(st.e_t_inf_m, color=color, ls=":", lw=1)
    ax1.set(xlabel="bare-ice lowering $z_{ice}$ (m)", ylabel="cone height $H$ (m)",
            title="Cone height against ice lowering")
    ax1.text(0.99, 0.02, "dot: end of transition z1   dotted: H_inf   dashed: z95\n"
             "shading: 16-84 % band from the input uncertainties", transform=ax1.transAxes,
             ha="right", va="bottom", fontsize=7, color="0.3")
    ax2.set(xlabel="ice-cone height $h$ (m)", ylabel="top dirt thickness $e_t$ (m)",
            title="Top thickness against ice height (dotted: $e_{t,\\infty}$)")
    ax1.legend(fontsize=8)
    ax1.grid(alpha=0.3)
    ax2.grid(alpha=0.3)
    try:
        fig.savefig(path, dpi=120)
    finally:
        plt.close(fig)


def centre_flux_2d_over_1d(R0_m: float, e_t0_m: float, theta0_deg: float,
                           delta_m: float) -> float | None:
    """2D (cross-section) over 1D heat flux into the ice at the centre of a flat pile: the
    evidence for the cone model's 1D conduction (Eqs. 2, 7, 8) that the report shows; None
    when the 2D solve has no answer."""
    import math

    from dirtcone.model.dem.heat import HeatParams, solve_layer_heat

    try:
        hp = HeatParams(lambda_W_mK=delta_m * 10.0, h_eff_W_m2K=10.0, T_air_C=10.0)
        x = np.linspace(-1.5 * R0_m, 1.5 * R0_m, 601)
        top = np.clip(np.minimum(e_t0_m, (R0_m - np.abs(x)) *
                                 math.tan(math.radians(theta0_deg))), 0.0, None)
        sol = solve_layer_heat(x, np.zeros_like(x), top, hp, n_layers=24)
    except DirtconeError:
        return None
    j_1d = hp.bare_flux_W_m2 / (1.0 + e_t0_m / delta_m)
    return float(np.interp(0.0, sol.x_m, sol.j_c_W_m2) / j_1d)
