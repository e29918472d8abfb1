"""The tracker on small field-like scenes (timelapse/synthetic.py FieldOptions), as CI
runs them: a flat-topped pile (Table I's cone 2) sharpening into a cone at 3.1 mm/px,
plain and with every realistic switch and defect at once. The issue's targets for the
default method: >= 95 % of the good frames with H, H within 0.5 cm RMS and 0.2 cm bias,
z_ice within 1 cm, and the cone flags' precision and recall >= 0.95."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dirtcone.commands.synth_scene import field_scene
from dirtcone.timelapse.evaluate import read_csv
from dirtcone.timelapse.process import run_track
from dirtcone.timelapse.site import load_timelapse_site
from dirtcone.timelapse.synthetic import FieldOptions

N = 34
PLAIN = FieldOptions(cone_x=(0.5,), cone_base_y=(0.72,))
WORST = dataclasses.replace(PLAIN, drops=((9, 0),), fog=((12, 0.4), (20, 0.8)),
                            snow=((0, 24, 25),), occluders=((6, 0),))


def _scores(folder, tracks):
    j = tracks.merge(read_csv(folder / "truth.csv"), on=["frame", "cone"],
                     suffixes=("", "_t"))
    good = j["cone_flag"] == "ok"
    has_h = np.isfinite(j["H_m"])
    dh = (j["H_m"] - j["H_m_t"])[good & has_h]
    dz = (j["z_ice_m"] - j["z_ice_m_t"])[good & np.isfinite(j["z_ice_m"])]
    tp = float((~has_h & ~good).sum())
    return {"with_H": float(has_h[good].mean()), "H_rms": float(np.sqrt(np.mean(dh**2))),
            "H_bias": float(dh.mean()), "z_rms": float(np.sqrt(np.mean(dz**2))),
            "precision": tp / max(1.0, float((~has_h).sum())),
            "recall": tp / max(1.0, float((~good).sum())), "n_bad": int((~good).sum())}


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
