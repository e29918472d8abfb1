"""The netCDF reading helper process of :func:`dirtcone.io.open_netcdf` (see there).

A small process, started on a dirtcone process's first netCDF read (``python -c`` with the
same dirtcone), that imports netCDF4 and xarray and then reads each file it is sent, from
memory, and sends the loaded dataset back. The parent gives each read a time limit and
kills a helper that does not answer within it (a damaged file can make netCDF-C loop); a
helper that crashed is replaced; and a helper is replaced after
:data:`dirtcone.io.NETCDF_HELPER_FAILED_READS` failed reads, so that what netCDF-C leaks
on failed opens stays bounded. Each read names its in-memory file uniquely, so no read
meets what an earlier failed open left open in HDF5.

Protocol, on two pipes: the helper writes ``b"R"`` once it is ready; then each request is
an 8-byte little-endian length and a pickle of ``(path, data, kind, what, open_kwargs)``;
each reply the same framing around a pickle of ``(outcome, warnings)``: ``outcome`` is
``("ok", dataset)`` or ``("error", message)``, ``warnings`` a list of
``(category, message)`` the read raised (the parent issues them again). The helper ends
when its input closes (the parent exited or closed it).
"""

from __future__ import annotations

import os
import pickle
import signal
import struct
import warnings
from pathlib import Path

HEADER = struct.Struct("<Q")


def read_exactly(fd: int, n: int) -> bytes | None:
    """``n`` bytes from ``fd``, or None at end of file."""
    chunks, left = [], n
    while left:
        chunk = os.read(fd, min(left, 1 << 20))
        if not chunk:
            return None
        chunks.append(chunk)
        left -= len(chunk)
    return b"".join(chunks)


def write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]


def send_message(fd: int, payload: bytes) -> None:
    write_all(fd, HEADER.pack(len(payload)) + payload)


def _warning_records(caught) -> list[tuple[type, str]]:
    out = []
    for w in caught:
        category = w.category
        try:
            pickle.dumps(category)
        except Exception:                        # a class pickle cannot name
            category = UserWarning
        out.append((category, str(w.message)))
    return out


def read_request(request: tuple, label: str) -> bytes:
    """Read one request in this process: the pickled ``(outcome, warnings)``. ``label``:
    the name the in-memory file gets in netCDF-C and HDF5, unique to each read of this
    process, so that no read can meet what an earlier failed open left behind."""
    from dirtcone.io import _load_netcdf

    path, data, kind, what, open_kwargs = request
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            outcome = _load_netcdf(Path(path), data, kind, what, open_kwargs, label=label)
        return pickle.dumps((outcome, _warning_records(caught)),
                            protocol=pickle.HIGHEST_PROTOCOL)
    except Exception as exc:             # (a dataset pickle cannot send, too): a clear error
        return pickle.dumps((("error", f"{what} cannot be read ({type(exc).__name__}): it "
                                       f"is damaged; copy or download it again"), []))


def serve() -> None:
    """The helper's main loop (see the module docstring)."""
    # the protocol's pipes get descriptors of their own; a library that prints to stdout
    # then writes to stderr, not into a reply, and nothing reads the terminal
    in_fd, out_fd = os.dup(0), os.dup(1)
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)
    os.dup2(2, 1)
    os.close(null)
    # Ctrl-C at a terminal goes to the whole process group: the parent decides, and it
    # stops this process by closing its input
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    import netCDF4  # noqa: F401  (imported once, before the first request)
    import xarray  # noqa: F401

    import dirtcone.io  # noqa: F401
    write_all(out_fd, b"R")
    count = 0
    while True:
        header = read_exactly(in_fd, HEADER.size)
        if header is None:
            return
        body = read_exactly(in_fd, HEADER.unpack(header)[0])
        if body is None:
            return
        count += 1
        reply = read_request(pickle.loads(body), f"<memory {os.getpid()}-{count}>")
        try:
            send_message(out_fd, reply)
        except BrokenPipeError:
            return
