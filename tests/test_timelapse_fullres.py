"""One check at the paper's full resolution (4608x3456): a tilted, rolled camera frame is
registered to its reference within 0.1 px and the cone's points are found."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dirtcone.timelapse.evaluate import read_csv, stabilization_errors, static_grid, track_errors
from dirtcone.timelapse.process import run_track
from dirtcone.timelapse.site import load_timelapse_site
from dirtcone.timelapse.synthetic import SceneSpec, render_scene


@pytest.mark.slow
def test_full_resolution_frame_registered_and_tracked(tmp_path):
    spec = SceneSpec(width=4608, height=3456, n_frames=2, n_cones=1, seed=8,
                     start="2019-06-07T10:00:00", step_frame=1, daylight=True)
    site_path = render_scene(tmp_path, spec, z_ice_m=np.array([0.0, -0.004]),
                             height_m=np.array([0.20, 0.203]))
    run_track(load_timelapse_site(site_path), tmp_path / "out")
    truth = read_csv(tmp_path / "truth.csv")
    stab = read_csv(tmp_path / "out" / "stabilization.csv")
    errors = stabilization_errors(truth, stab, static_grid(4608, 3456))
    moved = truth["frame"].iloc[-1]
    assert stab.set_index("frame").loc[moved, "flag"] == "ok"
    # The step (0.25 deg pitch, 0.15 deg yaw, 0.12 deg roll) moves the frame by ~25 px.
    assert errors[moved] < 0.1
    tr = track_errors(truth, read_csv(tmp_path / "out" / "tracks.csv"))
    assert tr["n_ok"] == 2
    assert tr["H_rms_m"] < 0.002 and tr["z_rms_m"] < 0.002 and math.isfinite(tr["H_rms_m"])
