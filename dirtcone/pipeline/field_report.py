"""The field report of ``dirtcone run``: what a glaciologist needs to see, in one HTML file.

It carries the paper's views of the data: H against z_ice for each cone with the model and
its band; z_ice(t) with the melt fit; the station's radiation, temperature and wind with
their QC flags; the tracked points drawn on frames; the stabilisation residuals; the fitted
parameters with uncertainties (and, for a synthetic site with a truth file, how close they
are to the truth); the evidence behind each modelling choice; the time of each stage; and
every warning.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from dirtcone.errors import DirtconeError
from dirtcone.io import NETCDF_LOCK, read_json_if_present
from dirtcone.pipeline import outputs as registry
from dirtcone.pipeline.cone_job import ConesSummaryRecord
from dirtcone.pipeline.melt_job import MeltFitRecord
from dirtcone.pipeline.report import Figure, Link, Section, Table, write_report
from dirtcone.pipeline.site import SiteFile


def _plt():
    from dirtcone.plotting import figures

    plt = figures()   # (no pyplot: the backend is left alone)

    return plt


_load = read_json_if_present


def _pm(entry) -> str:
    if not entry:
        return "–"
    v, s = entry.get("value"), entry.get("stderr")
    if v is None:
        return "–"
    if s is None or not math.isfinite(s):
        return f"{v:.4g} (no stderr)"
    return f"{v:.4g} ± {s:.2g}"


#: (summary key, label, scale, unit) of the simulation table
_SIM_ROWS = (("n_grains", "grains", 1, ""), ("n_steps", "time steps", 1, ""),
             ("wall_s", "wall time", 1, "s"),
             ("particle_steps_per_s", "particle-steps per second", 1, ""),
             ("theta0_deg", "initial pile's side angle theta0", 1, "deg"),
             ("theta_cone_deg", "cone angle theta", 1, "deg"), ("A", "A = e_s/e_t", 1, ""),
             ("H_final_m", "final H", 1e3, "mm"), ("e_t_final_m", "final e_t", 1e3, "mm"),
             ("z_ice_final_m", "final z_ice", 1e3, "mm"),
             ("max_inertial_number", "largest inertial number", 1, ""))


def _simulation_section(folder: Path) -> Section | None:
    """The site's ``[simulation]`` run: its profiles, measured angles and the cone model's
    theta fitted to it (docs/simulator.md)."""
    summary = _load(folder / "summary.json")
    if summary is None:
        return None
    rows = []
    for key, label, scale, unit in _SIM_ROWS:
        v = summary.get(key)
        rows.append([label, None if v is None else float(f"{v * scale:.4g}"), unit])
    fit = summary.get("cone_model_fit") or {}
    text = ["A run of the bundled 2D DEM-thermal simulator (the site file's [simulation]): "
            "grains on melting ice, the heat flux solved through the grain layer. Its cone "
            "angle and A = e_s/e_t are measured on the profiles; the cone model's theta is "
            "fitted to its H(z_ice) and e_t(h), as the paper's Fig. 7 does."]
    if fit.get("theta_deg") is not None:
        rows.append(["cone model's theta fitted to the run", _pm(
            {"value": fit["theta_deg"], "stderr": fit.get("theta_stderr_deg")}), "deg"])
    figures = []
    if (folder / "profiles.png").is_file():
        figures.append(Figure.from_file(folder / "profiles.png", "Simulated profiles",
                                        "Ice line and grain-top profiles at the output "
                                        "times, and H(z_ice), e_t(h) with the fitted model."))
    return Section("Simulation", text=text, figures=figures,
                   tables=[Table(["quantity", "value", "unit"], rows)],
                   warnings=[f"simulation: {w}" for w in fit.get("warnings", [])])



# ----------------------------------------------------------------------------- numbers

def _round_sig(x: float, sig: int = 2) -> float:
    return 0.0 if x == 0 else round(x, -math.floor(math.log10(abs(x))) + sig - 1)


def pm(value, stderr=None, unit: str = "", scale: float = 1.0) -> str:
    """``value ± stderr unit``, the value rounded to the stderr's second significant digit
    (``1.417 ± 0.30`` never ``1.417 ± 0.3``); ``value unit`` without a stderr."""
    if value is None or not math.isfinite(value):
        return "–"
    v = value * scale
    u = f" {unit}" if unit else ""
    if stderr is None or not math.isfinite(stderr) or stderr <= 0:
        return f"{v:.4g}{u}"
    e = _round_sig(stderr * scale)
    decimals = max(0, -math.floor(math.log10(abs(e))) + 1)
    return f"{v:.{decimals}f} ± {e:.{decimals}f}{u}"


def verdict(recovered, truth, stderr=None, *, rel_tol: float = 0.03) -> tuple[str, str]:
    """(deviation text, verdict) of a recovered value against the truth: with a standard
    error, within 2 sigma "agrees", 2-3 sigma "marginal", beyond "differs"; without one,
    within ``rel_tol`` "agrees", up to 3 ``rel_tol`` "marginal"."""
    if recovered is None or truth is None:
        return "–", "–"
    if stderr:
        dev = (recovered - truth) / stderr
        return f"{dev:+.1f} sigma", ("agrees" if abs(dev) <= 2 else
                                     "marginal" if abs(dev) <= 3 else "differs")
    rel = (recovered - truth) / truth if truth else float("inf")
    return f"{100 * rel:+.1f} %", ("agrees" if abs(rel) <= rel_tol else
                                   "marginal" if abs(rel) <= 3 * rel_tol else "differs")


# ----------------------------------------------------------------------------- inputs

def _read_csv(path: Path):
    import pandas as pd

    return pd.read_csv(path, comment="#") if path.is_file() else None


def _aws_facts(aws: Path) -> dict | None:
    import json

    import xarray as xr

    if not aws.is_file():
        return None
    with NETCDF_LOCK, xr.open_dataset(aws) as ds:
        ds = ds.load()
    corr = json.loads(ds.attrs.get("site_correction", "{}"))
    qc = json.loads(ds.attrs.get("qc_summary", "{}"))
    t = ds["time"].values.astype("datetime64[m]")
    return {"ds": ds, "correction": corr, "qc": qc,
            "period": (str(t[0]).replace("T", " "), str(t[-1]).replace("T", " ")),
            "interval_min": (qc.get("nominal_interval_s") or 0) / 60,
            "source": ds.attrs.get("source_file", ""), "n": int(ds.sizes["time"])}


def _local(t_utc, zone: str) -> str:
    import zoneinfo

    import pandas as pd

    t = pd.Timestamp(t_utc)
    t = t.tz_localize("UTC") if t.tzinfo is None else t
    return f"{t.tz_convert(zoneinfo.ZoneInfo(zone)):%Y-%m-%d %H:%M} {zone}"


def _melt_lowering(melt: MeltFitRecord | None):
    """(times, observed lowering cm, {model: fitted lowering cm}, chosen) of the melt fit's
    series, or None for a fit written before the series were recorded."""
    from dirtcone.pipeline.report_figures import lowering_cm

    series = None if melt is None else melt.series
    if not series:
        return None
    conv = series.get("z_convention", "level")
    z = np.asarray(series["z_ice_m"], dtype=float)
    z0 = z[0] if conv == "level" else 0.0
    obs = lowering_cm(z, convention=conv) if conv != "level" else 100 * (z0 - z)
    fits = {k: (100 * (z0 - np.asarray(v, dtype=float)) if conv == "level"
                else lowering_cm(v, convention=conv))
            for k, v in series["fits_z_ice_m"].items()}
    times = np.asarray(series["time_utc"], dtype="datetime64[s]")
    return times, obs, fits, series.get("chosen", melt.model)


def _cone_scales(tracks: Path) -> dict:
    """Each cone's scale from tracks.csv's ``# cone_scales:`` header line ({} without)."""
    if not tracks.is_file():
        return {}
    with open(tracks, encoding="utf-8") as fh:
        for line in fh:
            if not line.startswith("#"):
                break
            if line.startswith("# cone_scales:"):
                return json.loads(line[len("# cone_scales:"):])
    return {}


# ----------------------------------------------------------------------------- sections

def _headline(site: SiteFile, out: Path, melt, aws, stab, cones, notes: list[str]) -> Section:
    rows = []
    sdata = site.data.get("site", {})
    where = ", ".join(x for x in (
        f"{sdata['latitude_deg']:.4f} N" if sdata.get("latitude_deg") is not None else "",
        f"{sdata['longitude_deg']:.4f} E" if sdata.get("longitude_deg") is not None else "",
        f"{sdata['altitude_m']:g} m a.s.l." if sdata.get("altitude_m") is not None else "")
        if x)
    rows.append(["site", f"{site.name} ({site.kind} site)" + (f"; {where}" if where else "")])
    cam = site.data.get("camera", {})
    zone = cam.get("timezone", "UTC")
    if stab is not None and len(stab):
        timed = stab[stab["time"].notna()]
        t0, t1 = timed["time"].min(), timed["time"].max()
        rows.append(["period of the frames", f"{str(t0)[:16].replace('T', ' ')} to "
                     f"{str(t1)[:16].replace('T', ' ')} UTC; {_local(t0, zone)[:16]} to "
                     f"{_local(t1, zone)} (the camera's zone)"])
        n_ok = int((stab["flag"].astype(str) == "ok").sum())
        rows.append(["frames good / total", f"{n_ok} / {len(stab)}"])
    low = _melt_lowering(melt)
    if low is not None:
        times, obs, _, _ = low
        days = (times[-1] - times[0]).astype("timedelta64[s]").astype(float) / 86400
        total = float(obs[-1] - obs[0])
        rate = total / days if days > 0 else float("nan")
        rows.append(["total ice lowering", f"{total:.1f} cm over {days:.1f} days "
                     f"({(melt.ablation_source if melt else '').split('/')[-1] or 'tracked'})"])
        rows.append(["mean melt rate", f"{rate:.2f} cm/day of ice"])
    if aws is not None:
        c = aws["correction"]
        if c.get("station_altitude_m") is not None and c.get("site_altitude_m") is not None:
            rows.append(["station to site", f"{c['station_altitude_m']:g} m -> "
                         f"{c['site_altitude_m']:g} m: air temperature "
                         f"{c.get('air_temperature_offset_K', 0):+.1f} K (lapse rate "
                         f"{c.get('lapse_rate_K_per_km', 0):g} K/km); shortwave x "
                         f"{c.get('shortwave_factor', 1):g}, wind x {c.get('wind_factor', 1):g}"])
        rows.append(["station series", f"{aws['period'][0]} to {aws['period'][1]} UTC, "
                     f"{aws['n']} steps of {aws['interval_min']:g} min"])
    scale = cam.get("scale")
    if scale:
        (x0, y0), (x1, y1) = scale["points_px"]
        px_m = math.hypot(x1 - x0, y1 - y0) / scale["length_m"]
        rows.append(["image scale", f"{px_m:.1f} px/m at the scale object (1 px = "
                     f"{1000 / px_m:.1f} mm), from {scale['length_m']:g} m between "
                     f"[camera.scale] points_px"])
    for name, sc in _cone_scales(out / "tracks.csv").items():
        rows.append([f"{name} scale", f"{sc['scale_method']}: {sc['px_per_m']:.1f} px/m along "
                     f"the vertical at the cone ({sc['vertical_lean_deg']:+.1f} deg from the "
                     f"image's y axis), {sc['ratio_to_single_scale']:.3f} x the single "
                     f"scale's H"])
    if cam.get("reference_frame"):
        rows.append(["reference frame", cam["reference_frame"]])
    if melt:
        rows.append(["melt model", f"{melt.model}: " + ", ".join(
            f"{_LABELS.get(k, k)} = {pm(v.value, v.stderr)}" for k, v in melt.params.items())])
    for name, c in cones.items():
        fit = c.fit
        if fit:
            rows.append([f"{name}", f"{fit.name} = {pm(fit.value, fit.stderr)}; "
                         f"{c.outcome or ''}"])
    return Section("Summary", tables=[Table([], rows)], text=notes,
                   lead="The facts to check against the field notes first.")


_INPUT_LABELS = {"V0_m3": "V0", "e_t0_m": "e_t0", "R0_m": "R0", "delta_m": "delta",
                 "alpha_ice": "alpha_ice", "theta0_deg": "theta0", "theta_deg": "theta"}

_LABELS = {"alpha_ice": "alpha_ice", "h_eff_W_m2K": "h_eff (W m-2 K-1)",
           "h0_W_m2K": "h0 (W m-2 K-1)", "beta_J_m3K": "beta (J m-3 K-1)"}


def _results(site: SiteFile, melt, cones, from_melt: dict) -> Section:
    from dirtcone.pipeline.report_figures import H_inf_uncertainty

    sec = Section("Results", lead="One row per cone, then the melt block; every value with "
                                  "its 1-sigma uncertainty.")
    rows = []
    for name, c in cones.items():
        fit = c.fit
        sH, se = H_inf_uncertainty(c.params, c.band_sigmas)
        rmse = None if fit is None else fit.rmse_m
        rows.append([name, f"{fit.name} = {pm(fit.value, fit.stderr)}" if fit
                     else "–", pm(c.H_inf_m, sH, "cm", 100),
                     pm(c.e_t_inf_m, se, "cm", 100), c.outcome or "–",
                     "–" if rmse is None else f"{rmse * 1000:.1f} mm",
                     "–" if c.n_observed is None else c.n_observed])
    if rows:
        sec.tables.append(Table(
            ["cone", "fitted", "H_inf", "e_t,inf", "outcome", "fit RMSE", "points"], rows,
            caption="H_inf, e_t,inf: the steady height and top thickness of the fitted model "
                    "(the fixed point of its growth law, the paper's 'Steady state'); their "
                    "uncertainty moves each uncertain input (the fitted "
                    "parameter's error given the inputs, and the inputs' own 1 sigma: "
                    "[cones.model.sigma]) by its sigma on its own and adds the changes in "
                    "quadrature"))
    if melt:
        p = melt.params
        mrows = [["melt model", melt.model, melt.selection_reason]]
        for k, v in p.items():
            mrows.append([_LABELS.get(k, k), pm(v.value, v.stderr), "fitted"])
        h = melt.h_eff_mean
        if "h_eff_W_m2K" not in p and h:
            mrows.append(["mean h_eff (W m-2 K-1)", pm(h.value, h.stderr), "over the series"])
        tf = melt.temperature_factor
        if tf is not None:
            mrows.append(["TF (mm w.e. d-1 K-1)", pm(tf.value, tf.stderr),
                          "temperature factor from h_eff"])
        phi = melt.phi_tilde_mean
        if phi is not None:
            parts = melt.document.get("phi_tilde_stderr_parts") or {}
            mrows.append(["<Phi~>", pm(phi.value, phi.stderr),
                          "mean shortwave over h_eff dT, from the station series and the "
                          "fit; 1 sigma from h_eff's error and the day-to-day spread of the "
                          "station's means" + (" (" + ", ".join(
                              f"{k} {v:.2g}" for k, v in parts.items() if v is not None)
                              + ")" if parts else "")])
        lam = site.model.lambda_W_mK
        if lam and h is not None and h.value:
            d = lam / h.value
            sd = d * h.stderr / h.value if h.stderr else None
            mrows.append(["delta = lambda/h_eff", pm(d, sd, "cm", 100),
                          f"lambda = {lam:g} W m-1 K-1 (given) over the fitted h_eff"])
        elif site.model.delta_m:
            mrows.append(["delta", pm(site.model.delta_m, None, "cm", 100), "given"])
        if from_melt.get("alpha_ice") is not None:
            mrows.append(["alpha_ice used by the cone model", pm(from_melt["alpha_ice"]),
                          "from the melt fit"])
        sec.tables.append(Table(["melt", "value ± 1 sigma", "note"], mrows))
    return sec


def _truth_section(site: SiteFile, out: Path, melt, cones, stab_px_per_m) -> Section | None:
    truth = _load(site.base_dir / "truth" / "truth.json")
    if not truth:
        return None
    rows = []
    p = {} if melt is None else melt.params
    tm = truth.get("melt", {})

    def add(label, rec, sig, true, unit="", scale=1.0, rel_tol=0.03):
        dev, ver = verdict(rec, true, sig, rel_tol=rel_tol)
        rows.append([label, pm(true, None, unit, scale), pm(rec, sig, unit, scale), dev, ver])

    melt_truth = {}
    for key in ("alpha_ice", "h_eff_W_m2K", "h0_W_m2K", "beta_J_m3K"):
        true = truth.get(key, tm.get(key))
        if key in p and true is not None:
            add(_LABELS.get(key, key), p[key].value, p[key].stderr, true)
            melt_truth[key] = true
    joint = None if melt is None else melt.joint_deviation(melt_truth)
    if joint is not None:
        # the parameters lie on a ridge: each may "agree" alone while the pair is far
        # outside the joint region, so the joint distance is the melt fit's verdict
        rows.append([" and ".join(_LABELS.get(k, k) for k in joint.names) + " jointly",
                     ", ".join(f"{melt_truth[k]:.4g}" for k in joint.names),
                     ", ".join(pm(p[k].value, p[k].stderr) for k in joint.names),
                     f"d2 = {joint.d2:.1f} (sqrt {joint.sqrt_d2:.1f}; p = "
                     f"{joint.p_value:.2g}, {joint.sigma_equivalent:.1f} sigma)",
                     joint.verdict])
    if melt and truth.get("phi_tilde") is not None and melt.phi_tilde_mean is not None:
        add("<Phi~>", melt.phi_tilde_mean.value, melt.phi_tilde_mean.stderr,
            truth["phi_tilde"])
    h = None if melt is None else melt.h_eff_mean
    lam = site.model.lambda_W_mK
    if truth.get("delta_m") is not None and lam and h is not None and h.value:
        d = lam / h.value
        add("delta", d, d * h.stderr / h.value if h.stderr else None,
            truth["delta_m"], "cm", 100)
    low = _melt_lowering(melt)
    if low is not None and tm.get("total_lowering_m") is not None:
        add("total lowering", (low[1][-1] - low[1][0]) / 100, None, tm["total_lowering_m"],
            "cm", 100)
    for name, c in cones.items():
        fit = c.fit
        if fit is not None and fit.name == "f" and truth.get("f") is not None:
            add(f"f of {name}", fit.value, fit.stderr, truth["f"])
    # tracking against the scene's truth, per cone
    scene = _read_csv(site.base_dir / "truth" / "scene_truth.csv")
    tracks = _read_csv(registry.TRACKS.at(out))
    if scene is not None and tracks is not None:
        m = tracks.merge(scene[["frame", "cone", "H_m", "z_ice_m"]], on=["frame", "cone"],
                         suffixes=("", "_true"))
        one_px = 1 / stab_px_per_m if stab_px_per_m else None
        for name, g in m.groupby("cone", sort=False):
            for col, label in (("H_m", "H"), ("z_ice_m", "z_ice")):
                ok = np.isfinite(g[col]) & np.isfinite(g[col + "_true"])
                if ok.sum() < 2:
                    continue
                err = g[col][ok] - g[col + "_true"][ok]
                rms = float(np.sqrt(np.mean(err ** 2)))
                ver = "–"
                if one_px:
                    ver = "agrees" if rms <= one_px else ("marginal" if rms <= 2 * one_px
                                                          else "differs")
                rows.append([f"{name}: tracked {label}, RMS error over {int(ok.sum())} frames",
                             "0", f"{rms * 1000:.1f} mm", "–" if not one_px else
                             f"{rms / one_px:.2f} px", ver])
    if not rows:
        return None
    return Section("Compared with the truth", tables=[Table(
        ["quantity", "truth", "recovered", "recovered - truth", "verdict"], rows,
        caption="Synthetic site: recovered against the truth it was rendered from. Verdict: "
                "within 2 sigma agrees, 2-3 sigma marginal, beyond differs; the melt "
                "parameters together by their joint (Mahalanobis) distance d2 with the fit's "
                "covariance, at the same probabilities (p >= 0.046 agrees, >= 0.0027 "
                "marginal): this, not the rows alone, is the melt fit's verdict; a value without "
                "a standard error: within 3 % agrees, 3-9 % marginal; tracking errors: "
                "within 1 px agrees, 1-2 px marginal. The standard errors cover the scatter "
                "of the data (inflated for correlated residuals), not a systematic bias of "
                "the tracked heights")],
        lead="Every recovered quantity that the truth files hold.")


def _truth_curves(site: SiteFile, melt) -> dict | None:
    """Per cone, (lowering cm, H cm) of the truth (frames.csv), its lowering counted from
    the first time of the melt series, as the tracked lowering is."""
    frames = _read_csv(site.base_dir / "truth" / "frames.csv")
    low = _melt_lowering(melt)
    if frames is None or "z_ice_m" not in frames.columns or low is None:
        return None
    import pandas as pd

    t = pd.to_datetime(frames["time_utc"], utc=True).dt.tz_localize(None).to_numpy(
        dtype="datetime64[s]")
    z = frames["z_ice_m"].to_numpy(dtype=float)
    z_start = float(np.interp(low[0][0].astype(float), t.astype(float), z))
    out = {}
    for col in frames.columns:
        if col.startswith("H_") and col.endswith("_m"):
            after = t >= low[0][0]
            out[col[2:-2]] = (100 * (z_start - z[after]), 100 * frames[col].to_numpy()[after])
    return out


def _inputs_and_outputs(site: SiteFile, out: Path, aws, stab, melt) -> Section:
    rows = [["site file", str(site.path)]]
    cam = site.data.get("camera", {})
    if cam:
        n = len(stab) if stab is not None else "?"
        rows.append(["frames", f"{site.resolve(cam.get('frames', 'frames'))} ({n} files, "
                     f"times from {cam.get('timestamp', 'exif')}, zone "
                     f"{cam.get('timezone', 'UTC')})"])
        if cam.get("picks"):
            rows.append(["manual picks", str(site.resolve(cam["picks"]))])
    if aws is not None:
        rows.append(["station log", f"{aws['source']} ({aws['period'][0]} to "
                     f"{aws['period'][1]} UTC, every {aws['interval_min']:g} min)"])
    if melt:
        rows.append(["ice-surface series of the melt fit", melt.ablation_source])
    truth = site.base_dir / "truth"
    if truth.is_dir():
        rows.append(["truth (synthetic site)", str(truth)])
    links = []
    for f in sorted(out.iterdir()):
        if f.is_file() and not f.name.startswith(".") and f.name != registry.REPORT.name:
            links.append([Link(f.name, f.name), registry.describe(f.name)])
    for f in sorted((out / "qa").glob("*.png")) if (out / "qa").is_dir() else []:
        links.append([Link(f"qa/{f.name}", f"qa/{f.name}"), "quality-check figure"])
    for f in sorted((out / "logs").glob("*")) if (out / "logs").is_dir() else []:
        links.append([Link(f"logs/{f.name}", f"logs/{f.name}"), "the run's log"])
    return Section("Inputs and outputs", tables=[
        Table(["input", "file"], rows),
        Table(["output file", "what it holds"], links,
              caption="Links open the files beside this report (copy the whole folder)")])


def _tracking_section(site: SiteFile, out: Path, stab, tracks) -> Section | None:
    import pandas as pd

    from dirtcone.pipeline.report_figures import (
        crop_strips,
        stabilization_figure,
        tracking_qc_figure,
    )
    from dirtcone.pipeline.tracking_summary import (
        frame_warnings,
        summarize_frames,
        summarize_tracks,
        tracking_warnings,
    )

    if tracks is None and stab is None:
        return None
    sec = Section("Tracking", lead="Did it track the right points? Crops at the camera's "
                                   "own pixels, then the registration and the tracked series.")
    qa = out / "qa"
    if (qa / "setup.png").is_file():
        sec.figures.append(Figure.from_file(
            qa / "setup.png", "The setup on the reference frame",
            "The static mask (shaded) with the stabiliser's textured patches in it (squares), "
            "the scale object's two points and length, and each cone's top (red), left base "
            "(green) and right base (blue) as the site file gives them."))
    cam = site.data.get("camera", {})
    if tracks is not None:
        picks = _read_csv(registry.PICKS_EXPORT.at(out))
        pq = _read_csv(registry.POINT_QUALITY.at(out))
        shown = tracks
        if pq is not None and len(pq):
            # the lowest correlation peak of the points that have one (a silhouette apex
            # has none), so that a frame's quality is never lost to one point's NaN
            q = pq.groupby(["frame", "cone"])["peak"].min().rename("q")
            shown = tracks.merge(q, left_on=["frame", "cone"], right_index=True, how="left")
            shown["quality"] = shown["q"]
        fig = crop_strips(shown, picks if picks is not None else pd.DataFrame(
            columns=["frame", "cone", "point", "x_px", "y_px"]),
            site.resolve(cam.get("frames", "frames")), zone=cam.get("timezone", "UTC"))
        if fig is not None:
            sec.figures.append(Figure.from_matplotlib(
                fig, "Each cone in the first, middle, last and lowest-quality frame",
                "Crops of the frames at their own resolution (each pixel drawn as a square, "
                "never smoothed), with the tracked top (red), left base (green) and right "
                "base (blue) and the flank lines between them; times are the camera's "
                "local time; quality: the lowest correlation peak of the tracked points.",
                dpi=100))
    if stab is not None:
        counts, _ = summarize_frames(stab)
        sec.text.append("Frames: " + ", ".join(f"{k} {v}" for k, v in counts.most_common())
                        + " (each file's reason is in stabilization.csv).")
        sec.warnings.extend(frame_warnings(stab))
        fig = stabilization_figure(stab)
        sec.figures.append(Figure.from_matplotlib(
            fig, "Registration of each frame to the reference",
            "Top: the RMS residual of the static points after registration (the reference "
            "frame dotted). Bottom: the frames that were not registered, by reason: they "
            "have no value, and are never drawn as a residual."))
    if tracks is not None:
        summaries = summarize_tracks(tracks)
        sec.tables.append(Table(
            ["cone", "frames", "good frames", "with H", "lost", "main reasons lost"],
            [s.as_row() for s in summaries.values()],
            caption="Per cone: frames that passed the frame checks (light, blur, fog, file), "
                    "and of those the frames where the tracker gave H; a flagged point gives "
                    "no value rather than a guess"))
        sec.warnings.extend(tracking_warnings(summaries))
        fig = tracking_qc_figure(tracks)
        if fig is not None:
            sec.figures.append(Figure.from_matplotlib(
                fig, "Tracked lowering and H",
                "Top: the ice lowering, the mean of the cones' base points. Middle: each "
                "cone's lowering minus that mean (a cone whose base points drift stands "
                "out). Bottom: each cone's H."))
    if (qa / "contact_sheet.png").is_file():
        sec.figures.append(Figure.from_file(
            qa / "contact_sheet.png", "Contact sheet",
            "Whole frames across the sequence with the tracked points and each frame's flag "
            "(red top, green left base, blue right base)."))
    return sec


def build_report(site: SiteFile, out: Path, run_info: dict) -> Path:
    from dirtcone.pipeline.plots_station import qc_table, station_figure
    from dirtcone.pipeline.report_figures import cones_figure, melt_figure, melt_ridge_figure

    melt_doc = _load(registry.MELT_FIT_JSON.at(out))
    melt = MeltFitRecord(melt_doc) if melt_doc else None
    summary = ConesSummaryRecord(_load(registry.CONES_SUMMARY.at(out)) or {})
    cones = summary.cones
    stab = _read_csv(registry.STABILIZATION.at(out))
    tracks = _read_csv(registry.TRACKS.at(out))
    aws = _aws_facts(registry.AWS.at(out))
    errors = [f"stage {k}: {v}" for k, v in run_info.get("failed", {}).items()]
    errors += [f"cone {k}: {v}" for k, v in summary.errors.items()]
    cam = site.data.get("camera", {})
    px_per_m = None
    if cam.get("scale"):
        (x0, y0), (x1, y1) = cam["scale"]["points_px"]
        px_per_m = math.hypot(x1 - x0, y1 - y0) / cam["scale"]["length_m"]
    info = []          # information, not warnings
    for n in summary.notes:
        info.append(n if n.endswith(".") else n + ".")
    if site.kind == "field" and not site.cone_models:
        info.append("No cone has a [cones.model] table: this run tracked the cones, read the "
                    "station and fitted the melt model; add each pile's [cones.model] "
                    "(e_t0_m and V0_m3 or R0_m) to model the cones.")
    sections = [_headline(site, out, melt, aws, stab, cones, [])]
    if cones or melt:
        res = _results(site, melt, cones, summary.from_melt_fit)
        res.text.extend(info)
        sections.append(res)
    else:
        sections[0].text.extend(info)
    truth = _truth_section(site, out, melt, cones, px_per_m)
    if truth is not None:
        sections.append(truth)
    tl = _tracking_section(site, out, stab, tracks)
    if tl is not None:
        sections.append(tl)
    if cones and (registry.CONES_CSV.at(out)).is_file():
        import pandas as pd

        curves = pd.read_csv(registry.CONES_CSV.at(out), comment="#")
        fig = cones_figure({k: c.summary for k, c in cones.items()}, curves, truth_curves=_truth_curves(site, melt),
                           lab=site.kind == "lab")
        s = Section("Cones", lead="H against the ice lowering with the model (left), and "
                                  "against time (right); residuals below each.",
                    figures=[Figure.from_matplotlib(
                        fig, "Cone height against ice lowering and time",
                        "Dots: the tracked (or measured) H; line: the cone model with the "
                        "fitted parameter; shading: the band that the input uncertainties "
                        "put around it (each input drawn on its own, the fitted parameter "
                        "with its error given the inputs); dashed: the truth (synthetic "
                        "sites). The lowering counts from the first tracked frame. Right: "
                        "the model evaluated at each observation's lowering.", dpi=100)])
        budget_inputs = sorted({k for c in cones.values() if c.fit
                                for k in c.fit.stderr_inputs})
        budget = []
        for name, c in cones.items():
            fit = c.fit
            s.warnings.extend(f"{name}: {w}" for w in (fit.warnings if fit else ()))
            if fit and fit.stderr_inputs and fit.stderr_fit is not None:
                budget.append([name, fit.name, _round_sig(fit.stderr_fit),
                               *[_round_sig(fit.stderr_inputs.get(k, 0.0))
                                 for k in budget_inputs],
                               _round_sig(fit.stderr or float("nan"))
                               if fit.stderr else None])
            v0, v_geom = c.V0_m3, c.V0_from_geometry_m3
            if v0 and v_geom and abs(v_geom / v0 - 1) > 0.05:
                s.text.append(f"{name}: its initial volume V0 = {v0 * 1e3:.3g} litres was "
                              f"given and used; its R0, e_t0 and theta0 would give "
                              f"{v_geom * 1e3:.3g} litres (Eq. 16/17).")
        if budget:
            s.tables.append(Table(
                ["cone", "fitted", "from the fit alone",
                 *[f"from {_INPUT_LABELS.get(k, k)}" for k in budget_inputs], "total"],
                budget, caption="Uncertainty budget of each cone's fitted parameter (1 sigma): "
                                "the fit's own error, then what each input's 1 sigma adds "
                                "(the input moved by its sigma, the fit repeated); the total "
                                "adds them in quadrature"))
        sections.append(s)
    if melt:
        # a short gap bridged by interpolation is information; the rest are warnings
        filled = [w for w in melt.warnings if w.startswith("filled ")]
        s = Section("Melt", lead="The ice lowering and the melt model fitted to it.",
                    warnings=[w for w in melt.warnings if w not in filled])
        s.text.append(f"Chosen: {melt.model}; RMSE {melt.rmse_m * 1000:.2f} mm, "
                      f"leave-one-day-out CV RMSE "
                      f"{(melt.cv_rmse_m or float('nan')) * 1000:.2f} mm over "
                      f"{melt.n_obs} observations ({melt.ablation_source}). "
                      f"{melt.melt_rule[:1].upper()}{melt.melt_rule[1:]}.")
        if filled:
            s.text.append("Short gaps of the station series bridged by linear interpolation "
                          "for the fit: " + "; ".join(filled) + ".")
        low = _melt_lowering(melt)
        if low is not None:
            s.figures.append(Figure.from_matplotlib(
                melt_figure(*low), "Ice lowering and the melt fit",
                "Top: the observed lowering (the tracked base points averaged over the "
                "cones, or the stake series) and the chosen model. Bottom: observed minus "
                "model for every candidate, the chosen one joined by a line.", dpi=100))
        elif (registry.MELT_FIT_PNG.at(out)).is_file():
            s.figures.append(Figure.from_file(registry.MELT_FIT_PNG.at(out), "The melt fit", ""))
        ridge = melt_ridge_figure(melt.document.get("params", {}), melt.correlation,
                                  truth=_load(site.base_dir / "truth" / "truth.json"))
        if ridge is not None:
            s.figures.append(Figure.from_matplotlib(
                ridge, "The alpha_ice / h ridge",
                "The chosen fit's 1- and 2-sigma ellipses (its standard errors and their "
                "correlation): alpha_ice and the exchange coefficient trade off along the "
                "ridge, so their combination is known far better than either alone.",
                dpi=100))
        sections.append(s)
    if aws is not None:
        s = Section("Station", lead="The checked series at the site, with what quality "
                                    "control did to them.")
        fig = station_figure(aws["ds"])
        if fig is not None:
            s.figures.append(Figure.from_matplotlib(
                fig, "Station series at the site",
                "Checked and corrected to the site's altitude (see the summary). Red ticks: "
                "values quality control removed (not used: the melt fit bridges short gaps "
                "or skips them); grey ticks: values it corrected and kept (a small negative "
                "night-time shortwave set to 0, which is expected). Daily albedo: the day's "
                "SW out over SW in, when SW in exceeds 50 W m-2.", dpi=100))
        header, rows = qc_table(aws["ds"])
        if rows:
            s.tables.append(Table(header, rows, caption="Time steps per variable and flag "
                                                        "(aws.nc holds the flag of each "
                                                        "value: *_qc, CF flag_masks)"))
        from dirtcone.pipeline.site import weather_site
        from dirtcone.pipeline.timezone_check import station_timezone_warning

        try:
            tz = station_timezone_warning(aws["ds"], weather_site(site))
        except DirtconeError:
            tz = None
        if tz:
            s.warnings.append(tz)
        s.warnings.extend(aws["correction"].get("warnings", []))
        sections.append(s)
    sim = _simulation_section(out / "simulation")
    if sim is not None:
        sections.append(sim)
    why = _why_section(melt, stab, cones)
    if why is not None:
        sections.append(why)
    sections.append(_inputs_and_outputs(site, out, aws, stab, melt))
    sections.append(_timing_section(run_info, list(cones)))
    warnings = list(run_info.get("warnings", []))
    title = (site.report.title or f"Field report: {site.name}") if site.kind == "field" \
        else (site.report.title or f"Lab report: {site.name}")
    return write_report(registry.REPORT.at(out), sections, title=title, warnings=warnings,
                        errors=errors)


def _why_section(melt, stab, cones) -> Section | None:
    why = Section("Why this model", lead="The evidence behind each modelling choice.")
    if melt:
        why.text.append("Melt model: " + melt.selection_reason)
        why.tables.append(Table(["candidate", "RMSE (mm)", "CV RMSE (mm)", "AIC", "BIC"], [
            [c.get("model"), _mm(c.get("rmse_m")), _mm(c.get("cv_rmse_m")),
             None if c.get("aic") is None else round(c["aic"], 1),
             None if c.get("bic") is None else round(c["bic"], 1)]
            for c in melt.candidates],
            caption="Every melt model tried: the simplest within one standard error of the "
                    "best cross-validated error is chosen"))
    if stab is not None:
        counts = stab["model"].fillna("none").value_counts()
        why.text.append("Camera motion model per frame, the simplest that the static points "
                        "support (chosen by BIC): " + ", ".join(
                            f"{k}: {v} frames" for k, v in counts.items()) + ".")
    heat_rows = []
    for name, c in cones.items():
        p = c.params
        if p.get("R0_m") and p.get("e_t0_m") and p.get("theta0_deg"):
            ratio = c.heat_2d_over_1d_centre
            heat_rows.append([name, round(p["e_t0_m"] / p["R0_m"], 3),
                              round(p["e_t0_m"] / p["delta_m"], 3),
                              None if ratio is None else round(ratio, 4)])
    if heat_rows:
        why.text.append(
            "Heat: the cone model treats conduction through the dirt as 1D (Eqs. 2, 7, 8). "
            "The evidence: a 2D finite-element solve of each initial pile's cross-section "
            "against the 1D flux h_eff dT/(1 + Bi) at the pile's centre. A ratio near 1 says "
            "1D suffices for the transition; in the cone regime the 1D form needs "
            "e_s << h/tan(theta).")
        why.tables.append(Table(["cone", "e_t0/R0", "e_t0/delta", "2D/1D flux at centre"],
                                heat_rows))
    return why if (why.text or why.tables) else None


def _timing_section(run_info: dict, cone_order: list[str]) -> Section:
    cached = set(run_info.get("cached", []))
    timings = run_info.get("timings_s", {})

    def order(k):
        for i, c in enumerate(cone_order):
            if k.endswith(f"/{c}]") or k.endswith(f"/{c}"):
                return (1, i)
        return (0 if not k.startswith("cone") else 1, 0)

    rows = [[k, f"{v:.2f}" + (" (cached)" if k in cached else "")]
            for k, v in sorted(timings.items(), key=lambda kv: order(kv[0]))]
    if timings:
        rows.append(["total before the report", f"{sum(timings.values()):.2f}"])
    return Section("Time spent", tables=[Table(
        ["stage", "seconds"], rows,
        caption="(cached): current from an earlier run (--resume), which took that long; "
                "the report itself is rebuilt on every run")],
        text=[f"dirtcone {run_info['version']}; the run's log: {run_info['log']}."]
        if run_info.get("version") else [])


def _mm(v):
    return None if v is None else round(v * 1000, 2)
