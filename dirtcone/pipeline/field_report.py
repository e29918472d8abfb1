"""The field report of ``dirtcone run``: what a glaciologist needs to see, in one HTML file.

It carries the paper's views of the data: H against z_ice for each cone with the model and
its band; z_ice(t) with the melt fit; the station's radiation, temperature and wind with
their QC flags; the tracked points drawn on frames; the stabilisation residuals; the fitted
parameters with uncertainties (and, for a synthetic site with a truth file, how close they
are to the truth); the evidence behind each modelling choice; the time of each stage; and
every warning.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from dirtcone.io import NETCDF_LOCK, read_json_if_present
from dirtcone.pipeline.cone_job import centre_flux_2d_over_1d  # noqa: F401 (re-export)
from dirtcone.pipeline.report import Figure, Section, Table, write_report
from dirtcone.pipeline.site import SiteFile


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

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


def _cones_figure(cones: dict, curves_csv: Path, lab: bool) -> Figure:
    import pandas as pd

    plt = _plt()
    df = pd.read_csv(curves_csv, comment="#")
    names = list(cones)
    fig, axes = plt.subplots(1, 2 if lab else len(names), figsize=(
        10 if lab else 4.2 * len(names), 3.8), squeeze=False, constrained_layout=True)
    for i, name in enumerate(names):
        c = cones[name]
        ax = axes[0, 0 if lab else i]
        d = df[df["cone"] == name] if "cone" in df.columns else df
        if "H_lower_m" in d.columns and d["H_lower_m"].notna().any():
            ax.fill_between(d["z_ice_m"], d["H_lower_m"], d["H_upper_m"], color="C0",
                            alpha=0.2, lw=0, label="16-84 % band")
        ax.plot(d["z_ice_m"], d["H_m"], "C0-", label="model")
        obs = c.get("observed", {})
        if obs.get("z_ice_m"):
            ax.plot(obs["z_ice_m"], obs["H_m"], "k.", ms=3, label="tracked" if not lab
                    else "measured")
        fit = c.get("fit") or {}
        title = name + (f": {fit['name']} = {_pm(fit)}" if fit else "")
        ax.set(xlabel="bare-ice lowering $z_{ice}$ (m)", ylabel="H (m)", title=title)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        if lab and obs.get("h_m"):
            ax2 = axes[0, 1]
            ax2.plot(d["h_m"], d["e_t_m"], "C0-", label="model")
            ax2.plot(obs["h_m"], obs["e_t_m"], "k.", ms=3, label="measured")
            ax2.set(xlabel="h (m)", ylabel="$e_t$ (m)", title="top thickness")
            ax2.grid(alpha=0.3)
            ax2.legend(fontsize=7)
    return Figure.from_matplotlib(fig, "Cone height against ice lowering",
                                  "Markers: the tracked (or measured) H against the bare-ice "
                                  "lowering; line: the cone model with the fitted parameter; "
                                  "shading: the band that the input uncertainties (initial "
                                  "volume and thickness, delta, the fitted parameter) put "
                                  "around it (a forward band: each input drawn on its own, "
                                  "the fitted parameter with its error given the inputs).")


def _weather_figure(aws: Path) -> Figure | None:
    import xarray as xr

    if not aws.is_file():
        return None
    plt = _plt()
    names = [("surface_downwelling_shortwave_flux_in_air", "shortwave in (W m$^{-2}$)"),
             ("air_temperature", "air temperature (°C)"), ("wind_speed", "wind (m s$^{-1}$)")]
    with NETCDF_LOCK, xr.open_dataset(aws) as ds:
        present = [(n, lab) for n, lab in names if n in ds]
        if not present:
            return None
        fig, axes = plt.subplots(len(present), 1, figsize=(9, 2.2 * len(present)),
                                 sharex=True, squeeze=False, constrained_layout=True)
        for ax, (n, lab) in zip(axes[:, 0], present, strict=True):
            t = ds["time"].values
            v = ds[n].values
            ax.plot(t, v, lw=0.7, color="C0")
            qc = ds.get(n + "_qc")
            if qc is not None:
                from dirtcone.weather.qc import BAD

                flags = qc.values.astype(np.uint8)
                raw_name = n + "_raw"
                yv = ds[raw_name].values if raw_name in ds else v
                floor = np.nanmin(v) if np.isfinite(v).any() else 0.0
                removed = (flags & BAD) != 0
                kept = (flags != 0) & ~removed    # corrected, still used (e.g. set to 0)
                for mask, color, label in (
                        (removed, "red", f"removed by QC ({int(removed.sum())})"),
                        (kept, "orange", f"corrected by QC, used ({int(kept.sum())})")):
                    if mask.any():
                        ax.plot(t[mask], np.where(np.isfinite(yv[mask]), yv[mask], floor),
                                marker="|", linestyle="none", ms=6, color=color,
                                label=label)
                if (flags != 0).any():
                    ax.legend(fontsize=7, loc="upper right")
            ax.set_ylabel(lab, fontsize=8)
            ax.grid(alpha=0.3)
    return Figure.from_matplotlib(fig, "Station series at the site",
                                  "Checked and site-corrected series. Red ticks: values that "
                                  "quality control removed (missing, out of range, spike, "
                                  "stuck sensor: not used, the melt fit bridges or skips "
                                  "them); orange ticks: values it corrected and kept (a small "
                                  "negative night-time shortwave set to 0). The flags per "
                                  "value are in aws.nc (*_qc, CF flag_masks).")


def _truth_rows(site: SiteFile, melt: dict | None, cones: dict | None) -> list[list]:
    truth = _load(site.base_dir / "truth" / "truth.json")
    if not truth:
        return []
    rows = []
    flat = {}
    for k, v in truth.items():
        if isinstance(v, dict):
            for kk, vv in v.items():
                if isinstance(vv, (int, float)):
                    flat.setdefault(kk, vv)
        elif isinstance(v, (int, float)):
            flat[k] = v
    params = (melt or {}).get("params", {})
    for key, label in (("alpha_ice", "alpha_ice"), ("h_eff_W_m2K", "h_eff (W m-2 K-1)"),
                       ("h0_W_m2K", "h0 (W m-2 K-1)"), ("beta_J_m3K", "beta (J m-3 K-1)")):
        if key in flat and key in params:
            est = params[key]
            dev = (est["value"] - flat[key]) / est["stderr"] if est.get("stderr") else None
            rows.append([label, flat[key], _pm(est), None if dev is None else round(dev, 2)])
    if "f" in flat and cones:
        for name, c in cones.items():
            fit = c.get("fit") or {}
            if fit.get("name") == "f":
                dev = (fit["value"] - flat["f"]) / fit["stderr"] if fit.get("stderr") else None
                rows.append([f"f of {name}", flat["f"], _pm(fit),
                             None if dev is None else round(dev, 2)])
    return rows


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


def build_report(site: SiteFile, out: Path, run_info: dict) -> Path:
    melt = _load(out / "melt_fit.json")
    summary = _load(out / "cones_summary.json") or {}
    cones = summary.get("cones", {})
    sections: list[Section] = []
    warnings: list[str] = []
    errors = [f"stage {k}: {v}" for k, v in run_info.get("failed", {}).items()]
    errors += [f"cone {k}: {v}" for k, v in summary.get("errors", {}).items()]

    # summary
    rows = []
    if melt:
        for name, est in melt.get("params", {}).items():
            rows.append([f"melt: {name}", _pm(est)])
        rows.append(["melt: mean h_eff (W m-2 K-1)", _pm(melt.get("h_eff_mean_W_m2K"))])
        rows.append(["melt: TF (mm w.e. d-1 K-1)", melt.get("TF_mm_we_per_day_K")])
        rows.append(["melt: <Phi~>", melt.get("phi_tilde_mean")])
    for k, v in summary.get("from_melt_fit", {}).items():
        rows.append([f"cone model input: {k}", v])
    for name, c in cones.items():
        fit = c.get("fit") or {}
        if fit:
            rows.append([f"{name}: {fit['name']}", _pm(fit)])
        rows.append([f"{name}: outcome", c.get("outcome")])
        rows.append([f"{name}: H_inf (m)", c.get("H_inf_m")])
        rows.append([f"{name}: e_t,inf (m)", c.get("e_t_inf_m")])
    sec = Section("Results", text=[
        f"Site {site.name} ({site.kind} site, {site.path.name})."
        + (f" Station series {melt['period_utc'][0]} to {melt['period_utc'][1]} UTC."
           if melt else "")],
        tables=[Table(["quantity", "value ± 1 sigma"], rows)])
    truth = _truth_rows(site, melt, cones)
    if truth:
        sec.tables.append(Table(["parameter", "truth", "recovered", "(recovered - truth)/sigma"],
                                truth, caption="Synthetic site: recovered against the truth "
                                               "it was rendered from. The standard errors "
                                               "cover the scatter of the data (inflated for "
                                               "correlated residuals), not a systematic bias "
                                               "of the tracked heights"))
    sections.append(sec)
    if cones and (out / "cones.csv").is_file():
        s = Section("Cones: H against z_ice", figures=[_cones_figure(cones, out / "cones.csv",
                                                                     site.kind == "lab")])
        for name, c in cones.items():
            fit = c.get("fit") or {}
            for w in fit.get("warnings", []):
                s.warnings.append(f"{name}: {w}")
            s.text.append(f"{name}: {c.get('note', '')}.")
            if fit.get("stderr_inputs") and fit.get("stderr") is not None \
                    and fit.get("stderr_fit") is not None:
                parts = ", ".join(f"{k} {v:.2g}" for k, v in sorted(
                    fit["stderr_inputs"].items(), key=lambda kv: -kv[1]) if v > 0)
                s.text.append(
                    f"{name}: {fit['name']} = {fit['value']:.4g} ± {fit['stderr']:.2g}: the "
                    f"fit alone gives ± {fit['stderr_fit']:.2g}; the uncertainty of the inputs "
                    f"it holds fixed adds (each moved by its 1 sigma, the fit repeated) "
                    f"{parts}.")
        sections.append(s)
    if melt and (out / "melt_fit.png").is_file():
        sections.append(Section("Ice lowering and the melt fit", text=[
            f"Melt model: {melt['model']}; RMSE {melt['rmse_m'] * 100:.2f} cm, leave-one-day-"
            f"out CV RMSE {(melt.get('cv_rmse_m') or float('nan')) * 100:.2f} cm over "
            f"{melt['n_obs']} observations ({melt.get('ablation_source', '')}).",
            melt.get("melt_rule", "")],
            figures=[Figure.from_file(out / "melt_fit.png", "z_ice(t) with the melt fit",
                                      "Observed ice-surface height (tracked base points "
                                      "averaged over the cones, or the stake series) and the "
                                      "fitted melt models; residuals below.")],
            warnings=list(melt.get("warnings", []))))
    wfig = _weather_figure(out / "aws.nc")
    if wfig is not None:
        sections.append(Section("Station: radiation, temperature, wind", figures=[wfig]))
    qa = out / "qa"
    tl_figs = []
    for fname, title, cap in (
            ("contact_sheet.png", "Tracked points on frames",
             "Frames across the sequence with the tracked top and base points of each cone "
             "and each frame's flag."),
            ("stabilization_residuals.png", "Stabilisation residuals",
             "Registration residual on the static background and inlier count per frame."),
            ("H_z_ice.png", "Tracked H(t) and z_ice(t)", "Per cone, from the tracker.")):
        if (qa / fname).is_file():
            tl_figs.append(Figure.from_file(qa / fname, title, cap))
    tracks_csv = out / "tracks.csv"
    if tl_figs or tracks_csv.is_file():
        tl = Section("Time-lapse tracking", figures=tl_figs)
        if tracks_csv.is_file():
            import pandas as pd

            from dirtcone.pipeline.tracking_summary import (
                frame_warnings,
                summarize_frames,
                summarize_tracks,
                tracking_warnings,
            )

            summaries = summarize_tracks(pd.read_csv(tracks_csv, comment="#"))
            stab_csv = out / "stabilization.csv"
            if stab_csv.is_file():
                stab_df = pd.read_csv(stab_csv, comment="#")
                counts, _ = summarize_frames(stab_df)
                tl.text.append("Frames: " + ", ".join(
                    f"{k} {v}" for k, v in counts.most_common()) + " (each file's reason "
                    "is in stabilization.csv).")
                tl.warnings.extend(frame_warnings(stab_df))
            tl.tables.append(Table(
                ["cone", "frames", "good frames", "with H", "lost", "main reasons lost"],
                [s.as_row() for s in summaries.values()],
                caption="Per cone: frames that passed the frame checks (light, blur, fog, "
                        "file), and of those the frames where the tracker gave H; a flagged "
                        "point gives no value rather than a guess"))
            tl.warnings.extend(tracking_warnings(summaries))
        sections.append(tl)
    sim = _simulation_section(out / "simulation")
    if sim is not None:
        sections.append(sim)
    # why this model
    why = Section("Why this model")
    if melt:
        why.text.append("Melt model: " + melt.get("selection_reason", ""))
        why.tables.append(Table(["candidate", "RMSE (cm)", "CV RMSE (cm)", "AIC", "BIC"], [
            [c.get("model"), _cm(c.get("rmse_m")), _cm(c.get("cv_rmse_m")), c.get("aic"),
             c.get("bic")] for c in melt.get("candidates", [])],
            caption="Every melt model tried: the simplest within one standard error of the "
                    "best cross-validated error is chosen"))
    stab = out / "stabilization.csv"
    if stab.is_file():
        import pandas as pd

        st = pd.read_csv(stab, comment="#")
        counts = st["model"].fillna("none").value_counts()
        why.text.append("Camera motion model per frame, the simplest that the static points "
                        "support (chosen by BIC): " + ", ".join(
                            f"{k}: {v} frames" for k, v in counts.items()) + ".")
    heat_rows = []
    for name, c in cones.items():
        p = c.get("params", {})
        if p.get("R0_m") and p.get("e_t0_m") and p.get("theta0_deg"):
            ratio = c.get("heat_2d_over_1d_centre")     # computed by the cones stage
            heat_rows.append([name, round(p["e_t0_m"] / p["R0_m"], 3),
                              round(p["e_t0_m"] / p["delta_m"], 3),
                              None if ratio is None else round(ratio, 4)])
    if heat_rows:
        why.text.append(
            "Heat: the cone model treats conduction through the dirt as 1D (Eqs. 2, 7, 8). "
            "The evidence: a 2D finite-element solve of each initial pile's cross-section "
            "(the simulator's mesh-following heat solver) against the 1D flux "
            "h_eff dT/(1 + Bi) at the pile's centre. A ratio near 1 says 1D suffices for the "
            "transition; in the cone regime the 1D form needs e_s << h/tan(theta).")
        why.tables.append(Table(["cone", "e_t0/R0", "e_t0/delta", "2D/1D flux at centre"],
                                heat_rows))
    if why.text or why.tables:
        sections.append(why)
    cached = set(run_info.get("cached", []))
    timings = run_info.get("timings_s", {})
    timing_rows = [[k, f"{v:.2f}" + (" (cached)" if k in cached else "")]
                   for k, v in timings.items()]
    if timings:
        timing_rows.append(["total before the report", f"{sum(timings.values()):.2f}"])
    sections.append(Section("Time spent", tables=[Table(
        ["stage", "seconds"], timing_rows,
        caption="(cached): current from an earlier run (--resume), which took that long; "
                "the report itself is rebuilt on every run")],
        text=[f"dirtcone {run_info.get('version', '')}; log: {run_info.get('log', '')}."]))
    for s in sections:
        warnings.extend(s.warnings)
    warnings.extend(summary.get("notes", []))
    title = (site.report.title or f"Field report: {site.name}") if site.kind == "field" \
        else (site.report.title or f"Lab report: {site.name}")
    return write_report(out / "report.html", sections, title=title, warnings=warnings,
                        errors=errors)


def _cm(v):
    return None if v is None else round(v * 100, 3)
