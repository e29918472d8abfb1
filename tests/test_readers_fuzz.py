"""Readers that cannot be crashed (issue 16 item 5): the TOA5, CSV and netCDF station-log
readers and the frame discovery, fed random bytes, truncations, bit flips, repeated and
over-long lines of real files from ../shared, give a result or a clear dirtcone error,
never another exception. The slow variants draw 10,000 cases per reader (fixed seed); the
fast ones 60. Links and special files are skipped with a reason."""

from __future__ import annotations

import os
import random
import shutil
import socket
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, seed, settings
from hypothesis import strategies as st

from dirtcone.errors import DirtconeError
from dirtcone.timelapse.frames import discover_frames
from dirtcone.weather.readers import read_station

HEF = "data/aws/hintereisferner_2018/008_station_hintereis_lf_toa5_cr3000_a_small.dat"
FRAME = "data/timelapse/columbia_AK10_2009/AK10_20090803_055410.JPG"
COLUMNS = {"time": "TIMESTAMP", "air_temperature": "Tair_Avg", "wind_speed": "Wspeed",
           "surface_downwelling_shortwave_flux_in_air": "SWin_Avg"}


@pytest.fixture(scope="module")
def seeds(shared_dir, tmp_path_factory) -> dict[str, bytes]:
    """A real file of each format: the first 12 records of a TOA5 log, the same as CSV
    (its column line and records), the same as netCDF, and a real frame's first 64 kB
    (EXIF and the start of the image)."""
    import xarray as xr

    lines = (shared_dir / HEF).read_bytes().splitlines(keepends=True)[:16]
    toa5 = b"".join(lines)
    csv_bytes = lines[1] + b"".join(lines[4:])
    tmp = tmp_path_factory.mktemp("seeds")
    (tmp / "s.dat").write_bytes(toa5)
    ds = read_station(tmp / "s.dat", format="toa5", columns=COLUMNS, units={})
    nc = tmp / "s.nc"
    ds.attrs = {}
    xr.Dataset({"TIMESTAMP": ("t", ds["time"].values), "Tair_Avg": (
        "t", ds["air_temperature"].values, {"units": "degC"})}).to_netcdf(nc)
    frame = (shared_dir / FRAME).read_bytes()[:65536]
    return {"toa5": toa5, "csv": csv_bytes, "netcdf": nc.read_bytes(), "frame": frame}


def mutate(seed_bytes: bytes, kind: str, rng: random.Random) -> bytes:
    """Random bytes, or the seed truncated, bit-flipped, with bytes inserted, lines
    repeated or a line grown past the csv module's 128 kB field limit; ``mix``: one to
    four of the first four. Every choice from ``rng`` (one draw of hypothesis per case:
    a case costs the reader's work, not hypothesis' bookkeeping of dozens of draws)."""
    if kind == "random":
        return rng.randbytes(rng.randint(0, 2048))
    data = bytearray(seed_bytes)
    n_ops = rng.randint(1, 4) if kind == "mix" else 1
    for _ in range(n_ops):
        op = kind if kind != "mix" else rng.choice(["truncate", "flip", "insert", "repeat"])
        if not data:
            break
        at = rng.randrange(len(data))
        if op == "truncate":
            data = data[:at]
        elif op == "flip":
            for _ in range(rng.randint(1, 16)):
                data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
        elif op == "insert":
            data[at:at] = rng.randbytes(rng.randint(1, 64))
        elif op == "repeat":
            end = data.find(b"\n", at) + 1 or len(data)
            data[at:at] = data[at:end] * rng.randint(2, 5)
        elif op == "long":
            data[at:at] = rng.choice([b"x", b"1", b",", b'"', b"\x00"]) * (
                140_000 if rng.random() < 0.5 else 3)
    return bytes(data)


KINDS = ["random", "truncate", "flip", "insert", "repeat", "long", "mix"]


def _read_station(path: Path, fmt: str) -> None:
    columns = ({"time": "TIMESTAMP", "air_temperature": "Tair_Avg"} if fmt == "netcdf"
               else COLUMNS)
    try:
        read_station(path, format=fmt, columns=columns, units={})
    except DirtconeError:
        pass                         # a clear error; anything else fails the test


def _discover(folder: Path) -> None:
    try:
        discover_frames(folder)
    except DirtconeError:
        pass


#: Cases per hypothesis draw in the slow variant: hypothesis' own work per example (about
#: 1.5-2 ms: its database, its coverage of the draw) is paid once for a batch of cases,
#: each case still a fresh mutation of its own seed (docs/reliability.md, "Figures").
BATCH = 10


def _fuzz(fmt: str, n: int, batch: int = 1):
    """``n`` cases of ``fmt``: ``n // batch`` hypothesis draws (seed 16) of a mutation
    kind and a seed, each draw reading ``batch`` files (the first of the drawn kind, the
    others of kinds and seeds that follow from the drawn seed)."""
    @seed(16)
    @settings(max_examples=-(-n // batch), deadline=None, database=None,
              suppress_health_check=list(HealthCheck))
    @given(kind=st.sampled_from(KINDS), case=st.integers(0, 2**63))
    def run(seeds, tmp_path, kind, case):
        rng = random.Random(case)
        for i in range(batch):
            payload = mutate(seeds[fmt], kind if i == 0 else rng.choice(KINDS),
                             random.Random(case if i == 0 else rng.getrandbits(63)))
            if fmt == "frame":
                folder = tmp_path / "frames"
                folder.mkdir(exist_ok=True)
                (folder / "IMG_20190607_060000.jpg").write_bytes(payload)
                _discover(folder)
            else:
                path = tmp_path / {"toa5": "s.dat", "csv": "s.csv", "netcdf": "s.nc"}[fmt]
                path.write_bytes(payload)
                _read_station(path, fmt)
    return run


#: every reader, netCDF included: its hang (a damaged netCDF-4 file rewritten in place after
#: a failed open, docs/reliability.md) is gone since dirtcone.io.open_netcdf opens from memory
FORMATS = ["toa5", "csv", "netcdf", "frame"]


@pytest.fixture
def case_dir(tmp_path):
    """Where each case's file is written: a memory file system where there is one (a
    case's write and read cost microseconds there, up to 10 ms on a busy disk), else
    ``tmp_path``."""
    import tempfile

    shm = Path("/dev/shm")
    if shm.is_dir() and os.access(shm, os.W_OK):
        with tempfile.TemporaryDirectory(dir=shm, prefix="dirtcone-fuzz-") as d:
            yield Path(d)
    else:
        yield tmp_path


@pytest.fixture(autouse=True)
def _netcdf_limit(monkeypatch):
    """A netCDF case that makes the library loop costs the read's time limit: 10 s here,
    not the product's 60 (a case reads in milliseconds)."""
    import dirtcone.io

    monkeypatch.setattr(dirtcone.io, "NETCDF_READ_LIMIT_S", 10.0)


@pytest.mark.shared
@pytest.mark.parametrize("fmt", FORMATS)
def test_fuzzed_inputs_never_crash_a_reader(seeds, case_dir, fmt):
    _fuzz(fmt, 60)(seeds, case_dir)


@pytest.mark.slow
@pytest.mark.shared
@pytest.mark.parametrize("fmt", FORMATS)
def test_many_fuzzed_inputs_never_crash_a_reader(seeds, case_dir, fmt):
    """The issue's 10,000 cases per reader (``DIRTCONE_FUZZ_CASES`` to change it), in
    draws of :data:`BATCH` cases (the time: docs/reliability.md)."""
    _fuzz(fmt, int(os.environ.get("DIRTCONE_FUZZ_CASES", "10000")), BATCH)(seeds, case_dir)


# ------------------------------------------------------------------ the netCDF hang (issue 16)

#: Two draws of the fast netCDF fuzz (seed 16, cases 10 and 11): after the first failed to
#: open from its path, the second, written over it in place, spun forever in netCDF-C/HDF5
#: (netCDF4 1.7.5, netCDF-C 4.10.1, HDF5 2.2.0): the failed open left HDF5's file open,
#: and the second open met that stale file by its inode (docs/reliability.md).
HANG_PAIR = [("mix", 52532), ("truncate", 1757443)]


def _open_in_turn(path: Path, payloads: list[bytes], results) -> None:
    """In a forked child: write each payload over ``path`` in place and read it; report
    the outcome of each and the descriptors left open on ``path``."""
    out = []
    for payload in payloads:
        with open(path, "r+b" if path.exists() else "wb") as fh:     # same inode
            fh.truncate(0)
            fh.write(payload)
        try:
            ds = read_station(path, format="netcdf", columns={"time": "TIMESTAMP",
                                                              "air_temperature": "Tair_Avg"})
            out.append(("ok", int(ds.sizes["time"])))
        except DirtconeError as exc:
            out.append(("error", str(exc)))
        except Exception as exc:                      # reported: fails the test
            out.append(("traceback", repr(exc)))
    fd_dir = Path("/proc/self/fd")
    held = sum(1 for fd in fd_dir.iterdir() if os.path.realpath(fd) == str(path.resolve())
               ) if fd_dir.is_dir() else 0
    results.put((out, held))


@pytest.mark.shared
def test_a_damaged_netcdf_rewritten_in_place_after_a_failed_open_cannot_hang(seeds, tmp_path):
    """The pair that hung, then the repaired file, all at one path in one process: each
    open returns within seconds (a forked child, killed after 60 s), the damaged ones with
    a clear error naming the file, the repaired one with its data, and no descriptor is
    left open on the file."""
    import multiprocessing

    payloads = [mutate(seeds["netcdf"], kind, random.Random(case)) for kind, case in HANG_PAIR]
    payloads.append(seeds["netcdf"])
    path = tmp_path / "station.nc"
    ctx = multiprocessing.get_context("fork")
    results = ctx.Queue()
    child = ctx.Process(target=_open_in_turn, args=(path, payloads, results))
    child.start()
    try:
        out, held = results.get(timeout=60)
    except Exception:                                 # no answer: a hang
        out, held = None, None
    finally:
        child.join(5)
        if child.is_alive():
            child.kill()
            child.join()
    assert out is not None, "a netCDF open hung (no answer in 60 s)"
    assert [kind for kind, _ in out] == ["error", "error", "ok"], out
    for _, message in out[:2]:
        assert str(path) in message and ("damaged" in message or "not a netCDF" in message)
    assert out[2][1] == 12
    assert held == 0


@pytest.mark.shared
@pytest.mark.parametrize("beside", ["alone", "another thread"])
def test_a_netcdf_file_that_makes_the_library_loop_is_refused_within_the_limit(
        seeds, tmp_path, monkeypatch, beside):
    """A case of the slow fuzz: 140 kB of NUL bytes inserted at byte 2088 of the netCDF
    seed; netCDF4.Dataset never returns on it, from its path or from memory, even in a
    fresh process (netCDF-C 4.10.1, HDF5 2.2.0). The read runs in a helper process with a
    time limit: a clear error naming the file within the limit (or at once, with a
    library that does not loop on it). Also with another thread running (a progress
    bar's monitor, a Dask worker): there the read was in-process, without a limit, before
    the helper process (a fork beside threads can block the child)."""
    import threading

    import dirtcone.io

    stop = threading.Event()
    if beside == "another thread":
        threading.Thread(target=stop.wait, daemon=True).start()
        assert threading.active_count() > 1
    try:
        monkeypatch.setattr(dirtcone.io, "NETCDF_READ_LIMIT_S", 3.0)
        nc = seeds["netcdf"]
        path = tmp_path / "station.nc"
        path.write_bytes(nc[:2088] + b"\x00" * 140_000 + nc[2088:])
        good = tmp_path / "good.nc"                 # the helper started before the clock
        good.write_bytes(nc)
        read_station(good, format="netcdf", columns={"time": "TIMESTAMP"})
        start = time.monotonic()
        with pytest.raises(DirtconeError, match=str(path)):
            read_station(path, format="netcdf", columns={"time": "TIMESTAMP"})
        # a hang guard, not a timing: the read costs the 3 s limit at most, 40 x less
        assert time.monotonic() - start < 120
    finally:
        stop.set()


#: a reading helper that says it is ready, takes every request and never answers one: a
#: read that does not end, on any machine at any load. It ends when its input closes, or
#: after NEVER_ANSWERS_LIFE_S (then the parent reads its end as a crash: a time limit that
#: does not work fails the test instead of hanging it)
NEVER_ANSWERS_LIFE_S = 300.0
_NEVER_ANSWERS = ("import os, select, sys, time\n"
                  "end = time.monotonic() + float(sys.argv[1])\n"
                  "os.write(1, b'R')\n"
                  "while (time.monotonic() < end\n"
                  "       and select.select([0], [], [], max(0.0, end - time.monotonic()))[0]\n"
                  "       and os.read(0, 1 << 16)):\n"
                  "    pass\n")


def _never_answering_helper():
    """A :class:`dirtcone.io._NetcdfHelper` whose process is :data:`_NEVER_ANSWERS`."""
    import subprocess
    import sys

    from dirtcone.io import _NetcdfHelper

    helper = object.__new__(_NetcdfHelper)
    helper.owner, helper.failed_reads = os.getpid(), 0
    helper.proc = subprocess.Popen([sys.executable, "-c", _NEVER_ANSWERS,
                                    str(NEVER_ANSWERS_LIFE_S)],
                                   stdin=subprocess.PIPE, stdout=subprocess.PIPE, bufsize=0)
    assert helper.proc.stdout.read(1) == b"R"
    return helper


def test_a_netcdf_read_that_does_not_end_is_stopped_and_refused(tmp_path, monkeypatch):
    """The time limit itself, whatever the library does: a read that has not answered
    within the limit is refused and named, its reading process is killed, and the next
    read gets a new one. The read that does not end is a helper that never answers (a
    real read within a 0 s limit could answer first on a loaded machine: a race)."""
    import numpy as np
    import xarray as xr

    import dirtcone.io

    path = tmp_path / "station.nc"
    xr.Dataset({"air_temperature": ("time", np.array([1.5, 2.0]), {"units": "degC"})},
               coords={"time": np.array(["2019-06-07T00:00", "2019-06-07T00:10"],
                                        dtype="datetime64[ns]")}).to_netcdf(path)
    assert read_station(path, format="netcdf").sizes["time"] == 2     # the helper is up
    first = dirtcone.io._helper
    first.close()
    never = _never_answering_helper()
    monkeypatch.setattr(dirtcone.io, "_NetcdfHelper", lambda: never)
    monkeypatch.setattr(dirtcone.io, "NETCDF_READ_LIMIT_S", 0.5)
    with pytest.raises(DirtconeError, match=rf"{path}.*did not finish reading it in 0.5 s "
                                            rf".*loop forever"):
        read_station(path, format="netcdf")
    assert dirtcone.io._helper is never and never.proc.poll() is not None   # killed
    monkeypatch.undo()
    assert read_station(path, format="netcdf").sizes["time"] == 2
    assert dirtcone.io._helper.proc.pid not in (first.proc.pid, never.proc.pid)


def _read_in_fork(path: Path, results) -> None:
    import dirtcone.io

    results.put((dirtcone.io._helper is None, int(read_station(path, format="netcdf")
                                                  .sizes["time"]),
                 dirtcone.io._helper.proc.pid))


def test_a_forked_process_reads_with_a_helper_of_its_own(tmp_path):
    """A pool worker forked after its parent's first netCDF read neither uses nor holds
    the parent's helper: it starts its own (the parent's sees its parent's exit at once)."""
    import multiprocessing

    import numpy as np
    import xarray as xr

    import dirtcone.io

    path = tmp_path / "station.nc"
    xr.Dataset({"air_temperature": ("time", np.array([1.5, 2.5, 3.5]), {"units": "degC"})},
               coords={"time": np.array(["2019-06-07T00:00", "2019-06-07T00:10",
                                         "2019-06-07T00:20"], dtype="datetime64[ns]")}
               ).to_netcdf(path)
    read_station(path, format="netcdf")
    parents = dirtcone.io._helper.proc.pid
    ctx = multiprocessing.get_context("fork")
    results = ctx.Queue()
    child = ctx.Process(target=_read_in_fork, args=(path, results))
    child.start()
    forgot, n, helper = results.get(timeout=120)
    child.join(30)
    assert forgot and n == 3 and helper != parents
    assert dirtcone.io._helper.proc.pid == parents and dirtcone.io._helper.usable()
    assert read_station(path, format="netcdf").sizes["time"] == 3


def test_a_crashed_reading_process_is_replaced(tmp_path):
    """The helper killed between two reads (out of memory, a user's kill): the next read
    starts a new one and succeeds."""
    import signal

    import numpy as np
    import xarray as xr

    import dirtcone.io

    path = tmp_path / "station.nc"
    xr.Dataset({"air_temperature": ("time", np.array([1.5]), {"units": "degC"})},
               coords={"time": np.array(["2019-06-07T00:00"], dtype="datetime64[ns]")}
               ).to_netcdf(path)
    read_station(path, format="netcdf")
    first = dirtcone.io._helper.proc
    os.kill(first.pid, signal.SIGKILL)
    first.wait(10)
    assert read_station(path, format="netcdf").sizes["time"] == 1
    assert dirtcone.io._helper.proc.pid != first.pid


def test_a_file_without_a_netcdf_signature_is_refused_before_netcdf_c_reads_it(tmp_path):
    path = tmp_path / "station.nc"
    path.write_text("TIMESTAMP,Tair_Avg\n2019-06-01 00:00,1.5\n")
    with pytest.raises(DirtconeError, match=r"is not a netCDF file.*give the netCDF file"):
        read_station(path, format="netcdf")
    path.write_bytes(b"CDF\x01" + b"\xff" * 40)      # a netCDF-3 signature, bad header
    with pytest.raises(DirtconeError, match=r"netCDF-3 signature but cannot be opened"):
        read_station(path, format="netcdf")


# ----------------------------------------------------------------------------- special files

def test_a_toa5_field_over_128_kB_is_read(tmp_path, shared_dir):
    lines = (shared_dir / HEF).read_bytes().splitlines(keepends=True)[:20]
    lines[0] = lines[0].replace(b'"cr3000_HefStation"', b'"' + b"S" * 200_000 + b'"')
    (tmp_path / "s.dat").write_bytes(b"".join(lines))
    ds = read_station(tmp_path / "s.dat", format="toa5", columns=COLUMNS, units={})
    assert ds.sizes["time"] == 16


def test_a_unit_of_140_kB_is_refused_at_once(tmp_path, shared_dir, monkeypatch):
    """A case of the slow fuzz: 140,000 'x' inside the units line's 'm/s' of Wspeed; pint's
    unit parser ran for minutes on it (found at 6 min of CPU). Refused naming the line."""
    lines = (shared_dir / HEF).read_bytes().splitlines(keepends=True)[:20]
    units = lines[2].split(b",")
    at = lines[1].split(b",").index(b'"Wspeed"')
    units[at] = b'"m/' + b"x" * 140_000 + b's"'
    lines[2] = b",".join(units)
    (tmp_path / "s.dat").write_bytes(b"".join(lines))
    # "at once": pint's parser (minutes on it) never sees a spelling over MAX_UNIT_CHARS
    # (what it is given is recorded, not timed: a timing flakes on a loaded machine)
    from dirtcone.weather import vocabulary

    seen, registry = [], vocabulary._registry()

    class _Spy:
        def parse_units(self, text):
            seen.append(len(text))
            return registry.parse_units(text)

        def __getattr__(self, name):
            return getattr(registry, name)

    monkeypatch.setattr(vocabulary, "_registry", _Spy)
    vocabulary.parse_unit.cache_clear()
    with pytest.raises(DirtconeError, match=r"line 3, column 'Wspeed': the header's unit for "
                                            r"wind_speed is 140003 characters long"):
        read_station(tmp_path / "s.dat", format="toa5", columns=COLUMNS, units={})
    assert max(seen, default=0) <= vocabulary.MAX_UNIT_CHARS


def _specials(tmp_path: Path, suffix: str = "") -> dict[str, Path]:
    loop = tmp_path / f"loop{suffix}"
    loop.symlink_to(loop)
    dangling = tmp_path / f"dangling{suffix}"
    dangling.symlink_to(tmp_path / "nowhere")
    fifo = tmp_path / f"fifo{suffix}"
    os.mkfifo(fifo)
    sock_path = tmp_path / f"sock{suffix}"
    sock = socket.socket(socket.AF_UNIX)
    sock.bind(str(sock_path))
    sock.close()
    return {"is a symbolic link loop": loop, "is a dangling symbolic link": dangling,
            "is a named pipe": fifo, "is a socket": sock_path}


def test_a_station_log_that_is_no_regular_file_is_refused_with_the_reason(tmp_path):
    for why, path in _specials(tmp_path).items():
        with pytest.raises(DirtconeError, match=f"the station log {why}"):
            read_station(path, format="toa5")


def test_frames_that_are_links_loops_or_sockets_are_listed_as_unusable(tmp_path, repo_dir):
    folder = tmp_path / "frames"
    folder.mkdir()
    for p in sorted((repo_dir / "sample_data" / "timelapse_demo" / "frames").iterdir())[:2]:
        shutil.copy(p, folder / p.name)
    specials = _specials(folder, ".jpg")
    frames = discover_frames(folder)
    assert len(frames.frames) == 2
    reasons = {p.name: w for p, w in frames.unusable}
    for why, p in specials.items():
        assert why in reasons[p.name], reasons
    loop = tmp_path / "frames_loop"
    loop.symlink_to(loop)
    with pytest.raises(DirtconeError, match="the frames folder is a symbolic link loop"):
        discover_frames(loop)


def test_where_the_helper_cannot_start_the_file_is_read_here_and_nothing_is_left(
        tmp_path, monkeypatch, caplog):
    """A platform where waiting on the helper's pipe fails (``select`` on pipes raises
    OSError on Windows): the helper it started is ended, not left behind, and the file is
    read in this process, with a warning that it had no time limit."""
    import subprocess

    import numpy as np
    import xarray as xr

    import dirtcone.io

    path = tmp_path / "station.nc"
    xr.Dataset({"air_temperature": ("time", np.array([1.5, 2.5]), {"units": "degC"})},
               coords={"time": np.array(["2019-06-07T00:00", "2019-06-07T01:00"],
                                        dtype="datetime64[ns]")}).to_netcdf(path)
    started = []
    real_popen = subprocess.Popen

    def popen(*args, **kwargs):
        started.append(real_popen(*args, **kwargs))
        return started[-1]

    def no_select(self, seconds):
        raise OSError("select() on a pipe is not supported here")

    dirtcone.io._close_helper()
    monkeypatch.setattr(subprocess, "Popen", popen)
    monkeypatch.setattr(dirtcone.io._NetcdfHelper, "_wait_readable", no_select)
    with caplog.at_level("WARNING", logger="dirtcone.io"):
        assert read_station(path, format="netcdf").sizes["time"] == 2
    assert "without a time limit" in caplog.text
    assert started and all(p.poll() is not None for p in started), "a helper was left"
    assert dirtcone.io._helper is None
