"""``dirtcone fit-cone``: fit theta, f or delta of the cone model to an observed H(z_ice)."""

from __future__ import annotations

import sys

from dirtcone.commands._say import command_line, say
from dirtcone.commands.cone import OPTIONS
from dirtcone.errors import ConfigError
from dirtcone.model.fit_names import FIT_ALIASES

FIT_NAMES = {k: v for k, v in FIT_ALIASES.items() if k in ("theta", "f", "delta", "A")}


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "fit-cone", help="fit the cone model's adjustable parameter to observations",
        description="Fit theta (lab, simulations), f (field) or delta (the inverse use) to "
                    "an observed H(z_ice) [and e_t(h)]. The cone's other parameters come "
                    "from --params and/or the options of `dirtcone cone`.")
    p.add_argument("--obs", required=True, metavar="OBS.csv",
                   help="columns z_ice_m,H_m[,h_m,e_t_m]")
    p.add_argument("--fit", required=True, choices=sorted(FIT_NAMES),
                   help="the parameter to adjust")
    p.add_argument("--params", metavar="FILE.toml")
    p.add_argument("--cone", metavar="NAME")
    # the metavars (units) and help of `dirtcone cone`'s same options
    cone = subparsers.choices.get("cone")
    same = {a.dest: a for a in (cone._actions if cone is not None else [])}
    for opt, key in OPTIONS.items():
        like = same.get(opt)
        if opt == "geometry":
            p.add_argument("--geometry", choices=["2d", "3d"],
                           help=like.help if like is not None else None)
        else:
            p.add_argument("--" + opt.replace("_", "-"), dest=opt,
                           type=int if key == "n_points" else float,
                           metavar=like.metavar if like is not None else None,
                           help=like.help if like is not None else None)
    p.add_argument("--out", required=True, metavar="FIT.json")
    p.add_argument("--plot", metavar="FILE.png")
    p.set_defaults(func=run)


def run(args) -> int:
    from dirtcone.commands.cone import entries_from_args
    from dirtcone.pipeline.cone_fit_job import run_fit_job

    entries, inputs = entries_from_args(args)
    if len(entries) != 1:
        raise ConfigError(f"{args.params}: choose one cone with --cone NAME")
    entry = entries[0]
    fit = run_fit_job(entry, args.obs, FIT_NAMES[args.fit], args.out, plot_png=args.plot,
                      inputs=inputs, command=command_line(args))
    say(args, f"{fit.name} = {fit.value:.6g} ± {fit.stderr:.3g} (RMSE {fit.rmse_m:.3g} m, "
              f"{fit.n_obs} observations)")
    for w in fit.warnings:
        print(f"warning: {w}", file=sys.stderr)
    say(args, f"wrote {args.out}" + (f", {args.plot}" if args.plot else ""))
    return 0
