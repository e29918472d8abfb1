"""The simulation job: configuration in, DIR/sim.nc + DIR/summary.json + DIR/profiles.png out.

- :func:`load_simulation_config` reads a TOML file (optionally ``preset = "demo"`` at the
  top, whose values the file's tables then override) into a frozen
  :class:`~dirtcone.model.dem.simulation.SimulationConfig`;
- :func:`resolve_config` applies a preset and the command line's ``--mu`` / ``--seed``;
- :func:`run_simulation_job` runs it and writes the outputs atomically, with provenance;
- :func:`run_sweep` runs a grid over ``mu``, ``e_t0_over_r`` and ``R0_over_r`` through
  :func:`dirtcone.executors.make_executor` (serial, processes or Dask) and records each
  run's summary or error.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import logging
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from dirtcone.config import from_mapping, load_toml, to_mapping
from dirtcone.errors import ConfigError
from dirtcone.io import NETCDF_LOCK, atomic_path, read_json_if_present, save_figure, write_json
from dirtcone.model.dem.simulation import (
    PRESETS,
    SimulationConfig,
    SimulationResult,
    preset,
    projected_wall_s,
    run_simulation,
)
from dirtcone.pipeline.sim_checkpoint import (
    CHECKPOINT_NAME,
    StopRequests,
    read_checkpoint,
    write_checkpoint,
)
from dirtcone.provenance import provenance

log = logging.getLogger(__name__)

SUMMARY_KEYS = ("n_grains", "n_steps", "wall_s", "particle_steps_per_s", "theta0_deg",
                "theta_cone_deg", "A", "e_t_final_m", "H_final_m", "z_ice_final_m",
                "com_height_m", "kinetic_energy_J", "max_inertial_number")


# ------------------------------------------------------------------------ configuration


def _deep_merge(base: Mapping, override: Mapping) -> dict:
    out = dict(base)
    for k, v in override.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = v
    return out


def _preset_mapping(name: str, where: str) -> dict:
    if not isinstance(name, str):
        raise ConfigError(f"{where}: preset must be a preset's name (text), got "
                          f"{type(name).__name__} {name!r}; choose one of "
                          f"{', '.join(sorted(PRESETS))}")
    if name not in PRESETS:
        raise ConfigError(f"{where}: unknown preset {name!r}; choose one of "
                          f"{', '.join(sorted(PRESETS))}")
    return to_mapping(preset(name))


def config_from_table(table: Mapping[str, Any], *, where: str = "") -> SimulationConfig:
    """A :class:`SimulationConfig` from a parsed table (``preset`` key allowed on top)."""
    table = dict(table)
    name = table.pop("preset", None)
    base = _preset_mapping(name, where or "config") if name is not None else {}
    return from_mapping(SimulationConfig, _deep_merge(base, table), where=where)


#: the largest simulation run without asking (``--max-grains``, ``--max-heat-nodes``, or
#: ``[limits]`` in a site file): the paper's pile has ~4900 grains and ~1600 x 7 heat nodes
MAX_GRAINS = 200_000
MAX_HEAT_NODES = 5_000_000
#: rough costs for the estimate in the refusal (the engine's arrays, neighbour lists and
#: the heat solve's sparse matrix; the paper pile's 6.3e6 particle-steps/s on one idle
#: thread, benchmarks/run_paper_scale.py --measure-updates, docs/simulator.md)
_BYTES_PER_GRAIN = 2_000
_BYTES_PER_HEAT_NODE = 200
PAPER_PILE_PARTICLE_STEPS_PER_S = 6.3e6


def simulation_size(cfg: SimulationConfig) -> dict[str, float]:
    """Estimates, before anything is allocated: grains (the trapezoidal pile at a packing of
    0.8, plus the fixed floor grains), heat-mesh nodes (columns x (n_layers + 1)), memory
    [bytes], and the settling phase's time [s]."""
    p, g, th = cfg.pile, cfg.grains, cfg.thermal
    top = max(2 * p.R0_over_r - 2 * p.e_t0_over_r / math.tan(math.radians(
        p.build_side_angle_deg)), 0.0)
    area = 0.5 * (2 * p.R0_over_r + top) * p.e_t0_over_r            # in <r>^2
    width = p.domain_width_over_R0 * p.R0_over_r
    n_fixed = width / (2 * g.fixed_grain_radius_over_mean * g.fixed_grain_spacing_over_diameter)
    n_grains = 0.8 * area / math.pi + n_fixed
    nodes = width / th.column_spacing_over_r * (th.n_layers + 1)
    return {"n_grains": n_grains, "heat_nodes": nodes,
            "memory_bytes": n_grains * _BYTES_PER_GRAIN + nodes * _BYTES_PER_HEAT_NODE,
            "settle_s": n_grains * cfg.run.settle_max_steps / PAPER_PILE_PARTICLE_STEPS_PER_S}


def check_simulation_size(cfg: SimulationConfig, *, max_grains: int = MAX_GRAINS,
                          max_heat_nodes: int = MAX_HEAT_NODES, where: str = "",
                          raise_with: tuple[str, str] = ("--max-grains", "--max-heat-nodes")
                          ) -> dict:
    """Refuse, with the estimate (:func:`simulation_size`), a simulation over the limits."""
    est = simulation_size(cfg)
    prefix = f"{where}: " if where else ""
    memory = f"about {est['memory_bytes'] / 2**30:.3g} GiB of memory"
    cost = f"{memory} and {est['settle_s'] / 3600:.3g} h to settle the pile"
    if est["n_grains"] > max_grains:
        raise ConfigError(f"{prefix}pile: about {est['n_grains']:.3g} grains ({cost}); at most "
                          f"{max_grains}: a smaller pile (pile.e_t0_over_r, R0_over_r, "
                          f"domain_width_over_R0), or raise the limit with {raise_with[0]}")
    if est["heat_nodes"] > max_heat_nodes:
        raise ConfigError(f"{prefix}thermal.n_layers = {cfg.thermal.n_layers}: about "
                          f"{est['heat_nodes']:.3g} heat-mesh nodes ({memory}); at most "
                          f"{max_heat_nodes}: fewer layers (8 is the default), or raise "
                          f"the limit with {raise_with[1]}")
    return est


def load_simulation_config(path: str | os.PathLike) -> SimulationConfig:
    """Read a simulation TOML file (see docs/simulator.md for its tables)."""
    return config_from_table(load_toml(path), where=str(path))


def resolve_config(config_path: str | os.PathLike | None = None, *,
                   preset_name: str | None = None, mu: float | None = None,
                   seed: int | None = None, force_dt: bool | None = None) -> SimulationConfig:
    """The configuration a command line asks for: a file or a preset, then overrides."""
    if (config_path is None) == (preset_name is None):
        raise ConfigError("give either a CONFIG.toml or --preset NAME (not both)")
    if config_path is not None:
        cfg = load_simulation_config(config_path)
    else:
        cfg = config_from_table({"preset": preset_name}, where="--preset")
        if mu is not None and preset_name in ("paper", "demo"):
            cfg = PRESETS[preset_name](mu)   # it picks the pile's cut from mu
    table = to_mapping(cfg)
    if mu is not None:
        table["contact"]["mu"] = mu
    if seed is not None:
        table["run"]["seed"] = seed
    if force_dt is not None:
        table["run"]["force_dt"] = force_dt
    return from_mapping(SimulationConfig, table, where="command line")


# ------------------------------------------------------------------------------ summary


def _finite_or_none(v) -> float | None:
    return float(v) if v is not None and math.isfinite(float(v)) else None


def cone_regime_window(res: SimulationResult, fraction: float = 0.25) -> np.ndarray:
    """Indices of the outputs in the last ``fraction`` of the ablated depth."""
    z = np.asarray(res.series.get("z_ice_m", []))
    if z.size < 2:
        return np.zeros(0, int)
    return np.flatnonzero(z >= (1 - fraction) * z[-1])


def summarize(res: SimulationResult) -> dict[str, Any]:
    """The summary.json record: :data:`SUMMARY_KEYS` (null where they do not apply).

    ``theta_cone_deg`` is the median ice-flank angle over the last quarter of the ablated
    depth, ``A`` the slope of ``e_s = A e_t`` (least squares through the origin, as the
    paper's suppl. Fig. A) over the same window.
    """
    s = res.series
    out: dict[str, Any] = {
        "n_grains": res.n_grains,
        "n_steps": res.n_steps,
        "wall_s": res.wall_s,
        "particle_steps_per_s": _finite_or_none(res.particle_steps_per_s),
        "theta0_deg": None, "theta_cone_deg": None, "A": None, "e_t_final_m": None,
        "H_final_m": None, "z_ice_final_m": None,
        "com_height_m": _finite_or_none(res.final_com_height_m),
        "kinetic_energy_J": _finite_or_none(res.final_kinetic_energy_J),
        "max_inertial_number": _finite_or_none(res.max_inertial_number),
        "max_energy_closure_mismatch": _finite_or_none(res.max_energy_closure_mismatch),
    }
    if res.config.scenario == "cone" and s.get("z_ice_m"):
        win = cone_regime_window(res)
        theta = np.asarray(s["theta_deg"])[win]
        theta = theta[np.isfinite(theta)]
        es = np.asarray(s["e_s_m"])[win]
        et = np.asarray(s["e_t_m"])[win]
        ok = np.isfinite(es) & np.isfinite(et)
        out.update({
            "theta0_deg": _finite_or_none(res.theta0_deg),
            "theta_cone_deg": float(np.median(theta)) if theta.size else None,
            "A": (float((es[ok] * et[ok]).sum() / (et[ok] ** 2).sum()) if ok.any()
                  else None),
            "e_t_final_m": _finite_or_none(s["e_t_m"][-1]),
            "H_final_m": _finite_or_none(s["H_m"][-1]),
            "z_ice_final_m": _finite_or_none(s["z_ice_m"][-1]),
            "e_t0_measured_m": _finite_or_none(res.e_t0_measured_m),
            "pile_avalanched": res.pile_avalanched,
            "R0_measured_m": _finite_or_none(res.R0_measured_m),
            "inertial_number_exceeded": res.inertial_number_exceeded,
            "max_inertial_z_ice_m": _finite_or_none(res.max_inertial_z_ice_m),
            "kernel_s": res.kernel_s,
            "heat_s": res.heat_s,
            "setup_wall_s": res.setup_wall_s,
            "melt_wall_s": res.melt_wall_s,
            # reached z_ice / run.z_ice_end_m (< 1 when --max-wall-s stopped the run) and
            # the wall time the whole run would take at this run's speed
            "completed_fraction": (float(s["z_ice_m"][-1] / res.config.run.z_ice_end_m)
                                   if res.config.run.z_ice_end_m > 0 else 1.0),
            "projected_full_run_wall_s": _finite_or_none(projected_wall_s(res)),
        })
    return out


# ---------------------------------------------------------------------------------------
# LINK TO THE CONE MODEL (for the lead): dirtcone.model.fitting is not on this branch.
# `cone_model_fit_inputs` gives what the fit needs (the simulated H(z_ice) and e_t(h) and
# the pile's parameters); pass the fitted result to `attach_cone_model_fit` (and to
# `plot_profiles(..., fitted=...)`) to store it in summary.json and draw it, as Fig. 7.
# ---------------------------------------------------------------------------------------


def cone_model_fit_inputs(res: SimulationResult) -> dict[str, Any]:
    """Arrays and parameters for fitting theta of the cone model to this run (Fig. 7).

    ``V0_m2`` is the settled pile's measured cross-section (the area between the ice line
    and the grain top at the first output, the bulk volume the model conserves) and
    ``R0_measured_m`` its measured foot half-width (where the layer is thicker than 5 % of
    its maximum); ``R0_m`` is the configured half-width of the cut, before the sides
    slumped.
    """
    cfg = res.config
    r = cfg.grains.mean_radius_m
    th = cfg.thermal
    V0 = R0_meas = None
    if res.y_ice_m:
        thick = np.asarray(res.y_top_m[0]) - np.asarray(res.y_ice_m[0])
        if thick.max() > 0:
            V0 = float(np.trapezoid(thick, res.x_m))
            covered = res.x_m[thick > 0.05 * thick.max()]
            R0_meas = 0.5 * float(covered.max() - covered.min())
    return {
        "V0_m2": V0,
        "R0_measured_m": R0_meas,
        "z_ice_m": np.asarray(res.series.get("z_ice_m", [])),
        "H_m": np.asarray(res.series.get("H_m", [])),
        "h_m": np.asarray(res.series.get("h_m", [])),
        "e_t_m": np.asarray(res.series.get("e_t_m", [])),
        "theta0_deg": res.theta0_deg,
        "e_t0_m": res.e_t0_measured_m,
        "R0_m": cfg.pile.R0_over_r * r,
        "delta_m": th.lambda_W_mK / th.h_eff_W_m2K,
        "geometry": "2D",
    }


def fit_cone_model_to_simulation(res: SimulationResult, summary: Mapping[str, Any]
                                 ) -> dict[str, Any] | None:
    """Fit the cone model's theta to the simulated H(z_ice) and e_t(h), as the paper's Fig. 7.

    The 2D model takes the settled pile's measured cross-section V0 (the volume it
    conserves; :func:`cone_model_fit_inputs`), its measured e_t0, delta = lambda/h_eff of
    the run, and the run's measured A (0.6 when it could not be measured); the measured
    theta0 and R0 are passed along but, with V0 given, the model does not use them. (The
    configured R0 with the slumped theta0 gave the model the wrong volume when the cut
    sides avalanched: 56 instead of 90 mm2 in the demo with a 60 deg cut, and a fitted
    theta of 40 +- 27 deg for a measured 28.7; docs/simulator.md.) Returns None (and logs
    why) when the run is too short or the model has no answer for it.
    """
    from dirtcone.errors import DirtconeError
    from dirtcone.model.analysis import ConeObservations, analyse_cone
    from dirtcone.model.cone import ConeParameters

    d = cone_model_fit_inputs(res)
    z, H, h, e = (np.asarray(d[k], float) for k in ("z_ice_m", "H_m", "h_m", "e_t_m"))
    ok = np.isfinite(z) & np.isfinite(H)
    if ok.sum() < 4 or d["e_t0_m"] is None or d["theta0_deg"] is None:
        log.info("cone-model fit skipped: too few samples or no measured pile")
        return None
    A = summary.get("A")
    A = float(A) if A is not None and np.isfinite(A) and A > 0 else 0.6
    try:
        V0 = d["V0_m2"]
        R0 = d["R0_measured_m"] if V0 is not None else d["R0_m"]
        p = ConeParameters(geometry="2d", R0_m=float(R0), e_t0_m=float(d["e_t0_m"]),
                           theta0_deg=float(d["theta0_deg"]),
                           V0_m3=None if V0 is None else float(V0),
                           theta_deg=float(summary.get("theta_cone_deg") or 25.0), A=A,
                           delta_m=float(d["delta_m"]))
        both = np.isfinite(h) & np.isfinite(e)
        analysis = analyse_cone(
            p, obs=ConeObservations(z[ok] - z[ok][0], H[ok], h_m=h[both], e_t_m=e[both]),
            fit="theta", z_grid_m=np.linspace(0.0, float(z[ok][-1] - z[ok][0]), 200),
            band_samples=0)
        fit, curve = analysis.fit, analysis.curve
    except DirtconeError as exc:
        log.warning("cone-model fit not possible for this run: %s", exc)
        return None
    return {"theta_deg": fit.value, "theta_stderr_deg": fit.stderr, "A": A,
            "V0_m2": p.V0_m3,
            "rmse_m": fit.rmse_m, "warnings": list(fit.warnings),
            "z_ice_m": curve.z_ice_m + float(z[ok][0]), "H_model_m": curve.H_m,
            "h_model_m": curve.h_m, "e_t_model_m": curve.e_t_m}


def attach_cone_model_fit(summary: dict[str, Any],
                          fitted: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Store the cone model's fitted result (or null) under ``summary["cone_model_fit"]``.

    ``fitted`` is what the lead's ``dirtcone.model.fitting`` returns, as a mapping
    (e.g. ``{"theta_deg": ..., "A": ..., "z_ice_m": [...], "H_model_m": [...],
    "h_model_m": [...], "e_t_model_m": [...]}``); arrays are stored as lists.
    """
    summary = dict(summary)
    summary["cone_model_fit"] = None if fitted is None else {
        k: (np.asarray(v).tolist() if isinstance(v, (list, tuple, np.ndarray)) else v)
        for k, v in fitted.items()}
    return summary


# -------------------------------------------------------------------------------- files


def to_dataset(res: SimulationResult, prov: Mapping[str, Any]):
    """The run as an xarray Dataset (profiles on (time, x), scalars on time)."""
    import xarray as xr

    s = res.series
    t = np.asarray(s.get("time_s", []), float)
    units = {"time_s": "s", "z_ice_m": "m", "h_m": "m", "e_t_m": "m", "H_m": "m",
             "e_s_m": "m", "A": "1", "theta_deg": "degree", "theta_top_deg": "degree",
             "kinetic_energy_J": "J", "inertial_number": "1", "heat_into_ice_W_m": "W m-1",
             "com_height_m": "m"}
    names = {"z_ice_m": "ablated bare-ice thickness", "h_m": "ice dome height",
             "e_t_m": "grain thickness at the summit", "H_m": "total height h + e_t",
             "e_s_m": "grain thickness on the flanks (normal to them)",
             "A": "e_s / e_t", "theta_deg": "ice cone flank angle",
             "theta_top_deg": "grain-top flank angle",
             "kinetic_energy_J": "kinetic energy of the mobile grains per metre of depth",
             "inertial_number": "inertial number estimate",
             "heat_into_ice_W_m": "heat into the ice under the layer per metre",
             "com_height_m": "centre-of-mass height of the mobile grains",
             "energy_closure_mismatch": "heat through the ice surface (from the temperature "
                                        "gradient) over the latent heat of the applied "
                                        "melt, minus 1, at the latest heat update"}
    data = {}
    for k, v in s.items():
        if k == "time_s":
            continue
        data[k] = ("time", np.asarray(v, float), {"units": units.get(k, "1"),
                                                   "long_name": names.get(k, k)})
    # no CF standard_name "time": that needs "units = seconds since <date>", and a
    # simulation has no calendar date
    coords = {"time": ("time", t, {"units": "s",
                                   "long_name": "time since the ice started melting"})}
    if res.y_ice_m:
        coords["x"] = ("x", res.x_m, {"units": "m", "long_name": "horizontal position"})
        data["y_ice"] = (("time", "x"), np.asarray(res.y_ice_m),
                         {"units": "m", "long_name": "ice line height (fixed grains)"})
        data["y_top"] = (("time", "x"), np.asarray(res.y_top_m),
                         {"units": "m", "long_name": "grain top surface height"})
    ds = xr.Dataset(data, coords=coords)
    ds.attrs.update({
        "title": "dirtcone 2D DEM-thermal simulation",
        "Conventions": "CF-1.8",
        "scenario": res.config.scenario,
        "theta0_deg": float(res.theta0_deg) if math.isfinite(res.theta0_deg) else np.nan,
        "provenance": json.dumps(prov, default=str),
    })
    return ds


def plot_profiles(res: SimulationResult, path: str | os.PathLike,
                  fitted: Mapping[str, Any] | None = None) -> None:
    """profiles.png: ice (blue) and grain top (red) profiles, H(z_ice) and e_t(h)."""
    from dirtcone.plotting import figures

    plt = figures()   # (no pyplot: the backend is left alone)

    s = res.series
    if res.config.scenario != "cone":
        fig, axs = plt.subplots(1, 2, figsize=(10, 4))
        t = np.asarray(s["time_s"])
        axs[0].plot(t, s["com_height_m"])
        axs[0].set(xlabel="t [s]", ylabel="centre-of-mass height [m]")
        axs[1].semilogy(t[1:], np.asarray(s["kinetic_energy_J"])[1:])
        axs[1].set(xlabel="t [s]", ylabel="kinetic energy [J/m]")
        fig.suptitle("lammps-pile: settling bed")
        fig.tight_layout()
        save_figure(fig, path, dpi=110)
        return
    fig, axs = plt.subplots(1, 3, figsize=(15, 4.5),
                            gridspec_kw={"width_ratios": [2, 1, 1]})
    x = res.x_m * 1e3
    n = len(res.y_ice_m)
    for i in np.unique(np.linspace(0, n - 1, min(n, 6)).astype(int)):
        axs[0].plot(x, res.y_ice_m[i] * 1e3, "b-", lw=1)
        axs[0].plot(x, res.y_top_m[i] * 1e3, "r-", lw=1)
    axs[0].set(xlabel="x [mm]", ylabel="y [mm]", title="ice (blue) and grain top (red)")
    axs[0].set_aspect("equal", adjustable="datalim")
    z = np.asarray(s["z_ice_m"]) * 1e3
    axs[1].plot(z, np.asarray(s["H_m"]) * 1e3, "k.-", ms=3, label="simulation")
    axs[2].plot(np.asarray(s["h_m"]) * 1e3, np.asarray(s["e_t_m"]) * 1e3, "k.-", ms=3,
                label="simulation")
    if fitted is not None and "H_model_m" in fitted:
        axs[1].plot(np.asarray(fitted["z_ice_m"]) * 1e3,
                    np.asarray(fitted["H_model_m"]) * 1e3, "g--", label="cone model")
        if "h_model_m" in fitted and "e_t_model_m" in fitted:
            axs[2].plot(np.asarray(fitted["h_model_m"]) * 1e3,
                        np.asarray(fitted["e_t_model_m"]) * 1e3, "g--",
                        label="cone model")
    axs[1].set(xlabel="z_ice [mm]", ylabel="H [mm]", title="H(z_ice)")
    axs[2].set(xlabel="h [mm]", ylabel="e_t [mm]", title="e_t(h)")
    axs[1].legend()
    fig.tight_layout()
    save_figure(fig, path, dpi=110)


def plot_snapshots(res: SimulationResult, folder: str | os.PathLike) -> list[Path]:
    """DIR/snapshots/snap_NNN.png: the grains (tan) and the ice grains (blue)."""
    from dirtcone.plotting import figures

    plt = figures()   # (no pyplot: the backend is left alone)
    from matplotlib.collections import EllipseCollection

    folder = Path(folder)
    paths = []
    for k, (t, x, y, r, mobile) in enumerate(res.snapshots):
        fig, ax = plt.subplots(figsize=(10, 3.5))
        ec = EllipseCollection(2 * r, 2 * r, 0, units="xy", offsets=np.c_[x, y],
                               offset_transform=ax.transData,
                               facecolors=np.where(mobile, "tan", "tab:blue"))
        ax.add_collection(ec)
        ax.set_xlim(x.min(), x.max())
        ax.set_ylim(y.min() - 2 * r.max(), y.max() + 2 * r.max())
        ax.set_aspect("equal")
        ax.set_title(f"t = {t:.3f} s")
        path = folder / f"snap_{k:03d}.png"
        paths.append(save_figure(fig, path, dpi=90))
    return paths


def run_simulation_job(cfg: SimulationConfig, out_dir: str | os.PathLike, *,
                       command: str | None = None, inputs=(),
                       max_wall_s: float | None = None,
                       fitted: Mapping[str, Any] | None = None,
                       progress=None, max_grains: int = MAX_GRAINS,
                       max_heat_nodes: int = MAX_HEAT_NODES, resume: bool = False,
                       checkpoint_every_s: float | None = None) -> dict[str, Any]:
    """Run ``cfg`` and write DIR/sim.nc, DIR/summary.json, DIR/profiles.png (and
    DIR/snapshots/ when ``run.n_snapshots > 0``); return the summary. ``progress``: also
    called as ``progress(fraction, message)`` after each output (a progress bar). A
    simulation over ``max_grains`` or ``max_heat_nodes`` is refused first
    (:func:`check_simulation_size`).

    Checkpoints (a cone run, with ``checkpoint_every_s`` or ``resume``): DIR/checkpoint.npz
    after the setup, every ``checkpoint_every_s`` of wall time and when the run stops early
    (``max_wall_s``, SIGTERM, Ctrl-C: it then raises what the signal raises, after the
    checkpoint; :mod:`.sim_checkpoint`); removed once the run reached its end.
    ``resume``: continue from DIR/checkpoint.npz (to the same final state, bit for bit);
    without one, start (or, when DIR/summary.json is of a finished run, return it).
    """
    check_simulation_size(cfg, max_grains=max_grains, max_heat_nodes=max_heat_nodes)
    out = Path(out_dir)
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    try:
        return _run_simulation_job(cfg, out, command=command, inputs=inputs,
                                   max_wall_s=max_wall_s, fitted=fitted, on_progress=progress,
                                   resume=resume, checkpoint_every_s=checkpoint_every_s)
    except BaseException:
        if created and not any(out.iterdir()):   # leave no empty --out behind
            out.rmdir()
        raise


def _run_simulation_job(cfg, out: Path, *, command, inputs, max_wall_s, fitted,
                        on_progress=None, resume=False, checkpoint_every_s=None):
    def progress(fraction: float, message: str) -> None:
        log.info("simulate %3.0f%%: %s", 100 * fraction, message)
        if on_progress is not None:
            on_progress(fraction, message)

    log.info("simulate: scenario %s, writing to %s", cfg.scenario, out)
    ckpt = out / CHECKPOINT_NAME
    checkpointing = cfg.scenario == "cone" and (resume or checkpoint_every_s is not None)
    if not checkpointing:
        res = run_simulation(cfg, progress=progress, max_wall_s=max_wall_s)
    else:
        state = None
        if ckpt.exists() and not resume:
            raise ConfigError(f"{ckpt}: the checkpoint of an unfinished run: continue it "
                              f"with --resume, or delete it to start again")
        if resume and ckpt.exists():
            state = read_checkpoint(ckpt, cfg)
            log.info("simulate: resuming from %s", ckpt)
        elif resume:
            done = read_json_if_present(out / "summary.json")
            if isinstance(done, dict) and (done.get("completed_fraction") or 0) >= 1:
                log.info("simulate: %s is of a finished run; nothing to resume", out)
                return done
        with StopRequests() as stop:
            res = run_simulation(cfg, progress=progress, max_wall_s=max_wall_s,
                                 resume=state, should_stop=stop.requested,
                                 checkpoint=lambda st: write_checkpoint(ckpt, st, cfg),
                                 checkpoint_every_s=checkpoint_every_s)
        if res.interrupted:
            raise stop.exception()
    prov = provenance(config=cfg, inputs=inputs, seeds={"run.seed": cfg.run.seed},
                      command=command)
    ds = to_dataset(res, prov)
    with NETCDF_LOCK, atomic_path(out / "sim.nc") as tmp:
        ds.to_netcdf(tmp)
    summary = summarize(res)
    if fitted is None:
        fitted = fit_cone_model_to_simulation(res, summary)
    plot_profiles(res, out / "profiles.png", fitted=fitted)
    if res.snapshots:
        plot_snapshots(res, out / "snapshots")
    summary = attach_cone_model_fit(summary, fitted)
    summary["provenance"] = prov
    write_json(out / "summary.json", summary)
    if checkpointing and (summary.get("completed_fraction") or 0) >= 1:
        ckpt.unlink(missing_ok=True)
    log.info("simulate: done in %.1f s (%.3g particle-steps/s)", res.wall_s,
             res.particle_steps_per_s)
    return summary


# -------------------------------------------------------------------------------- sweep


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """The ``[sweep]`` table: lists of values; every combination is one run."""

    mu: tuple[float, ...] = ()
    e_t0_over_r: tuple[float, ...] = ()
    R0_over_r: tuple[float, ...] = ()
    stop_on_error: bool = False
    max_wall_s: float | None = None


def load_sweep(path: str | os.PathLike) -> tuple[SimulationConfig, SweepSpec]:
    """A sweep file: a simulation config (``preset = ...`` and/or tables) plus ``[sweep]``."""
    table = load_toml(path)
    spec = from_mapping(SweepSpec, table.pop("sweep", {}), where=f"{path} [sweep]")
    return config_from_table(table, where=str(path)), spec


def sweep_configs(base: SimulationConfig, spec: SweepSpec) -> list[tuple[str, SimulationConfig]]:
    """(name, config) for every combination of the sweep's values."""
    mus = spec.mu or (base.contact.mu,)
    ets = spec.e_t0_over_r or (base.pile.e_t0_over_r,)
    rs = spec.R0_over_r or (base.pile.R0_over_r,)
    runs = []
    for k, (mu, et, r0) in enumerate(itertools.product(mus, ets, rs)):
        table = to_mapping(base)
        table["contact"]["mu"] = mu
        table["pile"]["e_t0_over_r"] = et
        table["pile"]["R0_over_r"] = r0
        cfg = from_mapping(SimulationConfig, table, where=f"sweep run {k}")
        runs.append((f"run_{k:03d}_mu{mu:g}_et{et:g}_R{r0:g}", cfg))
    return runs


def _sweep_task(name: str, cfg: SimulationConfig, out_dir: str, max_wall_s: float | None,
                command: str | None = None) -> dict[str, Any]:
    """One run of a sweep (a task of :func:`dirtcone.pipeline.tasks.run_tasks`, which
    records a failure of any kind per run)."""
    summary = run_simulation_job(cfg, Path(out_dir) / name, command=command,
                                 max_wall_s=max_wall_s)
    return {"name": name, "ok": True, **{k: summary.get(k) for k in SUMMARY_KEYS}}


#: the files one run of a sweep writes in DIR/<run>/
SWEEP_RUN_OUTPUTS = ("sim.nc", "summary.json", "profiles.png")


def _sweep_record(task, result, stopped_by: str | None, unfinished: bool) -> dict[str, Any]:
    """sweep.json's record of one run: its summary keys, its error, or why it did not run."""
    if result is not None and result.status in ("done", "cached"):
        return {**result.value, "status": result.status}
    if result is not None:
        return {"name": task.entity, "ok": False, "status": "failed",
                "error": result.error.splitlines()[0]}
    if unfinished:
        why = (f"already running when {stopped_by} failed (stop_on_error): its result was "
               f"not collected")
    else:
        why = f"not run: stop_on_error after {stopped_by} failed"
    return {"name": task.entity, "ok": False, "status": "not run", "error": why}


def run_sweep(sweep_path: str | os.PathLike, out_dir: str | os.PathLike, *,
              workers: int | None = None, scheduler: str | None = None,
              command: str | None = None, resume: bool = False) -> list[dict[str, Any]]:
    """Run every combination as a task of :func:`dirtcone.pipeline.tasks.run_tasks`; write
    DIR/sweep.json and sweep.csv.

    Each run is one task: its key is the run's configuration (and dirtcone's version), its
    manifest (DIR/.dirtcone/cache/) is written when it succeeds, and ``resume`` skips a run
    whose outputs are current; before a run runs again its earlier outputs are moved to
    DIR/.dirtcone/stale/. A failing run is recorded and the others go on, unless
    ``stop_on_error``: then the runs are submitted only as workers free up (one at a time
    with the serial executor; all at once on a Dask cluster, whose size is not known here)
    and the runs not yet started are not started. Every run has a record in sweep.json:
    its summary keys, its error, or why it was not run.
    """

    base, spec = load_sweep(sweep_path)
    runs = sweep_configs(base, spec)
    if (workers or 1) > 1 or scheduler is not None:
        # runs side by side: each on one thread (threads of several runs competing for
        # the same cores wait for each other at every step)
        runs = [(name, dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, n_threads=1))
                 if cfg.run.n_threads == 0 else cfg) for name, cfg in runs]
    from dirtcone.io import locked_output

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with locked_output(out):        # held by the parent for the whole sweep
        return _run_sweep_locked(runs, spec, base, out, sweep_path, workers=workers,
                                 scheduler=scheduler, command=command, resume=resume)


def _run_sweep_locked(runs, spec, base, out: Path, sweep_path, *, workers, scheduler,
                      command, resume) -> list[dict[str, Any]]:
    from dirtcone.executors import make_executor
    from dirtcone.pipeline.tasks import DirtconeTaskError, Task, run_tasks

    tasks = [Task("simulate", name, _sweep_task,
                  {"name": name, "cfg": cfg, "out_dir": str(out),
                   "max_wall_s": spec.max_wall_s},
                  outputs=[out / name / f for f in SWEEP_RUN_OUTPUTS],
                  options={"command": command})
             for name, cfg in runs]
    window = None
    if spec.stop_on_error and scheduler is None:
        window = max(1, workers or 1)
    stopped_by, unfinished = None, set()
    with make_executor(workers=workers, scheduler=scheduler) as ex:
        try:
            done = run_tasks(tasks, ex, cache_dir=out / ".dirtcone" / "cache",
                             resume=resume, stop_on_error=spec.stop_on_error,
                             stale_dir=out / ".dirtcone" / "stale", window=window,
                             description="sweep", root=out)
            by_name = {r.entity: r for r in done}
            aligned = [by_name.get(t.entity) for t in tasks]
        except DirtconeTaskError as exc:
            aligned = exc.results
            unfinished = set(exc.unfinished)
            stopped_by = next(t.entity for t, r in zip(tasks, aligned, strict=True)
                              if r is not None and r.status == "failed")
    results = [_sweep_record(t, r, stopped_by, i in unfinished)
               for i, (t, r) in enumerate(zip(tasks, aligned, strict=True))]
    for rec in results:
        log.info("sweep: %s %s", rec["name"], "ok" if rec["ok"] else f"FAILED: {rec['error']}")
    prov = provenance(config={"base": to_mapping(base), "sweep": to_mapping(spec)},
                      inputs=[sweep_path], command=command)
    write_json(out / "sweep.json", {"runs": results, "provenance": prov})
    import pandas as pd

    from dirtcone.io import atomic_write
    from dirtcone.provenance import csv_header_lines

    with atomic_write(out / "sweep.csv", "w", encoding="utf-8") as fh:
        fh.write("\n".join(csv_header_lines(prov)) + "\n")
        pd.DataFrame(results).to_csv(fh, index=False)
    return results
