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
from typing import Any

import numpy as np

from dirtcone.config import from_mapping, load_toml, to_mapping
from dirtcone.errors import ConfigError
from dirtcone.io import OutputSet, check_output_path, check_plot_path, write_json
from dirtcone.model.analysis import (
    MAX_POINTS,  # noqa: F401 (the cone file's limit, documented here)
    ConeAnalysis,
    ConeObservations,
    ConeSpec,
    analyse_cone,
    cone_spec_from_mapping,
)
from dirtcone.provenance import provenance

log = logging.getLogger(__name__)

CSV_COLUMNS = ("z_ice_m", "h_m", "e_t_m", "H_m", "regime")
SUMMARY_KEYS = ("h1_m", "z1_m", "vt0_over_vice", "e_t_inf_m", "H_inf_m", "z95_m")


#: one cone of a parameter file: :class:`dirtcone.model.analysis.ConeSpec` (the same keys
#: in ``cones.toml`` and in a site file's ``[cones.model]``)
ConeEntry = ConeSpec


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
        where = f"{path} [cone]" if "cone" in data else f"{path} [[cones]] #{i + 1}"
        entries.append(cone_spec_from_mapping(defaults, table, where=where,
                                              overrides=overrides))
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
    """alpha_ice, <Phi~> and delta = lambda/h_eff from a ``fit-melt`` result (its JSON):
    :meth:`dirtcone.pipeline.melt_job.MeltFitRecord.known_values`."""
    from dirtcone.pipeline.melt_job import MeltFitRecord

    return MeltFitRecord(fit).known_values(lambda_W_mK)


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


#: a cone's curve and band (and fit): :class:`dirtcone.model.analysis.ConeAnalysis`
ConeResult = ConeAnalysis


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
        for key, value in entry.sigma.items():
            if value > 0 and getattr(p, key, None) is None:
                raise ConfigError(f"uncertainty given for {key!r}, which this cone's "
                                  f"parameters do not set")
        result = analyse_cone(p, name=entry.name, sigmas=entry.sigma, zmax_m=entry.zmax_m,
                              n_points=entry.n_points, band_samples=band_samples, seed=seed)
        log.debug("%s: %s", entry.name, result.curve.state.note)
        results.append(result)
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
    """A cone's summary: :meth:`dirtcone.model.analysis.ConeAnalysis.summary`."""
    return result.summary()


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


# ------------------------------------------------------------------ the site run's cones


def tracked_observations(tracks_csv: str | os.PathLike, cone: str, ablation
                         ) -> ConeObservations:
    """One tracked cone's H (tracks.csv) against the bare-ice lowering since the first
    frame of ``ablation`` (the melt fit's series, the mean over the cones), with each
    frame's 1-sigma: the row's ``H_sigma_m`` and the series' ``z_ice_sigma_m`` (where both
    are there for every frame; else the fit is unweighted)."""
    import pandas as pd

    tracks = pd.read_csv(tracks_csv, comment="#")
    z0 = float(ablation.z_ice_m[0])
    stamps = [str(t)[:19] for t in np.asarray(ablation.times, dtype="datetime64[s]")]
    lowering = dict(zip(stamps, ablation.z_ice_m - z0, strict=True))
    z_sigma = (dict(zip(stamps, ablation.z_ice_sigma_m, strict=True))
               if ablation.z_ice_sigma_m is not None else None)
    rows = tracks[(tracks["cone"] == cone) & np.isfinite(tracks["H_m"])]
    times = pd.to_datetime(rows["time"], utc=True).dt.tz_localize(None).to_numpy(
        dtype="datetime64[ns]")
    keys = [str(t)[:19] for t in np.asarray(times, dtype="datetime64[s]")]
    z = np.array([lowering.get(k, np.nan) for k in keys])
    H = rows["H_m"].to_numpy(dtype=float)
    ok = np.isfinite(z) & (z >= 0)
    sH = sz = None
    if "H_sigma_m" in rows.columns and z_sigma is not None:
        sH = pd.to_numeric(rows["H_sigma_m"], errors="coerce").to_numpy(dtype=float)[ok]
        sz = np.array([z_sigma.get(k, np.nan) for k in keys])[ok]
        if not (np.all(np.isfinite(sH) & (sH > 0)) and np.all(np.isfinite(sz))):
            sH = sz = None
    return ConeObservations(z[ok], H[ok], time_utc=[k for k, g in zip(keys, ok, strict=True)
                                                    if g], H_sigma_m=sH, z_ice_sigma_m=sz)


def fitted_cone_summary(a: ConeAnalysis) -> dict:
    """A fitted cone's record in cones_summary.json: the model's summary, the 2D/1D heat
    check of its pile, the fit, the band's sigmas and the observations."""
    from dirtcone.model.pile_heat import pile_heat_evidence

    s = a.summary()
    s["heat_2d_over_1d_centre"] = pile_heat_evidence(a.params)
    s["fit"] = None if a.fit_record is None else dict(a.fit_record)
    s["band_sigmas"] = dict(a.band_sigmas)
    if a.observed is not None:
        s["observed"] = a.observed.as_dict()
    return s


# ------------------------------------------------------------- cones_summary.json, typed


@dataclass(frozen=True)
class ConeFitRecord:
    """A cone's fitted parameter as cones_summary.json records it."""

    name: str
    value: float
    stderr: float | None = None           #: with the inputs' 1-sigma where propagated
    stderr_fit: float | None = None       #: the fit's own, given the inputs
    rmse_m: float | None = None
    stderr_inputs: Mapping[str, float] = field(default_factory=dict)
    warnings: tuple[str, ...] = ()

    @classmethod
    def from_dict(cls, d: Mapping) -> ConeFitRecord:
        return cls(d["name"], d["value"], d.get("stderr"), d.get("stderr_fit"),
                   d.get("rmse_m"), dict(d.get("stderr_inputs") or {}),
                   tuple(d.get("warnings") or ()))


@dataclass(frozen=True)
class ConeRecord:
    """One cone of cones_summary.json (:func:`fitted_cone_summary`'s record), typed."""

    name: str
    summary: Mapping[str, Any]

    @property
    def outcome(self) -> str | None:
        return self.summary.get("outcome")

    @property
    def H_inf_m(self) -> float | None:
        return self.summary.get("H_inf_m")

    @property
    def e_t_inf_m(self) -> float | None:
        return self.summary.get("e_t_inf_m")

    @property
    def params(self) -> Mapping[str, Any]:
        return self.summary.get("params", {})

    @property
    def band_sigmas(self) -> Mapping[str, float]:
        return self.summary.get("band_sigmas", {})

    @property
    def fit(self) -> ConeFitRecord | None:
        f = self.summary.get("fit")
        return ConeFitRecord.from_dict(f) if f else None

    @property
    def n_observed(self) -> int | None:
        return (self.summary.get("observed") or {}).get("n")

    @property
    def V0_m3(self) -> float | None:
        return self.summary.get("V0_m3")

    @property
    def V0_from_geometry_m3(self) -> float | None:
        return self.summary.get("V0_from_geometry_m3")

    @property
    def heat_2d_over_1d_centre(self) -> float | None:
        return self.summary.get("heat_2d_over_1d_centre")


@dataclass(frozen=True)
class ConesSummaryRecord:
    """cones_summary.json (the cones and lab stages' result): ``cones`` (name -> the
    cone's record), ``errors`` (cones that failed), ``from_melt_fit`` (what the melt fit
    gave every cone) and its ``from_melt_fit_sigma``, ``notes``, ``provenance``."""

    document: Mapping[str, Any]

    @classmethod
    def read(cls, path: str | os.PathLike) -> ConesSummaryRecord:
        import json

        return cls(json.loads(Path(path).read_text()))

    def to_json(self, path: str | os.PathLike) -> None:
        """Write the record atomically (:func:`dirtcone.io.write_json`)."""
        write_json(path, dict(self.document))

    @property
    def cones(self) -> dict[str, ConeRecord]:
        return {k: ConeRecord(k, v) for k, v in self.document.get("cones", {}).items()}

    @property
    def errors(self) -> dict[str, str]:
        return dict(self.document.get("errors", {}))

    @property
    def notes(self) -> list[str]:
        return list(self.document.get("notes", []))

    @property
    def from_melt_fit(self) -> dict[str, float]:
        return dict(self.document.get("from_melt_fit", {}))
