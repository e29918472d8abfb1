"""The melt-fit job: site weather + an observed z_ice(t) -> fit.json (and a plot).

Wiring only: the ablation series is read by :mod:`dirtcone.weather.ablation`, the weather
turned into the model's forcing by :mod:`dirtcone.weather.forcing`, the fit is
:mod:`dirtcone.model.melt_fit` (``auto``: :mod:`dirtcone.model.melt_select`).

``dirtcone fit-melt SITE.toml --ablation OBS.csv [--model ...] --out fit.json`` calls
:func:`run_fit_melt`. The weather comes from :func:`dirtcone.weather.station.load_weather`
(read, checked, corrected to the site); the physics from :mod:`dirtcone.model.melt`.
"""

from __future__ import annotations

import json
import math
import os
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import xarray as xr

from dirtcone.config import to_mapping
from dirtcone.errors import (
    ConfigError,
    DirtconeWarning,
    InputDataError,
    ModelDomainError,
)
from dirtcone.io import write_json
from dirtcone.model.melt import (
    MeltForcing,
    mean_phi_tilde_with_stderr,
    parse_model,
    temperature_factor,
)
from dirtcone.model.melt_fit import MeltFit, albedo_check, fit_melt
from dirtcone.model.melt_select import select_melt_model
from dirtcone.provenance import provenance
from dirtcone.weather.ablation import (
    Ablation,
    ablation_from_sensor,
    read_ablation,
)
from dirtcone.weather.forcing import forcing_from_weather, obs_seconds, station_albedo
from dirtcone.weather.site import load_site
from dirtcone.weather.station import load_weather, refuse_overwriting_inputs


def fit_summary(fit: MeltFit) -> dict:
    """The JSON form of one candidate fit."""
    params = {}
    for i, name in enumerate(fit.param_names):
        entry = {"value": float(fit.values[i]), "stderr": float(fit.stderr[i]),
                 "stderr_covariance": float(fit.stderr_covariance[i])}
        if fit.stderr_bootstrap is not None:
            entry["stderr_bootstrap"] = float(fit.stderr_bootstrap[i])
        params[name] = entry
    return {"model": fit.model.name, "params": params, "n_params": fit.n_params,
            "rmse_m": fit.rmse_m, "cv_rmse_m": fit.cv_rmse_m, "cv_rmse_se_m": fit.cv_rmse_se_m,
            "aic": fit.aic, "bic": fit.bic, "warnings": list(fit.warnings)}


@dataclass(frozen=True)
class Estimate:
    """A value with its 1-sigma (None: not known)."""

    value: float
    stderr: float | None = None


@dataclass(frozen=True)
class ConeInputs:
    """What the melt fit gives the cone model: values, their 1-sigma, and notes."""

    known: dict[str, float]
    sigma: dict[str, float]
    notes: list[str]


@dataclass(frozen=True)
class MeltFitRecord:
    """``melt_fit.json`` (the melt stage's and ``dirtcone fit-melt``'s result) as a typed
    record: the stages downstream (the cones, the report) read it through its properties,
    not by string keys. ``document`` is the JSON as written; the schema is
    :func:`fit_melt_series`'s result plus ``warnings``, ``ablation_source``, ``series``,
    ``side_by_side`` and ``provenance``."""

    document: Mapping[str, Any]

    @classmethod
    def read(cls, path: str | os.PathLike) -> MeltFitRecord:
        return cls(json.loads(Path(path).read_text()))

    def to_json(self, path: str | os.PathLike) -> None:
        """Write the record atomically (:func:`dirtcone.io.write_json`)."""
        write_json(path, dict(self.document))

    @property
    def model(self) -> str | None:
        return self.document.get("model")

    @property
    def rmse_m(self) -> float:
        return self.document["rmse_m"]

    @property
    def params(self) -> dict[str, Estimate]:
        return {k: Estimate(v["value"], v.get("stderr"))
                for k, v in self.document.get("params", {}).items()}

    @property
    def alpha_ice(self) -> Estimate | None:
        """The fitted alpha_ice (None for a ``+measured-albedo`` model)."""
        return self.params.get("alpha_ice")

    @property
    def effective_albedo(self) -> float | None:
        """The station-measured albedo a ``+measured-albedo`` model uses in its place."""
        a = self.document.get("effective_albedo")
        return a["value"] if isinstance(a, Mapping) else a

    @property
    def h_eff_mean(self) -> Estimate | None:
        h = self.document.get("h_eff_mean_W_m2K") or {}
        return Estimate(h["value"], h.get("stderr")) if h.get("value") is not None else None

    @property
    def phi_tilde_mean(self) -> Estimate | None:
        """<Phi~> over the observed period with its propagated 1-sigma."""
        v = self.document.get("phi_tilde_mean")
        return None if v is None else Estimate(v, self.document.get("phi_tilde_mean_stderr"))

    @property
    def warnings(self) -> list[str]:
        return list(self.document.get("warnings", []))

    @property
    def selection_reason(self) -> str:
        return self.document.get("selection_reason", "")

    @property
    def temperature_factor(self) -> Estimate | None:
        """TF from <h_eff> [mm w.e. d-1 K-1]."""
        tf = self.document.get("TF_mm_we_per_day_K")
        return None if tf is None else Estimate(
            tf, self.document.get("TF_stderr_mm_we_per_day_K"))

    @property
    def cv_rmse_m(self) -> float | None:
        return self.document.get("cv_rmse_m")

    @property
    def n_obs(self) -> int:
        return self.document["n_obs"]

    @property
    def ablation_source(self) -> str:
        return self.document.get("ablation_source", "")

    @property
    def melt_rule(self) -> str:
        return self.document.get("melt_rule", "")

    @property
    def candidates(self) -> list[Mapping]:
        """Every model tried, with its scores (fit_summary's form)."""
        return list(self.document.get("candidates", []))

    @property
    def correlation(self) -> Mapping:
        return self.document.get("correlation") or {}

    def covariance(self, names) -> np.ndarray | None:
        """The covariance of the parameters ``names`` (from ``covariance``, or from
        ``correlation`` and the stderrs of an older file); None where one is missing."""
        cov = self.document.get("covariance") or {}
        if cov.get("names") and cov.get("matrix") is not None:
            all_names, m = list(cov["names"]), np.asarray(cov["matrix"], float)
        else:
            corr = self.correlation
            if not corr.get("names") or corr.get("matrix") is None:
                return None
            all_names = list(corr["names"])
            se = [self.params[n].stderr for n in all_names]
            if any(s is None for s in se):
                return None
            m = np.asarray(corr["matrix"], float) * np.outer(se, se)
        if any(n not in all_names for n in names):
            return None
        idx = [all_names.index(n) for n in names]
        return m[np.ix_(idx, idx)]

    def joint_deviation(self, reference: Mapping[str, float]):
        """The joint (Mahalanobis) distance of the fitted parameters from ``reference``
        (:func:`dirtcone.model.melt_fit.joint_deviation`; the names both have, at least
        two), or None."""
        from dirtcone.model.melt_fit import joint_deviation

        names = [n for n in self.params if reference.get(n) is not None]
        cov = self.covariance(names) if len(names) >= 2 else None
        if cov is None:
            return None
        return joint_deviation([self.params[n].value for n in names], cov,
                               [reference[n] for n in names], names=names)

    @property
    def series(self) -> Mapping | None:
        return self.document.get("series")

    def known_values(self, lambda_W_mK: float | None) -> dict[str, float]:
        """alpha_ice, <Phi~> and delta = lambda/h_eff, where the fit gives them."""
        known = {}
        a = self.alpha_ice
        if a is not None:
            known["alpha_ice"] = a.value
        elif self.effective_albedo is not None:
            known["alpha_ice"] = self.effective_albedo
        if self.phi_tilde_mean is not None:
            known["phi_tilde"] = self.phi_tilde_mean.value
        h = self.h_eff_mean
        if lambda_W_mK is not None and h is not None and h.value:
            known["delta_m"] = lambda_W_mK / h.value
        return known

    def cone_inputs(self, *, lambda_W_mK: float | None, delta_m: float | None = None,
                    alpha_dirt: float | None = None, where: str = "[model]") -> ConeInputs:
        """alpha_ice, <Phi~> and delta for the cone model, with their 1-sigma: delta =
        lambda / h_eff unless ``delta_m`` is given; the solar correction only with
        ``alpha_dirt`` and both alpha_ice and <Phi~> (else the lab form, noted)."""
        notes = []
        known, sig = {}, {}
        a = self.alpha_ice
        if a is not None:
            known["alpha_ice"] = a.value
            if a.stderr:
                sig["alpha_ice"] = a.stderr
        elif self.effective_albedo is not None:
            known["alpha_ice"] = self.effective_albedo
            notes.append("alpha_ice: the station's measured effective albedo")
        phi = self.phi_tilde_mean
        known["phi_tilde"] = None if phi is None else phi.value
        if phi is not None and phi.stderr:
            sig["phi_tilde"] = phi.stderr
        if delta_m is None:
            if lambda_W_mK is None:
                raise ConfigError(f"{where}: give lambda_W_mK (the dirt's conductivity, "
                                  f"delta = lambda/h_eff) or delta_m")
            h = self.h_eff_mean
            known["delta_m"] = lambda_W_mK / h.value
            if h.stderr:
                sig["delta_m"] = known["delta_m"] * h.stderr / h.value
            notes.append(f"delta = lambda/h_eff = {lambda_W_mK} / {h.value:.3g} = "
                         f"{known['delta_m'] * 100:.2f} cm")
        if alpha_dirt is None or known.get("alpha_ice") is None \
                or known.get("phi_tilde") is None:
            known.pop("alpha_ice", None)
            known.pop("phi_tilde", None)
            sig.pop("alpha_ice", None)
            sig.pop("phi_tilde", None)
            notes.append("no solar correction (needs alpha_dirt, alpha_ice and <Phi~>): the "
                         "lab form of the cone model")
        return ConeInputs(known, sig, notes)


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def cone_mapping(fit: MeltFit, forcing: MeltForcing, t0: float, t1: float) -> dict:
    """How the chosen melt model's parameters become the cone model's inputs (alpha_ice,
    h_eff -> delta = lambda / h_eff, <Phi~>), stated with the numbers
    (:func:`dirtcone.model.melt.non_solar_flux`)."""
    from dirtcone.model.melt import non_solar_flux

    d, d_se, offset = non_solar_flux(fit, forcing, t0, t1)
    h, h_se = fit.mean_h_eff_W_m2K(forcing, t0, t1)
    alpha = ("fitted alpha_ice" if "alpha_ice" in fit.param_names
             else "the station's measured effective albedo")
    rules = [f"alpha_ice: {alpha}",
             "h_eff: <h_eff> over the period (h0 + beta <u> for the wind model); delta = "
             "lambda / h_eff",
             "<Phi~> = <Phi> / D, D = <h_eff> (<T_air> - T_ice) + offset (the non-solar flux "
             "onto bare ice)"]
    if fit.model.offset:
        rules.append(f"the offset {offset:+.3g} W m-2 is albedo-independent, like the "
                     f"sensible flux: the cone model sees it as <T_air> raised by offset / "
                     f"<h_eff> = {offset / h:+.3g} K" if h else "offset with h_eff = 0")
    if fit.model.threshold:
        rules.append("+threshold: the cone model has no threshold; its inputs are those of "
                     "time-T with these parameters")
    return {"h_eff_W_m2K": h, "h_eff_stderr_W_m2K": h_se, "offset_W_m2": offset,
            "non_solar_flux_W_m2": d, "non_solar_flux_stderr_W_m2": d_se, "rules": rules}


def fit_melt_series(ds: xr.Dataset, ablation: Ablation, *, model: str = "auto",
                    bootstrap: int = 200, seed: int = 0, max_fill_gap_minutes: float = 120.0,
                    ) -> tuple[dict, dict]:
    """Fit ``model`` (or ``auto``) to ``ablation`` with the forcing of ``ds``.

    Returns (the fit.json content without provenance, plotting data).
    """
    forcing, origin, notes = forcing_from_weather(ds, ablation,
                                                  max_fill_gap_minutes=max_fill_gap_minutes)
    t = obs_seconds(ablation, origin)
    heights = -ablation.z_ice_m      # the melt model works on the ice surface's height
    weights = {} if ablation.z_ice_sigma_m is None else {"z_sigma_m": ablation.z_ice_sigma_m}
    # leave-one-day-out groups: the UTC day of each observation
    groups = ablation.times.astype("datetime64[D]").astype(np.int64)
    caught: list[str] = []
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always", DirtconeWarning)
        if model == "auto":
            n_days = np.unique(groups).size
            if n_days < 3:
                raise InputDataError(f"--model auto chooses by leave-one-day-out "
                                     f"cross-validation, which needs observations on at "
                                     f"least 3 UTC days; these span {n_days}: give a longer "
                                     f"series or name a model (--model constant-T)",
                                     path=ablation.path, column="time")
            try:
                sel = select_melt_model(forcing, t, heights, groups,
                                        bootstrap=bootstrap, seed=seed, posterior="auto",
                                        **weights)
            except ModelDomainError as exc:
                raise InputDataError(f"--model auto: {exc}", path=ablation.path) from None
            chosen, candidates, reason = sel.chosen, sel.candidates, sel.reason
        else:
            spec = parse_model(model)
            chosen = fit_melt(spec, forcing, t, heights, cv_groups=groups,
                              bootstrap=bootstrap, seed=seed, posterior="auto", **weights)
            candidates, reason = (chosen,), f"{spec.name} was asked for (--model)"
    caught = [str(w.message) for w in rec if issubclass(w.category, DirtconeWarning)]
    t0, t1 = float(t[0]), float(t[-1])
    albedo = None
    if forcing.upwelling_shortwave_W_m2 is not None:
        try:
            albedo = station_albedo(ds, forcing, origin, t0, t1)
        except ModelDomainError as exc:      # no daytime interval: nothing to compare
            notes.append(f"measured albedo: {exc}")
        else:
            msg = albedo_check(chosen, albedo[0], albedo[1])
            if msg:
                notes.append(msg)
    tf, tf_se = temperature_factor(chosen, forcing, t0, t1)
    h_mean, h_se = chosen.mean_h_eff_W_m2K(forcing, t0, t1)
    site_notes = json.loads(ds.attrs.get("site_correction", "{}")).get("warnings", [])
    if ablation.naive_timezone is not None:
        notes.insert(0, f"{Path(ablation.path).name}: times without a UTC offset were taken "
                        f"as local time in {ablation.naive_timezone!r} ([site] timezone; "
                        f"default UTC)")
    all_warnings = list(dict.fromkeys([*site_notes, *notes, *chosen.warnings, *caught]))
    try:
        phi_est = mean_phi_tilde_with_stderr(chosen, forcing, t0, t1)
        phi_t = phi_est.value
    except ModelDomainError as exc:
        phi_t = phi_est = None
        all_warnings.append(f"phi_tilde_mean undefined: {exc}")
    result = {
        "model": chosen.model.name,
        "selection_reason": reason,
        "params": fit_summary(chosen)["params"],
        "stderr_method": chosen.stderr_method,
        "correlation": {"names": list(chosen.param_names),
                        "matrix": chosen.correlation.tolist()},
        "covariance": {"names": list(chosen.param_names),
                       "matrix": chosen.covariance.tolist(),
                       "use": "joint (Mahalanobis) distances: d2 = dx^T C^-1 dx, chi-square "
                              "with as many degrees of freedom as parameters compared"},
        "posterior_test": chosen.posterior_test,
        "posterior": None if chosen.posterior is None else chosen.posterior.summary(),
        "rmse_m": chosen.rmse_m,
        "cv_rmse_m": chosen.cv_rmse_m,
        "cv_rmse_se_m": chosen.cv_rmse_se_m,
        "cv_days": chosen.cv_days,
        "aic": chosen.aic,
        "bic": chosen.bic,
        "n_obs": chosen.n_obs,
        "h_eff_mean_W_m2K": {"value": h_mean, "stderr": h_se},
        "TF_mm_we_per_day_K": tf,
        "TF_stderr_mm_we_per_day_K": tf_se,
        "phi_tilde_mean": phi_t,
        "phi_tilde_mean_stderr": None if phi_est is None else _finite(phi_est.stderr),
        "phi_tilde_stderr_parts": None if phi_est is None else {
            k: _finite(v) for k, v in phi_est.contributions.items()},
        "T_air_mean_C": forcing.mean(forcing.air_temperature_C, t0, t1),
        "shortwave_mean_W_m2": forcing.mean(forcing.shortwave_W_m2, t0, t1),
        "period_utc": [str(ablation.times[0])[:19], str(ablation.times[-1])[:19]],
        "ablation_naive_timezone": ablation.naive_timezone,
        "residual_lag1_autocorrelation": chosen.residual_lag1_autocorrelation,
        "weights": ("1/z_ice_sigma_m^2 per observation (relative)" if weights
                    else "uniform"),
        "nuisance": {"z0_m": {"value": -chosen.z0_m, "stderr": chosen.z0_stderr_m,
                              "meaning": "z_ice (lowering, +down, on the file's origin) at "
                                         "the start of the forcing window"}},
        "melt_rule": "ice melts only while the net flux Q is positive: dz/dt = -max(Q,0)/L_fus",
        "L_fus_J_m3": 303e6,
        "warnings": all_warnings,
        "candidates": [fit_summary(f) for f in candidates],
    }
    result["cone_mapping"] = cone_mapping(chosen, forcing, t0, t1)
    if albedo is not None:
        result["measured_albedo"] = {
            "value": albedo[0], "stderr": albedo[1], "days": albedo[2],
            "source": "station's up/down shortwave: sum(SW_out) / sum(SW_in) over the "
                      "intervals with SW_in > 50 W m-2 in the observed period; stderr from "
                      "the spread of the daily ratios"}
    if chosen.model.measured_albedo:
        # the cone model downstream needs an ice albedo: the one the station measured
        sw_in = forcing.mean(forcing.shortwave_W_m2, t0, t1)
        sw_out = forcing.mean(forcing.upwelling_shortwave_W_m2, t0, t1)
        result["effective_albedo"] = {
            "value": 1.0 - (sw_in - sw_out) / sw_in if sw_in > 0 else None,
            "source": "station-measured: 1 - sum(SW_in - SW_out) / sum(SW_in) over the "
                      "observed period (the surface under the station's upward-facing "
                      "pyranometer, not fitted)"}
    plot_data = {"times": ablation.times, "z_obs": ablation.z_ice_m,
                 "fits": {f.model.name: -f.fitted_m for f in candidates},
                 "chosen": chosen.model.name}
    return result, plot_data


def side_by_side(ds: xr.Dataset, sensor, result: dict, sensor_abl: Ablation | None = None,
                 sensor_notes: list[str] | None = None, **kwargs) -> dict:
    """The fit to the station's ablation sensor beside ``result`` (the fit to the tracked
    or filed z_ice), for fit.json's ``side_by_side``."""
    if sensor_abl is None:
        sensor_abl, sensor_notes = ablation_from_sensor(ds, sensor)
    other, _ = fit_melt_series(ds, sensor_abl, **kwargs)
    keys = ("model", "params", "rmse_m", "cv_rmse_m", "n_obs")
    return {"observed": {k: result[k] for k in keys},
            "station_sensor": {"column": sensor.ablation_column,
                               "sensor": sensor.ablation_sensor,
                               **{k: other[k] for k in (*keys, "selection_reason")},
                               "warnings": [*(sensor_notes or []), *other["warnings"]]}}


def run_fit_melt(site_path: str | os.PathLike, ablation_path: str | os.PathLike | None, *,
                 out: str | os.PathLike, model: str = "auto", plot: str | os.PathLike | None = None,
                 bootstrap: int = 200, seed: int = 0, max_bootstrap: int = 10_000,
                 command: str | None = None) -> dict:
    """The ``fit-melt`` command: load, fit, write ``out`` (JSON) and optionally a plot.

    The observation is ``ablation_path`` (a ``time,z_ice_m`` file) or, where the site file
    names one, the station's own ablation sensor (``[melt] ablation_column``); with both,
    the file's fit is the main one and the sensor's is reported beside it
    (``side_by_side``).
    """
    from dirtcone.config import check_int
    from dirtcone.pipeline.site import check_bootstrap

    check_int(bootstrap, "--bootstrap", low=0, high=2**31 - 1,
              why="the number of bootstrap refits; 0 turns the bootstrap off")
    check_int(seed, "--seed", low=0, high=2**32 - 1, why="numpy's seeds")
    check_bootstrap(bootstrap, max_bootstrap, n_models=6 if model == "auto" else 1,
                    key="--bootstrap", raise_with="--max-bootstrap")
    if model != "auto":
        parse_model(model)  # fail before reading anything
    if plot is not None:
        from dirtcone.pipeline.plots_melt import check_plot_path

        check_plot_path(plot)
    site = load_site(site_path)
    if ablation_path is None and site.sensor is None:
        raise ConfigError(f"{site.path.name}: no observation to fit: give --ablation OBS.csv "
                          f"or name the station's ablation sensor ([melt] ablation_column)")
    inputs = [site.path, site.weather_file] + ([ablation_path] if ablation_path else [])
    for target in (out, plot):
        if target is not None:
            refuse_overwriting_inputs(target, *inputs)
    ds = load_weather(site)
    sensor_abl, sensor_notes = (ablation_from_sensor(ds, site.sensor) if site.sensor
                                else (None, []))
    from dirtcone.weather.ablation import ablation_from_tracks, is_tracks_csv

    if ablation_path is None:
        ablation = sensor_abl
    elif is_tracks_csv(ablation_path):  # the tracker's output: the cones' mean lowering
        ablation = ablation_from_tracks(ablation_path)
    else:
        ablation = read_ablation(ablation_path, timezone=site.site.timezone or "UTC")
    kwargs = dict(model=model, bootstrap=bootstrap, seed=seed,
                  max_fill_gap_minutes=site.weather.qc.max_fill_gap_minutes)
    result, plot_data = fit_melt_series(ds, ablation, **kwargs)
    if ablation is sensor_abl:
        result["ablation_source"] = (f"station sensor {site.sensor.ablation_column!r} "
                                     f"({site.sensor.ablation_sensor})")
        result["warnings"] = [*sensor_notes, *result["warnings"]]
    elif sensor_abl is not None:
        result["side_by_side"] = side_by_side(ds, site.sensor, result, sensor_abl,
                                              sensor_notes, **kwargs)
    result["provenance"] = provenance(
        config={"site": to_mapping(site.site), "weather": to_mapping(site.weather),
                "sensor": to_mapping(site.sensor) if site.sensor else None,
                "model": model, "bootstrap": bootstrap},
        inputs=inputs, seeds={"bootstrap": seed},
        command=command or f"dirtcone fit-melt {site_path}"
                + (f" --ablation {ablation_path}" if ablation_path else "")
                + f" --model {model}")
    if plot is not None:  # drawn first: a failure leaves no fit.json without its figure
        from dirtcone.pipeline.plots_melt import plot_melt_fit

        plot_melt_fit(plot_data, plot, title=f"{site.site.name or site.path.stem}: "
                      f"{result['model']}")
    MeltFitRecord(result).to_json(out)
    return result


def field_case_inputs(case, folder: str | os.PathLike, *, lapse_rate_K_per_km: float = 6.5
                      ) -> tuple[MeltForcing, np.ndarray, np.ndarray]:
    """A synthetic field case (:func:`dirtcone.weather.synthetic.field_case`) through the
    real chain: its log written as TOA5 in ``folder``, read, checked, corrected to the
    site and bridged over gaps. Returns (forcing, observation times [s], ice heights [m]:
    minus the tracked lowering)."""
    from dirtcone.weather.correction import site_correct
    from dirtcone.weather.qc import quality_control
    from dirtcone.weather.readers import read_toa5
    from dirtcone.weather.site import SiteConfig, WeatherConfig
    from dirtcone.weather.synthetic import write_toa5

    path = write_toa5(case.station.frame, Path(folder) / f"case_{case.station.seed}.dat")
    weather = WeatherConfig(file=path, station_altitude_m=case.station_altitude_m,
                            lapse_rate_K_per_km=lapse_rate_K_per_km)
    ds = site_correct(quality_control(read_toa5(path)), SiteConfig(case.site_altitude_m),
                      weather)
    times = pd.DatetimeIndex(case.frames["time"]).as_unit("ns").to_numpy()
    ablation = Ablation(path=Path("frames"), times=times,
                        z_ice_m=case.frames["z_ice_m"].to_numpy(),
                        lines=np.arange(times.size) + 2)
    forcing, origin, _ = forcing_from_weather(ds, ablation)
    return forcing, obs_seconds(ablation, origin), -ablation.z_ice_m


def fit_field_case(case, folder: str | os.PathLike, *, model: str = "constant-T",
                   uncertainty: str = "auto", bootstrap: int = 200, seed: int = 0,
                   inputs: tuple | None = None, posterior: str = "auto") -> MeltFit:
    """Fit a synthetic field case through the real chain (:func:`field_case_inputs`;
    ``inputs``: its result, to fit one case several ways)."""
    forcing, t, heights = inputs or field_case_inputs(case, folder)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DirtconeWarning)
        return fit_melt(model, forcing, t, heights, uncertainty=uncertainty,
                        bootstrap=bootstrap, seed=seed, posterior=posterior)
