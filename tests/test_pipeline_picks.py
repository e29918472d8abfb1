"""Manual picks named in the site file (``[camera] picks``) reach `dirtcone run`."""

from __future__ import annotations

import pandas as pd
import pytest
from test_pipeline_run import make_field_site

from dirtcone.errors import InputNotFoundError
from dirtcone.pipeline.run import run_sites


def _tracks(out):
    return pd.read_csv(out / "tracks.csv", comment="#")


def test_site_file_picks_override_the_tracker_and_a_change_reruns_it(tmp_path):
    site = make_field_site(tmp_path / "s", n_frames=8)
    first = run_sites([site], tmp_path / "out", quiet=True)
    assert first.ok
    tracked = _tracks(tmp_path / "out")
    row = tracked[(tracked.cone == "cone-1") & tracked.H_m.notna()].iloc[-1]
    frame = row.frame
    # one pick, 3 px above the tracked top (in the frame's own pixels, from the export)
    export = pd.read_csv(tmp_path / "out" / "picks_export.csv", comment="#")
    top = export[(export.frame == frame) & (export.cone == "cone-1") &
                 (export.point == "top")].iloc[0]
    (tmp_path / "s" / "picks.csv").write_text(
        f"frame,cone,point,x_px,y_px\n{frame},cone-1,top,{top.x_px},{top.y_px - 3.0}\n")
    site.write_text(site.read_text().replace("[camera]\n", '[camera]\npicks = "picks.csv"\n', 1))
    again = run_sites([site], tmp_path / "out", resume=True, quiet=True)
    status = {r.stage: r.status for r in again.results}
    assert status["track"] == "done"              # the picks are an input of the stage
    picked = _tracks(tmp_path / "out")
    new = picked[(picked.frame == frame) & (picked.cone == "cone-1")].iloc[0]
    assert "manual" in new.flag
    px_per_m = (0.5 * (row.left_y_px + row.right_y_px) - row.top_y_px) / row.H_m
    # the frame is nearly the reference's pose: 3 px in its pixels are ~3 px there
    assert new.H_m == pytest.approx(row.H_m + 3.0 / px_per_m, abs=0.3 / px_per_m)


def test_a_missing_picks_file_is_named(tmp_path):
    site = make_field_site(tmp_path / "s", n_frames=4)
    site.write_text(site.read_text().replace("[camera]\n", '[camera]\npicks = "nope.csv"\n', 1))
    # checked when the site file is read, before any stage runs
    with pytest.raises(InputNotFoundError, match=r"\[camera\] picks not found: .*nope\.csv"):
        run_sites([site], tmp_path / "out", quiet=True)
    assert not (tmp_path / "out").exists()
