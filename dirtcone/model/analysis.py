"""One cone's analysis, the same for every caller: fit -> curve -> input propagation -> band.

The site run's field cones, the lab site, ``dirtcone fit-cone`` and the simulator's model
fit all go through :func:`analyse_cone`; ``dirtcone cone`` (no fit) too. It is pure: values
in, a :class:`ConeAnalysis` out, which the pipeline writes (``to_dict``/``from_dict`` are
the per-cone work file of ``dirtcone run``).

- :class:`ConeSpec`: one cone as a parameter file gives it (``cones.toml``'s ``[[cones]]``
  entry, ``site.toml``'s ``[cones.model]`` over ``[model]``): the fields of
  :class:`~dirtcone.model.cone.ConeParameters` plus ``name``, ``zmax_m``, ``n_points`` and a
  ``sigma`` table of 1-sigma uncertainties.
- :data:`FIT_ALIASES`: the short fit names of the site file and the CLI
  (``theta``, ``f``, ``delta``, ``A``, ``none``) -> parameter names.
- :func:`observed_zmax_m`: the one rule for how far a fitted curve extends.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from dirtcone.config import from_mapping, require, to_mapping
from dirtcone.errors import DirtconeError
from dirtcone.model.cone import ConeCurve, ConeParameters, cone_curve, cone_state
from dirtcone.model.fit_names import FIT_ALIASES
from dirtcone.model.fitting import (
    FITTABLE,
    InputPropagation,
    ParameterFit,
    PredictionBand,
    fit_parameter,
    prediction_band,
    propagate_input_uncertainty,
)

#: Largest number of points of a curve (the exact solution is vectorised over them).
MAX_POINTS = 1_000_000
#: the parameters of the cone model (ConeParameters' fields)
PARAMETER_KEYS = tuple(f.name for f in dataclasses.fields(ConeParameters))


def fit_name(alias: str | None) -> str | None:
    """The parameter a fit name adjusts (``"theta"`` -> ``"theta_deg"``); None: no fit."""
    if alias is None:
        return None
    require(alias in FIT_ALIASES, "fit", f"one of {', '.join(FIT_ALIASES)}, got {alias!r}")
    return FIT_ALIASES[alias]


def _empty() -> Mapping[str, float]:
    return MappingProxyType({})


@dataclass(frozen=True)
class ConeSpec:
    """One cone of a parameter file (the TOML keys, validated): the cone model's
    parameters, its name, its curve's range and the 1-sigma of its inputs."""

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
    sigma: Mapping[str, float] = field(default_factory=_empty)

    def __post_init__(self):
        require(2 <= self.n_points <= MAX_POINTS, "n_points",
                f"must lie between 2 and {MAX_POINTS}, got {self.n_points}")
        if self.zmax_m is not None:
            require(self.zmax_m > 0, "zmax_m", f"must be positive, got {self.zmax_m}")
        for key, value in self.sigma.items():
            require(key in PARAMETER_KEYS, f"sigma.{key}", f"not a cone parameter (one of "
                                                           f"{', '.join(sorted(PARAMETER_KEYS))})")
            require(value >= 0, f"sigma.{key}", f"must be >= 0, got {value}")
        self.params()  # validate the physics parameters now, naming the key

    def params(self) -> ConeParameters:
        return ConeParameters(**{k: getattr(self, k) for k in PARAMETER_KEYS})


#: every key a cone entry takes, in cones.toml and in site.toml's [cones.model] alike
CONE_KEYS = tuple(f.name for f in dataclasses.fields(ConeSpec))


def cone_spec_from_mapping(defaults: Mapping, entry: Mapping, *, where: str,
                           overrides: Mapping | None = None) -> ConeSpec:
    """A :class:`ConeSpec` from a file's defaults (``[model]``), one entry and overrides
    (the command line), in that order of precedence; the ``sigma`` tables merge."""
    merged = {**defaults, **entry, **(overrides or {})}
    if "sigma" in defaults or "sigma" in entry:
        merged["sigma"] = {**defaults.get("sigma", {}), **entry.get("sigma", {})}
    return from_mapping(ConeSpec, merged, where=where)


def observed_zmax_m(z_obs_m, zmax_m: float | None = None) -> float:
    """How far a curve fitted to observations extends: ``zmax_m`` when given, else 1.1
    times the largest observed z_ice and at least 5 cm. [m]"""
    if zmax_m is not None:
        return float(zmax_m)
    z = np.asarray(z_obs_m, dtype=float)
    return max(1.1 * float(np.nanmax(z, initial=0.0)) if z.size else 0.0, 0.05)


@dataclass(frozen=True)
class ConeObservations:
    """A cone's observed growth: H(z_ice) [and e_t(h)], with per-point 1-sigma."""

    z_ice_m: np.ndarray
    H_m: np.ndarray
    h_m: np.ndarray | None = None
    e_t_m: np.ndarray | None = None
    time_utc: Sequence[str] | None = None       #: the frames' times (tracked cones)
    H_sigma_m: np.ndarray | None = None
    z_ice_sigma_m: np.ndarray | None = None

    def as_dict(self) -> dict:
        """The ``observed`` record of a cone's summary."""
        if self.time_utc is not None:
            out = {"n": int(np.asarray(self.z_ice_m).size),
                   "z_ice_m": np.asarray(self.z_ice_m, float).tolist(),
                   "H_m": np.asarray(self.H_m, float).tolist(),
                   "time_utc": list(self.time_utc)}
        else:
            out = {k: (None if getattr(self, k) is None
                       else np.asarray(getattr(self, k), float).tolist())
                   for k in ("z_ice_m", "H_m", "h_m", "e_t_m")}
        for k in ("H_sigma_m", "z_ice_sigma_m"):
            if getattr(self, k) is not None:
                out[k] = np.asarray(getattr(self, k), float).tolist()
        return out


@dataclass(frozen=True)
class ConeAnalysis:
    """One cone analysed: the curve at the (fitted) parameters, the fit, the band."""

    name: str
    curve: ConeCurve
    band: PredictionBand | None = None
    fit: ParameterFit | None = None
    propagation: InputPropagation | None = None
    band_sigmas: Mapping[str, float] = field(default_factory=dict)
    observed: ConeObservations | None = None
    notes: tuple[str, ...] = ()
    #: the fit's record as written (fit.as_dict() with the propagated error, the notes)
    fit_record: Mapping | None = None

    @property
    def params(self) -> ConeParameters:
        return self.curve.params

    def summary(self) -> dict:
        """The cone's summary: the model's scalars, the parameters, V0, the band's ends,
        and (where there is one) the fit, the band's sigmas and the observations."""
        r = self.curve
        s = r.summary()
        s["params"] = to_mapping(r.params)
        s["V0_m3"] = r.state.V0_m3
        p = r.params
        if p.V0_m3 is not None and p.R0_m is not None and p.theta0_deg is not None:
            from dirtcone.model.geometry import initial_volume
            try:
                v_geom = float(initial_volume(p.geometry, p.R0_m, p.e_t0_m,
                                              np.radians(p.theta0_deg)))
            except DirtconeError:
                v_geom = None
            s["V0_from_geometry_m3"] = v_geom
            if v_geom is not None and abs(v_geom / p.V0_m3 - 1) > 0.05:
                s["note"] += (f"; V0_m3 = {p.V0_m3:.4g} was given and used, while R0, e_t0 "
                              f"and theta0 give {v_geom:.4g} (Eq. 16/17)")
        if self.band is not None:
            s["band"] = {"method": self.band.method, "n_samples": self.band.n_samples,
                         "n_rejected": self.band.n_rejected,
                         "quantiles": list(self.band.quantiles),
                         "H_at_zmax_lower_m": float(self.band.H_lower_m[-1]),
                         "H_at_zmax_upper_m": float(self.band.H_upper_m[-1])}
        return s

    def to_dict(self) -> dict:
        """The plain-data form (JSON): name, parameters, curve, band, fit, notes."""
        c = self.curve
        b = self.band
        return {
            "name": self.name, "params": to_mapping(c.params), "method": c.method,
            "curve": {"z_ice_m": c.z_ice_m.tolist(), "h_m": c.h_m.tolist(),
                      "e_t_m": c.e_t_m.tolist(), "H_m": c.H_m.tolist(),
                      "regime": [str(r) for r in c.regime]},
            "band": None if b is None else {
                "H_lower_m": b.H_lower_m.tolist(), "H_upper_m": b.H_upper_m.tolist(),
                "method": b.method, "n_samples": b.n_samples, "n_rejected": b.n_rejected,
                "quantiles": list(b.quantiles)},
            "fit": None if self.fit_record is None else dict(self.fit_record),
            "band_sigmas": dict(self.band_sigmas), "notes": list(self.notes)}

    @classmethod
    def from_dict(cls, doc: Mapping) -> ConeAnalysis:
        """The inverse of :meth:`to_dict` (the curve's arrays as written; the state
        recomputed from the parameters; the fit as its record)."""
        p = ConeParameters(**doc["params"])
        c = doc["curve"]
        curve = ConeCurve(np.asarray(c["z_ice_m"], float), np.asarray(c["h_m"], float),
                          np.asarray(c["e_t_m"], float), np.asarray(c["H_m"], float),
                          np.asarray(c["regime"], dtype=str), cone_state(p), p,
                          doc.get("method", "exact"))
        b = doc.get("band")
        band = None if b is None else PredictionBand(
            curve.z_ice_m, curve.H_m, np.asarray(b["H_lower_m"], float),
            np.asarray(b["H_upper_m"], float), b.get("method", "montecarlo"),
            int(b.get("n_samples", 0)), int(b.get("n_rejected", 0)),
            tuple(b.get("quantiles", (0.16, 0.84))))
        return cls(doc["name"], curve, band, band_sigmas=dict(doc.get("band_sigmas", {})),
                   notes=tuple(doc.get("notes", ())), fit_record=doc.get("fit"))


def analyse_cone(p: ConeParameters, *, name: str = "cone",
                 obs: ConeObservations | None = None, fit: str | None = None,
                 sigmas: Mapping[str, float] | None = None, zmax_m: float | None = None,
                 z_grid_m=None, n_points: int = 401, band_samples: int = 400, seed: int = 0,
                 propagate_inputs: bool = False, band_errors: str = "raise",
                 fit_bounds: tuple[float, float] | None = None) -> ConeAnalysis:
    """Fit (optional), curve at the fitted value, input propagation, band, in that order.

    Parameters
    ----------
    p : The cone's parameters (the fitted one's value is the fit's starting guess).
    obs : The observations to fit to (needed with ``fit``).
    fit : The parameter to fit (a :data:`FIT_ALIASES` name), or None.
    sigmas : 1-sigma of the inputs. Those the cone's parameters set (and > 0) make the
        band, with the fit's own standard error when it is finite and > 0 (the band
        samples the inputs itself, so it takes the fit's error conditional on them).
    zmax_m : The curve's range; default :func:`observed_zmax_m` with observations,
        :func:`~dirtcone.model.cone.default_zmax_m` without. ``z_grid_m``: the curve's
        z_ice values instead.
    propagate_inputs : Add the inputs' 1-sigma to the fit's standard error
        (:func:`~dirtcone.model.fitting.propagate_input_uncertainty`): the fit record's
        ``stderr`` is then the total, with ``stderr_fit`` and ``stderr_inputs`` beside it.
    band_errors : "raise", or "note": a band the model cannot draw is left out and the
        reason is noted (the fit stands).
    """
    notes: list[str] = []
    fitted = None
    name_fit = fit_name(fit)
    fit_kwargs = {}
    if name_fit is not None:
        if obs is None:
            raise DirtconeError(f"fitting {name_fit} needs observations")
        fit_kwargs = {"h_m": obs.h_m, "e_t_m": obs.e_t_m, "H_sigma_m": obs.H_sigma_m,
                      "z_ice_sigma_m": obs.z_ice_sigma_m}
        if obs.h_m is None:
            fit_kwargs.pop("h_m")
            fit_kwargs.pop("e_t_m")
        fitted = fit_parameter(p, name_fit, obs.z_ice_m, obs.H_m,
                               bounds=fit_bounds or FITTABLE.get(name_fit), **fit_kwargs)
        p = fitted.params
    if z_grid_m is not None:
        curve = cone_curve(p, np.asarray(z_grid_m, float))
    else:
        zmax = observed_zmax_m(obs.z_ice_m, zmax_m) if obs is not None else zmax_m
        curve = cone_curve(p, zmax_m=zmax, n_points=n_points)
    sig = {k: float(v) for k, v in (sigmas or {}).items()
           if v and getattr(p, k, None) is not None}
    record = None
    prop = None
    if fitted is not None:
        record = fitted.as_dict()
        if propagate_inputs:
            # the fit's error given its inputs, plus what their own 1-sigma adds
            prop = propagate_input_uncertainty(fitted, obs.z_ice_m, obs.H_m, sig,
                                               **fit_kwargs)
            record.update(stderr=prop.stderr_total, stderr_fit=prop.stderr_fit,
                          stderr_inputs=prop.contributions)
            if prop.failed:
                record["warnings"].append(
                    "input uncertainty not propagated for " + ", ".join(prop.failed))
        if math.isfinite(fitted.stderr) and fitted.stderr > 0:
            sig[name_fit] = fitted.stderr
    band = None
    if sig and band_samples:
        try:
            band = prediction_band(p, curve.z_ice_m, sig, n_samples=band_samples, seed=seed)
        except DirtconeError as exc:
            if band_errors != "note":
                raise
            note = f"no uncertainty band drawn: {exc}"
            notes.append(f"{name}: {note}")
            if record is not None:
                record.setdefault("warnings", []).append(note)
    return ConeAnalysis(name, curve, band, fitted, prop, sig, obs, tuple(notes), record)

