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


def _fuzz(fmt: str, n: int):
    @seed(16)
    @settings(max_examples=n, deadline=None, database=None,
              suppress_health_check=list(HealthCheck))
    @given(kind=st.sampled_from(KINDS), case=st.integers(0, 2**63))
    def run(seeds, tmp_path, kind, case):
        payload = mutate(seeds[fmt], kind, random.Random(case))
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


#: netCDF is left out for now: with this seed, after some earlier cases in the same
#: process, one case never returns from netCDF4.Dataset (netCDF-C/HDF5 spinning in C, found
#: 2026-12-18; the same file opened in a fresh process fails in 50 ms with a clear error).
#: A hang cannot be a test that runs in CI; issue #16 stays open until the reader is guarded
#: (docs/reliability.md, "known hang").
NETCDF_HANG = ("netCDF-C can spin forever inside netCDF4.Dataset on a fuzzed file after "
               "earlier fuzzed opens in the same process (issue #16, docs/reliability.md)")
FORMATS = ["toa5", "csv", pytest.param("netcdf", marks=pytest.mark.skip(reason=NETCDF_HANG)),
           "frame"]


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


@pytest.mark.shared
@pytest.mark.parametrize("fmt", FORMATS)
def test_fuzzed_inputs_never_crash_a_reader(seeds, case_dir, fmt):
    _fuzz(fmt, 60)(seeds, case_dir)


@pytest.mark.slow
@pytest.mark.shared
@pytest.mark.parametrize("fmt", FORMATS)
def test_many_fuzzed_inputs_never_crash_a_reader(seeds, case_dir, fmt):
    """The issue's 10,000 cases per reader (``DIRTCONE_FUZZ_CASES`` to change it; the
    time: docs/reliability.md)."""
    _fuzz(fmt, int(os.environ.get("DIRTCONE_FUZZ_CASES", "10000")))(seeds, case_dir)


# ----------------------------------------------------------------------------- special files

def test_a_toa5_field_over_128_kB_is_read(tmp_path, shared_dir):
    lines = (shared_dir / HEF).read_bytes().splitlines(keepends=True)[:20]
    lines[0] = lines[0].replace(b'"cr3000_HefStation"', b'"' + b"S" * 200_000 + b'"')
    (tmp_path / "s.dat").write_bytes(b"".join(lines))
    ds = read_station(tmp_path / "s.dat", format="toa5", columns=COLUMNS, units={})
    assert ds.sizes["time"] == 16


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
