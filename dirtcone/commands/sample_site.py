"""``dirtcone sample-site --out DIR``: render the synthetic Mer de Glace sample site."""

from __future__ import annotations

from dirtcone.commands._say import command_line, say, show_progress
from dirtcone.errors import ConfigError


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ConfigError(f"--size must look like 800x750, got {text!r}") from None
    return w, h


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "sample-site", help="render the synthetic Mer de Glace sample site with its truth",
        description="Writes DIR/site.toml, DIR/aws/station.dat, DIR/frames/ and DIR/truth/ "
                    "(deterministic for a seed).")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--seed", type=int, default=1, help="random seed (default 1)")
    p.add_argument("--days", type=int, default=12, help="campaign days from 7 June 2019 "
                                                         "(default 12)")
    p.add_argument("--size", default="800x750", help="frame size WxH (default 800x750)")
    p.add_argument("--start-hour", type=int, default=5,
                   help="first frame hour of each day, local time (default 5)")
    p.add_argument("--end-hour", type=int, default=22,
                   help="last frame hour of each day, local time (default 22)")
    p.set_defaults(func=main)


def main(args) -> int:
    from dirtcone.pipeline.sample_site import make_sample_site

    result = make_sample_site(args.out, seed=args.seed, days=args.days, size=_size(args.size),
                              start_hour=args.start_hour, end_hour=args.end_hour,
                              command=command_line(args),
                              progress=show_progress(args))
    t = result.truth
    say(args, f"wrote {result.site_file}: {result.n_frames} frames, lowering "
          f"{t['melt']['total_lowering_m']:.3f} m, phi_tilde {t['phi_tilde']:.3f}")
    return 0
