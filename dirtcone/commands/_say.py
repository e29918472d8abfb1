"""What a command tells the user: one summary line on success, and progress bars.

A command prints its summary with :func:`say` (silenced by ``--quiet``) and asks
:func:`show_progress` whether to draw a bar: only on a terminal, and not with ``--quiet``.
The command line its outputs record as their provenance is :func:`command_line`: the
arguments :func:`dirtcone.cli.main` parsed (not the process's ``sys.argv``, which is
another program's when ``main([...])`` is called from Python).
"""

from __future__ import annotations

import sys


def quiet(args) -> bool:
    return bool(getattr(args, "quiet", False))


def say(args, text: str) -> None:
    """Print ``text`` on stdout unless the command was given ``--quiet``."""
    if not quiet(args):
        print(text, flush=True)


def show_progress(args) -> bool:
    """A progress bar is drawn on stderr when it is a terminal and ``--quiet`` is not given."""
    return not quiet(args) and sys.stderr.isatty()


def command_line(args) -> str:
    """The command as parsed by :func:`dirtcone.cli.main` (``dirtcone cone --R0 ...``),
    for the outputs' provenance; ``dirtcone COMMAND`` when the namespace was built
    without ``main``."""
    line = getattr(args, "command_line", None)
    if line:
        return line
    return f"dirtcone {getattr(args, 'command', None) or ''}".rstrip()
