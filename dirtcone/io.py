"""Small file utilities shared by every subpackage: atomic writes and content hashes.

Outputs are never written in place: a temporary file in the destination folder is filled
and then renamed over the target (``os.replace`` is atomic on POSIX and Windows), so an
interrupted run leaves either the old file or the new one, never a partial file.
"""

from __future__ import annotations

import atexit
import contextlib
import hashlib
import json
import os
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

#: The netCDF-C and HDF5 libraries are not thread-safe: two threads of one process (a Dask
#: worker with several threads, a thread pool) writing or reading netCDF files at the same
#: time corrupt each other ("NetCDF: Can't open HDF5 attribute"). Every netCDF read and
#: write in dirtcone holds this lock; it serialises only netCDF I/O, not the work around it.
NETCDF_LOCK = threading.RLock()


#: The first bytes of a netCDF file: classic (CDF-1), 64-bit offset (CDF-2) and 64-bit data
#: (CDF-5) formats, and the HDF5 signature of netCDF-4 (at byte 0, 512, 1024, 2048, ...: an
#: HDF5 file may carry a user block before its superblock).
NETCDF3_SIGNATURES = (b"CDF\x01", b"CDF\x02", b"CDF\x05")
HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"


def netcdf_kind(data: bytes) -> str | None:
    """``"netCDF-3"`` or ``"netCDF-4/HDF5"`` from a file's signature, or ``None`` (not
    netCDF). Cheap: it looks at a few 8-byte slices, never parses the file."""
    if data[:4] in NETCDF3_SIGNATURES:
        return "netCDF-3"
    offset = 0
    while offset + len(HDF5_SIGNATURE) <= len(data):
        if data[offset:offset + len(HDF5_SIGNATURE)] == HDF5_SIGNATURE:
            return "netCDF-4/HDF5"
        offset = 512 if offset == 0 else 2 * offset
    return None


#: seconds a netCDF file may take to be read (in a helper process, see :func:`open_netcdf`)
#: before it is refused as one that makes netCDF-C loop; a station log takes milliseconds
NETCDF_READ_LIMIT_S = 60.0


@contextlib.contextmanager
def open_netcdf(path: str | os.PathLike, what: str = "the netCDF file",
                **open_kwargs) -> Iterator[Any]:
    """Read a netCDF file whole as an :class:`xarray.Dataset` (loaded into memory), from a
    copy of its bytes, in a child process with a time limit.

    Why: netCDF-C and HDF5 can spin forever on some damaged files, and a failed open can
    leave the process's netCDF-C in a state that hangs a later open (docs/reliability.md,
    "The netCDF hang"):

    - when netCDF-C fails to open a damaged netCDF-4 file it leaves the HDF5 file open,
      and HDF5 matches every later open of the same file (device and inode) to that stale
      open: a file rewritten in place after a failed open (a user who repairs it and
      retries in the same Python) is then parsed with the old cached metadata and can
      loop. An open from memory (``netCDF4.Dataset(memory=...)``) is a fresh file image
      each time, so no open meets an earlier one;
    - some damaged files loop in one open, from memory or not (one in the fuzz test:
      140 kB of NUL bytes inserted into a netCDF-4 file). No parse dirtcone could do
      first would foresee them, so the file is read in another process, which sends the
      loaded dataset back, and one that has not answered within
      :data:`NETCDF_READ_LIMIT_S` is killed and the file refused.

    That process is a small helper (:mod:`dirtcone._netcdf_reader`), started on this
    process's first netCDF read (about a second: it imports netCDF4 and xarray) and kept
    for the next ones (a read then costs milliseconds). It is started, not forked, so it
    works beside other threads (a Dask worker, a progress bar's monitor: a fork there can
    leave the child blocked on a lock one of them held); it is replaced when it crashed,
    when it was killed for the limit and after :data:`NETCDF_HELPER_FAILED_READS` failed
    reads (what netCDF-C leaks on a failed open stays bounded), and each read names its
    in-memory file uniquely. The read's warnings are issued again here.

    A file without a netCDF signature is refused before netCDF-C sees it. Every failure is
    an :class:`~dirtcone.errors.InputDataError` naming the file and what to do.
    ``open_kwargs`` go to :func:`xarray.open_dataset` (``decode_times=False``, ...). Where
    the helper cannot start, the file is read in this process, without the limit, and a
    warning is logged.
    """
    from dirtcone.errors import InputDataError

    path = Path(path)
    check_input_size(path, what)
    data = path.read_bytes()
    kind = netcdf_kind(data)
    if kind is None:
        raise InputDataError(
            f"{what} is not a netCDF file: it starts neither with 'CDF' (netCDF-3) nor "
            f"with the HDF5 signature (netCDF-4){' (it is empty)' if not data else ''}; "
            f"give the netCDF file, or the format of the file (toa5, csv)", path=path)
    with NETCDF_LOCK:
        outcome = _load_netcdf_in_helper(path, data, kind, what, open_kwargs)
    if outcome[0] == "error":
        raise InputDataError(outcome[1], path=path)
    yield outcome[1]


def _load_netcdf(path: Path, data: bytes, kind: str, what: str, open_kwargs: dict, *,
                 label: str | None = None) -> tuple:
    """("ok", the loaded dataset) or ("error", message) (the message without the path).
    ``label``: the in-memory file's name in netCDF-C (default: the path)."""
    import netCDF4
    import xarray as xr

    try:
        nc = netCDF4.Dataset(label or str(path), mode="r", memory=data)
    except OSError as exc:
        return ("error", f"{what} has a {kind} signature but cannot be opened "
                         f"({exc.strerror or exc}): it is damaged or truncated; copy or "
                         f"download it again")
    try:
        with xr.open_dataset(xr.backends.NetCDF4DataStore(nc), **open_kwargs) as ds:
            return ("ok", ds.load())
    except Exception as exc:            # bytes no check foresaw: still a clear error
        text = str(exc).splitlines()[0][:QUOTE_CHARS] if str(exc) else ""
        return ("error", f"{what} cannot be read ({type(exc).__name__}: {text}): it is "
                         f"damaged; copy or download it again")
    finally:
        if nc.isopen():
            nc.close()


#: seconds the netCDF reading helper may take to start (it imports netCDF4 and xarray)
NETCDF_HELPER_START_S = 120.0
#: failed reads after which the helper is replaced (netCDF-C leaks some memory on each)
NETCDF_HELPER_FAILED_READS = 200

_helper_lock = threading.Lock()
#: this process's netCDF reading helper (a process resource, like a pool's workers: started
#: on the first read, replaced when it died; a forked child forgets its parent's)
_helper: _NetcdfHelper | None = None


class _NetcdfHelper:
    """The parent's end of :mod:`dirtcone._netcdf_reader`: one helper process, its pipes."""

    def __init__(self):
        import subprocess
        import sys

        root = str(Path(__file__).resolve().parents[1])      # the same dirtcone
        code = (f"import sys; sys.path.insert(0, {root!r}); "
                f"from dirtcone._netcdf_reader import serve; serve()")
        self.owner = os.getpid()
        self.failed_reads = 0
        self.proc = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, bufsize=0)
        try:            # (select on a pipe raises OSError where it is not supported)
            if (self._wait_readable(NETCDF_HELPER_START_S)
                    and self.proc.stdout.read(1) == b"R"):
                return
        except OSError:
            self.close()
            raise
        self.close()
        raise OSError("the netCDF reading helper process did not start")

    def usable(self) -> bool:
        return self.owner == os.getpid() and self.proc.poll() is None

    def _wait_readable(self, seconds: float) -> bool:
        import select

        return bool(select.select([self.proc.stdout], [], [], max(0.0, seconds))[0])

    def read(self, request: tuple, wait_s: float) -> tuple | str | None:
        """The helper's reply to ``request``; ``"timeout"`` when it gave none within
        ``wait_s`` (it is then killed); None when it died."""
        import pickle

        from dirtcone import _netcdf_reader as nr

        try:
            nr.send_message(self.proc.stdin.fileno(), pickle.dumps(
                request, protocol=pickle.HIGHEST_PROTOCOL))
            if not self._wait_readable(wait_s):
                self.close()
                return "timeout"
            fd = self.proc.stdout.fileno()
            header = nr.read_exactly(fd, nr.HEADER.size)
            body = None if header is None else nr.read_exactly(fd, nr.HEADER.unpack(header)[0])
        except OSError:                                    # it died (a broken pipe)
            body = None
        if body is None:
            self.close()
            return None
        return pickle.loads(body)

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.proc.stdin.close()
        with contextlib.suppress(OSError):
            self.proc.kill()
        with contextlib.suppress(OSError):
            self.proc.wait(5)
        with contextlib.suppress(OSError):
            self.proc.stdout.close()


def _close_helper() -> None:
    global _helper
    with _helper_lock:
        if _helper is not None and _helper.owner == os.getpid():
            _helper.close()
        _helper = None


def _forget_helper_in_child() -> None:
    """After a fork, in the child: the parent's helper is not the child's. Its pipes are
    closed here (so that the helper sees its parent's exit as soon as the parent exits,
    not when the last forked worker does) and the child starts its own on its first read;
    the lock is new (a thread of the parent may have held it at the fork)."""
    global _helper, _helper_lock
    _helper_lock = threading.Lock()
    inherited, _helper = _helper, None
    if inherited is not None:
        for pipe in (inherited.proc.stdin, inherited.proc.stdout):
            with contextlib.suppress(OSError):
                pipe.close()
        inherited.proc.returncode = 0          # not this process's child: never waited for


atexit.register(_close_helper)
if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_helper_in_child)


def _load_netcdf_in_helper(path: Path, data: bytes, kind: str, what: str,
                           open_kwargs: dict) -> tuple:
    """("ok", dataset) or ("error", message), read by the helper process (started or
    replaced here as needed); its warnings are issued again in this process. Where the
    helper cannot start, the file is read in this process, without the time limit."""
    import logging
    import warnings

    global _helper
    request = (str(path), data, kind, what, open_kwargs)
    reply = None
    for _ in range(2):                # a helper that died since the last read: a new one
        with _helper_lock:
            if _helper is None or not _helper.usable():
                try:
                    _helper = _NetcdfHelper()
                except OSError as exc:
                    logging.getLogger(__name__).warning(
                        "%s is read without a time limit (%s)", path, exc)
                    _helper = None
                    return _load_netcdf(path, data, kind, what, open_kwargs)
            helper = _helper
        reply = helper.read(request, NETCDF_READ_LIMIT_S)
        if reply == "timeout":
            break
        if reply is not None:
            outcome, caught = reply
            if outcome[0] == "error":
                helper.failed_reads += 1
                if helper.failed_reads >= NETCDF_HELPER_FAILED_READS:
                    with _helper_lock:          # what netCDF-C leaked stays bounded
                        helper.close()
            for category, message in caught:
                warnings.warn(message, category, stacklevel=4)
            return outcome
    if reply is None:                 # died twice: a crash of the library, most likely
        return ("error", f"{what} has a {kind} signature but reading it stopped the netCDF "
                         f"reading process (a crash): it is damaged; copy or download it "
                         f"again")
    return ("error", f"{what} has a {kind} signature but netCDF-C did not finish reading "
                     f"it in {NETCDF_READ_LIMIT_S:g} s (a damaged file can make the library "
                     f"loop forever): copy or download it again")


def _umask_mode() -> int:
    """The mode a plainly created file would get (0o666 less the umask)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "w", **open_kwargs) -> Iterator[IO]:
    """Open a temporary file next to ``path``; rename it onto ``path`` only on success.

    The parent folder is created if needed. On an exception the temporary file is removed
    and ``path`` is left as it was.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise_write_error(exc, path)
    try:
        with os.fdopen(fd, mode, **open_kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, _umask_mode())      # mkstemp makes 0600; outputs are plain files
        os.replace(tmp, path)
    except OSError as exc:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        if exc.errno in _NO_SPACE:        # a full disk: a clear error naming the file
            raise_write_error(exc, path)
        raise
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path for a library that writes files itself (netCDF, PNG).

    The caller writes to the yielded path; it is renamed onto ``path`` on success.
    The temporary name keeps the target's suffix, so writers that dispatch on it work.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}",
                                   dir=path.parent)
    except OSError as exc:
        raise_write_error(exc, path)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.chmod(tmp_path, _umask_mode())
        os.replace(tmp_path, path)
    except OSError as exc:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        if exc.errno in _NO_SPACE:
            raise_write_error(exc, path)
        raise
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        raise


def save_figure(fig, path: str | os.PathLike, *, dpi: int = 100) -> Path:
    """Write a matplotlib figure to ``path`` atomically (its suffix picks the format) and
    close it (a pyplot figure; one of :mod:`dirtcone.plotting` needs none), also when
    writing fails."""
    from dirtcone.plotting import close

    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=dpi)
    finally:
        close(fig)
    return Path(path)


def read_json_if_present(path: str | os.PathLike) -> Any | None:
    """The JSON in ``path``, or None when the file is missing or unreadable (a record
    that may not exist yet: a cache manifest, an earlier run's provenance)."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def write_json(path: str | os.PathLike, obj: Any) -> None:
    """Write ``obj`` as pretty JSON, atomically. NaN and infinities become ``null``."""
    with atomic_write(path, "w", encoding="utf-8") as fh:
        json.dump(_json_safe(obj), fh, indent=2, sort_keys=False, allow_nan=False)
        fh.write("\n")


def _json_safe(obj: Any) -> Any:
    import math

    import numpy as np

    if isinstance(obj, dict):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return [_json_safe(v) for v in obj.tolist()]
    if isinstance(obj, (np.floating, float)):
        value = float(obj)
        return value if math.isfinite(value) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, Path):
        return str(obj)
    return obj


def sha256_file(path: str | os.PathLike, chunk_bytes: int = 1 << 20) -> str:
    """Hex SHA-256 of a file's bytes (streamed, so large files are fine)."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk_bytes):
            digest.update(block)
    return digest.hexdigest()


def sha256_json(obj: Any) -> str:
    """Hex SHA-256 of a JSON-serialisable object in canonical form (sorted keys)."""
    text = json.dumps(_json_safe(obj), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


class OutputSet:
    """Write several output files as one set: all appear, or none is touched.

    ``path(target)`` gives a temporary path beside ``target`` (same suffix) to write to;
    :meth:`commit` renames every temporary file onto its target, and :meth:`discard` (or
    leaving the ``with`` block with an exception) removes them all. Targets are checked
    up front by :func:`check_output_path`.
    """

    def __init__(self):
        self._pending: list[tuple[Path, Path]] = []

    def path(self, target: str | os.PathLike) -> Path:
        from dirtcone.errors import ConfigError

        target = check_output_path(target)
        try:
            target.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(f"cannot create the output folder {target.parent}: "
                              f"{exc.strerror}") from None
        fd, tmp = tempfile.mkstemp(prefix=f".{target.stem}.", suffix=f".tmp{target.suffix}",
                                   dir=target.parent)
        os.close(fd)
        self._pending.append((Path(tmp), target))
        return Path(tmp)

    def commit(self) -> None:
        mode = _umask_mode()
        for tmp, target in self._pending:
            os.chmod(tmp, mode)
            os.replace(tmp, target)
        self._pending.clear()

    def discard(self) -> None:
        for tmp, _ in self._pending:
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
        self._pending.clear()

    def __enter__(self) -> OutputSet:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.discard()


def check_output_path(path: str | os.PathLike, *, suffixes: tuple[str, ...] | None = None
                      ) -> Path:
    """Refuse an output path that is a folder, or whose suffix is not one of ``suffixes``."""
    from dirtcone.errors import ConfigError

    p = Path(path)
    if p.is_dir() or str(path).endswith(os.sep):
        raise ConfigError(f"output {path} is a folder: give a file name")
    if suffixes is not None and p.suffix.lower() not in suffixes:
        raise ConfigError(f"output {path}: the file name must end in "
                          f"{' or '.join(suffixes)}")
    if p.parent.exists() and not p.parent.is_dir():
        raise ConfigError(f"output {path}: {p.parent} is not a folder")
    return p


#: matplotlib formats that need outside tools (LaTeX for pgf; a Pillow built with avif).
_NEEDS_MORE = ("pgf", "avif")


def plot_formats() -> tuple[str, ...]:
    """The figure suffixes accepted (matplotlib's, less those needing outside tools)."""
    from matplotlib.backend_bases import FigureCanvasBase

    return tuple(sorted(f for f in FigureCanvasBase.get_supported_filetypes()
                        if f not in _NEEDS_MORE))


def check_plot_path(path: str | os.PathLike, *, option: str = "--plot") -> Path:
    """Refuse a figure path that cannot be written: a folder, no suffix, an unknown format.

    Called before any input is read, so that a typo costs nothing.
    """
    from dirtcone.errors import ConfigError

    text = os.fspath(path)
    p = Path(text)
    if text.endswith(("/", os.sep)) or p.is_dir():
        raise ConfigError(f"{option} {text}: is a folder; give a file name such as "
                          f"{Path(text) / 'figure.png'}")
    fmt = p.suffix.lstrip(".").lower()
    formats = plot_formats()
    if fmt not in formats:
        what = f"unknown figure format {p.suffix!r}" if fmt else "the file name has no suffix"
        raise ConfigError(f"{option} {text}: {what}; use one of "
                          f"{', '.join('.' + f for f in formats)} (e.g. figure.png)")
    return check_output_path(p)


#: the longest site or cone name accepted (it becomes a file or folder name)
MAX_NAME_CHARS = 100


def file_name(name: Any, *, key: str) -> str:
    """The file-name form of a site or cone name (its characters outside letters, digits,
    ``-``, ``_`` and ``.`` become ``_``), after refusing a name that is a path or could be
    taken for one: empty, over :data:`MAX_NAME_CHARS` characters, a path separator (``/``,
    ``\\``), ``..``, a leading dot (a hidden file), a control character.

    ``key`` names where the name was given (``"site.toml [site] name"``), for the message.
    Every file and folder that dirtcone names after a site or a cone comes from here.
    """
    import unicodedata

    from dirtcone.errors import ConfigError

    if not isinstance(name, str):
        raise ConfigError(f"{key}: a name must be a string, got {name!r}")
    why = None
    if not name.strip():
        why = "is empty"
    elif len(name) > MAX_NAME_CHARS:
        why = f"has {len(name)} characters (at most {MAX_NAME_CHARS})"
    elif any(unicodedata.category(c) in ("Cc", "Cf", "Zl", "Zp") for c in name):
        bad = next(c for c in name if unicodedata.category(c) in ("Cc", "Cf", "Zl", "Zp"))
        why = f"holds the control character {bad!r}"
    elif "/" in name or "\\" in name:
        why = "holds a path separator ('/' or '\\')"
    elif ".." in name:
        why = "holds '..'"
    elif name.startswith("."):
        why = "starts with a dot (it would be a hidden file)"
    if why is not None:
        raise ConfigError(f"{key}: the name {name[:MAX_NAME_CHARS]!r} {why}; a name becomes "
                          f"a file or folder name in --out, so give a plain name such as "
                          f"'cone-1' (letters, digits, spaces, '-', '_', '.')")
    return name_chars(name)


def name_chars(name: str) -> str:
    """``name`` with every character outside letters, digits, ``-``, ``_``, ``.`` as ``_``
    (the mapping of :func:`file_name`, without its checks)."""
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)


def unique_file_names(names: dict[str, str], *, what: str) -> dict[str, str]:
    """``{name: file name}`` for names given as ``{name: the key that gave it}``; a
    ConfigError when two names map to one file name (``cone 1`` and ``cone_1``; ``A`` and
    ``a`` on a case-insensitive file system), naming both keys."""
    from dirtcone.errors import ConfigError

    out: dict[str, str] = {}
    seen: dict[str, str] = {}
    for name, key in names.items():
        fname = file_name(name, key=key)
        folded = fname.casefold()
        if folded in seen:
            other = seen[folded]
            raise ConfigError(f"{key}: the {what} names {other!r} ({names[other]}) and "
                              f"{name!r} share the file name {fname!r} in --out (their "
                              f"results would overwrite each other): give them names that "
                              f"differ in a letter or digit")
        seen[folded] = name
        out[name] = fname
    return out


def check_inside(path: str | os.PathLike, root: str | os.PathLike, *, what: str) -> Path:
    """``path`` if it resolves inside ``root`` (links followed), else a ConfigError: no
    output is ever written outside --out."""
    from dirtcone.errors import ConfigError

    p, r = Path(os.path.realpath(path)), Path(os.path.realpath(root))
    if p != r and r not in p.parents:
        raise ConfigError(f"{what} {path} resolves to {p}, outside --out {root}: refused "
                          f"(dirtcone writes only inside --out)")
    return Path(path)


#: The byte locked on Windows (``msvcrt.locking`` locks a byte range, and a locked range
#: cannot be read by another process): far past the holder record, so that a second run
#: can still read who holds the lock.
_WINDOWS_LOCK_OFFSET = 1 << 20


def _try_lock(fd: int) -> bool:
    """Take an exclusive, non-blocking lock on open file ``fd``; False when another process
    holds it. POSIX: ``fcntl.flock``; Windows: ``msvcrt.locking`` of one byte at
    :data:`_WINDOWS_LOCK_OFFSET`. Both are released by the OS when the holder dies."""
    try:
        import fcntl
    except ImportError:                       # Windows
        import msvcrt

        os.lseek(fd, _WINDOWS_LOCK_OFFSET, os.SEEK_SET)
        try:
            msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)
        except OSError:
            return False
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return False
    return True


def _unlock(fd: int) -> None:
    try:
        import fcntl
    except ImportError:                       # Windows
        import msvcrt

        os.lseek(fd, _WINDOWS_LOCK_OFFSET, os.SEEK_SET)
        msvcrt.locking(fd, msvcrt.LK_UNLCK, 1)
        return
    fcntl.flock(fd, fcntl.LOCK_UN)


def _pid_alive(pid: int) -> bool | None:
    """Whether process ``pid`` of this host runs (None: cannot tell). Only used for the
    wording of the takeover warning: the OS lock alone decides who holds a folder."""
    if os.name != "posix":
        return None          # os.kill(pid, 0) would terminate the process on Windows
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (OSError, ValueError, OverflowError):
        return None
    return True


class FolderLock:
    """An exclusive lock on an output folder for one run: an OS lock (``fcntl.flock`` on
    POSIX, ``msvcrt.locking`` on Windows: the OS frees it when its holder dies, however it
    dies) on ``PATH.held``, an empty file never written, and the holder's pid, host and
    start time in ``path`` for the message a second run gets.

    The holder record is written atomically (a temporary file, then a rename): it is whole
    or absent, never empty or cut (a full disk is a clear error naming it, and the lock is
    not taken). :meth:`acquire` raises :class:`~dirtcone.errors.FolderInUseError` at once
    when another process holds the lock. A record whose holder is gone (a killed run: the
    file names a pid, the lock is free) is taken over with a warning. The record is removed
    on :meth:`release`; ``PATH.held`` is kept, so that two runs never lock two different
    files of one name.
    """

    def __init__(self, path: str | os.PathLike, *, what: str):
        self.path = Path(path)
        self.what = what
        self._fd: int | None = None

    @property
    def held_path(self) -> Path:
        """The file the OS lock is taken on (empty)."""
        return self.path.with_name(self.path.name + ".held")

    def _holder(self) -> dict:
        try:
            record = json.loads(Path(self.path).read_text() or "{}")
        except (OSError, ValueError):
            return {}
        return record if isinstance(record, dict) else {}

    def acquire(self) -> FolderLock:
        import datetime as dt
        import logging
        import socket
        import warnings

        from dirtcone.errors import DirtconeWarning, FolderInUseError

        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.held_path, os.O_RDWR | os.O_CREAT
                         | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_BINARY", 0), 0o644)
        except OSError as exc:
            raise_write_error(exc, self.held_path)
        if not _try_lock(fd):
            os.close(fd)
            h = self._holder()
            who = (f"pid {h.get('pid')} on {h.get('host')}, started {h.get('started_utc')}"
                   if h else "a process that has not written its name yet")
            raise FolderInUseError(
                f"{self.what} is in use by another dirtcone run ({who}; lock "
                f"{self.path}): wait until it ends, or give another --out") from None
        host = socket.gethostname()
        old = self._holder()
        if old.get("pid"):
            alive = None
            if old.get("host") == host:
                try:
                    alive = _pid_alive(int(old["pid"]))
                except (TypeError, ValueError):
                    alive = None
            state = {False: "which is no longer running", True: "which no longer holds it",
                     None: "which no longer holds it"}[alive]
            message = (f"{self.what}: the lock {self.path} was left by pid {old['pid']} on "
                       f"{old.get('host')} (started {old.get('started_utc')}), {state}: "
                       f"that run was killed; taking the lock over (its unfinished files "
                       f"are removed, its finished stages kept for --resume)")
            logging.getLogger("dirtcone").warning("%s", message)
            warnings.warn(message, DirtconeWarning, stacklevel=2)
        record = {"pid": os.getpid(), "host": host, "started_utc": dt.datetime.now(
            dt.UTC).isoformat(timespec="seconds")}
        try:
            write_json(self.path, record)
        except BaseException:
            _unlock(fd)
            os.close(fd)
            raise
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is None:
            return
        try:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.path)
            _unlock(self._fd)
        finally:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> FolderLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def out_lock(out: str | os.PathLike, *, folder: bool = True,
             option: str = "--out") -> FolderLock:
    """The lock of a command's output: ``DIR/.dirtcone/lock`` for a folder (every command
    that writes one: run, simulate, sweep, track), ``.NAME.lock`` beside a file
    (weather's aws.nc, fit-melt's fit.json). Not yet acquired."""
    out = Path(out)
    if folder:
        return FolderLock(out / ".dirtcone" / "lock", what=f"{option} {out}")
    return FolderLock(out.with_name(f".{out.name}.lock"), what=f"{option} {out}")


@contextlib.contextmanager
def locked_output(out: str | os.PathLike, *, folder: bool = True,
                  option: str = "--out") -> Iterator[FolderLock]:
    """Hold the lock of a command's output (:func:`out_lock`) while the block runs: a second
    command writing the same output is refused at once, naming the first. A folder that
    did not exist and holds nothing but the lock afterwards is removed again."""
    out = Path(out)
    created = folder and not os.path.lexists(out)
    lock = out_lock(out, folder=folder, option=option)
    lock.acquire()
    try:
        yield lock
    finally:
        lock.release()
        if created:
            with contextlib.suppress(OSError):
                work = lock.path.parent
                if [p.name for p in work.iterdir()] == [lock.held_path.name]:
                    lock.held_path.unlink()
                    work.rmdir()
                    out.rmdir()


#: the errno values of a full disk or quota
_NO_SPACE = {28, 122}       # ENOSPC, EDQUOT (Linux)


def raise_write_error(exc: OSError, path: str | os.PathLike) -> None:
    """Raise the :class:`~dirtcone.errors.OutputWriteError` of an OSError met writing
    ``path``: a full disk, a read-only folder or a permission, naming the file."""
    import errno

    from dirtcone.errors import OutputWriteError

    if exc.errno in _NO_SPACE or exc.errno == getattr(errno, "EDQUOT", 122):
        why = "no space left on the device (or the quota is used up)"
        advice = "free some space, or give an --out on another disk"
    elif exc.errno in (errno.EROFS, errno.EACCES, errno.EPERM):
        why = f"cannot write there ({exc.strerror})"
        advice = "give an --out you can write"
    else:
        why = f"writing failed ({exc.strerror or exc})"
        advice = "check the disk and the folder"
    raise OutputWriteError(f"{path}: {why}: {advice}; what was written before is kept "
                           f"(rerun with --resume)", path=path) from None


#: the temporary files of :func:`atomic_write`, :func:`atomic_path` and :class:`OutputSet`:
#: ``.NAME.XXXXXXXX.tmp`` or ``.STEM.XXXXXXXX.tmp.SUFFIX`` (mkstemp's 8 random characters)
_TEMP_NAME = r"^\..+\.[A-Za-z0-9_]{8}\.tmp(\.[A-Za-z0-9]+)?$"


def is_temp_file(path: str | os.PathLike) -> bool:
    """Whether ``path`` is named like a temporary file of this module."""
    import re

    return re.match(_TEMP_NAME, Path(path).name) is not None


def remove_temp_files(folders: Iterator[Path] | list[Path], *, recursive: bool = False
                      ) -> list[Path]:
    """Remove the temporary files (:func:`is_temp_file`) a killed run left in ``folders``
    (and their sub-folders when ``recursive``); returns those removed. Called by a run that
    holds the folder's lock, so no live writer owns them."""
    removed = []
    for folder in folders:
        folder = Path(folder)
        if not folder.is_dir():
            continue
        candidates = folder.rglob(".*") if recursive else folder.glob(".*")
        for p in candidates:
            if is_temp_file(p) and p.is_file() and not p.is_symlink():
                with contextlib.suppress(FileNotFoundError):
                    p.unlink()
                    removed.append(p)
    return removed


def unreadable_reason(path: str | os.PathLike, *, folder: bool = False) -> str | None:
    """None when ``path`` is a regular file (``folder``: a folder), links followed; else why
    it cannot be read: a symbolic link loop, a dangling link, a socket, a named pipe (which
    would block a reader for good), a device, a folder (or a file where a folder is
    expected), a permission."""
    import errno
    import stat

    try:
        st = os.stat(path)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            return "is a symbolic link loop"
        if os.path.islink(path):
            return f"is a dangling symbolic link (to {os.readlink(path)})"
        if exc.errno == errno.ENOENT:
            return "does not exist"
        return f"cannot be read ({exc.strerror})"
    mode = st.st_mode
    if stat.S_ISDIR(mode):
        return None if folder else "is a folder"
    if folder:
        return "is not a folder"
    if stat.S_ISREG(mode):
        return None if os.access(path, os.R_OK) else "cannot be read (permission denied)"
    if stat.S_ISSOCK(mode):
        return "is a socket"
    if stat.S_ISFIFO(mode):
        return "is a named pipe (FIFO)"
    return "is a device or special file"


#: the longest field a CSV or TOA5 reader accepts (the csv module's default is 128 kB)
CSV_FIELD_LIMIT = 2**31 - 1

#: the largest input data file (station log, netCDF) read [MB], raisable by the
#: environment variable named: ten years of 10-min station data are about 50 MB, and a
#: file read whole takes about three times its size in memory
MAX_INPUT_MB_ENV, MAX_INPUT_MB = "DIRTCONE_MAX_INPUT_MB", 512.0
#: the most characters of an input's text an error message quotes
QUOTE_CHARS = 200


def max_input_bytes() -> float:
    """:data:`MAX_INPUT_MB` in bytes, or the value of :data:`MAX_INPUT_MB_ENV`."""
    import math

    try:
        mb = float(os.environ.get(MAX_INPUT_MB_ENV, MAX_INPUT_MB))
    except ValueError:
        mb = MAX_INPUT_MB
    return (mb if math.isfinite(mb) and mb > 0 else MAX_INPUT_MB) * 1e6


def check_input_size(path: str | os.PathLike, what: str) -> None:
    """InputDataError when the file ``path`` is larger than :func:`max_input_bytes`
    (apparent size: a sparse file counts whole), before any byte is read."""
    from dirtcone.errors import InputDataError

    size = os.path.getsize(path)
    limit = max_input_bytes()
    if size > limit:
        raise InputDataError(f"{what} is {size / 1e6:.0f} MB, over the {limit / 1e6:g} MB an "
                             f"input file may have (is it the right file?); set "
                             f"{MAX_INPUT_MB_ENV} to a larger number of MB to read it",
                             path=path)


def bounded_text(text: str, limit: int = QUOTE_CHARS) -> str:
    """``text`` with every quoted run ('...' or "...") longer than ``limit`` characters cut
    to ``limit`` (and the count of those left out), and the whole cut to a few of them:
    a message never echoes a file's whole line."""
    import re

    def cut(m) -> str:
        q, body = m.group(1), m.group(2)
        return f"{q}{body[:limit]}{q}... ({len(body) - limit} more characters)"

    text = re.sub(r"(['\"])([^'\"\n]{" + str(limit + 1) + r",})\1", cut, text)
    most = 4 * limit + 400
    if len(text) > most:
        text = text[:most] + f"... ({len(text) - most} more characters)"
    return text


@contextlib.contextmanager
def reading(path: str | os.PathLike, what: str) -> Iterator[None]:
    """The boundary where a file's bytes enter: whatever the bytes, an error is an
    :class:`~dirtcone.errors.InputDataError` naming the file (never a traceback). A path
    that is not a regular file (:func:`unreadable_reason`) is refused before it is opened.
    Errors dirtcone raises on purpose pass unchanged."""
    import csv

    from dirtcone.errors import DirtconeError, InputDataError, InputNotFoundError

    why = unreadable_reason(path)
    if why == "does not exist":
        raise InputNotFoundError(what, path)
    if why is not None:
        raise InputDataError(f"{what} {why}: give a regular file", path=path)
    check_input_size(path, what)
    if csv.field_size_limit() < CSV_FIELD_LIMIT:     # lines of any length (TOA5 headers)
        csv.field_size_limit(CSV_FIELD_LIMIT)
    try:
        yield
    except DirtconeError as exc:
        if exc.args and isinstance(exc.args[0], str) and len(exc.args[0]) > QUOTE_CHARS:
            exc.args = (bounded_text(exc.args[0]), *exc.args[1:])
        raise
    except MemoryError:
        raise InputDataError(f"{what} is too large to read into memory", path=path) from None
    except Exception as exc:          # bytes no reader check foresaw: still a clear error
        text = str(exc).splitlines()[0][:QUOTE_CHARS] if str(exc) else ""
        raise InputDataError(f"{what} cannot be read ({type(exc).__name__}: {text}): check "
                             f"that it is the file and format the site file names",
                             path=path) from None
