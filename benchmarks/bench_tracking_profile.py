"""Where tracking's time goes at 4608x3456 (the speed benchmark's scene, three cones):
each PointTracker.update step (window warp, high-pass, matchTemplate, ECC, the
forward-backward ECC, getRectSubPix) and each silhouette measurement, single-threaded,
summed per frame (median over the frames of the best of ``--repeats``)."""

from __future__ import annotations

import argparse
import collections
import copy
import statistics
import sys
import time
from pathlib import Path

import cv2

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

from bench_timelapse import full_resolution_scene  # noqa: E402

from dirtcone.timelapse import track  # noqa: E402
from dirtcone.timelapse.frames import discover_frames  # noqa: E402
from dirtcone.timelapse.process import Context, ProcessOptions  # noqa: E402
from dirtcone.timelapse.site import load_timelapse_site  # noqa: E402

TIMES: collections.Counter = collections.Counter()
COUNTS: collections.Counter = collections.Counter()


def _timed(name, fn):
    def wrapper(*args, **kwargs):
        t0 = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            TIMES[name] += time.perf_counter() - t0
            COUNTS[name] += 1
    return wrapper


class _Cv2Proxy:
    """cv2 as the tracking module sees it, with the calls of interest timed."""

    TIMED = ("matchTemplate", "findTransformECC", "getRectSubPix", "GaussianBlur",
             "warpPerspective", "warpAffine", "resize", "remap")

    def __getattr__(self, name):
        attr = getattr(cv2, name)
        return _timed(f"cv2.{name}", attr) if name in self.TIMED else attr


def instrument() -> None:
    proxy = _Cv2Proxy()
    track.cv2 = proxy
    import dirtcone.timelapse.apex as apex
    import dirtcone.timelapse.stabilize as stabilize

    apex.cv2 = proxy
    stabilize_warp = stabilize.warp_window
    track.warp_window = _timed("warp_window (total)", stabilize_warp)
    track.highpass = _timed("highpass (total)", track.highpass)
    for name in ("update", "_refine", "_match", "_window_leaves_image"):
        setattr(track.PointTracker, name,
                _timed(f"PointTracker.{name}", getattr(track.PointTracker, name)))
    track.PointTracker._peak_ratio = staticmethod(
        _timed("PointTracker._peak_ratio", track.PointTracker._peak_ratio))
    for name in ("update", "_measure"):
        setattr(track.ConeTracker, name,
                _timed(f"ConeTracker.{name}", getattr(track.ConeTracker, name)))
    track.measure_silhouette = _timed("measure_silhouette", track.measure_silhouette)
    track._reduced_window = _timed("_reduced_window", track._reduced_window)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", default=str(REPO / "benchmarks" / "out" / "timelapse"))
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)
    cv2.setNumThreads(1)
    scene = full_resolution_scene(Path(args.work))
    site = load_timelapse_site(scene / "site.toml")
    frames = discover_frames(site.frames_dir, timezone=site.camera.timezone)
    ctx = Context(site, frames, ProcessOptions())
    trackers = [track.ConeTracker(c.name, ctx.reference, c.points()) for c in site.cones]
    decoded, initial = [], None
    for frame in frames.frames[1:]:
        gray, outcome = ctx.process(frame, initial)
        if outcome.registration.ok:
            initial = outcome.registration.matrix
            decoded.append((gray, initial))
    instrument()
    per_frame = collections.defaultdict(list)
    calls = {}
    for gray, matrix in decoded:
        best, best_times = float("inf"), None
        for _ in range(args.repeats):
            trial = [copy.deepcopy(t) for t in trackers]
            TIMES.clear()
            COUNTS.clear()
            t0 = time.perf_counter()
            for t in trial:
                t.update(gray, matrix)
            total = time.perf_counter() - t0
            if total < best:
                best, best_times, kept = total, dict(TIMES), trial
                calls = dict(COUNTS)
        trackers = kept
        per_frame["total"].append(1000 * best)
        for k, v in best_times.items():
            per_frame[k].append(1000 * v)
    print(f"\n== Tracking 3 cones at 4608x3456, single-threaded: {len(decoded)} frames, best "
          f"of {args.repeats} each, median over frames (ms per frame; calls per frame) ==")
    print(f"  {'total (3 ConeTracker.update)':36s} {statistics.median(per_frame['total']):7.2f}")
    for k in sorted(per_frame, key=lambda k: -statistics.median(per_frame[k])):
        if k != "total":
            print(f"  {k:36s} {statistics.median(per_frame[k]):7.2f}   x{calls.get(k, 0)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
