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
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

from dirtcone.config import (
    check_int,
    check_number,
    from_mapping,
    load_toml,
    refuse_unknown,
    require,
    to_mapping,
)
from dirtcone.errors import ConfigError, DirtconeError, InputDataError, InputNotFoundError
from dirtcone.io import file_name, unique_file_names, unreadable_reason
from dirtcone.model.fit_names import FIT_ALIASES

TABLES = ("site", "weather", "camera", "cones", "model", "melt", "lab", "report",
          "simulation", "limits")
#: [model] fit: the site file's names, from the one alias table of the cone model's fits
FITS = {k: FIT_ALIASES[k] for k in ("f", "theta", "delta", "none")}


def _empty() -> Mapping[str, float]:
    return MappingProxyType({})


#: the cone-model parameters a ``sigma`` table may give a 1-sigma uncertainty for
SIGMA_KEYS = ("e_t0_m", "R0_m", "V0_m3", "theta0_deg", "theta_deg", "A", "f", "delta_m",
              "alpha_ice", "alpha_dirt", "phi_tilde")

#: plausibility bounds of a dirt cone's sizes (the paper's piles: R0 ~0.25 m, e_t0 a few
#: cm, V0 ~0.01 m3): a value beyond them is a unit slip (mm or cm for m) or a typo
_METRES = "lengths are in metres"


def _check_sigma(sigma: Mapping[str, float]) -> None:
    refuse_unknown(sigma, SIGMA_KEYS, where="sigma")
    for key, value in sigma.items():
        check_number(value, f"sigma.{key}", low=0, why="a 1-sigma uncertainty")


def _check_angle(value: float | None, key: str) -> None:
    check_number(value, key, low=0, high=90, low_open=True, high_open=True,
                 why="an angle in degrees")


def _check_shared_parameters(obj) -> None:
    """The checks that [model] and [cones.model] share (theta, theta0, f, sigma)."""
    _check_angle(obj.theta_deg, "theta_deg")
    _check_angle(obj.theta0_deg, "theta0_deg")
    check_number(obj.f, "f", low=0, high=20, low_open=True,
                 why="the decompaction factor V/V0; the paper's are 1-2")
    _check_sigma(obj.sigma)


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
        _check_shared_parameters(self)
        check_number(self.A, "A", low=0, high=1.5, low_open=True,
                     why="the ratio e_s/e_t of side to top dirt thickness; the paper's 0.6")
        check_number(self.alpha_dirt, "alpha_dirt", low=0, high=1, why="an albedo")
        check_number(self.lambda_W_mK, "lambda_W_mK", low=0, high=50, low_open=True,
                     why="W m-1 K-1; dirt is 0.1-3")
        check_number(self.delta_m, "delta_m", low=0, high=1, low_open=True,
                     why=f"the thermal length lambda/h_eff; {_METRES}, the paper's are cm")
        check_number(self.zmax_m, "zmax_m", low=0, high=100, low_open=True, why=_METRES)


@dataclass(frozen=True)
class ConeModel:
    """``[cones.model]``: one cone's initial pile (and overrides of ``[model]``).

    It takes the keys of a ``cones.toml`` ``[[cones]]`` entry
    (:data:`dirtcone.model.analysis.CONE_KEYS`), so an entry can be pasted between the two
    files: the pile (``e_t0_m``, ``R0_m``, ``V0_m3``, ``theta0_deg``), any of the model's
    parameters for this cone alone (``geometry``, ``theta_deg``, ``A``, ``delta_m``, ``f``,
    ``alpha_ice``, ``alpha_dirt``, ``phi_tilde``: given here, they win over ``[model]`` and
    over the melt fit), the curve's ``zmax_m``, ``n_points``, and ``sigma``. A ``name``
    must be the ``[[cones]]`` entry's own.
    """

    e_t0_m: float
    R0_m: float | None = None
    V0_m3: float | None = None
    theta0_deg: float | None = None
    theta_deg: float | None = None
    f: float | None = None
    sigma: Mapping[str, float] = field(default_factory=_empty)
    name: str | None = None
    geometry: str | None = None
    A: float | None = None
    delta_m: float | None = None
    alpha_ice: float | None = None
    alpha_dirt: float | None = None
    phi_tilde: float | None = None
    zmax_m: float | None = None
    n_points: int | None = None

    def __post_init__(self):
        check_number(self.e_t0_m, "e_t0_m", low=0, high=2, low_open=True,
                     why=f"the pile's thickness; {_METRES}")
        check_number(self.R0_m, "R0_m", low=0, high=50, low_open=True,
                     why=f"the pile's radius; {_METRES}")
        check_number(self.V0_m3, "V0_m3", low=0, high=1000, low_open=True,
                     why="the dirt's volume in m3")
        _check_shared_parameters(self)
        require(self.geometry in (None, "2d", "3d"), "geometry",
                f"'2d' or '3d', got {self.geometry!r}")
        check_number(self.A, "A", low=0, high=1.5, low_open=True,
                     why="the ratio e_s/e_t of side to top dirt thickness; the paper's 0.6")
        check_number(self.delta_m, "delta_m", low=0, high=1, low_open=True,
                     why=f"the thermal length lambda/h_eff; {_METRES}, the paper's are cm")
        check_number(self.alpha_ice, "alpha_ice", low=0, high=1, why="an albedo")
        check_number(self.alpha_dirt, "alpha_dirt", low=0, high=1, why="an albedo")
        check_number(self.phi_tilde, "phi_tilde", low=0, why="<Phi~>, a ratio of fluxes")
        check_number(self.zmax_m, "zmax_m", low=0, high=100, low_open=True, why=_METRES)
        require(self.n_points is None or 10 <= self.n_points <= 100_000, "n_points",
                f"10 to 100000, got {self.n_points}")


@dataclass(frozen=True)
class MeltOptions:
    """``[melt]``: which melt model to fit, and to what."""

    model: str = "auto"
    #: a stake or sonic-ranger series (``time,z_ice_m``) instead of the tracked z_ice
    ablation: str | None = None
    bootstrap: int = 200
    seed: int = 0
    #: the station's own ablation sensor (dirtcone.weather.site.AblationSensorConfig)
    ablation_column: str | None = None
    ablation_sensor: str = "sonic"
    reset_threshold_m: float = 0.15
    max_reset_gap_hours: float = 6.0

    def __post_init__(self):
        if self.model != "auto":
            from dirtcone.model.melt import parse_model

            try:                             # an unknown model fails now, not after tracking
                parse_model(self.model)
            except DirtconeError as exc:
                raise ConfigError(f"model: {exc}") from None
        from dirtcone.weather.site import SENSORS

        # checked here too: without ablation_column nothing else would read it
        require(self.ablation_sensor in SENSORS, "ablation_sensor",
                f"must be one of {', '.join(SENSORS)}, got {self.ablation_sensor!r}")
        check_int(self.bootstrap, "bootstrap", low=0, high=2**31 - 1,
                  why="the number of bootstrap refits; 0 turns the bootstrap off")
        check_int(self.seed, "seed", low=0, high=2**32 - 1, why="numpy's seeds")


@dataclass(frozen=True)
class LabOptions:
    """``[lab]``: a lab experiment without camera: a CSV of measured z_ice, H (and h, e_t)."""

    observations: str


@dataclass(frozen=True)
class ReportOptions:
    """``[report]``: the report's title (default: the site's name)."""

    title: str | None = None


#: keys a table once took that another table now holds: refused with where they went,
#: never accepted and ignored
_MOVED = {("report", "contact_sheet_frames"): "[camera.processing] contact_sheet_frames "
                                              "(the frames of qa/contact_sheet.png)"}


def _refuse_moved(data: Mapping[str, Any], where: str) -> None:
    for (table, key), home in _MOVED.items():
        if isinstance(data.get(table), Mapping) and key in data[table]:
            raise ConfigError(f"{where} [{table}] {key}: not a key of [{table}] (it would "
                              f"have no effect); set {home} instead")


#: seconds one melt-model refit takes on the demo station's 7 days (measured: fit-melt
#: --bootstrap 0/200/1000 on sample_data/aws_demo, 6.7 ms per refit, load 7.5 on 2 cores)
REFIT_S = 0.007


@dataclass(frozen=True)
class LimitOptions:
    """``[limits]``: upper bounds on the work a site file can ask for, checked on load with
    an estimate of what it would cost; raise one here to go beyond it (docs/reliability.md).
    """

    #: [[cones]] tables (tracking time grows with each; the paper had 3)
    max_cones: int = 100
    #: [melt] bootstrap refits (each a refit of the melt model)
    max_bootstrap: int = 10_000
    #: grains of a [simulation] pile, and nodes of its heat mesh (memory)
    max_grains: int = 200_000
    max_heat_nodes: int = 5_000_000

    def __post_init__(self):
        for name in ("max_cones", "max_bootstrap", "max_grains", "max_heat_nodes"):
            check_int(getattr(self, name), name, low=1, high=2**62)


def check_bootstrap(bootstrap: int, limit: int, *, n_models: int, key: str,
                    raise_with: str) -> None:
    """Refuse a bootstrap over ``limit`` refits, with the time it would take."""
    if bootstrap > limit:
        hours = bootstrap * n_models * REFIT_S / 3600
        raise ConfigError(f"{key}: {bootstrap} bootstrap refits would take about "
                          f"{hours:.3g} h ({n_models} model(s) x {REFIT_S * 1e3:.0f} ms per "
                          f"refit on a week of data); at most {limit} (200 is plenty): "
                          f"lower it, or raise the limit with {raise_with}")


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
    limits: LimitOptions = field(default_factory=LimitOptions)
    #: the typed sections, built once when the file is loaded (a field site's): the
    #: time-lapse's (:class:`dirtcone.timelapse.site.TimelapseSite`) and the station's
    #: (:class:`dirtcone.weather.site.Site`); :func:`timelapse_site` and
    #: :func:`weather_site` return them (or build them from a stage's tables)
    timelapse: Any = field(default=None, compare=False, repr=False)
    station: Any = field(default=None, compare=False, repr=False)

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
    refuse_unknown(data, TABLES, what="table", where=str(path), brackets=True,
                   listed="valid tables")
    _refuse_moved(data, where)
    model = from_mapping(ModelDefaults, data.get("model", {}), where=f"{where} [model]")
    melt = from_mapping(MeltOptions, data.get("melt", {}), where=f"{where} [melt]")
    report = from_mapping(ReportOptions, data.get("report", {}), where=f"{where} [report]")
    limits = from_mapping(LimitOptions, data.get("limits", {}), where=f"{where} [limits]")
    check_bootstrap(melt.bootstrap, limits.max_bootstrap,
                    n_models=3 if melt.model == "auto" else 1,
                    key=f"{where} [melt] bootstrap",
                    raise_with="[limits] max_bootstrap")
    lab = (from_mapping(LabOptions, data["lab"], where=f"{where} [lab]")
           if "lab" in data else None)
    cones = data.get("cones", [])
    if not isinstance(cones, list):
        raise ConfigError(f"{path}: [[cones]] must be an array of tables")
    if len(cones) > limits.max_cones:
        raise ConfigError(f"{where}: {len(cones)} [[cones]] tables; at most "
                          f"{limits.max_cones} (each is tracked in every frame: about "
                          f"{len(cones) / 3:.3g} times the tracking time of the paper's 3 "
                          f"cones): give fewer, or raise [limits] max_cones")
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
            own = cone_models[name].name
            if own is not None and own != name:
                raise ConfigError(f"{where} [[cones]] {name!r} [cones.model] name: "
                                  f"{own!r} is not the cone's name {name!r}; remove it or "
                                  f"make them the same")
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
    if complete and not cone_models and kind == "lab":
        raise ConfigError(f"{path}: no cone has a [cones.model] table with its initial pile "
                          f"(e_t0_m and V0_m3 or R0_m): nothing to model")
    name = site_name(path, data)
    unique_file_names(cone_names, what="cone")
    site = SiteFile(path, MappingProxyType(dict(data)), name, kind, model,
                    MappingProxyType(cone_models), melt, lab, report, limits)
    if complete:
        check_cone_models(site)
        if kind == "field":
            site = dataclasses.replace(site, timelapse=timelapse_site(site),
                                       station=weather_site(site))
            _check_field_tables(site)
        if site.has_simulation:
            simulation_config(site)      # checked now: a typo fails before hours of work
    return site


#: what the melt fit gives the cone model (a stand-in value is used to check on load)
_FROM_MELT_FIT = ("alpha_ice", "phi_tilde", "delta_m")


def check_cone_models(site: SiteFile) -> None:
    """Every cone's model built now, with a stand-in for what the melt fit will give (delta
    from lambda / h_eff), so that a bad [model] or [cones.model] value, or a missing one,
    fails on load and not after hours of tracking; and every sigma names a parameter the
    cone's model sets."""
    m = site.model
    if site.kind == "field" and m.delta_m is None and m.lambda_W_mK is None:
        raise ConfigError(f"{site.path.name} [model]: give lambda_W_mK (the dirt's "
                          f"conductivity, delta = lambda/h_eff) or delta_m")
    stand_in: dict[str, float] = {} if m.delta_m is not None else {"delta_m": 0.05}
    if site.kind == "field" and m.alpha_dirt is not None:
        stand_in.update(alpha_ice=0.4, phi_tilde=0.5)
    for name in site.cone_models:
        where = f"{site.path.name} [[cones]] {name!r} [cones.model]"
        try:
            p = cone_parameters(site, name, **stand_in)
        except ConfigError as exc:
            text = str(exc)
            raise ConfigError(text if text.startswith(site.path.name)
                              else f"{where} (or [model]): {text}") from None
        for key in cone_sigmas(site, name):
            if key not in _FROM_MELT_FIT and getattr(p, key, None) is None:
                raise ConfigError(f"{where} sigma.{key}: an uncertainty for {key}, which "
                                  f"this cone's model does not set (give {key} in "
                                  f"[cones.model], or remove its sigma)")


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
    frames = site.base_dir / tl.camera.frames
    why = unreadable_reason(frames, folder=True)
    if why is not None and why != "does not exist":   # (missing: the track stage says so)
        raise InputDataError(f"{where} [camera] frames: the frames folder {why}", path=frames)
    ws = weather_site(site)
    why = unreadable_reason(ws.weather_file)
    if why == "does not exist":
        raise InputNotFoundError(f"{where} [weather] file (the station log)", ws.weather_file)
    if why is not None:
        raise InputDataError(f"{where} [weather] file: the station log {why}: give a regular "
                             f"file", path=ws.weather_file)
    if site.melt.ablation and not site.resolve(site.melt.ablation).is_file():
        raise InputNotFoundError(f"{where} [melt] ablation", site.resolve(site.melt.ablation))


def timelapse_site(site: SiteFile):
    """The site's time-lapse configuration (:class:`dirtcone.timelapse.site.TimelapseSite`):
    the one built on load, or (a stage's partial tables) built from its tables."""
    if site.timelapse is not None:
        return site.timelapse
    from dirtcone.timelapse.site import timelapse_site_from_mapping

    return timelapse_site_from_mapping(site.timelapse_tables(), base_dir=site.base_dir,
                                       where=site.path.name, source=site.path)


def weather_site(site: SiteFile):
    """The site's station configuration (:class:`dirtcone.weather.site.Site`), from the
    tables already read (the same checks as :func:`dirtcone.weather.site.load_site`): the
    one built on load, or built from a stage's tables."""
    if site.station is not None:
        return site.station
    from dirtcone.weather.site import AblationSensorConfig, Site, SiteConfig, WeatherConfig

    for table in ("site", "weather"):
        if table not in site.data:
            raise ConfigError(f"{site.path}: missing table [{table}] (see docs/weather.md "
                              f"for the site file's layout)")
    where = site.path.name
    return Site(path=site.path,
                site=from_mapping(SiteConfig, site.data["site"], where=f"{where} [site]"),
                weather=from_mapping(WeatherConfig, site.data["weather"],
                                     where=f"{where} [weather]"),
                sensor=None if not site.melt.ablation_column else AblationSensorConfig(
                    site.melt.ablation_column, site.melt.ablation_sensor,
                    site.melt.reset_threshold_m, site.melt.max_reset_gap_hours))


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

    def own(key, default):
        value = getattr(cm, key)
        return default if value is None else value

    values = {
        "geometry": own("geometry", m.geometry), "e_t0_m": cm.e_t0_m, "R0_m": cm.R0_m,
        "V0_m3": cm.V0_m3, "theta0_deg": own("theta0_deg", m.theta0_deg),
        "theta_deg": own("theta_deg", m.theta_deg), "A": own("A", m.A), "f": own("f", m.f),
        "delta_m": own("delta_m", m.delta_m), "alpha_dirt": own("alpha_dirt", m.alpha_dirt),
    }
    values.update({k: v for k, v in known.items() if v is not None})
    # a value the cone's own table gives wins over the melt fit's
    values.update({k: getattr(cm, k) for k in ("delta_m", "alpha_ice", "phi_tilde")
                   if getattr(cm, k) is not None})
    if values["theta_deg"] is None:
        values["theta_deg"] = 30.0 if site.model.fit == "theta" else None
    missing = [k for k in ("theta_deg", "delta_m") if values.get(k) is None]
    if missing:
        raise ConfigError(f"{site.path.name} cone {cone!r}: the cone model needs "
                          f"{' and '.join(missing)} ([model] or [cones.model]; delta_m can "
                          f"come from [model] lambda_W_mK and the melt fit's h_eff)")
    names = {f.name for f in dataclasses.fields(ConeParameters)}
    return ConeParameters(**{k: v for k, v in values.items() if k in names})


def cone_curve_options(site: SiteFile, cone: str) -> tuple[float | None, int]:
    """The cone's curve range and points: its [cones.model] zmax_m, n_points over [model]'s."""
    cm = site.cone_models[cone]
    return (cm.zmax_m if cm.zmax_m is not None else site.model.zmax_m,
            cm.n_points if cm.n_points is not None else site.model.n_points)


def cone_sigmas(site: SiteFile, cone: str) -> dict[str, float]:
    return {**site.model.sigma, **site.cone_models[cone].sigma}


#: the keys of ``[simulation]`` that are the pipeline's, not the simulator's
SIMULATION_KEYS = ("config", "max_wall_s")


def simulation_config(site: SiteFile):
    """The site's ``[simulation]`` as (SimulationConfig, max_wall_s, config file or None);
    every key is checked by the simulator's own loader, named with the table."""
    from dirtcone.pipeline.simulate_job import (
        SimulationConfig,
        config_from_table,
        load_simulation_config,
    )

    table = dict(site.data["simulation"])
    where = f"{site.path.name} [simulation]"
    refuse_unknown(table, (*SIMULATION_KEYS, "preset",
                           *(f.name for f in dataclasses.fields(SimulationConfig))),
                   where=where)
    max_wall_s = table.pop("max_wall_s", None)
    if max_wall_s is not None and not (isinstance(max_wall_s, (int, float))
                                       and not isinstance(max_wall_s, bool)
                                       and math.isfinite(max_wall_s) and max_wall_s > 0):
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
        return _sized(load_simulation_config(path), site, where), max_wall_s, path
    if not table:
        raise ConfigError(f"{where}: empty; give config = \"sim.toml\" or preset = "
                          f"\"demo\" (docs/simulator.md)")
    return _sized(config_from_table(table, where=where), site, where), max_wall_s, None


def _sized(cfg, site: SiteFile, where: str):
    """``cfg`` once its size is within the site's [limits] (refused with the estimate)."""
    from dirtcone.pipeline.simulate_job import check_simulation_size

    check_simulation_size(cfg, max_grains=site.limits.max_grains,
                          max_heat_nodes=site.limits.max_heat_nodes, where=where,
                          raise_with=("[limits] max_grains", "[limits] max_heat_nodes"))
    return cfg
