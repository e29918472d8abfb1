"""Manual picks named in the site file (``[camera] picks``) reach `dirtcone run`.

That a pick overrides the tracker and a change of the picks reruns the track stage is
tested on a copy of the field run in ``test_pipeline_run.py`` (no first run of its own)."""

from __future__ import annotations

import pytest
from test_pipeline_run import make_field_site

from dirtcone.errors import InputNotFoundError
from dirtcone.pipeline.run import run_sites


def test_a_missing_picks_file_is_named(tmp_path):
    site = make_field_site(tmp_path / "s", n_frames=4)
    site.write_text(site.read_text().replace("[camera]\n", '[camera]\npicks = "nope.csv"\n', 1))
    # checked when the site file is read, before any stage runs
    with pytest.raises(InputNotFoundError, match=r"\[camera\] picks not found: .*nope\.csv"):
        run_sites([site], tmp_path / "out", quiet=True)
    assert not (tmp_path / "out").exists()
