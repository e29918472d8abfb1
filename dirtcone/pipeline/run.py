"""``dirtcone run``: one command from a site folder to a field report.

Tasks (:mod:`dirtcone.pipeline.tasks`), each a stage of one site or one cone, run through a
``concurrent.futures.Executor`` (serial, ``--workers N`` processes, or ``--scheduler``
Dask), each submitted as soon as the tasks it needs have finished, cached by a hash of
their inputs and options so that ``--resume`` skips what is current:

field site: ``weather`` (station log -> aws.nc; first, as it takes seconds: a station log
that cannot be used fails the site before hours of tracking) -> ``track`` (frames ->
stabilisation.csv, tracks.csv, qa/) -> ``melt`` (melt model fitted to the tracked z_ice, or to a stake
series -> melt_fit.json) -> ``cone`` for each cone (its solar cone model with delta and
<Phi~> from the melt fit, f fitted to its tracked H(z_ice), the uncertainty band) ->
``cones`` (cones.csv, cones_summary.json) -> ``report`` (report.html).

lab site: ``lab`` (theta, or the site's ``[model] fit``, fitted to measured H, e_t, z_ice)
-> ``report``.

Either kind, when the site file has ``[simulation]``: ``simulate`` (the 2D DEM-thermal
simulator -> simulation/sim.nc, summary.json, profiles.png), independent of the site's
data, so it runs (and may fail) on its own; the report shows it.

A failing stage of one site is reported (in the log, the report and the return value)
and the other sites go on; the later stages of that site are skipped and their earlier
outputs moved aside (DIR/.dirtcone/stale/), so that the report shows nothing stale. A
failing cone is reported as ``cones[SITE/CONE]`` and the site's other cones go on.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import math
import os
import time
from collections.abc import Sequence
from concurrent.futures import FIRST_COMPLETED, wait
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dirtcone import __version__
from dirtcone.errors import ConfigError, DirtconeError, Terminated
from dirtcone.executors import make_executor
from dirtcone.io import (
    NETCDF_LOCK,
    FolderLock,
    check_inside,
    file_name,
    read_json_if_present,
    remove_temp_files,
    sha256_file,
    unique_file_names,
    write_json,
)
from dirtcone.pipeline.site import (
    SiteFile,
    cone_parameters,
    cone_sigmas,
    load_site_file,
    resolved_config,
    site_from_tables,
    timelapse_site,
    weather_site,
)
from dirtcone.pipeline.tasks import Task, TaskResult, TaskRunner, manifest_path, retire
from dirtcone.pipeline.tracking_summary import (
    frame_warnings,
    summarize_tracks,
    tracking_warnings,
)

log = logging.getLogger(__name__)

#: the stages of each kind of site (the graph: :func:`_site_nodes`)
FIELD_STAGES = ("track", "weather", "melt", "cone", "cones", "simulate", "report")
LAB_STAGES = ("lab", "simulate", "report")


# ----------------------------------------------------------------------------- stages
#
# Each stage gets the site-file tables its cache key was computed from (``config``) and
# builds its configuration from them: it never reads the site file again, so an edit made
# while a long stage runs cannot give a later stage other settings than its key records.

def _site(site_path: str, config: dict) -> SiteFile:
    return site_from_tables(site_path, config, complete=False)


def stage_track(site_path: str, out: str, config: dict, progress: bool = False,
                longitude_deg: float | None = None) -> dict:
    """Frames -> qa/setup.png (first), stabilization.csv, tracks.csv and qa/ (the
    time-lapse tracker); ``longitude_deg`` checks the camera clock against the sun."""
    from dirtcone.pipeline.setup_check import check_setup
    from dirtcone.timelapse.process import run_track

    site = _site(site_path, config)
    tl = timelapse_site(site)
    setup = check_setup(tl, Path(out) / "qa" / "setup.png",      # before the long part
                        longitude_deg=longitude_deg)
    paths = run_track(tl, out, picks=tl.picks_path, picks_mode=tl.camera.picks_mode,
                      command=f"dirtcone run {site_path}", progress=progress)
    tracks = _read_csv(Path(out) / "tracks.csv")
    good = np.isfinite(tracks["H_m"])
    # every file the tracker wrote (its QA figures too): a lost one reruns the stage
    written = {str(p) for p in paths.values()} | {
        str(p) for p in (Path(out) / "qa").glob("*.png")}
    return {"n_frames": int(tracks["frame"].nunique()),
            "n_values": len(tracks), "n_good_values": int(good.sum()),
            "warnings": setup.warnings
            + frame_warnings(_read_csv(Path(out) / "stabilization.csv"))
            + tracking_warnings(summarize_tracks(tracks)),
            "outputs": sorted(written)}


def stage_weather(site_path: str, out: str, config: dict) -> dict:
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
    to_netcdf(ds, Path(out) / "aws.nc", record=provenance(
        config={"site": to_mapping(wsite.site), "weather": to_mapping(wsite.weather)},
        inputs=[site_path, wsite.weather_file], command=f"dirtcone run {site_path}"))
    from dirtcone.pipeline.timezone_check import station_timezone_warning

    tz = station_timezone_warning(ds, wsite)      # the logger's clock against the sun
    return {"n_times": int(ds.sizes["time"]), "variables": sorted(map(str, ds.data_vars)),
            "period_utc": [str(ds["time"].values[0])[:19], str(ds["time"].values[-1])[:19]],
            "warnings": qc_notes + ([tz] if tz else [])}


def ablation_from_tracks(tracks_csv: Path, notes: list[str] | None = None):
    """The ablation series the melt fit uses (:mod:`dirtcone.pipeline.ablation`): z_ice
    averaged over the cones per frame, frames far outside the bulk of the sequence's times
    (:func:`~dirtcone.pipeline.ablation.time_outliers`) flagged ``time_outlier`` and left
    out, with a note appended to ``notes``."""
    from dirtcone.pipeline.ablation import ablation_from_tracks as from_tracks

    return from_tracks(tracks_csv, notes=notes)


def _weather_window(ds) -> tuple[np.datetime64, np.datetime64]:
    """The period the weather series covers (the start of its first averaging interval to
    the end of its last), as the melt fit reads it."""
    times = ds["time"].values.astype("datetime64[ns]")
    step = np.median(np.diff(times)) if times.size > 1 else np.timedelta64(0, "ns")
    label = ds.attrs.get("time_label", "end")
    return (times[0] - step, times[-1]) if label == "end" else (times[0], times[-1] + step)


def trim_to_weather(ablation, ds) -> tuple[object, str | None]:
    """The tracked series restricted to the weather's period, and a warning naming what was
    dropped (None when nothing was). No overlap at all is left to the fit's own error."""
    import dataclasses

    w0, w1 = _weather_window(ds)
    inside = (ablation.times >= w0) & (ablation.times <= w1)
    if inside.all() or not inside.any() or inside.sum() < 2:
        return ablation, None
    dropped = ablation.times[~inside]

    def fmt(t):
        return str(t)[:16].replace("T", " ")

    periods = []
    if (ablation.times < w0).any():
        periods.append(f"{fmt(dropped.min())} to {fmt(ablation.times[ablation.times < w0][-1])}")
    if (ablation.times > w1).any():
        periods.append(f"{fmt(ablation.times[ablation.times > w1][0])} to {fmt(dropped.max())}")
    message = (f"the weather covers only part of the tracked period: the melt fit uses the "
               f"{int(inside.sum())} frames from {fmt(ablation.times[inside][0])} to "
               f"{fmt(ablation.times[inside][-1])} UTC and leaves out {dropped.size} frames "
               f"({' and '.join(periods)} UTC, outside the station series {fmt(w0)} to "
               f"{fmt(w1)} UTC); extend the station log to use them")
    return dataclasses.replace(ablation, times=ablation.times[inside],
                               z_ice_m=ablation.z_ice_m[inside],
                               lines=ablation.lines[inside]), message


def stage_melt(site_path: str, out: str, config: dict) -> dict:
    """The melt model fitted to z_ice(t): melt_fit.json and melt_fit.png (as one set)."""
    import warnings as _warnings

    import xarray as xr

    from dirtcone.config import to_mapping
    from dirtcone.errors import DirtconeWarning
    from dirtcone.io import OutputSet
    from dirtcone.pipeline.melt_job import fit_melt_series, read_ablation
    from dirtcone.pipeline.plots_melt import plot_melt_fit
    from dirtcone.provenance import provenance

    site = _site(site_path, config)
    wsite = weather_site(site)
    out = Path(out)
    notes = []
    with NETCDF_LOCK, xr.open_dataset(out / "aws.nc") as ds:
        ds = ds.load()
    if site.melt.ablation:
        source = site.resolve(site.melt.ablation)
        ablation = read_ablation(source, timezone=wsite.site.timezone or "UTC")
    else:
        source = out / "tracks.csv"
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
        inputs=[site_path, source, out / "aws.nc"], seeds={"bootstrap": site.melt.seed})
    with OutputSet() as outputs:
        plot_melt_fit(plot_data, outputs.path(out / "melt_fit.png"),
                      title=f"{site.name}: z_ice(t) and the melt fit ({result['model']})")
        write_json(outputs.path(out / "melt_fit.json"), result)
    return {"model": result["model"], "rmse_m": result["rmse_m"], "warnings": notes}


def _melt_knowns(site: SiteFile, fit: dict) -> tuple[dict, dict, list[str]]:
    """alpha_ice, <Phi~> and delta for the cone model from the melt fit, with 1-sigma."""
    notes = []
    params = fit.get("params", {})
    known, sig = {}, {}
    alpha = params.get("alpha_ice")
    if alpha is not None:
        known["alpha_ice"] = alpha["value"]
        if alpha.get("stderr"):
            sig["alpha_ice"] = alpha["stderr"]
    elif fit.get("effective_albedo") is not None:
        known["alpha_ice"] = fit["effective_albedo"]["value"] if isinstance(
            fit["effective_albedo"], dict) else fit["effective_albedo"]
        notes.append("alpha_ice: the station's measured effective albedo")
    known["phi_tilde"] = fit.get("phi_tilde_mean")
    h = fit.get("h_eff_mean_W_m2K", {})
    if site.model.delta_m is None:
        if site.model.lambda_W_mK is None:
            raise ConfigError(f"{site.path.name} [model]: give lambda_W_mK (the dirt's "
                              f"conductivity, delta = lambda/h_eff) or delta_m")
        known["delta_m"] = site.model.lambda_W_mK / h["value"]
        if h.get("stderr"):
            sig["delta_m"] = known["delta_m"] * h["stderr"] / h["value"]
        notes.append(f"delta = lambda/h_eff = {site.model.lambda_W_mK} / "
                     f"{h['value']:.3g} = {known['delta_m'] * 100:.2f} cm")
    if site.model.alpha_dirt is None or known.get("alpha_ice") is None \
            or known.get("phi_tilde") is None:
        known.pop("alpha_ice", None)
        known.pop("phi_tilde", None)
        notes.append("no solar correction (needs alpha_dirt, alpha_ice and <Phi~>): the lab "
                     "form of the cone model")
    return known, sig, notes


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


def _heat_evidence(p) -> float | None:
    """The 2D/1D flux ratio at the centre of the initial pile (the report's "why 1D heat")."""
    from dirtcone.pipeline.cone_job import centre_flux_2d_over_1d

    if not (p.R0_m and p.e_t0_m and p.theta0_deg and p.delta_m):
        return None
    return centre_flux_2d_over_1d(p.R0_m, p.e_t0_m, p.theta0_deg, p.delta_m)


def stage_cone(site_path: str, out: str, config: dict, cone: str, work: str) -> dict:
    """One cone's model with f fitted to its tracked H(z_ice), the band: ``work`` (JSON:
    the curve, the band, the summary), which the ``cones`` stage gathers."""
    from dirtcone.config import to_mapping
    from dirtcone.model.cone import cone_curve
    from dirtcone.model.fitting import (
        fit_parameter,
        prediction_band,
        propagate_input_uncertainty,
    )
    from dirtcone.pipeline.cone_job import ConeResult, summary_of

    site = _site(site_path, config)
    out = Path(out)
    fit = json.loads((out / "melt_fit.json").read_text())
    known, fit_sig, _ = _melt_knowns(site, fit)
    tracks = _read_csv(out / "tracks.csv")
    notes: list[str] = []
    # the lowering since the first frame the melt fit kept (no time outlier)
    ab = ablation_from_tracks(out / "tracks.csv", notes)
    z0 = float(ab.z_ice_m[0])
    lowering = {t: z - z0 for t, z in zip(_iso_utc(ab.times), ab.z_ice_m, strict=True)}
    try:
        p = cone_parameters(site, cone, **known)
        obs = tracks[(tracks["cone"] == cone) & np.isfinite(tracks["H_m"])]
        keys = _iso_utc(_to_utc64(obs["time"]))
        z_obs = np.array([lowering.get(k, np.nan) for k in keys])
        H_obs = obs["H_m"].to_numpy(dtype=float)
        ok = np.isfinite(z_obs) & (z_obs >= 0)
        z_obs, H_obs = z_obs[ok], H_obs[ok]
        t_obs = [k for k, good in zip(keys, ok, strict=True) if good]
        fit_name = {"f": "f", "theta": "theta_deg", "delta": "delta_m"}.get(site.model.fit)
        fitted = None
        if fit_name is not None:
            fitted = fit_parameter(p, fit_name, z_obs, H_obs)
            p = fitted.params
        zmax = site.model.zmax_m or max(1.1 * float(np.max(z_obs, initial=0.0)), 0.05)
        curve = cone_curve(p, zmax_m=zmax, n_points=site.model.n_points)
    except DirtconeError as exc:
        message = f"cone {cone!r}: {exc}; {_cone_advice(site, cone)}"
        try:
            error = type(exc)(message)
        except TypeError:                   # an error class with other arguments
            error = DirtconeError(message)
        raise error from None
    sig = {k: v for k, v in {**fit_sig, **cone_sigmas(site, cone)}.items()
           if v and getattr(p, k, None) is not None}
    fit_record = fitted.as_dict() if fitted is not None else None
    if fitted is not None:
        # the fit's error given its inputs, plus what their own 1-sigma adds
        # (the melt fit's alpha_ice and delta, the pile's V0, e_t0, R0)
        prop = propagate_input_uncertainty(fitted, z_obs, H_obs, sig)
        fit_record.update(stderr=prop.stderr_total, stderr_fit=prop.stderr_fit,
                          stderr_inputs=prop.contributions)
        if prop.failed:
            fit_record["warnings"].append(
                "input uncertainty not propagated for " + ", ".join(prop.failed))
    if fitted is not None and math.isfinite(fitted.stderr):
        # the band samples the inputs itself: the fit's conditional error here
        sig[fit_name] = fitted.stderr
    band = None
    if sig and site.model.band_samples:
        try:
            band = prediction_band(p, curve.z_ice_m, sig, n_samples=site.model.band_samples,
                                   seed=0)
        except DirtconeError as exc:      # the fit stands; the band is left out
            note = f"no uncertainty band drawn: {exc}"
            log.warning("cone %s: %s", cone, note)
            notes.append(f"{cone}: {note}")
            if fit_record is not None:
                fit_record.setdefault("warnings", []).append(note)
    s = summary_of(ConeResult(cone, curve, band))
    s["heat_2d_over_1d_centre"] = _heat_evidence(p)
    s["fit"] = fit_record
    s["band_sigmas"] = sig
    s["observed"] = {"n": int(z_obs.size), "z_ice_m": z_obs.tolist(), "H_m": H_obs.tolist(),
                     "time_utc": t_obs}
    write_json(work, {
        "cone": cone, "summary": s, "notes": notes,
        "config": {"model": to_mapping(site.model), "cone": to_mapping(site.cone_models[cone])},
        "curve": {"z_ice_m": curve.z_ice_m.tolist(), "h_m": curve.h_m.tolist(),
                  "e_t_m": curve.e_t_m.tolist(), "H_m": curve.H_m.tolist(),
                  "regime": [str(r) for r in curve.regime]},
        "band": None if band is None else {"H_lower_m": band.H_lower_m.tolist(),
                                           "H_upper_m": band.H_upper_m.tolist()}})
    return {"cone": cone, "outcome": s.get("outcome"), "warnings": notes}


def stage_cones(site_path: str, out: str, config: dict, works: dict[str, str],
                errors: dict[str, str]) -> dict:
    """The cones' results (``works``: cone -> its stage_cone file) gathered into cones.csv
    and cones_summary.json, written as one set; ``errors``: the cones that failed."""
    from types import SimpleNamespace

    from dirtcone.config import to_mapping
    from dirtcone.io import OutputSet
    from dirtcone.pipeline.cone_job import write_curves_csv
    from dirtcone.provenance import csv_header_lines, provenance

    if not works:
        raise DirtconeError("no cone could be modelled: " + "; ".join(
            f"{k}: {v}" for k, v in errors.items()))
    site = _site(site_path, config)
    out = Path(out)
    known, _, notes = _melt_knowns(site, json.loads((out / "melt_fit.json").read_text()))
    results, summaries = [], {}
    for name in site.cone_models:           # in the site file's order
        if name not in works:
            continue
        doc = json.loads(Path(works[name]).read_text())
        c = {k: np.asarray(v) for k, v in doc["curve"].items()}
        band = None if doc["band"] is None else SimpleNamespace(
            **{k: np.asarray(v, dtype=float) for k, v in doc["band"].items()})
        results.append(SimpleNamespace(name=name, curve=SimpleNamespace(**c), band=band))
        summaries[name] = doc["summary"]
        notes.extend(doc.get("notes", []))
    notes = list(dict.fromkeys(notes))     # a note that each cone made (a time outlier): once
    record = provenance(config={"model": to_mapping(site.model),
                                "cones": {k: to_mapping(v) for k, v in site.cone_models.items()},
                                "from_melt_fit": known},
                        inputs=[site_path, out / "melt_fit.json", out / "tracks.csv"],
                        seeds={"band": 0}, command=f"dirtcone run {site_path}")
    with OutputSet() as outputs:
        write_curves_csv(results, outputs.path(out / "cones.csv"),
                         header_lines=csv_header_lines(record), cone_column=True)
        write_json(outputs.path(out / "cones_summary.json"), {
            "cones": summaries, "errors": errors, "from_melt_fit": known, "notes": notes,
            "provenance": record})
    return {"cones": sorted(summaries), "errors": errors}


def stage_lab(site_path: str, out: str, config: dict) -> dict:
    """Lab site: the adjustable parameter fitted to measured z_ice, H (and h, e_t), with the
    band that ``[cones.model.sigma]`` (and the fit's error) put around the model."""
    from dirtcone.config import to_mapping
    from dirtcone.io import OutputSet
    from dirtcone.model.cone import cone_curve
    from dirtcone.model.fitting import fit_parameter, prediction_band
    from dirtcone.pipeline.cone_fit_job import read_cone_observations
    from dirtcone.pipeline.cone_job import ConeResult, summary_of, write_curves_csv
    from dirtcone.provenance import csv_header_lines, provenance

    site = _site(site_path, config)
    out = Path(out)
    obs_path = site.resolve(site.lab.observations)
    obs = read_cone_observations(obs_path)
    if len(site.cone_models) != 1:          # load_site_file refuses this already
        raise ConfigError(f"{Path(site_path).name}: a lab site models exactly one pile")
    name = next(iter(site.cone_models))
    p = cone_parameters(site, name)
    fit_name = {"f": "f", "theta": "theta_deg", "delta": "delta_m"}.get(site.model.fit)
    fitted = fit_parameter(p, fit_name, obs["z_ice_m"], obs["H_m"], h_m=obs["h_m"],
                           e_t_m=obs["e_t_m"]) if fit_name else None
    if fitted is not None:
        p = fitted.params
    zmax = site.model.zmax_m or 1.1 * float(np.nanmax(obs["z_ice_m"]))
    curve = cone_curve(p, zmax_m=zmax, n_points=site.model.n_points)
    sig = {k: v for k, v in cone_sigmas(site, name).items()
           if v and getattr(p, k, None) is not None}
    if fitted is not None and math.isfinite(fitted.stderr) and fitted.stderr > 0:
        sig[fit_name] = fitted.stderr
    band = (prediction_band(p, curve.z_ice_m, sig, n_samples=site.model.band_samples, seed=0)
            if sig and site.model.band_samples else None)
    res = ConeResult(name, curve, band)
    s = summary_of(res)
    s["heat_2d_over_1d_centre"] = _heat_evidence(p)
    s["fit"] = fitted.as_dict() if fitted else None
    s["band_sigmas"] = sig
    s["observed"] = {k: (None if v is None else v.tolist()) for k, v in obs.items()}
    record = provenance(config={"model": to_mapping(site.model),
                                "cones": {name: to_mapping(site.cone_models[name])}},
                        inputs=[site_path, obs_path], seeds={"band": 0},
                        command=f"dirtcone run {site_path}")
    with OutputSet() as outputs:
        write_curves_csv([res], outputs.path(out / "cones.csv"),
                         header_lines=csv_header_lines(record), cone_column=True)
        write_json(outputs.path(out / "cones_summary.json"), {
            "cones": {name: s}, "errors": {}, "notes": [f"lab site: {site.lab.observations}"],
            "provenance": record})
    return {"cones": [name], "fit": s["fit"]}


def stage_simulate(site_path: str, out: str, config: dict) -> dict:
    """The site's ``[simulation]``: the 2D DEM-thermal simulator -> out/simulation/."""
    from dirtcone.pipeline.simulate_job import SUMMARY_KEYS, run_simulation_job
    from dirtcone.pipeline.site import simulation_config

    site = _site(site_path, config)
    cfg, max_wall_s, path = simulation_config(site)
    summary = run_simulation_job(cfg, Path(out) / "simulation",
                                 command=f"dirtcone run {site_path}",
                                 inputs=[path] if path else (), max_wall_s=max_wall_s,
                                 max_grains=site.limits.max_grains,
                                 max_heat_nodes=site.limits.max_heat_nodes)
    return {k: summary.get(k) for k in SUMMARY_KEYS}


def stage_report(site_path: str, out: str, config: dict, run_info: dict) -> dict:
    from dirtcone.pipeline.field_report import build_report

    path = build_report(_site(site_path, config), Path(out), run_info)
    return {"report": str(path)}


# ----------------------------------------------------------------------------- helpers

def _read_csv(path: Path):
    """A CSV written by dirtcone (its provenance in `#` lines)."""
    import pandas as pd

    return pd.read_csv(path, comment="#")


def _to_utc64(series) -> np.ndarray:
    import pandas as pd

    return pd.to_datetime(series, utc=True).dt.tz_localize(None).to_numpy(
        dtype="datetime64[ns]")


def _iso_utc(times) -> list[str]:
    return [str(t)[:19] for t in np.asarray(times, dtype="datetime64[s]")]


def _frame_files(site: SiteFile) -> list[Path]:
    cam = site.data.get("camera", {})
    folder = site.resolve(cam.get("frames", "frames"))
    if not folder.is_dir():
        return []
    files = sorted(p for p in folder.iterdir() if p.is_file())
    if cam.get("picks"):
        files.append(site.resolve(cam["picks"]))    # a changed pick re-runs the tracker
    return files


# ----------------------------------------------------------------------------- the run

#: the files a site's stages write in its output folder, and the folders they fill
SITE_OUTPUT_FILES = ("tracks.csv", "stabilization.csv", "point_quality.csv",
                     "picks_export.csv", "scale_check.csv", "picks_unused.csv",
                     "picks_validation.csv", "aws.nc", "melt_fit.json", "melt_fit.png",
                     "cones.csv", "cones_summary.json", "report.html")
SITE_OUTPUT_DIRS = ("qa", "simulation", ".dirtcone")
#: what the run writes at the top of DIR
RUN_OUTPUT_FILES = ("provenance.json",)
RUN_OUTPUT_DIRS = ("logs", ".dirtcone")


@dataclass
class RunResult:
    out_dir: Path
    sites: dict[str, Path]                 #: site name -> its output folder
    results: list[TaskResult] = field(default_factory=list)
    #: "stage[site]" (or "cones[site/cone]" for one cone) -> error
    failed: dict[str, str] = field(default_factory=dict)
    interrupted: bool = False

    @property
    def ok(self) -> bool:
        return not self.failed and not self.interrupted


def _tables(site: SiteFile, *names: str) -> dict:
    """The site-file tables a stage depends on (its cache key), so that editing one table
    reruns only the stages that read it."""
    data = site.data
    out = {n: data[n] for n in names if n != "cones" and n in data}
    if "cones" in names:
        out["cones"] = data.get("cones", [])
    return out


def _stage_tasks(stage: str, site: SiteFile, out: Path, run_info: dict,
                 progress: bool = False) -> Task:
    sp, o = str(site.path), str(out)
    if stage == "track":
        tl = site.timelapse_tables()
        return Task(stage, site.name, stage_track, {
            "site_path": sp, "out": o,
            "config": {**_tables(site, "camera"), "cones": tl["cones"]},
            "longitude_deg": site.data.get("site", {}).get("longitude_deg")},
            inputs=_frame_files(site),
            outputs=[out / n for n in ("tracks.csv", "stabilization.csv", "point_quality.csv",
                                       "picks_export.csv", "scale_check.csv",
                                       "picks_unused.csv", "picks_validation.csv")]
            + sorted((out / "qa").glob("*.png")),
            options={"progress": progress})
    if stage == "weather":
        wfile = weather_site(site).weather_file
        return Task(stage, site.name, stage_weather, {
            "site_path": sp, "out": o, "config": _tables(site, "site", "weather")},
            inputs=[wfile], outputs=[out / "aws.nc"])
    if stage == "melt":
        extra = [site.resolve(site.melt.ablation)] if site.melt.ablation else []
        return Task(stage, site.name, stage_melt, {
            "site_path": sp, "out": o, "config": _tables(site, "site", "weather", "melt")},
            inputs=[out / "tracks.csv", out / "aws.nc", *extra],
            outputs=[out / "melt_fit.json", out / "melt_fit.png"])
    if stage == "cone":
        cone = run_info["cone"]
        table = [c for c in site.data.get("cones", []) if c.get("name") == cone]
        return Task(stage, f"{site.name}/{cone}", stage_cone, {
            "site_path": sp, "out": o, "config": {**_tables(site, "model"), "cones": table},
            "cone": cone, "work": str(_cone_work(out, cone))},
            inputs=[out / "melt_fit.json", out / "tracks.csv"],
            outputs=[_cone_work(out, cone)])
    if stage == "cones":
        works = {c: str(_cone_work(out, c)) for c in run_info.get("ok", [])}
        return Task(stage, site.name, stage_cones, {
            "site_path": sp, "out": o, "config": _tables(site, "model", "cones"),
            "works": works, "errors": run_info.get("errors", {})},
            inputs=[out / "melt_fit.json", out / "tracks.csv", *works.values()],
            outputs=[out / "cones.csv", out / "cones_summary.json"])
    if stage == "lab":
        return Task(stage, site.name, stage_lab, {
            "site_path": sp, "out": o, "config": _tables(site, "lab", "model", "cones")},
            inputs=[site.resolve(site.lab.observations)],
            outputs=[out / "cones.csv", out / "cones_summary.json"])
    if stage == "simulate":
        cfg = site.data.get("simulation", {})
        extra = [site.resolve(cfg["config"])] if "config" in cfg else []
        sim = out / "simulation"
        return Task(stage, site.name, stage_simulate, {
            "site_path": sp, "out": o, "config": _tables(site, "simulation", "limits")},
            inputs=extra, outputs=[sim / "sim.nc", sim / "summary.json", sim / "profiles.png"])
    if stage == "report":
        # run_info holds this run's timings: the report is rebuilt on every run
        return Task(stage, site.name, stage_report, {
            "site_path": sp, "out": o, "config": dict(site.data), "run_info": run_info},
            inputs=[site.path, *[out / n for n in (
                "cones_summary.json", "melt_fit.json", "tracks.csv",
                "simulation/summary.json") if (out / n).is_file()]],
            outputs=[out / "report.html"])
    raise ValueError(stage)


def _cone_work(out: Path, cone: str) -> Path:
    return out / ".dirtcone" / "cones" / f"{file_name(cone, key=f'cone {cone!r}')}.json"


@dataclass
class _Node:
    """One task of the run's graph: a stage of a site (or of one of its cones)."""

    site: SiteFile
    stage: str
    label: str
    deps: tuple[str, ...]
    #: "all": runs when every dependency succeeded; "any": when one did (a site's cones
    #: gathered); "none": whatever they did (simulate, report)
    needs: str = "all"
    extra: dict = field(default_factory=dict)
    state: str = "pending"      # running, done, cached, failed, skipped


def _site_nodes(site: SiteFile) -> list[_Node]:
    n = site.name
    nodes = []
    if site.kind == "field":
        cones = [_Node(site, "cone", f"cone[{n}/{c}]", (f"melt[{n}]",), extra={"cone": c})
                 for c in site.cone_models]
        # the station log first (seconds): a bad one fails the site before hours of
        # tracking
        nodes += [_Node(site, "weather", f"weather[{n}]", ()),
                  _Node(site, "track", f"track[{n}]", (f"weather[{n}]",)),
                  _Node(site, "melt", f"melt[{n}]", (f"track[{n}]", f"weather[{n}]"))]
        if cones:       # no [cones.model]: a first look at tracking, station and melt
            nodes += [*cones, _Node(site, "cones", f"cones[{n}]",
                                    tuple(c.label for c in cones), needs="any")]
    else:
        nodes.append(_Node(site, "lab", f"lab[{n}]", ()))
    if site.has_simulation:
        nodes.append(_Node(site, "simulate", f"simulate[{n}]", (), needs="none"))
    nodes.append(_Node(site, "report", f"report[{n}]", tuple(x.label for x in nodes),
                       needs="none"))
    return nodes


def check_run_options(workers: int | None, scheduler: str | None,
                      timeout_s: float = 5.0) -> None:
    """Refuse bad executor options before anything is written: ``workers`` below 1, both
    options at once, or a scheduler that does not answer within ``timeout_s``."""
    import socket
    from urllib.parse import urlparse

    if workers is not None and scheduler is not None:
        raise ConfigError("give either --workers or --scheduler, not both")
    if workers is not None and (not isinstance(workers, int) or workers < 1):
        raise ConfigError(f"--workers must be at least 1, got {workers}")
    if scheduler is None:
        return
    url = urlparse(scheduler if "://" in scheduler else f"tcp://{scheduler}")
    if url.scheme not in ("tcp", "tls") or not url.hostname:
        return          # inproc://, ucx://...: left to Dask to check
    port = url.port or 8786
    try:
        with socket.create_connection((url.hostname, port), timeout=timeout_s):
            pass
    except OSError as exc:
        raise ConfigError(f"--scheduler {scheduler}: no Dask scheduler answers at "
                          f"{url.hostname}:{port} within {timeout_s:g} s ({exc.strerror or exc}); "
                          f"start one (dask scheduler) or check the address") from None


def _load_sites(site_paths) -> list[SiteFile]:
    """Every site file read and checked (each path once), before any work."""
    seen, sites = set(), []
    for p in site_paths:
        key = Path(p).resolve()
        if key in seen:
            log.warning("site file %s given twice: run once", p)
            continue
        seen.add(key)
        sites.append(load_site_file(p))
    by_name: dict[str, list[str]] = {}
    for s in sites:
        by_name.setdefault(s.name, []).append(str(s.path))
    shared = {k: v for k, v in by_name.items() if len(v) > 1}
    if shared:
        name, files = next(iter(shared.items()))
        raise ConfigError(f"the site files {' and '.join(files)} share the [site] name "
                          f"{name!r} (their outputs would mix): give each [site] name a "
                          f"different value")
    return sites


def _check_out_dir(out_dir: Path) -> None:
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError(f"--out {out_dir} is a file: give a folder (it is created if "
                          f"needed)")
    parent = next((p for p in [out_dir, *out_dir.parents] if p.exists()), None)
    if parent is not None and not os.access(parent, os.W_OK):
        raise ConfigError(f"--out {out_dir}: cannot create or write it ({parent} is not "
                          f"writable): give another folder")


def _site_inputs(site: SiteFile) -> dict[Path, str]:
    """Every file a site's run reads, with what it is."""
    inputs = {site.path.resolve(): "the site file"}
    if site.kind == "field":
        tl = timelapse_site(site)
        if tl.frames_dir.is_dir():
            for p in tl.frames_dir.iterdir():
                if p.is_file():
                    inputs[p.resolve()] = "a frame ([camera] frames)"
        if tl.picks_path is not None:
            inputs[tl.picks_path.resolve()] = "[camera] picks"
        inputs[weather_site(site).weather_file.resolve()] = "the station log ([weather] file)"
        if site.melt.ablation:
            inputs[site.resolve(site.melt.ablation)] = "[melt] ablation"
    if site.lab is not None:
        inputs[site.resolve(site.lab.observations)] = "[lab] observations"
    if site.has_simulation and "config" in site.data["simulation"]:
        inputs[site.resolve(site.data["simulation"]["config"])] = "[simulation] config"
    return inputs


def refuse_overwriting_inputs(sites: Sequence[SiteFile], out_of: dict[str, Path],
                              out_dir: Path) -> None:
    """ConfigError naming both paths when a file the run reads is one it would write (or
    lies in a folder it writes), or when outputs would land in a frames folder."""
    files: dict[Path, str] = {}
    folders: dict[Path, str] = {}
    for name, o in out_of.items():
        o = o.resolve()
        files.update({o / n: f"the output {n} of site {name}" for n in SITE_OUTPUT_FILES})
        folders.update({o / n: f"the output folder {n}/ of site {name}"
                        for n in SITE_OUTPUT_DIRS})
    root = out_dir.resolve()
    files.update({root / n: f"the run's {n}" for n in RUN_OUTPUT_FILES})
    folders.update({root / n: f"the run's folder {n}/" for n in RUN_OUTPUT_DIRS})
    advice = ("inputs are never overwritten: give another --out, or keep the input outside "
              "it (to correct the tracker's points, copy picks_export.csv next to the site "
              "file, correct it, and name the copy in [camera] picks)")
    for s in sites:
        for path, what in _site_inputs(s).items():
            if path in files:
                raise ConfigError(f"{path} is {what} of {s.path.name} and also "
                                  f"{files[path]} in {out_of[s.name]}: {advice}")
            for folder, fwhat in folders.items():
                if folder == path or folder in path.parents:
                    raise ConfigError(f"{path} is {what} of {s.path.name} and lies in "
                                      f"{fwhat} ({folder}), which the run writes: {advice}")
        if s.kind == "field":
            frames = timelapse_site(s).frames_dir.resolve()
            for name, o in out_of.items():
                if o.resolve() == frames:
                    raise ConfigError(f"--out {out_dir}: the outputs of site {name} would go "
                                      f"into the frames folder {frames} of {s.path.name} "
                                      f"(and be read as frames next time): give another "
                                      f"--out")


def _previous_record(out_dir: Path) -> dict | None:
    return read_json_if_present(out_dir / "provenance.json")


def _site_set(record: dict) -> dict[str, str]:
    return {name: str(Path(s.get("site_file", "")).resolve())
            for name, s in record.get("sites", {}).items()}


def _refuse_other_sites(out_dir: Path, sites: Sequence[SiteFile], force: bool) -> dict | None:
    """The previous record of DIR when it is of the same sites; a ConfigError when it names
    other sites (unless ``force``)."""
    prev = _previous_record(out_dir)
    if prev is None:
        return None
    now = {s.name: str(s.path.resolve()) for s in sites}
    before = _site_set(prev)
    if before == now:
        return prev
    if not force:
        listed = ", ".join(f"{k} ({v})" for k, v in sorted(before.items())) or "none"
        raise ConfigError(f"--out {out_dir} holds the results of other sites: {listed}; "
                          f"give another --out, or --force to run there (the earlier "
                          f"outputs are then moved to {out_dir / '.dirtcone' / 'stale'})")
    log.warning("--force: %s held the results of %s; they are replaced", out_dir, before)
    return None


def _run_graph(nodes: list[_Node], by_label: dict[str, _Node], runner: TaskRunner,
               running: dict, make_task, record, retire_skipped, bar) -> None:
    """Start every task whose dependencies have finished, wait for one to complete, repeat
    (no barrier per stage: one site's weather runs beside another's track)."""
    while True:
        started = True
        while started:
            started = False
            for node in nodes:
                if node.state != "pending" or any(
                        by_label[d].state in ("pending", "running") for d in node.deps):
                    continue
                ok = [by_label[d].state in ("done", "cached") for d in node.deps]
                started = True
                if (node.needs == "all" and not all(ok)) or (
                        node.needs == "any" and not any(ok)):
                    node.state = "skipped"      # an earlier stage failed: its old outputs go
                    retire_skipped(node)
                    if bar is not None:
                        bar.update(1)
                    continue
                out = runner.start(make_task(node))
                if isinstance(out, TaskResult):
                    record(node, out)
                    if bar is not None:
                        bar.update(1)
                else:
                    node.state = "running"
                    running[out] = node
        if not running:
            return
        finished, _ = wait(list(running), return_when=FIRST_COMPLETED)
        for fut in finished:
            record(running.pop(fut), runner.finish(fut))
            if bar is not None:
                bar.update(1)


def run_sites(site_paths: Sequence[str | os.PathLike], out_dir: str | os.PathLike, *,
              workers: int | None = None, scheduler: str | None = None, resume: bool = False,
              quiet: bool = False, force: bool = False) -> RunResult:
    """Run every stage for every site; see the module docstring.

    Before anything is written: the options are checked (``workers`` >= 1, the scheduler
    answers), every site file and the files it names are checked, no input may be an
    output, and a DIR that holds another set of sites is refused unless ``force``. Before
    a stage runs again, the outputs of its previous run are moved to DIR/.dirtcone/stale/;
    so are those of stages that do not run this time (an earlier stage of the site failed):
    whatever sits in DIR after the run is current.
    """
    t_start = time.perf_counter()
    check_run_options(workers, scheduler)
    out_dir = Path(out_dir)
    _check_out_dir(out_dir)
    sites = _load_sites(site_paths)
    multi = len(sites) > 1
    folders = unique_file_names({s.name: f"{s.path} [site] name" for s in sites},
                                what="site")
    out_of = {s.name: (out_dir / folders[s.name] if multi else out_dir) for s in sites}
    for s in sites:
        check_inside(out_of[s.name], out_dir, what=f"the output folder of site {s.name!r}")
        for cone in s.cone_models:
            check_inside(_cone_work(out_of[s.name], cone), out_dir,
                         what=f"the work file of cone {cone!r}")
    refuse_overwriting_inputs(sites, out_of, out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--out {out_dir}: cannot create it ({exc.strerror}): give "
                          f"another folder") from None
    lock = FolderLock(out_dir / ".dirtcone" / "lock", what=f"--out {out_dir}")
    lock.acquire()           # one run per DIR: a second one is refused at once
    try:
        return _run_locked(sites, out_dir, out_of, workers=workers, scheduler=scheduler,
                           resume=resume, quiet=quiet, force=force, t_start=t_start)
    finally:
        lock.release()


def _run_locked(sites: list[SiteFile], out_dir: Path, out_of: dict[str, Path], *,
                workers: int | None, scheduler: str | None, resume: bool, quiet: bool,
                force: bool, t_start: float) -> RunResult:
    """The run proper, while this process holds DIR's lock."""
    # what a killed run was writing (nobody else writes here while the lock is held)
    removed = remove_temp_files([*out_of.values(), *(o / d for o in out_of.values()
                                                     for d in ("qa", "simulation"))])
    removed += remove_temp_files([out_dir / ".dirtcone", out_dir / "logs"], recursive=True)
    removed += remove_temp_files([out_dir])
    previous = _refuse_other_sites(out_dir, sites, force)
    for o in out_of.values():
        try:
            o.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(f"--out {out_dir}: cannot create {o} ({exc.strerror}): give "
                              f"another folder") from None
    handler, log_path, saved_level = _start_log(out_dir)
    cache_dir, stale_dir = out_dir / ".dirtcone" / "cache", out_dir / ".dirtcone" / "stale"
    result = RunResult(out_dir, out_of)
    timings: dict[str, dict[str, float]] = {s.name: {} for s in sites}
    cached: dict[str, list[str]] = {s.name: [] for s in sites}
    warned: dict[str, list[str]] = {s.name: [] for s in sites}    # the stages' warnings
    import sys

    on_terminal = not quiet and sys.stderr.isatty()
    # per-frame bars only where they can be read: a terminal, one site at a time
    show_progress = on_terminal and workers in (None, 1) and scheduler is None
    nodes = [n for s in sites for n in _site_nodes(s)]
    by_label = {n.label: n for n in nodes}
    error = None
    log.info("dirtcone %s run of %s into %s (workers=%s, scheduler=%s, resume=%s)",
             __version__, ", ".join(str(s.path) for s in sites), out_dir, workers, scheduler,
             resume)
    if removed:
        log.warning("removed %d unfinished file(s) of an interrupted run: %s", len(removed),
                    ", ".join(str(p.relative_to(out_dir)) for p in removed))

    def make_task(node: _Node) -> Task:
        s = node.site
        info = dict(node.extra)
        if node.stage == "cones":
            info["ok"] = [by_label[d].extra["cone"] for d in node.deps
                          if by_label[d].state in ("done", "cached")]
            info["errors"] = {by_label[d].extra["cone"]: result.failed.get(
                f"cones[{s.name}/{by_label[d].extra['cone']}]", "not run")
                for d in node.deps if by_label[d].state not in ("done", "cached")}
        if node.stage == "report":
            info = {"timings_s": timings[s.name], "cached": cached[s.name],
                    # (a failed cone is in cones_summary.json, which the report reads)
                    "failed": {k: v for k, v in result.failed.items()
                               if k.endswith(f"[{s.name}]")},
                    "log": str(log_path), "version": __version__,
                    "warnings": list(dict.fromkeys(warned[s.name]))}
        return _stage_tasks(node.stage, s, out_of[s.name], info, progress=show_progress)

    def record(node: _Node, r: TaskResult) -> None:
        node.state = r.status
        result.results.append(r)
        name = node.stage if node.stage != "cone" else f"cone {node.extra['cone']}"
        timings[node.site.name][name] = r.seconds
        if r.status == "cached":
            cached[node.site.name].append(name)
        if r.status == "failed":
            first = r.error.splitlines()[0]
            key = (f"cones[{node.site.name}/{node.extra['cone']}]" if node.stage == "cone"
                   else node.label)
            result.failed[key] = first
        elif isinstance(r.value, dict):
            # stages run in workers: their warnings reach this log through the result
            # (a cached stage's too, so a resumed run says it again)
            for w in r.value.get("warnings", []):
                log.warning("site %s, stage %s: %s", node.site.name, node.stage, w)
                warned[node.site.name].append(str(w))

    def retire_interrupted(node: _Node) -> None:
        retire(make_task(node), cache_dir, stale_dir)
        log.info("%s not run (interrupted) after a stage it reads ran: its earlier outputs "
                 "moved aside", node.label)

    def retire_skipped(node: _Node) -> None:
        retire(make_task(node), cache_dir, stale_dir)
        log.info("%s skipped: an earlier stage failed", node.label)

    bar = None
    try:
        with make_executor(workers=workers, scheduler=scheduler) as ex:
            runner = TaskRunner(ex, cache_dir=cache_dir, resume=resume, stale_dir=stale_dir)
            if on_terminal and not show_progress and len(nodes) >= 2:
                from tqdm import tqdm

                bar = tqdm(total=len(nodes), desc="tasks", unit="task", leave=False)
            running: dict = {}
            try:
                _run_graph(nodes, by_label, runner, running, make_task, record,
                           retire_skipped, bar)
            except BaseException:
                runner.cancel()             # what has not started is not started
                raise
    except KeyboardInterrupt as exc:
        result.interrupted = True
        how = "SIGTERM" if isinstance(exc, Terminated) else "Ctrl-C"
        error = f"interrupted ({how})"
        log.error("interrupted (%s) after %d task(s); the stages finished are kept: "
                  "rerun with --resume", how, len(result.results))
        _retire_downstream(nodes, retire_interrupted)
        raise
    except BaseException as exc:
        error = f"{type(exc).__name__}: {exc}"
        log.error("the run stopped: %s", error)
        raise
    finally:
        if bar is not None:
            bar.close()
        try:
            _write_provenance(out_dir, sites, result, timings, cached,
                              time.perf_counter() - t_start, previous, error)
        finally:
            _stop_log(handler, saved_level)
    return result


def _retire_downstream(nodes: list[_Node], retire_node) -> None:
    """After an interruption: the earlier outputs of every stage that did not run but reads
    (directly or not) a stage that ran or was running are moved aside, so that no result
    of the old inputs sits beside the new ones as if current (review 6, s1)."""
    touched = {n.label for n in nodes if n.state in ("running", "done")}
    for node in nodes:                      # (in dependency order)
        if node.state == "pending" and any(d in touched for d in node.deps):
            touched.add(node.label)
            try:
                retire_node(node)
            except (OSError, DirtconeError) as exc:   # never hide the interruption
                log.warning("%s: earlier outputs not moved aside: %s", node.label, exc)


def _write_provenance(out_dir, sites, result, timings, cached, wall_s, previous,
                      error) -> None:
    """DIR/provenance.json: written when a task ran (merged with the previous record of the
    same sites for the stages not run again); otherwise only the previous record's
    ``last_run`` says what happened."""
    now = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    last_run = {"created_utc": now, "interrupted": result.interrupted, "error": error,
                "n_tasks": len(result.results)}
    if not result.results and previous is not None:
        write_json(out_dir / "provenance.json", {**previous, "last_run": last_run})
        return
    # (no task finished and no earlier record: a record of this run all the same, so that
    # an interrupted run is never silent)
    # the previous record's entries for stages still current (their record is there)
    stages = {}
    for name, entry in (previous or {}).get("stages", {}).items():
        stage, _, entity = name.partition("[")
        if entry.get("status") != "failed" and _manifest_exists(out_dir, stage,
                                                                 entity.rstrip("]")):
            stages[name] = entry
    for r in result.results:
        stages[f"{r.stage}[{r.entity}]"] = {
            "status": r.status, "seconds": r.seconds, "key": r.key,
            "inputs_sha256": r.inputs_sha256,
            "error": r.error.splitlines()[0] if r.error else None}
    inputs = {}
    for s in sites:
        inputs[str(s.path)] = sha256_file(s.path)
    for entry in stages.values():
        inputs.update(entry.get("inputs_sha256") or {})
    resolved = {}
    for s in sites:
        try:
            resolved[s.name] = resolved_config(s)
        except DirtconeError as exc:        # a file vanished since the start
            resolved[s.name] = {"error": str(exc)}
    write_json(out_dir / "provenance.json", {
        "software": "dirtcone", "version": __version__, "created_utc": now,
        "sites": {s.name: {"site_file": str(s.path), "kind": s.kind,
                           "config": _plain_config(s.data),
                           "resolved_config": resolved[s.name],
                           "output": str(result.sites[s.name])} for s in sites},
        "inputs_sha256": inputs,
        "stages": stages,
        "seeds": {s.name: {"melt_bootstrap": s.melt.seed, "band": 0} for s in sites},
        "timings_s": timings, "cached": cached, "wall_s": wall_s,
        "tasks": [{"stage": r.stage, "site": r.entity, "status": r.status,
                   "seconds": r.seconds} for r in result.results],
        "failed": result.failed, "interrupted": result.interrupted, "error": error,
        "last_run": last_run,
    })


def _manifest_exists(out_dir: Path, stage: str, entity: str) -> bool:
    return manifest_path(out_dir / ".dirtcone" / "cache", stage, entity).is_file()


def _plain_config(data) -> dict:
    from dirtcone.config import to_mapping

    return to_mapping(dict(data))


def _start_log(out_dir: Path) -> tuple[logging.Handler, Path, int]:
    """A log file for this run (its own name: time to the microsecond and the pid) on the
    "dirtcone" logger at INFO; returns the handler, the path and the logger's old level."""
    logs = out_dir / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%S.%f")
    path = logs / f"run-{stamp}-{os.getpid()}.log"
    handler = logging.FileHandler(path, encoding="utf-8")
    handler.setLevel(logging.INFO)
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger("dirtcone")
    saved = root.level
    root.addHandler(handler)
    if root.level == logging.NOTSET or root.level > logging.INFO:
        root.setLevel(logging.INFO)
    return handler, path, saved


def _stop_log(handler: logging.Handler, saved_level: int) -> None:
    root = logging.getLogger("dirtcone")
    root.removeHandler(handler)
    handler.close()
    root.setLevel(saved_level)
