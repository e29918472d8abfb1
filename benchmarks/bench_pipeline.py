"""Wall time of `dirtcone run` over N sites: serial, --workers 2, and a Dask LocalCluster.

Each site is the small demo field site of tests/test_pipeline_run.py (demo frames, the demo
station, two cones). Prints one line per scheduler and the speed-up over serial.

    python benchmarks/bench_pipeline.py [--sites 4] [--frames 14]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from test_pipeline_run import make_field_site

from dirtcone.pipeline.run import run_sites


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sites", type=int, default=4)
    ap.add_argument("--frames", type=int, default=14)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        sites = [make_field_site(tmp / f"s{i}", name=f"site-{i}", n_frames=args.frames)
                 for i in range(args.sites)]
        times = {}
        t0 = time.perf_counter()
        r = run_sites(sites, tmp / "serial", quiet=True)
        times["serial"] = time.perf_counter() - t0
        assert r.ok, r.failed
        t0 = time.perf_counter()
        r = run_sites(sites, tmp / "workers2", workers=2, quiet=True)
        times["--workers 2"] = time.perf_counter() - t0
        assert r.ok, r.failed
        from dask.distributed import LocalCluster

        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                          dashboard_address=None) as cluster:
            t0 = time.perf_counter()
            r = run_sites(sites, tmp / "dask", scheduler=cluster.scheduler_address,
                          quiet=True)
            times["Dask LocalCluster (2 workers)"] = time.perf_counter() - t0
        assert r.ok, r.failed
        t0 = time.perf_counter()
        r = run_sites(sites, tmp / "serial", quiet=True, resume=True)
        times["serial, --resume (all current)"] = time.perf_counter() - t0
    print(f"{args.sites} sites x {args.frames} frames, on {len(sites)} site files")
    for k, v in times.items():
        print(f"  {k:32s} {v:7.2f} s   speed-up {times['serial'] / v:4.2f}x")


if __name__ == "__main__":
    main()
