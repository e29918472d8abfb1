"""``dirtcone cone``: the paper's cone-growth model H(z_ice) for one pile or a file of piles."""

from __future__ import annotations

import argparse

from dirtcone.commands._say import command_line, say, show_progress
from dirtcone.errors import ConfigError

#: command-line option -> ConeEntry key
OPTIONS = {
    "geometry": "geometry", "R0": "R0_m", "e0": "e_t0_m", "V0": "V0_m3",
    "theta0": "theta0_deg", "theta": "theta_deg", "A": "A", "delta": "delta_m",
    "alpha_ice": "alpha_ice", "alpha_dirt": "alpha_dirt", "phi_tilde": "phi_tilde",
    "f": "f", "zmax": "zmax_m", "n_points": "n_points",
}


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "cone", help="predict H(z_ice) with the paper's cone model",
        description="Predict a dirt cone's height H against the bare-ice lowering z_ice "
                    "(Sec. IV of the paper). Lab model without the solar options; field "
                    "model with --alpha-ice, --alpha-dirt and --phi-tilde. Units are SI, "
                    "angles in degrees. Options override values from --params.")
    p.add_argument("--params", metavar="FILE.toml",
                   help="cone parameters: a [cone] table or [[cones]] entries, defaults "
                        "in [model] (see docs/cone_model.md), or a site file (its "
                        "[[cones]] [cones.model] piles over its [model])")
    p.add_argument("--melt-fit", dest="melt_fit", metavar="FIT.json",
                   help="with a site file: alpha_ice, <Phi~> and delta = lambda/h_eff from "
                        "this fit-melt result (or the melt_fit.json of dirtcone run)")
    p.add_argument("--cone", metavar="NAME", help="only this cone of a [[cones]] file")
    p.add_argument("--geometry", choices=["2d", "3d"])
    p.add_argument("--R0", type=float, metavar="M", help="base half-width/radius of the pile")
    p.add_argument("--e0", type=float, metavar="M", help="initial thickness e_t0")
    p.add_argument("--V0", type=float, metavar="M3",
                   help="initial volume (m3; m2 per metre in 2D); default from R0, e0, theta0")
    p.add_argument("--theta0", type=float, metavar="DEG", help="side angle of the pile")
    p.add_argument("--theta", type=float, metavar="DEG", help="cone angle")
    p.add_argument("--A", type=float, metavar="X", help="e_s/e_t (paper: 0.6)")
    p.add_argument("--delta", type=float, metavar="M", help="thermal length lambda/h_eff")
    p.add_argument("--alpha-ice", dest="alpha_ice", type=float, metavar="X")
    p.add_argument("--alpha-dirt", dest="alpha_dirt", type=float, metavar="X")
    p.add_argument("--phi-tilde", dest="phi_tilde", type=float, metavar="X")
    p.add_argument("--f", type=float, metavar="X", help="decompaction factor V/V0")
    p.add_argument("--zmax", type=float, metavar="M", help="largest z_ice of the curve")
    p.add_argument("--n-points", dest="n_points", type=int, metavar="N")
    p.add_argument("--out", required=True, metavar="FILE.csv")
    p.add_argument("--summary", metavar="FILE.json")
    p.add_argument("--plot", metavar="FILE.png")
    p.add_argument("--seed", type=int, default=0, help="seed of the Monte Carlo band")
    p.set_defaults(func=run)


def entry_from_options(values):
    """A ConeEntry from command-line values; messages name the options, not TOML keys."""
    import re

    from dirtcone.pipeline.cone_job import entry_from_mapping

    try:
        return entry_from_mapping(values, where="command line")
    except ConfigError as exc:
        text = str(exc)
        for opt, key in sorted(OPTIONS.items(), key=lambda kv: -len(kv[1])):
            flag = "--" + opt.replace("_", "-")
            text = re.sub(rf"'{re.escape(key)}'|\b{re.escape(key)}\b(?=:)", flag, text)
        raise ConfigError(text.replace("required key --", "required option --")) from None


def entries_from_args(args) -> tuple[list, list[str]]:
    """The cones the options describe: a --params file (with --cone) and/or options."""
    from dirtcone.pipeline.cone_job import load_cone_file

    overrides = {key: getattr(args, opt) for opt, key in OPTIONS.items()
                 if getattr(args, opt, None) is not None}
    if not args.params:
        if args.cone:
            raise ConfigError("--cone selects a cone of a --params file; give --params")
        return [entry_from_options(overrides)], []
    melt_fit = None
    if getattr(args, "melt_fit", None):
        from dirtcone.io import read_json_if_present

        melt_fit = read_json_if_present(args.melt_fit)
        if melt_fit is None:
            from dirtcone.errors import InputNotFoundError

            raise InputNotFoundError("--melt-fit", args.melt_fit)
    entries = load_cone_file(args.params, overrides, melt_fit=melt_fit)
    if args.cone:
        entries = [e for e in entries if e.name == args.cone]
        if not entries:
            raise ConfigError(f"{args.params}: no cone named {args.cone!r}")
    return entries, [args.params]


def run(args: argparse.Namespace) -> int:
    from dirtcone.pipeline.cone_job import run_cone_job

    entries, inputs = entries_from_args(args)
    results = run_cone_job(entries, args.out, summary_json=args.summary, plot_png=args.plot,
                           inputs=inputs, command=command_line(args),
                           seed=args.seed, progress=show_progress(args))
    for r in results:
        st = r.curve.state
        note = st.note if st.note.startswith(st.outcome) else f"{st.outcome}; {st.note}"
        say(args, f"{r.name}: {note}")
    say(args, f"wrote {args.out}" + (f", {args.summary}" if args.summary else "")
          + (f", {args.plot}" if args.plot else ""))
    return 0
