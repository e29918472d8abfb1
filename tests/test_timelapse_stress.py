"""The tracker on small field-like scenes (timelapse/synthetic.py FieldOptions), as CI
runs them: a flat-topped pile (Table I's cone 2) sharpening into a cone at 3.1 mm/px,
plain and with every realistic switch and defect at once. The issue's targets for the
default method: >= 95 % of the good frames with H, H within 0.5 cm RMS and 0.2 cm bias,
z_ice within 1 cm, and the cone flags' precision and recall >= 0.95."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dirtcone.pipeline.scenes import field_scene
from dirtcone.timelapse.evaluate import read_csv
from dirtcone.timelapse.process import run_track
from dirtcone.timelapse.site import load_timelapse_site
from dirtcone.timelapse.synthetic import FieldOptions

N = 34
PLAIN = FieldOptions(cone_x=(0.5,), cone_base_y=(0.72,))
WORST = dataclasses.replace(PLAIN, drops=((9, 0),), fog=((12, 0.4), (20, 0.8)),
                            snow=((0, 24, 25),), occluders=((6, 0),))


def _scores(folder, tracks, cone=None):
    j = tracks.merge(read_csv(folder / "truth.csv"), on=["frame", "cone"],
                     suffixes=("", "_t"))
    if cone is not None:
        j = j[j["cone"] == cone]
    good = j["cone_flag"] == "ok"
    has_h = np.isfinite(j["H_m"])
    dh = (j["H_m"] - j["H_m_t"])[good & has_h]
    dz = (j["z_ice_m"] - j["z_ice_m_t"])[good & np.isfinite(j["z_ice_m"])]
    tp = float((~has_h & ~good).sum())
    return {"with_H": float(has_h[good].mean()), "H_rms": float(np.sqrt(np.mean(dh**2))),
            "H_bias": float(dh.mean()), "z_rms": float(np.sqrt(np.mean(dz**2))),
            "precision": tp / max(1.0, float((~has_h).sum())),
            "recall": tp / max(1.0, float((~good).sum())), "n_bad": int((~good).sum())}


#: Two piles, the second farther away (0.6 x the scale: its own px_per_m in the site).
TWO = dataclasses.replace(PLAIN, cone_x=(0.27, 0.74), cone_base_y=(0.72, 0.62),
                          cone_scales=(1.0, 0.6))


def test_two_cones_at_two_distances(tmp_path):
    """The near pile (3.1 mm/px) meets the targets; the far one (5.2 mm/px, beyond the
    targets' ~3 mm/px) meets them scaled by its pixel size, with its own px_per_m."""
    site_file = field_scene(tmp_path / "two", n_frames=N, field=TWO)
    tracks = read_csv(run_track(load_timelapse_site(site_file), tmp_path / "out")["tracks"])
    for cone, factor in (("cone-1", 1.0), ("cone-2", 1 / 0.6)):
        s = _scores(tmp_path / "two", tracks, cone)
        assert s["with_H"] >= 0.95, (cone, s)
        assert s["H_rms"] <= 0.005 * factor and abs(s["H_bias"]) <= 0.002 * factor, (cone, s)
        assert s["z_rms"] <= 0.01 * factor, (cone, s)


@pytest.mark.parametrize("name, field, bad", [
    ("plain", PLAIN, ()),
    ("worst", WORST, ((15, "blurred"),)),
])
def test_field_scene_meets_the_targets(tmp_path, name, field, bad):
    site_file = field_scene(tmp_path / name, n_frames=N, field=field, bad_frames=bad)
    tracks = read_csv(run_track(load_timelapse_site(site_file), tmp_path / "out")["tracks"])
    s = _scores(tmp_path / name, tracks)
    assert s["with_H"] >= 0.95, s
    assert s["H_rms"] <= 0.005 and abs(s["H_bias"]) <= 0.002, s
    assert s["z_rms"] <= 0.01, s
    if s["n_bad"]:
        assert s["recall"] >= 0.95 and s["precision"] >= 0.95, s
