"""``dirtcone fit-melt SITE.toml --ablation OBS.csv [--model ...] --out fit.json``."""

from __future__ import annotations

import argparse
import logging

from dirtcone.commands._say import command_line, say

log = logging.getLogger(__name__)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "fit-melt", help="fit a melt model to an observed ice-surface lowering",
        description="Fit a melt model (the enhanced temperature index: constant-T, time-T, "
                    "wind, time-T+threshold, time-T+offset; seb, the surface energy balance, "
                    "where the station measures longwave, humidity and pressure; or auto: "
                    "the simplest within one standard error of the best leave-one-day-out "
                    "CV error among the physical fits) to z_ice(t), with the site's weather.")
    p.add_argument("site", metavar="SITE.toml", help="site file with [site] and [weather]")
    p.add_argument("--ablation", default=None, metavar="OBS.csv",
                   help="observed z_ice (bare-ice lowering, positive downward): CSV with "
                        "columns time,z_ice_m, or the tracks.csv of dirtcone track (the "
                        "cones' mean, good rows only); optional where the site file names "
                        "the station's ablation sensor ([melt] ablation_column)")
    p.add_argument("--model", default="auto",
                   help="constant-T | time-T | wind | seb | auto (default), optionally "
                        "with +offset, +threshold (time-T) and/or +measured-albedo")
    p.add_argument("--out", required=True, metavar="fit.json", help="output JSON")
    p.add_argument("--plot", default=None, metavar="FILE.png", help="also plot the fit")
    p.add_argument("--bootstrap", type=int, default=200,
                   help="block-bootstrap refits for autocorrelated residuals (default 200)")
    p.add_argument("--seed", type=int, default=0, help="seed of the bootstrap")
    p.add_argument("--max-bootstrap", type=int, default=10_000, metavar="N",
                   help="refuse --bootstrap above N refits (default 10000; the refusal "
                        "gives the time it would take)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dirtcone.io import locked_output
    from dirtcone.pipeline.melt_job import run_fit_melt

    with locked_output(args.out, folder=False):     # one command at a time per file
        result = run_fit_melt(args.site, args.ablation, out=args.out, model=args.model,
                              plot=args.plot, bootstrap=args.bootstrap, seed=args.seed,
                              max_bootstrap=args.max_bootstrap, command=command_line(args))
    say(args, fit_summary_line(result, args.out, args.plot))
    for w in result["warnings"]:
        log.warning("%s", w)
    return 0


def fit_summary_line(result: dict, out, plot=None) -> str:
    """``fit-melt: constant-T: alpha_ice = 0.3212 ± 0.0007, ... (RMSE 1.2 mm, CV RMSE
    1.3 mm, 288 observations); wrote fit.json``"""
    params = ", ".join(f"{k} = {v['value']:.4g} ± {v['stderr']:.2g}"
                       if v.get("stderr") is not None else f"{k} = {v['value']:.4g}"
                       for k, v in result["params"].items())
    cv = result.get("cv_rmse_m")
    cv_text = f", CV RMSE {cv * 1e3:.2f} mm" if cv is not None else ""
    return (f"{result['model']}: {params} (RMSE {result['rmse_m'] * 1e3:.2f} mm{cv_text}, "
            f"{result.get('n_obs', '?')} observations); wrote {out}"
            + (f", {plot}" if plot else ""))
