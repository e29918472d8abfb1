"""The ``dirtcone`` command line: a thin layer over functions that the tests call.

Each subcommand lives in a module of :mod:`dirtcone.commands` that defines
``register(subparsers)``; the parser it adds sets ``func``, a callable taking the
parsed namespace and returning an exit code. Errors that dirtcone raises on purpose are
printed as one clear line (no traceback) and give exit code 2; Ctrl-C prints
"interrupted; rerun with --resume" (no traceback) and gives 130.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
import warnings

from dirtcone import __version__
from dirtcone.errors import DirtconeError

#: Modules under dirtcone.commands, in the order ``dirtcone --help`` lists them.
COMMAND_MODULES: tuple[str, ...] = (
    "run",
    "pick",
    "cone",
    "fit_cone",
    "reproduce",
    "weather",
    "fit_melt",
    "ablation",
    "stabilize",
    "track",
    "synth_scene",
    "sample_site",
    "simulate",
    "sweep",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dirtcone",
        description="Dirt cones on glaciers: tracking, melt fits, cone model, simulation.",
    )
    parser.add_argument("--version", action="version", version=f"dirtcone {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log more detail")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(f"dirtcone.commands.{name}").register(subparsers)
    for sub in subparsers.choices.values():
        if not any("--quiet" in a.option_strings for a in sub._actions):
            sub.add_argument("-q", "--quiet", action="store_true",
                             help="print nothing on success and draw no progress bar")
        if not sub.epilog:
            sub.epilog = "dirtcone -v COMMAND ... logs more detail."
    return parser


def _log_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """A Python warning as one log line in words (no source path, no source line)."""
    module = getattr(category, "__module__", "") or ""
    name = "dirtcone" if module.startswith("dirtcone") else "warnings"
    logging.getLogger(name).warning("%s", message)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.DEBUG if args.verbose else logging.WARNING
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    for handler in logging.getLogger().handlers:   # the console; log files take INFO
        handler.setLevel(level)
    if not getattr(args, "func", None):
        parser.print_help()
        return 1
    saved_showwarning = warnings.showwarning
    warnings.showwarning = _log_warning
    try:
        return int(args.func(args) or 0)
    except (DirtconeError, OSError) as exc:      # user-facing: one line, no traceback
        print(f"dirtcone {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:                    # Ctrl-C: what is written stays written
        logging.getLogger("dirtcone").warning("%s interrupted (Ctrl-C)", args.command)
        print(f"dirtcone {args.command}: interrupted; rerun with --resume", file=sys.stderr)
        return 130
    finally:
        warnings.showwarning = saved_showwarning


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
