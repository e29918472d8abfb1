"""``dirtcone synth-scene --out DIR``: render a synthetic camera with ground truth.

The cone heights come from a curve H(z_ice) passed to :func:`synth_scene`; until the
cone-growth model (dirtcone.model.cone) is wired in, the default is the documented
stand-in :func:`standin_cone_height_m`.
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Callable

import numpy as np

from dirtcone.commands._say import say, show_progress
from dirtcone.errors import ConfigError
from dirtcone.timelapse.synthetic import (
    SceneSpec,
    default_bad_frames,
    frame_times,
    night_frames,
    render_scene,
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
                progress: bool = False, **spec_options):
    """Render a scene: ``n_frames`` hourly frames of ``size`` (W, H) px with the default
    defects (night, blurred, foggy, over-exposed, truncated, corrupt, resized frames),
    one rain frame and one hazy frame. ``cone_curve(z_ice_m) -> H_m`` gives the heights;
    cone i has (1 - 0.15 i) times that height."""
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
    p.set_defaults(func=main)


def main(args) -> int:
    if args.frames < 8:
        raise ConfigError(f"--frames must be at least 8, got {args.frames}")
    site = synth_scene(args.out, n_frames=args.frames, size=_size(args.size), seed=args.seed,
                       n_cones=args.cones, command=" ".join(["dirtcone", *sys.argv[1:]]),
                       progress=show_progress(args))
    say(args, f"wrote {site}: {args.frames} frames of {args.size} px with {args.cones} "
              f"cone(s) and their truth (truth.csv)")
    return 0
