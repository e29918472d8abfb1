"""The ``dirtcone`` command line: a thin layer over functions that the tests call.

Each subcommand lives in a module of :mod:`dirtcone.commands` that defines
``register(subparsers)``; the parser it adds sets ``func``, a callable taking the
parsed namespace and returning an exit code. Errors that dirtcone raises on purpose are
printed as one clear line (no traceback) and give exit code 2; Ctrl-C prints
"interrupted; rerun with --resume" (no traceback) and gives 130; SIGTERM is handled the
same way and gives 143.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import logging
import signal
import sys
import threading

from dirtcone import __version__
from dirtcone.errors import DirtconeError, Terminated

#: Modules under dirtcone.commands, in the order ``dirtcone --help`` lists them.
COMMAND_MODULES: tuple[str, ...] = (
    "run",
    "cone",
    "fit_cone",
    "reproduce",
    "weather",
    "fit_melt",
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
    return parser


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
    with _sigterm_as_interrupt():
        try:
            return int(args.func(args) or 0)
        except (DirtconeError, OSError) as exc:      # user-facing: one line, no traceback
            print(f"dirtcone {args.command}: error: {exc}", file=sys.stderr)
            return 2
        except KeyboardInterrupt as exc:             # Ctrl-C or SIGTERM: what is written
            term = isinstance(exc, Terminated)       # stays written
            logging.getLogger("dirtcone").warning(
                "%s interrupted (%s)", args.command, "SIGTERM" if term else "Ctrl-C")
            print(f"dirtcone {args.command}: interrupted{' (SIGTERM)' if term else ''}; "
                  f"rerun with --resume", file=sys.stderr)
            return 143 if term else 130


def _raise_terminated(signum, frame):
    raise Terminated()


@contextlib.contextmanager
def _sigterm_as_interrupt():
    """SIGTERM raises :class:`~dirtcone.errors.Terminated` (a KeyboardInterrupt) while a
    command runs, so that it is recorded and cleaned up as Ctrl-C is."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    saved = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, saved)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
