"""Wall time of `dirtcone run` over N sites: serial, --workers 2, and a Dask LocalCluster.

Each site is a copy of the bundled sample site (sample_data/mer_de_glace) keeping every
K-th frame (so the 12 days stay covered), under its own name. Prints one line per
scheduler with the speed-up over serial, the time of a resumed run with nothing to do,
and one site alone serial and with --workers 2 (a site's track and weather, and its cones,
are separate tasks). Also prints the machine's load average before and after.

    python benchmarks/bench_pipeline.py [--sites 4] [--every 8]
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import tempfile
import time
from pathlib import Path

from dirtcone.pipeline.run import run_sites

SAMPLE = Path(__file__).resolve().parents[1] / "sample_data" / "mer_de_glace"


def copy_site(dest: Path, name: str, every: int) -> Path:
    shutil.copytree(SAMPLE, dest, ignore=shutil.ignore_patterns("frames"))
    (dest / "frames").mkdir()
    text = (SAMPLE / "site.toml").read_text()
    ref = re.search(r'reference_frame\s*=\s*"([^"]+)"', text)
    frames = sorted((SAMPLE / "frames").iterdir())
    keep = set(frames[::every]) | ({SAMPLE / "frames" / ref.group(1)} if ref else set())
    for p in keep:
        shutil.copy(p, dest / "frames" / p.name)
    text = re.sub(r'(\[site\][^\[]*?name\s*=\s*)"[^"]*"', rf'\1"{name}"', text, count=1)
    (dest / "site.toml").write_text(text)
    return dest / "site.toml"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sites", type=int, default=4)
    ap.add_argument("--every", type=int, default=8, help="keep every K-th frame")
    args = ap.parse_args(argv)
    load0 = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        sites = [copy_site(tmp / f"s{i}", f"site-{i}", args.every) for i in range(args.sites)]
        n_frames = len(list((tmp / "s0" / "frames").iterdir()))
        times = {}

        def timed(label, **kw):
            t0 = time.perf_counter()
            r = run_sites(sites, tmp / kw.pop("out"), quiet=True, **kw)
            times[label] = time.perf_counter() - t0
            assert r.ok, r.failed

        timed("serial", out="serial")
        timed("--workers 2", out="workers2", workers=2)
        from dask.distributed import LocalCluster

        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                          dashboard_address=None) as cluster:
            timed("Dask LocalCluster (2 workers)", out="dask",
                  scheduler=cluster.scheduler_address)
        timed("serial, --resume (all current)", out="serial", resume=True)
        one = {}
        for label, kw in (("1 site, serial", {}), ("1 site, --workers 2", {"workers": 2})):
            t0 = time.perf_counter()
            r = run_sites(sites[:1], tmp / label.replace(" ", "_").replace(",", ""),
                          quiet=True, **kw)
            one[label] = time.perf_counter() - t0
            assert r.ok, r.failed
    print(f"{os.cpu_count()} CPUs; load average before {load0}, after "
          f"{', '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"{args.sites} sites x {n_frames} frames (every {args.every}th frame of the sample "
          f"site)")
    for k, v in times.items():
        print(f"  {k:32s} {v:7.2f} s   speed-up {times['serial'] / v:4.2f}x")
    for k, v in one.items():
        print(f"  {k:32s} {v:7.2f} s   speed-up {one['1 site, serial'] / v:4.2f}x")


if __name__ == "__main__":
    main()
