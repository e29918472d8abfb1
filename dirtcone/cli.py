"""The ``dirtcone`` command line: a thin layer over functions that the tests call.

Each subcommand lives in a module of :mod:`dirtcone.commands` that defines
``register(subparsers)``; the parser it adds sets ``func``, a callable taking the
parsed namespace and returning an exit code. Errors that dirtcone raises on purpose are
printed as one clear line (no traceback) and give exit code 2; Ctrl-C prints
"interrupted; rerun with --resume" (for a command that has --resume; no traceback) and
gives 130; SIGTERM is handled the same way and gives 143.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import signal
import sys
import threading
import warnings

from dirtcone import __version__
from dirtcone.commands import (
    ablation,
    cone,
    fit_cone,
    fit_melt,
    pick,
    reproduce,
    run,
    sample_site,
    simulate,
    stabilize,
    sweep,
    synth_scene,
    track,
    weather,
)
from dirtcone.errors import DirtconeError, Terminated
from dirtcone.executors import signal_main_thread

#: the subcommands, in the order ``dirtcone --help`` lists them: imported here (not by
#: name) so that the entry point is visible to import graphs and checkers; each defers its
#: heavy imports to its ``run`` (``dirtcone --help`` imports no OpenCV, pandas or scipy)
COMMANDS = (run, pick, cone, fit_cone, reproduce, weather, fit_melt, ablation, stabilize,
            track, synth_scene, sample_site, simulate, sweep)
#: their module names (as before: ``dirtcone.commands.NAME``)
COMMAND_MODULES: tuple[str, ...] = tuple(m.__name__.rsplit(".", 1)[1] for m in COMMANDS)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dirtcone",
        description="Dirt cones on glaciers: tracking, melt fits, cone model, simulation.",
    )
    parser.add_argument("--version", action="version", version=f"dirtcone {__version__}")
    # -v and -q go before or after the command: the command's own copies default to
    # SUPPRESS, so that one not given after the command keeps the value given before it
    parser.add_argument("-v", "--verbose", action="store_true",
                        help="log more detail (before or after COMMAND)")
    parser.add_argument("-q", "--quiet", action="store_true",
                        help="print nothing on success and draw no progress bar (before or "
                             "after COMMAND)")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module in COMMANDS:
        module.register(subparsers)
    for sub in subparsers.choices.values():
        if not any("--quiet" in a.option_strings for a in sub._actions):
            sub.add_argument("-q", "--quiet", action="store_true",
                             help="print nothing on success and draw no progress bar")
        sub.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS,
                         help="log more detail")
        for action in sub._actions:
            if action.dest == "quiet":
                action.default = argparse.SUPPRESS
        _checked_option_types(sub)
    return parser


def _log_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """A Python warning as one log line in words (no source path, no source line)."""
    module = getattr(category, "__module__", "") or ""
    name = "dirtcone" if module.startswith("dirtcone") else "warnings"
    logging.getLogger(name).warning("%s", message)


def finite_float(text: str) -> float:
    """An option's number: finite, and without the digit separator ``_`` that Python's
    ``float()`` accepts (``--R0 0_055`` would be 55 m)."""
    import math

    if "_" in text:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number (no '_' in numbers; "
                                         f"a decimal point is '.')")
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r}: must be a finite number")
    return value


def seed_int(text: str) -> int:
    """A random seed: an integer from 0 to 2**32 - 1 (what numpy accepts)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if not 0 <= value < 2**32:
        raise argparse.ArgumentTypeError(f"{value}: a seed is an integer from 0 to "
                                         f"{2**32 - 1}")
    return value


def workers_int(text: str) -> int:
    """A number of worker processes: 1 to 4 per CPU core of this machine."""
    import os

    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    most = 4 * (os.cpu_count() or 1)
    if not 1 <= value <= most:
        raise argparse.ArgumentTypeError(f"{value}: from 1 to {most} (4 per CPU core of this "
                                         f"machine; each worker is a process)")
    return value


def _checked_option_types(parser: argparse.ArgumentParser) -> None:
    """Every float option finite (:func:`finite_float`), every --seed a numpy seed, every
    --workers bounded: checked by argparse, so a bad value is a usage error (exit 2)."""
    for action in parser._actions:
        if action.type is float:
            action.type = finite_float
        elif action.type is int and action.dest == "seed":
            action.type = seed_int
        elif action.type is int and action.dest == "workers":
            action.type = workers_int


def main(argv: list[str] | None = None) -> int:
    """Parse ``argv`` (None: the process's arguments) and run the command; its outputs'
    provenance records ``argv`` as parsed (``args.command_line``)."""
    import shlex

    argv = sys.argv[1:] if argv is None else [str(a) for a in argv]
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:                  # a usage error (printed) or --help
        return exc.code if isinstance(exc.code, int) else 2
    args.command_line = shlex.join(["dirtcone", *argv])
    level = logging.DEBUG if args.verbose else logging.WARNING
    # -v is dirtcone's own debug output: the root logger stays at WARNING, so that numba's
    # compiler (tens of MB of DEBUG lines on a first compile), dask and matplotlib stay quiet
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    for handler in logging.getLogger().handlers:   # the console; log files take INFO
        handler.setLevel(level)
    logging.getLogger("dirtcone").setLevel(logging.DEBUG if args.verbose else logging.NOTSET)
    if not getattr(args, "func", None):
        parser.print_help()
        return 1
    saved_showwarning = warnings.showwarning
    warnings.showwarning = _log_warning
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
            # (what is written stays written; only some commands can go on from it)
            again = ("rerun with --resume" if hasattr(args, "resume")
                     else "what was written is kept")
            print(f"dirtcone {args.command}: interrupted{' (SIGTERM)' if term else ''}; "
                  f"{again}", file=sys.stderr)
            return 143 if term else 130
        finally:
            warnings.showwarning = saved_showwarning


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
    saved_hook = sys.unraisablehook
    sys.unraisablehook = _interrupt_again(saved_hook)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, saved)
        sys.unraisablehook = saved_hook


def _interrupt_again(hook):
    """An ``unraisablehook`` for interrupts that land where Python cannot raise them.

    A SIGTERM (or Ctrl-C) arriving while Python runs a weakref callback, a finaliser or an
    at-fork hook raises there, and Python can only print it ("Exception ignored in ...",
    a traceback) and go on as if nothing happened. Here it is not printed, and the same
    signal is sent again a moment later, from a timer thread, so that it stops the command
    at a normal point. Anything else goes to ``hook``."""
    def unraisable(info) -> None:
        if isinstance(info.exc_value, KeyboardInterrupt):
            signum = signal.SIGTERM if isinstance(info.exc_value, Terminated) else signal.SIGINT
            # (to the main thread: Python runs handlers there, and a signal sent to the
            # process could be taken by a thread, leaving the main thread waiting)
            threading.Timer(0.01, signal_main_thread, (signum,)).start()
            return
        hook(info)
    return unraisable


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
