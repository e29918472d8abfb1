"""The package's exceptions and warnings.

Every error says what was wrong, where (file, line, column, frame or key) and what to do.
They subclass the built-in exception a caller would expect (``ValueError`` for bad values,
``FileNotFoundError`` for missing inputs), so generic handlers keep working.
"""

from __future__ import annotations


class DirtconeError(Exception):
    """Base class of every error raised on purpose by dirtcone."""


class ConfigError(DirtconeError, ValueError):
    """A configuration file or mapping is invalid (unknown key, wrong type, bad value)."""


class InputDataError(DirtconeError, ValueError):
    """An input data file cannot be used as it is.

    Parameters
    ----------
    message
        What is wrong and what to do.
    path, line, column
        Where, as far as known (``line`` is 1-based, as an editor shows it).
    """

    def __init__(self, message: str, *, path=None, line: int | None = None,
                 column: str | None = None):
        self.path = None if path is None else str(path)
        self.line = line
        self.column = column
        where = []
        if self.path is not None:
            where.append(self.path)
        if line is not None:
            where.append(f"line {line}")
        if column is not None:
            where.append(f"column {column!r}")
        prefix = (", ".join(where) + ": ") if where else ""
        super().__init__(prefix + message)


class InputNotFoundError(DirtconeError, FileNotFoundError):
    """A file or folder that the configuration names does not exist."""

    def __init__(self, what: str, path):
        import os

        self.path = str(path)
        why = "check the path; relative paths are taken from the folder of the file that " \
              "names them"
        if os.path.islink(self.path):       # a link there, but nothing usable behind it
            try:
                os.stat(self.path)
            except OSError as exc:
                import errno

                why = ("it is a symbolic link loop" if exc.errno == errno.ELOOP else
                       f"it is a dangling symbolic link to {os.readlink(self.path)}")
        super().__init__(f"{what} not found: {self.path} ({why})")


class ModelDomainError(DirtconeError, ValueError):
    """The physical model has no answer for these parameters (and says why)."""


class DirtconeWarning(UserWarning):
    """Warnings issued by dirtcone (the test suite turns them into errors)."""


class OutputWriteError(DirtconeError, OSError):
    """An output could not be written (a full disk, a read-only folder): names the file."""

    def __init__(self, message: str, *, path=None):
        super().__init__(message)
        self.path = None if path is None else str(path)

    def __str__(self) -> str:
        return self.args[0] if self.args else ""


class FolderInUseError(DirtconeError, RuntimeError):
    """An output folder is in use by another dirtcone run (its lock is held)."""


class Terminated(KeyboardInterrupt):
    """SIGTERM received (``timeout``, systemd, a batch scheduler): handled as Ctrl-C, exit
    code 143."""
