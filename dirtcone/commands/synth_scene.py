"""``dirtcone synth-scene --out DIR``: render a synthetic camera with ground truth.

The cone heights come from a curve H(z_ice) passed to :func:`synth_scene`; until the
cone-growth model (dirtcone.model.cone) is wired in, the default is the documented
stand-in :func:`standin_cone_height_m`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

from dirtcone.commands._say import command_line, say, show_progress
from dirtcone.errors import ConfigError


def standin_cone_height_m(z_ice_m, *, H0_m: float = 0.12, H_max_m: float = 0.45,
                          L_m: float = 0.25):
    """A saturating stand-in for the cone model: H = H_max - (H_max - H0) exp(z_ice / L).

    z_ice_m: ice level relative to the start (<= 0 as the ice melts) [m]; H0_m: initial
    height [m]; H_max_m: height reached when the pile has fully insulated [m]; L_m: ice
    lowering over which the cone approaches it [m]. Not the paper's model: a smooth,
    monotonic curve of the right size for testing the tracker.
    """
    import numpy as np  # (lazy: `dirtcone --help` stays fast)

    return H_max_m - (H_max_m - H0_m) * np.exp(np.asarray(z_ice_m) / L_m)


def steady_melt_ice_level_m(hours_since_start, melt_m_per_day: float = 0.05):
    """Ice level [m] relative to the start at the given times [h]: steady melt
    [m/day] (the tracker does not care about its diurnal shape)."""
    import numpy as np

    return -melt_m_per_day * np.asarray(hours_since_start, float) / 24.0


def synth_scene(out_dir, *, n_frames: int = 48, size: tuple[int, int] = (960, 720),
                seed: int = 0, n_cones: int = 2,
                cone_curve: Callable = standin_cone_height_m, command: str | None = None,
                progress: bool = False, **spec_options):
    """Render a scene: ``n_frames`` hourly frames of ``size`` (W, H) px with the default
    defects (night, blurred, foggy, over-exposed, truncated, corrupt, resized frames),
    one rain frame and one hazy frame. ``cone_curve(z_ice_m) -> H_m`` gives the heights;
    cone i has (1 - 0.15 i) times that height."""
    import numpy as np

    from dirtcone.timelapse.synthetic import (
        SceneSpec,
        default_bad_frames,
        frame_times,
        night_frames,
        render_scene,
    )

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


#: Table I's cone 2 (R0 0.26 m, e_t0 0.10 m, a flat top) under the field model with
#: the sample site's shared parameters: the pile of the field scenes.
FIELD_PILE = dict(geometry="3d", e_t0_m=0.10, theta_deg=49.0, A=0.6, delta_m=0.73 / 14.8,
                  R0_m=0.26, theta0_deg=55.0, V0_m3=0.019, alpha_ice=0.32, alpha_dirt=0.20,
                  phi_tilde=1.2, f=1.4)


def field_scene(out_dir, *, n_frames: int = 34, size: tuple[int, int] = (640, 480),
                seed: int = 5, px_per_m: float = 1 / 0.0031, model_lowering_m: float = 0.45,
                ice_lowering_m: float = 0.10, field=None, command: str | None = None,
                progress=None, **spec_options):
    """Render a field-like scene of one pile (:data:`FIELD_PILE`) at ``px_per_m`` (3.1
    mm/px by default): hourly frames from 06:00 to 22:00, the pile's outline from the
    cone model (:func:`dirtcone.model.outline.pile_outline`) at bare-ice lowerings from
    0 to ``model_lowering_m`` over the frames (the whole trapezoid-to-cone transition),
    the ice drawn lowering by ``ice_lowering_m`` (less, so that a short scene keeps the
    pile in view). ``field``: the :class:`~dirtcone.timelapse.synthetic.FieldOptions`
    (default: every realistic switch on, no defect, one cone; one pile per ``cone_x``,
    all alike). Returns the site file's path."""
    import numpy as np

    from dirtcone.model.cone import ConeParameters
    from dirtcone.model.outline import pile_outline
    from dirtcone.timelapse.synthetic import FieldOptions, SceneSpec, render_scene

    field = field or FieldOptions(cone_x=(0.5,), cone_base_y=(0.72,))
    n_cones = max(1, len(field.cone_x))
    spec = SceneSpec(width=size[0], height=size[1], n_frames=n_frames, seed=seed,
                     start="2019-06-07T06:00:00", first_hour=6, last_hour=22,
                     night_hours=(), n_cones=n_cones, px_per_m=px_per_m,
                     focal_px=1.1 * size[0], field=field, rod_length_m=0.4,
                     **{"step_frame": n_frames // 2, "jpeg_quality": 90, **spec_options})
    fraction = np.linspace(0.0, 1.0, n_frames)
    outline = pile_outline(ConeParameters(**FIELD_PILE), model_lowering_m * fraction)
    return render_scene(out_dir, spec, z_ice_m=-ice_lowering_m * fraction,
                        height_m=outline.H_m, base_half_width_m=outline.base_half_width_m,
                        top_half_width_m=outline.top_half_width_m, command=command,
                        progress=progress)


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ConfigError(f"--size must look like 960x720, got {text!r}") from None
    if w < 320 or h < 240:
        raise ConfigError(f"--size must be at least 320x240, got {text!r}")
    return w, h


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "synth-scene", help="render a synthetic time-lapse with ground truth",
        description="Writes DIR/frames/, DIR/site.toml and DIR/truth.csv.")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--frames", type=int, default=48, help="number of frames (default 48)")
    p.add_argument("--size", default="960x720", help="frame size WxH (default 960x720)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--cones", type=int, default=2, help="number of cones (default 2)")
    p.add_argument("--field", action="store_true",
                   help="a field-like scene: one flat-topped pile (Table I cone 2) that "
                        "sharpens into a cone, at 3.1 mm/px (--cones is ignored)")
    p.add_argument("--background", default="procedural",
                   help="with --field: a photograph whose glacier becomes the ice "
                        "(default: procedural ice)")
    p.set_defaults(func=main)


def main(args) -> int:
    if args.frames < 8:
        raise ConfigError(f"--frames must be at least 8, got {args.frames}")
    command = command_line(args)
    if args.field:
        from dirtcone.timelapse.synthetic import FieldOptions

        field = FieldOptions(background=args.background, cone_x=(0.5,), cone_base_y=(0.72,))
        site = field_scene(args.out, n_frames=args.frames, size=_size(args.size),
                           seed=args.seed, field=field, command=command,
                           progress=show_progress(args))
        what = "a field-like pile (Table I's cone 2, trapezoid to cone)"
    else:
        site = synth_scene(args.out, n_frames=args.frames, size=_size(args.size),
                           seed=args.seed, n_cones=args.cones, command=command,
                           progress=show_progress(args))
        what = f"{args.cones} cone(s)"
    say(args, f"wrote {site}: {args.frames} frames of {args.size} px with {what} and their "
              f"truth (truth.csv)")
    return 0
