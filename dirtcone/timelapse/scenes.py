"""Scene builders for the tests, the benchmarks and ``dirtcone synth-scene``: small
synthetic time-lapses with ground truth, drawn by :mod:`dirtcone.timelapse.synthetic`.

- :func:`synth_scene`: triangles on one base radius whose height follows a given curve
  H(z_ice) (default :func:`standin_cone_height_m`, a smooth stand-in, not the paper's
  model), under steady melt, with the default defects.
- :func:`outline_scene`: field-like piles whose outlines (height, base and top
  half-widths per frame) the caller gives, e.g. from the cone model
  (:func:`dirtcone.pipeline.scenes.field_scene` wires
  :func:`dirtcone.model.outline.pile_outline` in; this module stays below ``model``).
- :func:`pinhole_scene`: :func:`outline_scene` through a tilted pinhole camera, with a
  site file per scale method (single, distance, scale rod, GCP pose) for the same
  frames.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import numpy as np

from dirtcone.timelapse.synthetic import (
    PINHOLE_SCALE_METHODS,
    FieldOptions,
    SceneSpec,
    default_bad_frames,
    frame_times,
    night_frames,
    render_scene,
    write_scene_site,
)


def standin_cone_height_m(z_ice_m, *, H0_m: float = 0.12, H_max_m: float = 0.45,
                          L_m: float = 0.25):
    """A saturating stand-in for the cone model: H = H_max - (H_max - H0) exp(z_ice / L).

    z_ice_m: ice level relative to the start (<= 0 as the ice melts) [m]; H0_m: initial
    height [m]; H_max_m: height reached when the pile has fully insulated [m]; L_m: ice
    lowering over which the cone approaches it [m]. Not the paper's model: a smooth,
    monotonic curve of the right size for testing the tracker.
    """
    return H_max_m - (H_max_m - H0_m) * np.exp(np.asarray(z_ice_m) / L_m)


def steady_melt_ice_level_m(hours_since_start, melt_m_per_day: float = 0.05):
    """Ice level [m] relative to the start at the given times [h]: steady melt
    [m/day] (the tracker does not care about its diurnal shape)."""
    return -melt_m_per_day * np.asarray(hours_since_start, float) / 24.0


def synth_scene(out_dir, *, n_frames: int = 48, size: tuple[int, int] = (960, 720),
                seed: int = 0, n_cones: int = 2,
                cone_curve: Callable = standin_cone_height_m, command: str | None = None,
                progress: bool = False, **spec_options) -> Path:
    """Render a scene: ``n_frames`` hourly frames of ``size`` (W, H) px with the default
    defects (night, blurred, foggy, over-exposed, truncated, corrupt, resized frames),
    one rain frame and one hazy frame. ``cone_curve(z_ice_m) -> H_m`` gives the heights;
    cone i has (1 - 0.15 i) times that height. Returns the site file's path."""
    bad = spec_options.pop("bad_frames", None)
    spec = SceneSpec(width=size[0], height=size[1], n_frames=n_frames, seed=seed,
                     n_cones=n_cones,
                     rain_frames=spec_options.pop("rain_frames", (min(n_frames - 1, 11),)),
                     haze_frames=spec_options.pop("haze_frames", (min(n_frames - 1, 8),)),
                     **spec_options)
    if bad is None:
        bad = default_bad_frames(n_frames, night_frames(spec))
    spec = dataclasses.replace(spec, bad_frames=tuple(bad))
    times = frame_times(spec)
    hours = np.array([(t - times[0]).total_seconds() / 3600 for t in times])
    z = steady_melt_ice_level_m(hours)
    h = np.asarray(cone_curve(z), float)
    heights = np.stack([h * (1 - 0.15 * i) for i in range(n_cones)], axis=1)
    return render_scene(out_dir, spec, z_ice_m=z, height_m=heights, command=command,
                        progress=progress)


def field_spec(*, n_frames: int = 34, size: tuple[int, int] = (640, 480), seed: int = 5,
               px_per_m: float = 1 / 0.0031, field: FieldOptions | None = None,
               **spec_options) -> SceneSpec:
    """The :class:`SceneSpec` of a field-like scene: hourly frames from 06:00 to 22:00,
    ``px_per_m`` (3.1 mm/px by default), a camera step at the middle frame, ``field``
    (default: every realistic switch on, no defect, one cone in the middle)."""
    field = field or FieldOptions(cone_x=(0.5,), cone_base_y=(0.72,))
    n_cones = max(1, len(field.cone_x))
    return SceneSpec(width=size[0], height=size[1], n_frames=n_frames, seed=seed,
                     start="2019-06-07T06:00:00", first_hour=6, last_hour=22,
                     night_hours=(), n_cones=n_cones, px_per_m=px_per_m,
                     focal_px=1.1 * size[0], field=field, rod_length_m=0.4,
                     **{"step_frame": n_frames // 2, "jpeg_quality": 90, **spec_options})


def outline_scene(out_dir, spec: SceneSpec, *, H_m, base_half_width_m, top_half_width_m,
                  ice_lowering_m: float = 0.10, command: str | None = None,
                  progress=None) -> Path:
    """Render the field scene ``spec`` (:func:`field_spec`) of piles with the given
    outlines per frame [m] (arrays of ``spec.n_frames``, or of shape (frames, cones)),
    the ice lowering steadily by ``ice_lowering_m`` over the frames. Returns the site
    file's path."""
    fraction = np.linspace(0.0, 1.0, spec.n_frames)
    return render_scene(out_dir, spec, z_ice_m=-ice_lowering_m * fraction, height_m=H_m,
                        base_half_width_m=base_half_width_m,
                        top_half_width_m=top_half_width_m, command=command,
                        progress=progress)


def pinhole_scene(out_dir, *, H_m, base_half_width_m, top_half_width_m,
                  tilt_deg: float = 20.0, cone_x: float = 0.3, distance_m: float = 2.5,
                  camera_height_m: float = 1.2, n_frames: int = 20,
                  ice_lowering_m: float = 0.10, **spec_options) -> dict[str, Path]:
    """One pile (the given outlines) through a pinhole camera ``tilt_deg`` below the
    horizontal, ``camera_height_m`` above the ice, the pile ``distance_m`` from the lens
    at ``cone_x`` across the frame (off the centre by default). Renders the frames
    once and writes one site file per scale method (:data:`PINHOLE_SCALE_METHODS`:
    ``site_single.toml``, ``site_distance.toml``, ``site_scale.toml``,
    ``site_pose.toml``; their picks are the exact projections, see
    :class:`FieldOptions`). Returns {method: site file}."""
    field = FieldOptions(cone_x=(cone_x,), tilt_deg=tilt_deg, camera_height_m=camera_height_m,
                         cone_distance_m=(distance_m,), scale_method="single")
    spec = field_spec(n_frames=n_frames, field=field, **spec_options)
    outline_scene(out_dir, spec, H_m=H_m, base_half_width_m=base_half_width_m,
                  top_half_width_m=top_half_width_m, ice_lowering_m=ice_lowering_m)
    fraction = np.linspace(0.0, 1.0, n_frames)
    out = {}
    for method in PINHOLE_SCALE_METHODS:
        s = dataclasses.replace(spec, field=dataclasses.replace(field, scale_method=method))
        out[method] = write_scene_site(out_dir, s, z_ice_m=-ice_lowering_m * fraction,
                                       height_m=H_m, base_half_width_m=base_half_width_m,
                                       name=f"site_{method}.toml")
    return out
