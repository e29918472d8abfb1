"""Subcommands of the ``dirtcone`` CLI: argument parsing only, calling library functions."""
