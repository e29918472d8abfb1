"""``dirtcone run``: one command from a site folder to a field report.

Stages, each a task on one site (:mod:`dirtcone.pipeline.tasks`), run through a
``concurrent.futures.Executor`` (serial, ``--workers N`` processes, or ``--scheduler``
Dask), cached by a hash of their inputs and options so that ``--resume`` skips what is
current:

field site: ``track`` (frames -> stabilisation.csv, tracks.csv, qa/) ->
``weather`` (station log -> aws.nc) -> ``melt`` (melt model fitted to the tracked z_ice, or
to a stake series -> melt_fit.json) -> ``cones`` (each cone's solar cone model with delta
and <Phi~> from the melt fit, f fitted to the tracked H(z_ice), the uncertainty band ->
cones.csv, cones_summary.json) -> ``report`` (report.html).

lab site: ``lab`` (theta, or the site's ``[model] fit``, fitted to measured H, e_t, z_ice)
-> ``report``.

Either kind, when the site file has ``[simulation]``: ``simulate`` (the 2D DEM-thermal
simulator -> simulation/sim.nc, summary.json, profiles.png), independent of the site's
data, so it runs (and may fail) on its own; the report shows it.

A failing stage of one site is reported (in the log, the report and the return value)
and the other sites go on; the later stages of that site are skipped.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dirtcone import __version__
from dirtcone.errors import ConfigError, DirtconeError, InputDataError, InputNotFoundError
from dirtcone.executors import make_executor
from dirtcone.io import sha256_file, write_json
from dirtcone.pipeline.site import SiteFile, cone_parameters, cone_sigmas, load_site_file
from dirtcone.pipeline.tasks import Task, TaskResult, run_tasks
from dirtcone.pipeline.tracking_summary import (
    frame_warnings,
    summarize_tracks,
    tracking_warnings,
)

log = logging.getLogger(__name__)

FIELD_STAGES = ("track", "weather", "melt", "cones", "simulate", "report")
LAB_STAGES = ("lab", "simulate", "report")
#: stages that do not need the site's earlier stages (they run even after a failure)
INDEPENDENT_STAGES = ("simulate", "report")


# ----------------------------------------------------------------------------- stages

def stage_track(site_path: str, out: str, config: dict | None = None,
                progress: bool = False) -> dict:
    """Frames -> stabilization.csv, tracks.csv and qa/ (the time-lapse tracker)."""
    from dirtcone.timelapse.process import run_track
    from dirtcone.timelapse.site import timelapse_site_from_mapping

    site = load_site_file(site_path)
    tl = timelapse_site_from_mapping(site.timelapse_tables(), base_dir=site.base_dir,
                                     where=site.path.name, source=site.path)
    if tl.picks_path is not None and not tl.picks_path.is_file():
        raise InputNotFoundError(f"{site.path.name} [camera] picks", tl.picks_path)
    paths = run_track(tl, out, picks=tl.picks_path, picks_mode=tl.camera.picks_mode,
                      command=f"dirtcone run {site_path}", progress=progress)
    tracks = _read_tracks(Path(out) / "tracks.csv")
    good = np.isfinite(tracks["H_m"])
    return {"n_frames": int(tracks["frame"].nunique()),
            "n_values": len(tracks), "n_good_values": int(good.sum()),
            "warnings": frame_warnings(_read_tracks(Path(out) / "stabilization.csv"))
            + tracking_warnings(summarize_tracks(tracks)),
            "outputs": sorted(str(p) for p in paths.values())}


def stage_weather(site_path: str, out: str, config: dict | None = None) -> dict:
    """Station log -> checked, site-corrected series aws.nc."""
    from dirtcone.provenance import provenance
    from dirtcone.weather.site import load_site
    from dirtcone.weather.station import load_weather, to_netcdf

    wsite = load_site(site_path)
    ds = load_weather(wsite)
    to_netcdf(ds, Path(out) / "aws.nc", record=provenance(
        inputs=[site_path, wsite.weather_file], command=f"dirtcone run {site_path}"))
    return {"n_times": int(ds.sizes["time"]), "variables": sorted(map(str, ds.data_vars)),
            "period_utc": [str(ds["time"].values[0])[:19], str(ds["time"].values[-1])[:19]]}


def ablation_from_tracks(tracks_csv: Path):
    """The ice-surface series the melt fit uses: z_ice averaged over the cones per frame
    (as the paper averaged its three cones' base points)."""
    from dirtcone.pipeline.melt_job import Ablation

    t = _read_tracks(tracks_csv)
    t = t[np.isfinite(t["z_ice_m"])]
    if t.empty:
        raise InputDataError("no frame has a usable z_ice: the tracker flagged every base "
                             "point (see qa/contact_sheet.png)", path=tracks_csv,
                             column="z_ice_m")
    mean = t.groupby("time", sort=True)["z_ice_m"].mean()
    import pandas as pd

    times = pd.to_datetime(mean.index, utc=True).tz_convert("UTC").tz_localize(None)
    return Ablation(path=tracks_csv, times=times.to_numpy(dtype="datetime64[ns]"),
                    z_ice_m=mean.to_numpy(dtype=float),
                    lines=np.arange(len(mean)) + 1)


def stage_melt(site_path: str, out: str, config: dict | None = None) -> dict:
    """The melt model fitted to z_ice(t): melt_fit.json and melt_fit.png."""
    import xarray as xr

    from dirtcone.pipeline.melt_job import fit_melt_series, read_ablation
    from dirtcone.pipeline.plots_melt import plot_melt_fit
    from dirtcone.provenance import provenance
    from dirtcone.weather.site import load_site

    site = load_site_file(site_path)
    wsite = load_site(site_path)
    out = Path(out)
    if site.melt.ablation:
        source = site.resolve(site.melt.ablation)
        ablation = read_ablation(source, timezone=wsite.site.timezone or "UTC")
    else:
        source = out / "tracks.csv"
        ablation = ablation_from_tracks(source)
    with xr.open_dataset(out / "aws.nc") as ds:
        ds = ds.load()
    result, plot_data = fit_melt_series(ds, ablation, model=site.melt.model,
                                        bootstrap=site.melt.bootstrap, seed=site.melt.seed,
                                        max_fill_gap_minutes=wsite.weather.qc.max_fill_gap_minutes)
    result["ablation_source"] = str(source)
    result["provenance"] = provenance(config={"melt": site.melt.__dict__},
                                      inputs=[site_path, source], seeds={"bootstrap":
                                                                         site.melt.seed})
    plot_melt_fit(plot_data, out / "melt_fit.png",
                  title=f"{site.name}: z_ice(t) and the melt fit ({result['model']})")
    write_json(out / "melt_fit.json", result)
    return {"model": result["model"], "rmse_m": result["rmse_m"]}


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


def stage_cones(site_path: str, out: str, config: dict | None = None) -> dict:
    """Each cone's model with f fitted to its tracked H(z_ice): cones.csv, cones_summary.json."""
    from dirtcone.model.fitting import (
        fit_parameter,
        prediction_band,
        propagate_input_uncertainty,
    )
    from dirtcone.pipeline.cone_job import ConeResult, summary_of, write_curves_csv
    from dirtcone.provenance import provenance

    site = load_site_file(site_path)
    out = Path(out)
    fit = json.loads((out / "melt_fit.json").read_text())
    known, fit_sig, notes = _melt_knowns(site, fit)
    tracks = _read_tracks(out / "tracks.csv")
    ab = ablation_from_tracks(out / "tracks.csv")
    z0 = float(ab.z_ice_m[0])
    lowering = {t: z0 - z for t, z in zip(_iso_utc(ab.times), ab.z_ice_m, strict=True)}
    results, summaries, errors = [], {}, {}
    for name in site.cone_models:
        try:
            p = cone_parameters(site, name, **known)
            obs = tracks[(tracks["cone"] == name) & np.isfinite(tracks["H_m"])]
            keys = _iso_utc(_to_utc64(obs["time"]))
            z_obs = np.array([lowering.get(k, np.nan) for k in keys])
            H_obs = obs["H_m"].to_numpy(dtype=float)
            ok = np.isfinite(z_obs) & (z_obs >= 0)
            z_obs, H_obs = z_obs[ok], H_obs[ok]
            fit_name = {"f": "f", "theta": "theta_deg", "delta": "delta_m"}.get(site.model.fit)
            fitted = None
            if fit_name is not None:
                fitted = fit_parameter(p, fit_name, z_obs, H_obs)
                p = fitted.params
            zmax = site.model.zmax_m or max(1.1 * float(np.max(z_obs, initial=0.0)), 0.05)
            from dirtcone.model.cone import cone_curve

            curve = cone_curve(p, zmax_m=zmax, n_points=site.model.n_points)
            sig = {k: v for k, v in {**fit_sig, **cone_sigmas(site, name)}.items()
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
            band = (prediction_band(p, curve.z_ice_m, sig, n_samples=site.model.band_samples,
                                    seed=0) if sig and site.model.band_samples else None)
            res = ConeResult(name, curve, band)
            results.append(res)
            s = summary_of(res)
            s["fit"] = fit_record
            s["band_sigmas"] = sig
            s["observed"] = {"n": int(z_obs.size), "z_ice_m": z_obs.tolist(),
                             "H_m": H_obs.tolist()}
            summaries[name] = s
        except DirtconeError as exc:
            log.error("cone %s: %s", name, exc)
            errors[name] = f"{type(exc).__name__}: {exc}"
    if not results:
        raise DirtconeError("no cone could be modelled: " + "; ".join(
            f"{k}: {v}" for k, v in errors.items()))
    write_curves_csv(results, out / "cones.csv")
    write_json(out / "cones_summary.json", {
        "cones": summaries, "errors": errors, "from_melt_fit": known, "notes": notes,
        "provenance": provenance(config={"model": site.model.__dict__},
                                 inputs=[site_path], seeds={"band": 0})})
    return {"cones": sorted(summaries), "errors": errors}


def stage_lab(site_path: str, out: str, config: dict | None = None) -> dict:
    """Lab site: the adjustable parameter fitted to measured z_ice, H (and h, e_t)."""
    from dirtcone.model.cone import cone_curve
    from dirtcone.model.fitting import fit_parameter
    from dirtcone.pipeline.cone_fit_job import read_cone_observations
    from dirtcone.pipeline.cone_job import ConeResult, summary_of, write_curves_csv
    from dirtcone.provenance import provenance

    site = load_site_file(site_path)
    out = Path(out)
    obs_path = site.resolve(site.lab.observations)
    obs = read_cone_observations(obs_path)
    name = next(iter(site.cone_models))
    p = cone_parameters(site, name)
    fit_name = {"f": "f", "theta": "theta_deg", "delta": "delta_m"}.get(site.model.fit)
    fitted = fit_parameter(p, fit_name, obs["z_ice_m"], obs["H_m"], h_m=obs["h_m"],
                           e_t_m=obs["e_t_m"]) if fit_name else None
    if fitted is not None:
        p = fitted.params
    zmax = site.model.zmax_m or 1.1 * float(np.nanmax(obs["z_ice_m"]))
    res = ConeResult(name, cone_curve(p, zmax_m=zmax, n_points=site.model.n_points), None)
    write_curves_csv([res], out / "cones.csv")
    s = summary_of(res)
    s["fit"] = fitted.as_dict() if fitted else None
    s["observed"] = {k: (None if v is None else v.tolist()) for k, v in obs.items()}
    write_json(out / "cones_summary.json", {
        "cones": {name: s}, "errors": {}, "notes": [f"lab site: {site.lab.observations}"],
        "provenance": provenance(config={"model": site.model.__dict__},
                                 inputs=[site_path, obs_path])})
    return {"cones": [name], "fit": s["fit"]}


def stage_simulate(site_path: str, out: str, config: dict | None = None) -> dict:
    """The site's ``[simulation]``: the 2D DEM-thermal simulator -> out/simulation/."""
    from dirtcone.pipeline.simulate_job import SUMMARY_KEYS, run_simulation_job
    from dirtcone.pipeline.site import simulation_config

    site = load_site_file(site_path)
    cfg, max_wall_s, path = simulation_config(site)
    summary = run_simulation_job(cfg, Path(out) / "simulation",
                                 command=f"dirtcone run {site_path}",
                                 inputs=[path] if path else (), max_wall_s=max_wall_s)
    return {k: summary.get(k) for k in SUMMARY_KEYS}


def stage_report(site_path: str, out: str, run_info: dict) -> dict:
    from dirtcone.pipeline.field_report import build_report

    path = build_report(load_site_file(site_path), Path(out), run_info)
    return {"report": str(path)}


# ----------------------------------------------------------------------------- helpers

def _read_tracks(path: Path):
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

@dataclass
class RunResult:
    out_dir: Path
    sites: dict[str, Path]                 #: site name -> its output folder
    results: list[TaskResult] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)    #: "stage[site]" -> error

    @property
    def ok(self) -> bool:
        return not self.failed


def _tables(site: SiteFile, *names: str) -> dict:
    """The site-file tables a stage depends on (its cache key), so that editing one table
    reruns only the stages that read it."""
    data = site.data
    out = {n: data.get(n) for n in names if n != "cones"}
    if "cones" in names:
        out["cones"] = data.get("cones", [])
    return out


def _stage_tasks(stage: str, site: SiteFile, out: Path, run_info: dict,
                 progress: bool = False) -> Task:
    sp, o = str(site.path), str(out)
    if stage == "track":
        return Task(stage, site.name, stage_track, {
            "site_path": sp, "out": o,
            "config": {**_tables(site, "camera"), "cones": site.timelapse_tables()["cones"]}},
            inputs=_frame_files(site),
            outputs=[out / "tracks.csv", out / "stabilization.csv"],
            options={"progress": progress})
    if stage == "weather":
        wfile = site.resolve(site.data.get("weather", {}).get("file", ""))
        return Task(stage, site.name, stage_weather, {
            "site_path": sp, "out": o, "config": _tables(site, "site", "weather")},
            inputs=[wfile], outputs=[out / "aws.nc"])
    if stage == "melt":
        extra = [site.resolve(site.melt.ablation)] if site.melt.ablation else []
        return Task(stage, site.name, stage_melt, {
            "site_path": sp, "out": o, "config": _tables(site, "site", "weather", "melt")},
            inputs=[out / "tracks.csv", out / "aws.nc", *extra],
            outputs=[out / "melt_fit.json", out / "melt_fit.png"])
    if stage == "cones":
        return Task(stage, site.name, stage_cones, {
            "site_path": sp, "out": o, "config": _tables(site, "model", "cones")},
            inputs=[out / "melt_fit.json", out / "tracks.csv"],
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
            "site_path": sp, "out": o, "config": _tables(site, "simulation")},
            inputs=extra, outputs=[sim / "sim.nc", sim / "summary.json", sim / "profiles.png"])
    if stage == "report":
        return Task(stage, site.name, stage_report, {"site_path": sp, "out": o,
                                                    "run_info": run_info},
                    inputs=[site.path, *[out / n for n in (
                        "cones_summary.json", "melt_fit.json", "tracks.csv",
                        "simulation/summary.json") if
                        (out / n).is_file()]],
                    outputs=[out / "report.html"])
    raise ValueError(stage)


def run_sites(site_paths: Sequence[str | os.PathLike], out_dir: str | os.PathLike, *,
              workers: int | None = None, scheduler: str | None = None, resume: bool = False,
              quiet: bool = False) -> RunResult:
    """Run every stage for every site; see the module docstring."""
    t_start = time.perf_counter()
    out_dir = Path(out_dir)
    sites = [load_site_file(p) for p in site_paths]     # every site checked before any work
    names = [s.name for s in sites]
    if len(set(names)) != len(names):
        raise ConfigError(f"two sites share a name: {names}; give each [site] name a "
                          f"different value")
    multi = len(sites) > 1
    out_of = {s.name: (out_dir / s.name if multi else out_dir) for s in sites}
    for o in out_of.values():
        o.mkdir(parents=True, exist_ok=True)
    log_path = _start_log(out_dir)
    result = RunResult(out_dir, out_of)
    timings: dict[str, dict[str, float]] = {s.name: {} for s in sites}
    warnings: dict[str, list[str]] = {s.name: [] for s in sites}
    alive = {s.name for s in sites}
    # per-frame bars only where they can be read: a terminal, one site at a time
    import sys

    show_progress = (not quiet and sys.stderr.isatty() and workers in (None, 1)
                     and scheduler is None)
    stages = [st for st in FIELD_STAGES if any(s.kind == "field" for s in sites)] + \
        [st for st in LAB_STAGES if any(s.kind == "lab" for s in sites)]
    stages = [*dict.fromkeys(s for s in stages if s != "report"), "report"]
    try:
        with make_executor(workers=workers, scheduler=scheduler) as ex:
            for stage in stages:
                # the report runs for every site: a failed one says what went wrong
                todo = [s for s in sites
                        if (s.name in alive or stage in INDEPENDENT_STAGES)
                        and stage in (FIELD_STAGES if s.kind == "field" else LAB_STAGES)
                        and (stage != "simulate" or s.has_simulation)]
                if not todo:
                    continue
                tasks = []
                for s in todo:
                    info = {"timings_s": timings[s.name], "failed": {
                        k: v for k, v in result.failed.items() if k.endswith(f"[{s.name}]")},
                        "log": str(log_path), "version": __version__}
                    tasks.append(_stage_tasks(stage, s, out_of[s.name], info,
                                              progress=show_progress))
                res = run_tasks(tasks, ex, cache_dir=out_dir / ".dirtcone" / "cache",
                                resume=resume, progress=not quiet, description=stage)
                for r in res:
                    result.results.append(r)
                    timings[r.entity][stage] = r.seconds
                    if r.status == "failed":
                        first = r.error.splitlines()[0]
                        result.failed[f"{stage}[{r.entity}]"] = first
                        log.error("site %s, stage %s failed: %s", r.entity, stage, first)
                        if stage not in INDEPENDENT_STAGES:
                            alive.discard(r.entity)
                            warnings[r.entity].append(f"stage {stage} failed: {first}")
                    elif isinstance(r.value, dict):
                        # stages run in workers: their warnings reach this log through
                        # the result (a cached stage's too, so a resumed run says it again)
                        for w in r.value.get("warnings", []):
                            log.warning("site %s, stage %s: %s", r.entity, stage, w)
    finally:
        _write_provenance(out_dir, sites, result, timings, time.perf_counter() - t_start)
        _stop_log()
    return result


def _write_provenance(out_dir, sites, result, timings, wall_s) -> None:
    from dirtcone.config import to_mapping

    inputs = {}
    for s in sites:
        inputs[str(s.path)] = sha256_file(s.path)
    write_json(out_dir / "provenance.json", {
        "software": "dirtcone", "version": __version__,
        "created_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "sites": {s.name: {"site_file": str(s.path), "kind": s.kind,
                           "config": to_mapping(dict(s.data)),
                           "output": str(result.sites[s.name])} for s in sites},
        "inputs_sha256": inputs,
        "seeds": {s.name: {"melt_bootstrap": s.melt.seed, "band": 0} for s in sites},
        "timings_s": timings, "wall_s": wall_s,
        "tasks": [{"stage": r.stage, "site": r.entity, "status": r.status,
                   "seconds": r.seconds} for r in result.results],
        "failed": result.failed,
    })


_LOG_HANDLERS: list[logging.Handler] = []


def _start_log(out_dir: Path) -> Path:
    logs = out_dir / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    path = logs / f"run-{_dt.datetime.now(_dt.UTC).strftime('%Y%m%dT%H%M%S')}.log"
    handler = logging.FileHandler(path, encoding="utf-8")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger("dirtcone")
    root.addHandler(handler)
    if root.level == logging.NOTSET or root.level > logging.INFO:
        root.setLevel(logging.INFO)
    _LOG_HANDLERS.append(handler)
    return path


def _stop_log() -> None:
    root = logging.getLogger("dirtcone")
    while _LOG_HANDLERS:
        h = _LOG_HANDLERS.pop()
        root.removeHandler(h)
        h.close()
