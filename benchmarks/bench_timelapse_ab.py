"""A/B of the per-frame speed at 4608x3456: the old time-lapse defaults (tracking
templates up to 65x65) against the current ones, run alternately in one process
(``bench_timelapse.speed`` each; the shared machine's load moves both alike).

    python benchmarks/bench_timelapse_ab.py [--rounds 2] [--repeats 3]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_timelapse as bt

from dirtcone.timelapse.process import ProcessOptions
from dirtcone.timelapse.track import TrackingOptions


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", default=str(bt.REPO / "benchmarks" / "out" / "timelapse"))
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    scene = bt.full_resolution_scene(Path(args.work))
    old = ProcessOptions(tracking=TrackingOptions(max_template_half_px=32))
    rows = []
    for k in range(args.rounds):
        for label, opts in (("old (templates <= 65x65)", old), ("new", ProcessOptions())):
            print(f"\n##### round {k + 1}: {label}")
            m = bt.speed(scene, args.repeats, opts)
            rows.append((k + 1, label, m))
    print("\n== A/B summary (median over frames, ms) ==")
    print(f"{'round':5s} {'setting':26s} {'grey dec':>8s} {'strict':>7s} {'process':>8s} "
          f"{'track':>6s} {'work':>6s} {'/grey':>6s} {'/strict':>7s}")
    for k, label, m in rows:
        print(f"{k:5d} {label:26s} {m['decode_grey_ms']:8.1f} {m['decode_strict_ms']:7.1f} "
              f"{m['decode_checks_stabilise_ms']:8.1f} {m['track_3_cones_ms']:6.1f} "
              f"{m['work_ms']:6.1f} {m['ratio_to_grey_decode']:6.2f} "
              f"{m['ratio_to_strict_decode']:7.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
