"""``dirtcone synth-scene --out DIR``: render a synthetic camera with ground truth
(the scenes: :mod:`dirtcone.timelapse.scenes` and :mod:`dirtcone.pipeline.scenes`)."""

from __future__ import annotations

from dirtcone.commands._say import command_line, say, show_progress
from dirtcone.errors import ConfigError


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
    # (imported here, not at the top: `dirtcone --help` stays fast)
    from dirtcone.pipeline.scenes import field_scene
    from dirtcone.timelapse.scenes import synth_scene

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
