"""Independent test-scene generator for the time-lapse dirt-cone tracker.

Shares no code with dirtcone.  Usage::

    from benchmarks.indep_scenegen import make_scene, random_params
    params = random_params(seed)              # dict of every random choice
    make_scene(out_dir, params)               # frames/, site.toml, truth.csv, params.json

See README.md in this folder for what is randomised and the model equations used.
"""
from .params import random_params
from .scene import make_scene

__all__ = ["make_scene", "random_params"]
