"""python -m benchmarks.indep_scenegen --seed 3 --out DIR [--tilt-deg 25 --n-cones 2 --frames 72 --size 1152x864]"""
import argparse

from . import make_scene, random_params


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m benchmarks.indep_scenegen", description=__doc__)
    ap.add_argument("--seed", type=int, required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--tilt-deg", type=float, default=None)
    ap.add_argument("--n-cones", type=int, default=None, choices=[1, 2, 3])
    ap.add_argument("--frames", type=int, default=None)
    ap.add_argument("--size", default=None, help="WxH, e.g. 1152x864")
    ap.add_argument("--check", action="store_true", help="run check.py on the result")
    a = ap.parse_args(argv)
    size = tuple(int(v) for v in a.size.lower().split("x")) if a.size else None
    p = random_params(a.seed, tilt_deg=a.tilt_deg, n_cones=a.n_cones, frames=a.frames, size=size)
    make_scene(a.out, p)
    if a.check:
        from .check import check_scene
        check_scene(a.out)


if __name__ == "__main__":
    main()
