"""netCDF-C/HDF5 is not thread-safe: dirtcone's netCDF writes and reads from several threads
of one process (a Dask worker with several threads) must not crash or corrupt each other.
Without dirtcone.io.NETCDF_LOCK this script crashes the interpreter (segmentation fault)
or fails with "NetCDF: Can't open HDF5 attribute"; it runs in a subprocess so that a crash
is a clean test failure."""

from __future__ import annotations

import subprocess
import sys

SCRIPT = r"""
import os, sys, tempfile
from concurrent.futures import ThreadPoolExecutor
import numpy as np, pandas as pd, xarray as xr
from dirtcone.weather.readers import read_netcdf
from dirtcone.weather.station import to_netcdf

folder = tempfile.mkdtemp()
t = pd.date_range("2019-06-07", periods=5000, freq="10min")
ds = xr.Dataset({"air_temperature": ("time", 5 + np.random.default_rng(0).random(t.size)),
                 "wind_speed": ("time", np.random.default_rng(1).random(t.size))},
                coords={"time": t})
for v, sn, u in (("air_temperature", "air_temperature", "degC"),
                 ("wind_speed", "wind_speed", "m s-1")):
    ds[v].attrs.update(standard_name=sn, units=u)
ds.attrs.update({f"note{i}": "x" * 80 for i in range(20)})

def write_then_read(k):
    path = os.path.join(folder, f"s{k}.nc")
    to_netcdf(ds, path, record={"k": k})
    back = read_netcdf(path)
    assert back.sizes["time"] == t.size, back
    return k

with ThreadPoolExecutor(4) as ex:
    done = sorted(f.result() for f in [ex.submit(write_then_read, k) for k in range(80)])
assert done == list(range(80))
print("ok")
"""


def test_netcdf_io_from_several_threads():
    proc = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr[-2000:]
