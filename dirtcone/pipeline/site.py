"""The site file of ``dirtcone run``: one TOML file for every area of a field or lab site.

Tables (each validated by the area that owns it; unknown tables and keys are named with
the nearest valid one):

- ``[site]``, ``[weather]`` (+ ``.columns``, ``.units``, ``.qc``): the station
  (:mod:`dirtcone.weather.site`).
- ``[camera]`` (+ ``.scale``) and ``[[cones]]`` with ``name, top_px, left_base_px,
  right_base_px``: the time-lapse (:mod:`dirtcone.timelapse.site`).
- ``[cones.model]`` in each cone (``R0_m, e_t0_m, V0_m3, theta0_deg, theta_deg, f`` and a
  ``sigma`` table of 1-sigma uncertainties), and ``[model]`` with the cone-model defaults for
  the site (:class:`ModelDefaults`): the cone model.
- ``[melt]``: the melt fit (:class:`MeltOptions`); ``[lab]``: a lab site without camera
  (:class:`LabOptions`); ``[report]``: :class:`ReportOptions`.
- ``[simulation]`` (optional): a run of the 2D DEM-thermal simulator beside the site's data,
  either ``config = "sim.toml"`` (a simulation file, docs/simulator.md) or ``preset =
  "demo"`` with the simulator's tables inline (``[simulation.contact] mu = 0.3`` ...), and
  ``max_wall_s`` to cap its melt phase (:func:`simulation_config`).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

from dirtcone.config import from_mapping, load_toml, nearest_key, require, to_mapping
from dirtcone.errors import ConfigError, InputNotFoundError
from dirtcone.io import file_name, unique_file_names

TABLES = ("site", "weather", "camera", "cones", "model", "melt", "lab", "report",
          "simulation")
FITS = {"f": "f", "theta": "theta_deg", "delta": "delta_m", "none": None}


def _empty() -> Mapping[str, float]:
    return MappingProxyType({})


@dataclass(frozen=True)
class ModelDefaults:
    """``[model]``: the cone model's parameters shared by the site's cones."""

    geometry: str = "3d"
    theta_deg: float | None = None
    theta0_deg: float | None = None
    A: float = 0.6
    alpha_dirt: float | None = None
    #: conductivity of the dirt; with the fitted h_eff it gives delta = lambda / h_eff
    lambda_W_mK: float | None = None
    #: or the thermal length itself (lab sites, or to override the fit's)
    delta_m: float | None = None
    fit: str = "f"
    f: float = 1.0
    zmax_m: float | None = None
    n_points: int = 301
    band_samples: int = 300
    sigma: Mapping[str, float] = field(default_factory=_empty)

    def __post_init__(self):
        require(self.geometry in ("2d", "3d"), "geometry", f"'2d' or '3d', got {self.geometry!r}")
        require(self.fit in FITS, "fit", f"one of {', '.join(FITS)}, got {self.fit!r}")
        require(self.lambda_W_mK is None or self.lambda_W_mK > 0, "lambda_W_mK",
                f"must be positive, got {self.lambda_W_mK}")
        require(10 <= self.n_points <= 100_000, "n_points", f"10 to 100000, got {self.n_points}")
        require(0 <= self.band_samples <= 10_000, "band_samples",
                f"0 to 10000, got {self.band_samples}")


@dataclass(frozen=True)
class ConeModel:
    """``[cones.model]``: one cone's initial pile (and overrides of ``[model]``)."""

    e_t0_m: float
    R0_m: float | None = None
    V0_m3: float | None = None
    theta0_deg: float | None = None
    theta_deg: float | None = None
    f: float | None = None
    sigma: Mapping[str, float] = field(default_factory=_empty)

    def __post_init__(self):
        require(self.e_t0_m > 0, "e_t0_m", f"must be positive, got {self.e_t0_m}")


@dataclass(frozen=True)
class MeltOptions:
    """``[melt]``: which melt model to fit, and to what."""

    model: str = "auto"
    #: a stake or sonic-ranger series (``time,z_ice_m``) instead of the tracked z_ice
    ablation: str | None = None
    bootstrap: int = 200
    seed: int = 0


@dataclass(frozen=True)
class LabOptions:
    """``[lab]``: a lab experiment without camera: a CSV of measured z_ice, H (and h, e_t)."""

    observations: str


@dataclass(frozen=True)
class ReportOptions:
    title: str | None = None
    contact_sheet_frames: int = 8


@dataclass(frozen=True)
class SiteFile:
    """A parsed, checked site file: the raw tables and the pipeline's own options."""

    path: Path
    data: Mapping[str, Any]
    name: str
    kind: str                       #: "field" (camera and station) or "lab"
    model: ModelDefaults
    cone_models: Mapping[str, ConeModel]
    melt: MeltOptions
    lab: LabOptions | None
    report: ReportOptions

    @property
    def base_dir(self) -> Path:
        return self.path.parent

    @property
    def has_simulation(self) -> bool:
        return "simulation" in self.data

    def timelapse_tables(self) -> dict[str, Any]:
        """The tables for the time-lapse loader: the cones without their model sub-table."""
        cones = [{k: v for k, v in c.items() if k != "model"} for c in self.data.get("cones", [])]
        return {**self.data, "cones": cones}

    def resolve(self, relative: str) -> Path:
        return (self.base_dir / relative).resolve()


def load_site_file(path: str | os.PathLike) -> SiteFile:
    """Read and check a site file; every message names the file and the key.

    Every table is checked now, before any stage runs: the pipeline's own, ``[camera]`` and
    ``[[cones]]`` (the time-lapse loader), ``[site]`` and ``[weather]`` (the weather
    loader), ``[simulation]``; and the files they name (frames folder, station log, picks,
    stake series, lab observations, simulation file) must exist.
    """
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"{path} is a folder: give its site file (e.g. {path / 'site.toml'})")
    return site_from_tables(path, load_toml(path))


def site_from_tables(path: str | os.PathLike, data: Mapping[str, Any], *,
                     complete: bool = True) -> SiteFile:
    """A :class:`SiteFile` from parsed tables (``load_site_file`` without the reading).

    ``complete=False`` builds it from a subset of the tables (what one stage's cache key
    holds, so that the stage uses exactly the configuration its key was computed from):
    the checks that need the other tables are skipped.
    """
    path = Path(path)
    where = path.name
    for key in data:
        if key not in TABLES:
            hint = nearest_key(key, TABLES)
            raise ConfigError(f"{path}: unknown table [{key}]"
                              + (f"; did you mean [{hint}]?" if hint else "")
                              + f" (valid tables: {', '.join(TABLES)})")
    model = from_mapping(ModelDefaults, data.get("model", {}), where=f"{where} [model]")
    melt = from_mapping(MeltOptions, data.get("melt", {}), where=f"{where} [melt]")
    report = from_mapping(ReportOptions, data.get("report", {}), where=f"{where} [report]")
    lab = (from_mapping(LabOptions, data["lab"], where=f"{where} [lab]")
           if "lab" in data else None)
    cones = data.get("cones", [])
    if not isinstance(cones, list):
        raise ConfigError(f"{path}: [[cones]] must be an array of tables")
    cone_models = {}
    cone_names: dict[str, str] = {}
    for i, cone in enumerate(cones):
        if not isinstance(cone, Mapping):
            raise ConfigError(f"{path}: [[cones]] #{i + 1} must be a table, got {cone!r}")
        name = cone.get("name", f"cone-{i + 1}")
        key = f"{where} [[cones]] #{i + 1} name"
        file_name(name, key=key)
        if name in cone_names:
            raise ConfigError(f"{key}: cone names must be unique, {name!r} is also "
                              f"{cone_names[name]}")
        cone_names[name] = key
        if "model" in cone:
            cone_models[name] = from_mapping(ConeModel, cone["model"],
                                             where=f"{where} [[cones]] {name!r} [model]")
    if lab is not None:
        kind = "lab"
        obs = (path.parent / lab.observations)
        if not obs.is_file():
            raise InputNotFoundError(f"{where} [lab] observations", obs)
        if "camera" in data:
            raise ConfigError(f"{path}: a site has either [lab] (no camera) or [camera]")
        if len(cone_models) > 1:
            raise ConfigError(f"{path}: a lab site models one pile, from one observation "
                              f"file; found {len(cone_models)} cones with [cones.model] "
                              f"({', '.join(cone_models)}): give each its own site file")
    else:
        kind = "field"
        for table in ("camera", "weather", "site"):
            if complete and table not in data:
                raise ConfigError(f"{path}: a field site needs [{table}] (or [lab] for a lab "
                                  f"experiment without camera)")
    if complete and not cone_models:
        raise ConfigError(f"{path}: no cone has a [cones.model] table with its initial pile "
                          f"(e_t0_m and V0_m3 or R0_m): nothing to model")
    name = site_name(path, data)
    unique_file_names(cone_names, what="cone")
    site = SiteFile(path, MappingProxyType(dict(data)), name, kind, model,
                    MappingProxyType(cone_models), melt, lab, report)
    if complete:
        if kind == "field":
            _check_field_tables(site)
        if site.has_simulation:
            simulation_config(site)      # checked now: a typo fails before hours of work
    return site


def site_name(path: Path, data: Mapping[str, Any]) -> str:
    """``[site] name``, or the name of the site file's folder; checked by
    :func:`dirtcone.io.file_name` (it names the site's folder in a multi-site run)."""
    table = data.get("site", {})
    given = table.get("name") if isinstance(table, Mapping) else None
    if given is not None:
        file_name(given, key=f"{path.name} [site] name")
        return given
    folder = Path(os.path.realpath(path)).parent.name
    file_name(folder, key=f"{path.name}: no [site] name, and the site file's folder name")
    return folder


def _check_field_tables(site: SiteFile) -> None:
    """[camera], [[cones]], [site], [weather] and the files they name, checked on load (cheap),
    so that a typo in the station's table does not wait for hours of tracking."""
    where = site.path.name
    tl = timelapse_site(site)
    if tl.picks_path is not None and not tl.picks_path.is_file():
        raise InputNotFoundError(f"{where} [camera] picks", tl.picks_path)
    ws = weather_site(site)
    if not ws.weather_file.is_file():
        raise InputNotFoundError(f"{where} [weather] file (the station log)", ws.weather_file)
    if site.melt.ablation and not site.resolve(site.melt.ablation).is_file():
        raise InputNotFoundError(f"{where} [melt] ablation", site.resolve(site.melt.ablation))


def timelapse_site(site: SiteFile):
    """The site's time-lapse configuration (:class:`dirtcone.timelapse.site.TimelapseSite`)."""
    from dirtcone.timelapse.site import timelapse_site_from_mapping

    return timelapse_site_from_mapping(site.timelapse_tables(), base_dir=site.base_dir,
                                       where=site.path.name, source=site.path)


def weather_site(site: SiteFile):
    """The site's station configuration (:class:`dirtcone.weather.site.Site`), from the
    tables already read (the same checks as :func:`dirtcone.weather.site.load_site`)."""
    from dirtcone.weather.site import Site, SiteConfig, WeatherConfig

    for table in ("site", "weather"):
        if table not in site.data:
            raise ConfigError(f"{site.path}: missing table [{table}] (see docs/weather.md "
                              f"for the site file's layout)")
    where = site.path.name
    return Site(path=site.path,
                site=from_mapping(SiteConfig, site.data["site"], where=f"{where} [site]"),
                weather=from_mapping(WeatherConfig, site.data["weather"],
                                     where=f"{where} [weather]"))


def resolved_config(site: SiteFile) -> dict[str, Any]:
    """The site's configuration as the stages use it, defaults included (for provenance)."""
    out: dict[str, Any] = {
        "model": to_mapping(site.model), "melt": to_mapping(site.melt),
        "report": to_mapping(site.report),
        "cones": {k: to_mapping(v) for k, v in site.cone_models.items()}}
    if site.lab is not None:
        out["lab"] = to_mapping(site.lab)
    if site.kind == "field":
        tl = timelapse_site(site)
        ws = weather_site(site)
        out["camera"] = to_mapping(tl.camera)
        out["tracked_cones"] = [to_mapping(c) for c in tl.cones]
        out["site"] = to_mapping(ws.site)
        out["weather"] = to_mapping(ws.weather)
    if site.has_simulation:
        cfg, max_wall_s, path = simulation_config(site)
        out["simulation"] = {"config": to_mapping(cfg), "max_wall_s": max_wall_s,
                             "file": None if path is None else str(path)}
    return out


def cone_parameters(site: SiteFile, cone: str, **known: Any):
    """ConeParameters for one cone: its [cones.model], the site's [model], and ``known``
    values (alpha_ice, phi_tilde, delta_m from the melt fit)."""
    from dirtcone.model.cone import ConeParameters

    cm = site.cone_models[cone]
    m = site.model
    values = {
        "geometry": m.geometry, "e_t0_m": cm.e_t0_m, "R0_m": cm.R0_m, "V0_m3": cm.V0_m3,
        "theta0_deg": cm.theta0_deg if cm.theta0_deg is not None else m.theta0_deg,
        "theta_deg": cm.theta_deg if cm.theta_deg is not None else m.theta_deg,
        "A": m.A, "f": cm.f if cm.f is not None else m.f, "delta_m": m.delta_m,
        "alpha_dirt": m.alpha_dirt,
    }
    values.update({k: v for k, v in known.items() if v is not None})
    if values["theta_deg"] is None:
        values["theta_deg"] = 30.0 if site.model.fit == "theta" else None
    missing = [k for k in ("theta_deg", "delta_m") if values.get(k) is None]
    if missing:
        raise ConfigError(f"{site.path.name} cone {cone!r}: the cone model needs "
                          f"{' and '.join(missing)} ([model] or [cones.model]; delta_m can "
                          f"come from [model] lambda_W_mK and the melt fit's h_eff)")
    names = {f.name for f in dataclasses.fields(ConeParameters)}
    return ConeParameters(**{k: v for k, v in values.items() if k in names})


def cone_sigmas(site: SiteFile, cone: str) -> dict[str, float]:
    return {**site.model.sigma, **site.cone_models[cone].sigma}


#: the keys of ``[simulation]`` that are the pipeline's, not the simulator's
SIMULATION_KEYS = ("config", "max_wall_s")


def simulation_config(site: SiteFile):
    """The site's ``[simulation]`` as (SimulationConfig, max_wall_s, config file or None);
    every key is checked by the simulator's own loader, named with the table."""
    from dirtcone.pipeline.simulate_job import config_from_table, load_simulation_config

    table = dict(site.data["simulation"])
    where = f"{site.path.name} [simulation]"
    max_wall_s = table.pop("max_wall_s", None)
    if max_wall_s is not None and not (isinstance(max_wall_s, (int, float))
                                       and max_wall_s > 0):
        raise ConfigError(f"{where}: max_wall_s must be a positive number of seconds, got "
                          f"{max_wall_s!r}")
    config = table.pop("config", None)
    if config is not None:
        if table:
            raise ConfigError(f"{where}: give either config = FILE or the simulator's "
                              f"tables (preset = ..., [simulation.contact] ...), not both "
                              f"(found {', '.join(sorted(table))} beside config)")
        path = site.resolve(config)
        if not path.is_file():
            raise InputNotFoundError(f"{where} config", path)
        return load_simulation_config(path), max_wall_s, path
    if not table:
        raise ConfigError(f"{where}: empty; give config = \"sim.toml\" or preset = "
                          f"\"demo\" (docs/simulator.md)")
    return config_from_table(table, where=where), max_wall_s, None
