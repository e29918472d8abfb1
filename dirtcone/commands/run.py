"""``dirtcone run``: site folder(s) -> field report, on one machine or a Dask cluster."""

from __future__ import annotations

import sys


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "run", help="process site(s) end to end into a field report",
        description="Frames -> stabilisation and tracks; station logs -> checked series; the "
                    "melt fit; each cone's model with f fitted to its tracked H(z_ice); the "
                    "HTML report. Outputs go to --out (one sub-folder per site when several "
                    "are given).")
    p.add_argument("sites", nargs="+", metavar="SITE.toml",
                   help="site file(s): [site], [weather], [camera], [[cones]], [model] "
                        "(docs/pipeline.md; dirtcone pick FRAME.jpg writes one)")
    p.add_argument("--out", default="dirtcone-out", metavar="DIR",
                   help="output folder (default dirtcone-out)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, metavar="N", help="processes on this machine")
    g.add_argument("--scheduler", metavar="ADDRESS",
                   help='a Dask scheduler (pip install "dirtcone[distributed]")')
    p.add_argument("--resume", action="store_true",
                   help="skip stages whose inputs and options have not changed")
    p.add_argument("-q", "--quiet", action="store_true",
                   help="print only failures and draw no progress bar (there is none when "
                        "stderr is not a terminal)")
    p.add_argument("--check", action="store_true",
                   help="check the site files, draw each site's setup (mask, scale and "
                        "cone points on the reference frame: DIR/qa/setup.png) and read "
                        "the station log, then stop")
    p.add_argument("--force", action="store_true",
                   help="run into a DIR that holds the results of other sites (they are "
                        "moved to DIR/.dirtcone/stale/)")
    p.set_defaults(func=run)


def _has_simulation(path) -> bool:
    """Whether a site file has a [simulation] table (for the compile notice; the file is
    checked properly by the run)."""
    import tomllib

    try:
        with open(path, "rb") as fh:
            return "simulation" in tomllib.load(fh)
    except (OSError, tomllib.TOMLDecodeError):
        return False


def run(args) -> int:
    import logging

    from dirtcone.commands._say import command_line, say
    from dirtcone.pipeline.run import run_sites

    if args.check:
        from dirtcone.pipeline.setup_check import check_sites

        for c in check_sites(args.sites, args.out):
            say(args, f"{c.site}:")
            for line in c.lines:
                say(args, f"  {line}")
            for w in c.warnings:
                logging.getLogger("dirtcone.pipeline.setup_check").warning("%s: %s", c.site, w)
            if c.picture is not None:
                say(args, f"  wrote {c.picture}: look at it before the run")
        return 0

    if not args.check and any(_has_simulation(p) for p in args.sites):
        from dirtcone.commands.simulate import compile_notice

        compile_notice(args)
    result = run_sites(args.sites, args.out, workers=args.workers, scheduler=args.scheduler,
                       resume=args.resume, quiet=args.quiet, force=args.force,
                       command=command_line(args))
    for name, folder in result.sites.items():
        report = folder / "report.html"
        say(args, f"{name}: {report if report.is_file() else 'no report'}")
    for task, error in result.failed.items():
        print(f"failed: {task}: {error.splitlines()[0]}", file=sys.stderr)
    cached = sum(r.status == "cached" for r in result.results)
    say(args, f"{len(result.results)} tasks, {cached} current (skipped), "
          f"{len(result.failed)} failed; provenance: {result.out_dir / 'provenance.json'}")
    return 0 if result.ok else 1
