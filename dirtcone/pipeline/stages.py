"""The stages of ``dirtcone run``: one plain function per stage, and each stage declared
once as data (:class:`Stage`, in :data:`STAGES`).

A stage function gets the site file's path, the site's output folder and the site-file
tables its declaration names (``config``, its cache key), and returns a small JSON-ready
dict (its ``warnings`` reach the run's log). The run's graph
(:mod:`dirtcone.pipeline.graph`) is built from the declarations: to add a stage, write
its function and add its :class:`Stage` to :data:`STAGES`.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dirtcone.errors import ConfigError, DirtconeError
from dirtcone.io import NETCDF_LOCK, write_json
from dirtcone.pipeline import outputs as registry
from dirtcone.pipeline.melt_window import ablation_from_tracks, trim_to_weather
from dirtcone.pipeline.site import (
    SiteFile,
    cone_parameters,
    cone_sigmas,
    site_from_tables,
    timelapse_site,
    weather_site,
)
from dirtcone.pipeline.tables import iso_utc as _iso_utc
from dirtcone.pipeline.tables import read_csv as _read_csv
from dirtcone.pipeline.tracking_summary import (
    frame_warnings,
    summarize_tracks,
    tracking_warnings,
)

log = logging.getLogger(__name__)

# ----------------------------------------------------------------------------- stages
#
# Each stage gets the site-file tables its cache key was computed from (``config``) and
# builds its configuration from them: it never reads the site file again, so an edit made
# while a long stage runs cannot give a later stage other settings than its key records.

def _site(site_path: str, config: dict) -> SiteFile:
    return site_from_tables(site_path, config, complete=False)


def stage_track(site_path: str, out: str, config: dict, progress: bool = False,
                longitude_deg: float | None = None, command: str | None = None) -> dict:
    """Frames -> qa/setup.png (first), stabilization.csv, tracks.csv and qa/ (the
    time-lapse tracker); ``longitude_deg`` checks the camera clock against the sun."""
    from dirtcone.pipeline.setup_check import check_setup
    from dirtcone.timelapse.process import run_track

    site = _site(site_path, config)
    tl = timelapse_site(site)
    setup = check_setup(tl, Path(out) / "qa" / "setup.png",      # before the long part
                        longitude_deg=longitude_deg)
    paths = run_track(tl, out, picks=tl.picks_path, picks_mode=tl.camera.picks_mode,
                      command=command or f"dirtcone run {site_path}", progress=progress)
    tracks = _read_csv(registry.TRACKS.at(out))
    good = np.isfinite(tracks["H_m"])
    # every file the tracker wrote (its QA figures too): a lost one reruns the stage
    written = {str(p) for p in paths.values()} | {
        str(p) for p in registry.QA_FIGURES.existing(out)}
    return {"n_frames": int(tracks["frame"].nunique()),
            "n_values": len(tracks), "n_good_values": int(good.sum()),
            "warnings": setup.warnings
            + frame_warnings(_read_csv(registry.STABILIZATION.at(out)))
            + tracking_warnings(summarize_tracks(tracks)),
            "outputs": sorted(written)}


def stage_weather(site_path: str, out: str, config: dict, command: str | None = None) -> dict:
    """Station log -> checked, site-corrected series aws.nc."""
    import warnings as _warnings

    from dirtcone.config import to_mapping
    from dirtcone.errors import DirtconeWarning
    from dirtcone.provenance import provenance
    from dirtcone.weather.station import load_weather, to_netcdf

    wsite = weather_site(_site(site_path, config))
    with _warnings.catch_warnings(record=True) as caught:     # QC's domain warnings
        _warnings.simplefilter("always", DirtconeWarning)
        ds = load_weather(wsite)
    qc_notes = [str(w.message) for w in caught if issubclass(w.category, DirtconeWarning)]
    for w in caught:                             # any other warning as it was
        if not issubclass(w.category, DirtconeWarning):
            _warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    to_netcdf(ds, registry.AWS.at(out), record=provenance(
        config={"site": to_mapping(wsite.site), "weather": to_mapping(wsite.weather)},
        inputs=[site_path, wsite.weather_file],
        command=command or f"dirtcone run {site_path}"))
    from dirtcone.pipeline.timezone_check import station_timezone_warning

    tz = station_timezone_warning(ds, wsite)      # the logger's clock against the sun
    return {"n_times": int(ds.sizes["time"]), "variables": sorted(map(str, ds.data_vars)),
            "period_utc": [str(ds["time"].values[0])[:19], str(ds["time"].values[-1])[:19]],
            "warnings": qc_notes + ([tz] if tz else [])}


def stage_melt(site_path: str, out: str, config: dict) -> dict:
    """The melt model fitted to z_ice(t): melt_fit.json and melt_fit.png (as one set)."""
    import warnings as _warnings

    import xarray as xr

    from dirtcone.config import to_mapping
    from dirtcone.errors import DirtconeWarning
    from dirtcone.io import OutputSet
    from dirtcone.pipeline.melt_job import MeltFitRecord, fit_melt_series, read_ablation
    from dirtcone.pipeline.plots_melt import plot_melt_fit
    from dirtcone.provenance import provenance

    site = _site(site_path, config)
    wsite = weather_site(site)
    out = Path(out)
    notes = []
    with NETCDF_LOCK, xr.open_dataset(registry.AWS.at(out)) as ds:
        ds = ds.load()
    if site.melt.ablation:
        source = site.resolve(site.melt.ablation)
        ablation = read_ablation(source, timezone=wsite.site.timezone or "UTC")
    else:
        source = registry.TRACKS.at(out)
        ablation, note = trim_to_weather(ablation_from_tracks(source, notes), ds)
        if note:
            _warnings.warn(note, DirtconeWarning, stacklevel=1)
            log.warning("%s", note)
            notes.append(note)
    result, plot_data = fit_melt_series(ds, ablation, model=site.melt.model,
                                        bootstrap=site.melt.bootstrap, seed=site.melt.seed,
                                        max_fill_gap_minutes=wsite.weather.qc.max_fill_gap_minutes)
    result["warnings"] = [*notes, *result.get("warnings", [])]
    result["ablation_source"] = str(source)
    if wsite.sensor is not None:                  # the station's own ablation sensor beside
        from dirtcone.pipeline.melt_job import side_by_side

        result["side_by_side"] = side_by_side(
            ds, wsite.sensor, result, model=site.melt.model, bootstrap=site.melt.bootstrap,
            seed=site.melt.seed, max_fill_gap_minutes=wsite.weather.qc.max_fill_gap_minutes)
    # the observed and fitted series, for the report's figures (z as the fit reads it)
    result["series"] = {
        "time_utc": _iso_utc(plot_data["times"]),
        "z_ice_m": np.asarray(plot_data["z_obs"], dtype=float).round(6).tolist(),
        "fits_z_ice_m": {k: np.asarray(v, dtype=float).round(6).tolist()
                         for k, v in plot_data["fits"].items()},
        "chosen": plot_data["chosen"], "z_convention": "lowering"}
    result["provenance"] = provenance(
        config={"melt": to_mapping(site.melt), "weather_qc": to_mapping(wsite.weather.qc)},
        inputs=[site_path, source, registry.AWS.at(out)], seeds={"bootstrap": site.melt.seed})
    with OutputSet() as outputs:
        plot_melt_fit(plot_data, outputs.path(registry.MELT_FIT_PNG.at(out)),
                      title=f"{site.name}: z_ice(t) and the melt fit ({result['model']})")
        MeltFitRecord(result).to_json(outputs.path(registry.MELT_FIT_JSON.at(out)))
    return {"model": result["model"], "rmse_m": result["rmse_m"], "warnings": notes}


def _melt_inputs(site: SiteFile, out: Path):
    """alpha_ice, <Phi~> and delta for the cone model from the melt fit, with 1-sigma
    (:meth:`~dirtcone.pipeline.melt_job.MeltFitRecord.cone_inputs`)."""
    from dirtcone.pipeline.melt_job import MeltFitRecord

    record = MeltFitRecord.read(registry.MELT_FIT_JSON.at(out))
    return record.cone_inputs(lambda_W_mK=site.model.lambda_W_mK, delta_m=site.model.delta_m,
                              alpha_dirt=site.model.alpha_dirt,
                              where=f"{site.path.name} [model]")


def _cone_advice(site: SiteFile, name: str) -> str:
    """What to check when a cone's model has no answer: its initial pile, with the numbers."""
    cm = site.cone_models[name]
    given = ", ".join(f"{k} = {v:g}" for k, v in (("V0_m3", cm.V0_m3), ("e_t0_m", cm.e_t0_m),
                                                 ("R0_m", cm.R0_m)) if v is not None)
    text = (f"check its initial pile in [[cones]] {name!r} [cones.model] ({given}) and "
            f"[model] theta_deg, theta0_deg")
    theta0 = cm.theta0_deg if cm.theta0_deg is not None else site.model.theta0_deg
    if cm.V0_m3 is not None and cm.R0_m is not None and theta0 is not None:
        from dirtcone.model.geometry import initial_volume

        try:
            v = float(initial_volume(site.model.geometry, cm.R0_m, cm.e_t0_m,
                                     np.radians(theta0)))
            text += (f": R0, e_t0 and theta0 give V0 = {v:.3g} m3 (Eq. 16/17), against "
                     f"V0_m3 = {cm.V0_m3:g} given")
        except DirtconeError:
            pass
    return text


def _with_cone_advice(site: SiteFile, cone: str, exc: DirtconeError) -> DirtconeError:
    """The error of a cone whose model has no answer, with what to check (its class kept)."""
    message = f"cone {cone!r}: {exc}; {_cone_advice(site, cone)}"
    try:
        return type(exc)(message)
    except TypeError:                   # an error class with other arguments
        return DirtconeError(message)


def stage_cone(site_path: str, out: str, config: dict, cone: str, work: str) -> dict:
    """One cone's model with f fitted to its tracked H(z_ice) (each frame weighed by its
    H_sigma_m and z_ice_sigma_m), the inputs' uncertainty propagated, the band: ``work``
    (the cone's :class:`~dirtcone.model.analysis.ConeAnalysis` and summary), which the
    ``cones`` stage gathers."""
    from dirtcone.config import to_mapping
    from dirtcone.model.analysis import analyse_cone
    from dirtcone.pipeline.cone_job import fitted_cone_summary, tracked_observations
    from dirtcone.pipeline.site import cone_curve_options

    site = _site(site_path, config)
    out = Path(out)
    inputs = _melt_inputs(site, out)
    notes: list[str] = []
    # the lowering since the first frame the melt fit kept (no time outlier)
    ab = ablation_from_tracks(registry.TRACKS.at(out), notes)
    obs = tracked_observations(registry.TRACKS.at(out), cone, ab)
    zmax_m, n_points = cone_curve_options(site, cone)
    try:
        a = analyse_cone(cone_parameters(site, cone, **inputs.known), name=cone, obs=obs,
                         fit=site.model.fit, sigmas={**inputs.sigma, **cone_sigmas(site, cone)},
                         zmax_m=zmax_m, n_points=n_points, band_samples=site.model.band_samples,
                         seed=0, propagate_inputs=True, band_errors="note")
    except DirtconeError as exc:
        raise _with_cone_advice(site, cone, exc) from None
    for note in a.notes:                  # the fit stands; a band it cannot draw is left out
        log.warning("cone %s", note)
    notes.extend(a.notes)
    s = fitted_cone_summary(a)
    write_json(work, {
        "cone": cone, "summary": s, "notes": notes,
        "config": {"model": to_mapping(site.model), "cone": to_mapping(site.cone_models[cone])},
        "analysis": a.to_dict()})
    return {"cone": cone, "outcome": s.get("outcome"), "warnings": notes}


def stage_cones(site_path: str, out: str, config: dict, works: dict[str, str],
                errors: dict[str, str], command: str | None = None) -> dict:
    """The cones' results (``works``: cone -> its stage_cone file) gathered into cones.csv
    and cones_summary.json, written as one set; ``errors``: the cones that failed."""
    from dirtcone.config import to_mapping
    from dirtcone.io import OutputSet
    from dirtcone.model.analysis import ConeAnalysis
    from dirtcone.pipeline.cone_job import ConesSummaryRecord, write_curves_csv
    from dirtcone.provenance import csv_header_lines, provenance

    if not works:
        raise DirtconeError("no cone could be modelled: " + "; ".join(
            f"{k}: {v}" for k, v in errors.items()))
    site = _site(site_path, config)
    out = Path(out)
    inputs = _melt_inputs(site, out)
    known, notes = inputs.known, list(inputs.notes)
    results, summaries = [], {}
    for name in site.cone_models:           # in the site file's order
        if name not in works:
            continue
        doc = json.loads(Path(works[name]).read_text())
        results.append(ConeAnalysis.from_dict(doc["analysis"]))
        summaries[name] = doc["summary"]
        notes.extend(doc.get("notes", []))
    notes = list(dict.fromkeys(notes))     # a note that each cone made (a time outlier): once
    record = provenance(config={"model": to_mapping(site.model),
                                "cones": {k: to_mapping(v) for k, v in site.cone_models.items()},
                                "from_melt_fit": known},
                        inputs=[site_path, registry.MELT_FIT_JSON.at(out), registry.TRACKS.at(out)],
                        seeds={"band": 0}, command=command or f"dirtcone run {site_path}")
    with OutputSet() as outputs:
        write_curves_csv(results, outputs.path(registry.CONES_CSV.at(out)),
                         header_lines=csv_header_lines(record), cone_column=True)
        ConesSummaryRecord({
            "cones": summaries, "errors": errors, "from_melt_fit": known,
            "from_melt_fit_sigma": inputs.sigma, "notes": notes, "provenance": record}).to_json(
            outputs.path(registry.CONES_SUMMARY.at(out)))
    return {"cones": sorted(summaries), "errors": errors}


def stage_lab(site_path: str, out: str, config: dict, command: str | None = None) -> dict:
    """Lab site: the adjustable parameter fitted to measured z_ice, H (and h, e_t), with the
    band that ``[cones.model.sigma]`` (and the fit's error) put around the model."""
    from dirtcone.config import to_mapping
    from dirtcone.io import OutputSet
    from dirtcone.model.analysis import ConeObservations, analyse_cone
    from dirtcone.pipeline.cone_fit_job import read_cone_observations
    from dirtcone.pipeline.cone_job import (
        ConesSummaryRecord,
        fitted_cone_summary,
        write_curves_csv,
    )
    from dirtcone.pipeline.site import cone_curve_options
    from dirtcone.provenance import csv_header_lines, provenance

    site = _site(site_path, config)
    out = Path(out)
    obs_path = site.resolve(site.lab.observations)
    obs = ConeObservations(**read_cone_observations(obs_path))
    if len(site.cone_models) != 1:          # load_site_file refuses this already
        raise ConfigError(f"{Path(site_path).name}: a lab site models exactly one pile")
    name = next(iter(site.cone_models))
    zmax_m, n_points = cone_curve_options(site, name)
    a = analyse_cone(cone_parameters(site, name), name=name, obs=obs, fit=site.model.fit,
                     sigmas=cone_sigmas(site, name), zmax_m=zmax_m, n_points=n_points,
                     band_samples=site.model.band_samples, seed=0)
    s = fitted_cone_summary(a)
    record = provenance(config={"model": to_mapping(site.model),
                                "cones": {name: to_mapping(site.cone_models[name])}},
                        inputs=[site_path, obs_path], seeds={"band": 0},
                        command=command or f"dirtcone run {site_path}")
    with OutputSet() as outputs:
        write_curves_csv([a], outputs.path(registry.CONES_CSV.at(out)),
                         header_lines=csv_header_lines(record), cone_column=True)
        ConesSummaryRecord({
            "cones": {name: s}, "errors": {}, "notes": [f"lab site: {site.lab.observations}"],
            "provenance": record}).to_json(
            outputs.path(registry.CONES_SUMMARY.at(out)))
    return {"cones": [name], "fit": s["fit"]}


def stage_simulate(site_path: str, out: str, config: dict, command: str | None = None) -> dict:
    """The site's ``[simulation]``: the 2D DEM-thermal simulator -> out/simulation/."""
    from dirtcone.pipeline.simulate_job import SUMMARY_KEYS, run_simulation_job
    from dirtcone.pipeline.site import simulation_config

    site = _site(site_path, config)
    cfg, max_wall_s, path = simulation_config(site)
    summary = run_simulation_job(cfg, Path(out) / "simulation",
                                 command=command or f"dirtcone run {site_path}",
                                 inputs=[path] if path else (), max_wall_s=max_wall_s,
                                 max_grains=site.limits.max_grains,
                                 max_heat_nodes=site.limits.max_heat_nodes)
    return {k: summary.get(k) for k in SUMMARY_KEYS}


def stage_report(site_path: str, out: str, config: dict, run_info: dict) -> dict:
    from dirtcone.pipeline.field_report import build_report

    path = build_report(_site(site_path, config), Path(out), run_info)
    return {"report": str(path)}



# ----------------------------------------------------------------------------- declarations

@dataclass(frozen=True)
class Stage:
    """One stage of a site's run, declared as data; :mod:`dirtcone.pipeline.graph` builds
    the run's tasks and their order from these declarations alone.

    The function is called as ``func(site_path=, out=, config=, **arguments(site, out,
    cone))`` (plus ``works``/``errors`` when it ``gathers``, ``run_info`` when it takes
    the ``run_record``, and the run's ``options`` it names).
    """

    name: str
    func: Callable[..., dict]
    #: the stages it runs after (their names; "*": every other stage the site has)
    after: tuple[str, ...] = ()
    #: "all": runs when every stage it runs after succeeded; "any": when one did (a site's
    #: cones gathered); "none": whatever they did (simulate, report)
    needs: str = "all"
    #: the site-file tables its ``config`` (and cache key) holds: a table's name, "*" (all),
    #: "cones:tracked" (the [[cones]] without their model) or "cones:this" (its own cone)
    tables: tuple[str, ...] = ()
    #: the run's files it reads (in the site's output folder) and writes
    reads: tuple[registry.Output, ...] = ()
    writes: tuple[registry.Output, ...] = ()
    #: the kinds of site it runs for ("field", "lab")
    kinds: tuple[str, ...] = ("field", "lab")
    #: one task per cone with a [cones.model] (entity SITE/CONE)
    per_cone: bool = False
    #: whether the site has it at all (None: always)
    when: Callable[[SiteFile], bool] | None = None
    #: the site's own files it reads (frames, station log...): their contents enter its key
    site_inputs: Callable[[SiteFile], list[Path]] | None = None
    #: extra keyword arguments from the site: ``arguments(site, out, cone)``
    arguments: Callable[[SiteFile, Path, str | None], dict[str, Any]] | None = None
    #: the name of the per-cone stage whose results it gathers (``works``, ``errors``)
    gathers: str | None = None
    #: takes the run's record so far (timings, cached, failed...) as ``run_info``
    run_record: bool = False
    #: the run's options it takes (not in its cache key): "progress" (per-frame bars),
    #: "command" (the command line its outputs' provenance records)
    options: tuple[str, ...] = ()

    def runs_for(self, site: SiteFile) -> bool:
        return site.kind in self.kinds and (self.when is None or self.when(site))


def _frame_files(site: SiteFile) -> list[Path]:
    """The frames (and the picks file): a changed frame or pick re-runs the tracker."""
    cam = site.data.get("camera", {})
    folder = site.resolve(cam.get("frames", "frames"))
    if not folder.is_dir():
        return []
    files = sorted(p for p in folder.iterdir() if p.is_file())
    if cam.get("picks"):
        files.append(site.resolve(cam["picks"]))
    return files


def _has_cones(site: SiteFile) -> bool:
    # no [cones.model]: a first look at tracking, station and melt
    return bool(site.cone_models)


#: every stage, in the order their tasks are started when several are ready
STAGES: tuple[Stage, ...] = (
    # the station log first (seconds): a bad one fails the site before hours of tracking
    Stage("weather", stage_weather, kinds=("field",),
          tables=("site", "weather", "melt:sensor"),
          writes=(registry.AWS,), site_inputs=lambda s: [weather_site(s).weather_file],
          options=("command",)),
    Stage("track", stage_track, after=("weather",), kinds=("field",),
          tables=("camera", "cones:tracked"),
          writes=(registry.TRACKS, registry.STABILIZATION, registry.POINT_QUALITY,
                  registry.PICKS_EXPORT, registry.SCALE_CHECK, registry.PICKS_UNUSED,
                  registry.PICKS_VALIDATION, registry.QA_FIGURES),
          site_inputs=_frame_files, options=("progress", "command"),
          arguments=lambda s, out, cone: {
              "longitude_deg": s.data.get("site", {}).get("longitude_deg")}),
    Stage("melt", stage_melt, after=("track", "weather"), kinds=("field",),
          tables=("site", "weather", "melt"), reads=(registry.TRACKS, registry.AWS),
          writes=(registry.MELT_FIT_JSON, registry.MELT_FIT_PNG),
          site_inputs=lambda s: [s.resolve(s.melt.ablation)] if s.melt.ablation else []),
    Stage("cone", stage_cone, after=("melt",), kinds=("field",), per_cone=True,
          when=_has_cones, tables=("model", "cones:this"),
          reads=(registry.MELT_FIT_JSON, registry.TRACKS), writes=(registry.CONE_WORK,),
          arguments=lambda s, out, cone: {"cone": cone,
                                          "work": str(registry.CONE_WORK.at(out, cone))}),
    Stage("cones", stage_cones, after=("cone",), needs="any", kinds=("field",),
          when=_has_cones, tables=("model", "cones"), gathers="cone",
          reads=(registry.MELT_FIT_JSON, registry.TRACKS),
          writes=(registry.CONES_CSV, registry.CONES_SUMMARY), options=("command",)),
    Stage("lab", stage_lab, kinds=("lab",), tables=("lab", "model", "cones"),
          writes=(registry.CONES_CSV, registry.CONES_SUMMARY),
          site_inputs=lambda s: [s.resolve(s.lab.observations)], options=("command",)),
    # independent of the site's data: runs (and may fail) on its own
    Stage("simulate", stage_simulate, needs="none", tables=("simulation", "limits"),
          when=lambda s: s.has_simulation,
          writes=(registry.SIM_NC, registry.SIM_SUMMARY, registry.SIM_PROFILES),
          site_inputs=lambda s: [s.resolve(s.data["simulation"]["config"])]
          if "config" in s.data["simulation"] else [], options=("command",)),
    # run_info holds this run's timings: the report is rebuilt on every run
    Stage("report", stage_report, after=("*",), needs="none", tables=("*",),
          reads=(registry.CONES_SUMMARY, registry.MELT_FIT_JSON, registry.TRACKS,
                 registry.SIM_SUMMARY),
          writes=(registry.REPORT,), site_inputs=lambda s: [s.path], run_record=True),
)


def stage(name: str, stages: tuple[Stage, ...] | None = None) -> Stage:
    """The declaration of the stage ``name``."""
    for s in (STAGES if stages is None else stages):
        if s.name == name:
            return s
    raise KeyError(name)
