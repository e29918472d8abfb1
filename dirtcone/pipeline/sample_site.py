"""The bundled sample site: a synthetic Mer de Glace campaign with its ground truth.

Modelled on the paper's field campaign (Mer de Glace, 7-19 June 2019; cones at 2000 m,
the weather station 600 m higher, 45.91 N 6.94 E), rendered deterministically from one
seed by the existing pieces:

1. **Weather.** :func:`dirtcone.weather.synthetic.synthetic_station` makes a 10-min
   station log (written as TOA5, ``aws/station.dat``); its noise-free truth, corrected to
   the site (:func:`~dirtcone.weather.synthetic.truth_forcing`), drives the truth melt
   model, the paper's constant-T model (Eq. S-Qice) with the field values
   alpha_ice = 0.32, h_eff = 14.8 W m-2 K-1:

       z_ice(t) = int max((1 - alpha_ice) Phi + h_eff (<T_air> - T_ice), 0) / L_fus dt
       (the lowering, positive downward),

   with <T_air> the mean over the frames' period (the convention of ``fit-melt``).
2. **Cones.** The field cone model (:func:`dirtcone.model.cone.cone_curve`, Eqs. 5-8)
   for the three cones of Table I, with delta = lambda / h_eff (lambda = 0.73 W m-1 K-1),
   the same alpha_ice, and <Phi~> = <Phi> / (h_eff (<T_air> - T_ice)) from the SAME truth
   forcing over the same period (:func:`dirtcone.model.insulation.phi_tilde`), f = 1.4:
   H(t) = H(z_ice lowering since the first frame).
3. **Frames.** :func:`dirtcone.timelapse.synthetic.render_scene` draws hourly frames
   (local time, Europe/Paris) with camera drift, jitter and a step, a daylight cycle,
   dark frames before sunrise and after sunset, rain, haze and one frame of each defect.
   It draws a field scene (:class:`~dirtcone.timelapse.synthetic.FieldOptions`): each
   pile's outline from the model (:func:`dirtcone.model.outline.pile_outline`: the flat
   trapezoid of Table I sharpening into a cone), gravel, sun-side shading, cast shadows
   and dawn and dusk light, through a pinhole camera (:data:`CAMERA`: tilted
   :data:`CAMERA_TILT_DEG` down, :data:`CAMERA_HEIGHT_M` above the ice) with cones 1
   and 3 at :data:`CONE_DISTANCES_M` 4 m and cone 2 at 7 m from the lens. The site file
   gives each cone its ``distance_m`` with ``[camera] focal_px`` and ``tilt_deg``
   (method (b) of docs/timelapse.md, "A scale for each cone"), so each cone is measured
   at its own scale; ``[camera.scale]`` (the rod at 125 px/m, near cone 2's scale)
   stays for the report's comparison with a single scale.

The site file (``site.toml``) holds every area's tables; the truth is in ``truth/``.
"""

from __future__ import annotations

import datetime as dt
import math
import os
import tomllib
import zoneinfo
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from dirtcone.errors import ConfigError
from dirtcone.io import atomic_write, write_json
from dirtcone.model.cone import ConeParameters
from dirtcone.model.constants import T_ICE_C
from dirtcone.model.insulation import phi_tilde, thermal_length_m
from dirtcone.model.melt import ice_height_m, parse_model
from dirtcone.model.outline import pile_outline
from dirtcone.provenance import csv_header_lines, provenance
from dirtcone.timelapse.synthetic import (
    FieldOptions,
    SceneSpec,
    default_bad_frames,
    frame_times,
    render_scene,
)
from dirtcone.weather.synthetic import (
    Truth,
    synthetic_station,
    truth_forcing,
    write_ablation_csv,
    write_toa5,
)

#: Version of this generator's recipe (bump when the output changes for the same seed).
GENERATOR_VERSION = "2"

#: The campaign: first day (local), site and station.
CAMPAIGN_START_DATE = "2019-06-07"
TIMEZONE = "Europe/Paris"
LATITUDE_DEG = 45.91
LONGITUDE_DEG = 6.94
SITE_ALTITUDE_M = 2000.0
STATION_ALTITUDE_M = 2600.0
LAPSE_RATE_K_PER_KM = 6.5

#: Truth melt model (the paper's field values, supplement).
MELT_TRUTH = Truth(model="constant-T", alpha_ice=0.32, h_eff_W_m2K=14.8)

#: The field model's shared parameters (Sec. IV B) and the decompaction truth.
MODEL_TABLE = {"geometry": "3d", "theta_deg": 49.0, "theta0_deg": 55.0, "A": 0.6,
               "alpha_dirt": 0.20, "lambda_W_mK": 0.73, "fit": "f", "f": 1.0}
F_TRUE = 1.4


@dataclass(frozen=True)
class SampleCone:
    """A cone of Table I: initial geometry and its 1-sigma uncertainties (SI)."""

    name: str
    R0_m: float
    e_t0_m: float
    V0_m3: float
    sigma_R0_m: float
    sigma_e_t0_m: float
    sigma_V0_m3: float


CONES = (
    SampleCone("cone-1", 0.24, 0.045, 0.007, 0.02, 0.002, 0.001),
    SampleCone("cone-2", 0.26, 0.100, 0.019, 0.02, 0.005, 0.004),
    SampleCone("cone-3", 0.12, 0.049, 0.0015, 0.01, 0.002, 0.0003),
)

#: Image scale of the sample scene's scale rod at a 750 px frame height [px/m].
PX_PER_M = 125.0
REFERENCE_HEIGHT_PX = 750

#: The camera (a pinhole, focal length 1.1 x the frame width): its tilt below the
#: horizontal [deg] and height above the ice [m]; the cones' distances from the lens
#: on the first frame [m] and their places across the frame [fractions of the width].
CAMERA_TILT_DEG = 6.0
CAMERA_HEIGHT_M = 1.1
CONE_DISTANCES_M = (4.0, 7.0, 4.0)
CONE_X = (0.25, 0.5, 0.75)

#: Local hours with the sun below the horizon at 45.9 N in June (sunrise ~5:50,
#: sunset ~21:30 CEST): frames taken then are dark.
NIGHT_HOURS = (0, 1, 2, 3, 4, 5, 22, 23)


@dataclass(frozen=True)
class SampleSiteResult:
    """What :func:`make_sample_site` wrote and the numbers of its truth."""

    folder: Path
    site_file: Path
    truth: dict
    n_frames: int


def _check_options(days: int, size: tuple[int, int], start_hour: int, end_hour: int):
    if not 1 <= days <= 31:
        raise ConfigError(f"--days must lie in 1..31, got {days}")
    w, h = size
    if w < 320 or h < 240:
        raise ConfigError(f"--size must be at least 320x240, got {w}x{h}")
    if not 0 <= start_hour < end_hour <= 23:
        raise ConfigError(f"--start-hour and --end-hour must satisfy 0 <= start < end <= 23, "
                          f"got {start_hour} and {end_hour}")


def _scene_spec(seed: int, days: int, size: tuple[int, int], start_hour: int,
                end_hour: int, px_per_m: float) -> SceneSpec:
    per_day = end_hour - start_hour + 1
    n = days * per_day
    night = tuple(hr for hr in range(start_hour, end_hour + 1) if hr in NIGHT_HOURS)
    is_dark = [(start_hour + i % per_day) in night for i in range(n)]
    bad = []
    for i, kind in default_bad_frames(n):  # one of each defect, moved off dark frames
        while i < n - 1 and is_dark[i]:
            i += 1
        if not is_dark[i] and i not in dict(bad):
            bad.append((i, kind))
    rng = np.random.default_rng(seed + 17)
    daylight = [i for i in range(n) if not is_dark[i] and i not in dict(bad)]
    pick = rng.choice(daylight, size=min(len(daylight), 2 + days // 2), replace=False)
    k = len(pick) // 2
    return SceneSpec(
        width=size[0], height=size[1], n_frames=n, seed=seed,
        start=f"{CAMPAIGN_START_DATE}T{start_hour:02d}:00:00", timezone=TIMEZONE,
        interval_h=1.0, first_hour=start_hour, last_hour=end_hour, night_hours=night,
        n_cones=len(CONES), px_per_m=px_per_m,
        field=FieldOptions(cone_x=CONE_X, tilt_deg=CAMERA_TILT_DEG,
                           camera_height_m=CAMERA_HEIGHT_M, cone_distance_m=CONE_DISTANCES_M,
                           scale_method="distance"),
        step_frame=-1, bad_frames=tuple(bad), jpeg_quality=85,
        rain_frames=tuple(sorted(int(i) for i in pick[:k])),
        haze_frames=tuple(sorted(int(i) for i in pick[k:])))


def _utc(times_local: list[dt.datetime]) -> pd.DatetimeIndex:
    zone = zoneinfo.ZoneInfo(TIMEZONE)
    return pd.DatetimeIndex([t.replace(tzinfo=zone).astimezone(dt.UTC) for t in times_local]
                            ).tz_localize(None)


def cone_parameters(cone: SampleCone, *, alpha_ice: float, phi_tilde_value: float,
                    h_eff_W_m2K: float, f: float = F_TRUE) -> ConeParameters:
    """The field model (Eqs. 5-8) of one sample cone with the truth's solar parameters."""
    return ConeParameters(
        geometry=MODEL_TABLE["geometry"], e_t0_m=cone.e_t0_m, theta_deg=MODEL_TABLE["theta_deg"],
        A=MODEL_TABLE["A"], delta_m=float(thermal_length_m(MODEL_TABLE["lambda_W_mK"],
                                                           h_eff_W_m2K)),
        R0_m=cone.R0_m, theta0_deg=MODEL_TABLE["theta0_deg"], V0_m3=cone.V0_m3,
        alpha_ice=alpha_ice, alpha_dirt=MODEL_TABLE["alpha_dirt"], phi_tilde=phi_tilde_value, f=f)


def make_sample_site(out_dir: str | os.PathLike, *, seed: int = 1, days: int = 12,
                     size: tuple[int, int] = (800, 750), start_hour: int = 5,
                     end_hour: int = 22, px_per_m: float | None = None,
                     command: str | None = None, progress: bool = False) -> SampleSiteResult:
    """Write the sample site into ``out_dir`` (see the module doc); ``progress``: a bar
    on stderr while the frames are drawn.

    Writes ``site.toml``, ``aws/station.dat``, ``frames/*.jpg`` and ``truth/``
    (``truth.json``, ``scene_truth.csv``: the renderer's per-frame truth, ``frames.csv``:
    z_ice and H per frame, ``ablation.csv``: z_ice in the ``fit-melt`` format).
    Other files in ``out_dir`` (e.g. ``cones.toml``) are left alone.

    Parameters
    ----------
    seed : Seed of the weather (``seed``) and of the scene (``seed + 1``).
    days : Campaign length, from 7 June 2019. [d]
    size : Frame size (width, height). [px]
    start_hour, end_hour : First and last frame hour of each day (local time).
    px_per_m : Image scale at the cones (default :data:`PX_PER_M` at a 750 px frame
        height, in proportion to the height). [px m-1]
    """
    _check_options(days, size, start_hour, end_hour)
    if px_per_m is None:
        px_per_m = PX_PER_M * size[1] / REFERENCE_HEIGHT_PX
    out = Path(out_dir)
    (out / "aws").mkdir(parents=True, exist_ok=True)
    (out / "truth").mkdir(parents=True, exist_ok=True)

    # 1. the station log and the truth forcing at the site
    station = synthetic_station(start=f"{CAMPAIGN_START_DATE} 00:10", days=float(days),
                                seed=seed, latitude_deg=LATITUDE_DEG,
                                longitude_deg=LONGITUDE_DEG)
    write_toa5(station.frame, out / "aws" / "station.dat", station_name="MDG_AWS_SYNTH")
    forcing, origin = truth_forcing(station, station_altitude_m=STATION_ALTITUDE_M,
                                    site_altitude_m=SITE_ALTITUDE_M,
                                    lapse_rate_K_per_km=LAPSE_RATE_K_PER_KM)

    # 2. frame times, the truth melt and the cones
    spec = _scene_spec(seed + 1, days, size, start_hour, end_hour, px_per_m)
    local = frame_times(spec)
    utc = _utc(local)
    t_s = (utc - origin).total_seconds().to_numpy()
    if t_s[0] < forcing.edges_s[0] or t_s[-1] > forcing.edges_s[-1]:
        raise ConfigError("the frames fall outside the station log: choose hours that end "
                          "before midnight UTC")
    T_mean = forcing.mean(forcing.air_temperature_C, t_s[0], t_s[-1])
    phi_mean = forcing.mean(forcing.shortwave_W_m2, t_s[0], t_s[-1])
    model = parse_model(MELT_TRUTH.model)
    z = ice_height_m(model, forcing, MELT_TRUTH.params(), t_s, T_mean_C=T_mean)
    z_rel = z - z[0]  # 0 at the first frame, when the piles were laid
    lowering = np.maximum(-z_rel, 0.0)
    phit = float(phi_tilde(phi_mean, MELT_TRUTH.h_eff_W_m2K, T_mean, T_ICE_C))
    params = [cone_parameters(c, alpha_ice=MELT_TRUTH.alpha_ice, phi_tilde_value=phit,
                              h_eff_W_m2K=MELT_TRUTH.h_eff_W_m2K) for c in CONES]
    outlines = [pile_outline(p, lowering) for p in params]
    heights = np.stack([o.H_m for o in outlines], axis=1)  # the model's H (Eqs. 5-8)

    # 3. the frames (render_scene also writes its own site.toml and truth.csv)
    render_scene(out, spec, z_ice_m=z_rel, height_m=heights,
                 base_half_width_m=np.stack([o.base_half_width_m for o in outlines], axis=1),
                 top_half_width_m=np.stack([o.top_half_width_m for o in outlines], axis=1),
                 command=command, progress=progress)
    scene_site = tomllib.loads((out / "site.toml").read_text(encoding="utf-8"))
    os.replace(out / "truth.csv", out / "truth" / "scene_truth.csv")
    _write_site_file(out / "site.toml", scene_site, seed=seed, days=days, size=size,
                     start_hour=start_hour, end_hour=end_hour)

    # 4. the truth files
    record = provenance(config=spec, seeds={"weather": seed, "scene": spec.seed},
                        command=command)
    flags = _expected_flags(out / "truth" / "scene_truth.csv", len(local))
    with atomic_write(out / "truth" / "frames.csv", "w", encoding="utf-8", newline="") as fh:
        for line in csv_header_lines(record):
            fh.write(line + "\n")
        fh.write("time_utc,time_local,frame,expected_flag,z_ice_m,"
                 + ",".join(f"H_{c.name}_m" for c in CONES) + "\n")
        for i, t in enumerate(local):
            name = t.strftime("IMG_%Y%m%d_%H%M%S") + ".jpg"
            fh.write(f"{utc[i].strftime('%Y-%m-%dT%H:%M:%SZ')},{t.isoformat()},{name},"
                     f"{flags[i]},{lowering[i]:.6f},"
                     + ",".join(f"{h:.6f}" for h in heights[i]) + "\n")
    write_ablation_csv(pd.DataFrame({"time": utc, "z_ice_m": lowering}),
                       out / "truth" / "ablation.csv", comments=(
                           "truth z_ice: bare-ice lowering (m, positive downward, 0 at the "
                           "first frame), noise-free, at each frame time (UTC)",
                           f"sample site generator v{GENERATOR_VERSION}, seed {seed}"))
    truth = {
        "generator": "dirtcone.pipeline.sample_site", "generator_version": GENERATOR_VERSION,
        "seed": seed, "scene_seed": spec.seed, "days": days, "size_px": list(size),
        "frame_hours_local": [start_hour, end_hour], "timezone": TIMEZONE,
        "n_frames": len(local), "px_per_m": px_per_m,
        "camera": {"focal_px": spec.f_px, "tilt_deg": CAMERA_TILT_DEG,
                   "height_above_ice_m": CAMERA_HEIGHT_M},
        "melt": {"model": MELT_TRUTH.model, "alpha_ice": MELT_TRUTH.alpha_ice,
                 "h_eff_W_m2K": MELT_TRUTH.h_eff_W_m2K,
                 "T_air_mean_C": T_mean, "shortwave_mean_W_m2": phi_mean,
                 "mean_over_utc": [utc[0].isoformat() + "Z", utc[-1].isoformat() + "Z"],
                 "total_lowering_m": float(lowering[-1]),
                 "forcing": "the station's noise-free truth corrected to the site "
                            f"({STATION_ALTITUDE_M:.0f} m -> {SITE_ALTITUDE_M:.0f} m, "
                            f"{LAPSE_RATE_K_PER_KM} K/km)"},
        "alpha_ice": MELT_TRUTH.alpha_ice, "h_eff_W_m2K": MELT_TRUTH.h_eff_W_m2K,
        "f": F_TRUE, "phi_tilde": phit, "delta_m": params[0].delta_m,
        "model": {k: v for k, v in MODEL_TABLE.items() if k not in ("fit", "f")},
        "cones": [{"name": c.name, "R0_m": c.R0_m, "e_t0_m": c.e_t0_m, "V0_m3": c.V0_m3,
                   "distance_m": CONE_DISTANCES_M[j],
                   "H_first_m": float(heights[0, j]), "H_last_m": float(heights[-1, j]),
                   "H_max_m": float(heights[:, j].max())} for j, c in enumerate(CONES)],
        "z_ice_origin": "z_ice = bare-ice lowering, positive downward; 0 at the first frame "
                        "(frames.csv, ablation.csv); scene_truth.csv gives it relative to "
                        "the reference frame, as `track` does",
        "provenance": record,
    }
    write_json(out / "truth" / "truth.json", truth)
    return SampleSiteResult(folder=out, site_file=out / "site.toml", truth=truth,
                            n_frames=len(local))


def _expected_flags(path: Path, n: int) -> list[str]:
    table = pd.read_csv(path, comment="#")
    per_frame = table.drop_duplicates("frame")["expected_flag"].tolist()
    if len(per_frame) != n:
        raise RuntimeError(f"{path}: {len(per_frame)} frames in the scene truth, expected {n}")
    return per_frame


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else "nan"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return str(v)


def _write_site_file(path: Path, scene: dict, *, seed: int, days: int,
                     size: tuple[int, int], start_hour: int, end_hour: int) -> None:
    """One site file for every area (weather, time-lapse, cone model, melt)."""
    cmd = (f"dirtcone sample-site --out sample_data/mer_de_glace --seed {seed} --days {days} "
           f"--size {size[0]}x{size[1]} --start-hour {start_hour} --end-hour {end_hour}")
    cam, scale = dict(scene["camera"]), scene["camera"]["scale"]
    cam.pop("scale")
    lines = [
        "# Synthetic Mer de Glace site (7-19 June 2019 campaign, the paper's Table I cones),",
        f"# written by: {cmd}",
        "# The truth that made it is in truth/ (see README.md).",
        "",
        "[site]",
        'name = "mer_de_glace_synthetic"',
        f"altitude_m = {SITE_ALTITUDE_M}",
        f"latitude_deg = {LATITUDE_DEG}",
        f"longitude_deg = {LONGITUDE_DEG}",
        "",
        "[weather]",
        'file = "aws/station.dat"',
        'format = "toa5"',
        f"station_altitude_m = {STATION_ALTITUDE_M}",
        'timezone = "UTC"',
        f"lapse_rate_K_per_km = {LAPSE_RATE_K_PER_KM}",
        "",
        "[weather.columns]",
        'time = "TIMESTAMP"',
        'air_temperature = "Tair_Avg"',
        'surface_downwelling_shortwave_flux_in_air = "SWin_Avg"',
        'surface_upwelling_shortwave_flux_in_air = "SWout_Avg"',
        'wind_speed = "Wspeed"',
        'relative_humidity = "Hum_Avg"',
        'air_pressure = "Press_Avg"',
        "",
        "[weather.units]",
        'air_temperature = "degC"',
        "",
        "[camera]",
    ]
    lines += [f"{k} = {_toml_value(v)}" for k, v in cam.items()]
    lines += ["", "[camera.scale]"] + [f"{k} = {_toml_value(v)}" for k, v in scale.items()]
    by_name = {c["name"]: c for c in scene["cones"]}
    for c in CONES:
        pts = by_name[c.name]
        lines += ["", "[[cones]]", f'name = "{c.name}"']
        lines += [f"{k} = [{pts[k][0]:.3f}, {pts[k][1]:.3f}]"
                  for k in ("top_px", "left_base_px", "right_base_px")]
        lines += [f"{k} = {_toml_value(v)}" for k, v in pts.items()
                  if k not in ("name", "top_px", "left_base_px", "right_base_px")]
        lines += ["[cones.model]", f"R0_m = {c.R0_m}", f"e_t0_m = {c.e_t0_m}",
                  f"V0_m3 = {c.V0_m3}", "[cones.model.sigma]", f"R0_m = {c.sigma_R0_m}",
                  f"e_t0_m = {c.sigma_e_t0_m}", f"V0_m3 = {c.sigma_V0_m3}"]
    lines += ["", "[model]"] + [f"{k} = {_toml_value(v)}" for k, v in MODEL_TABLE.items()]
    lines += ["", "[melt]", 'model = "auto"']
    with atomic_write(path, "w", encoding="utf-8") as fh:
        fh.write("\n".join(lines) + "\n")
