"""Manual picks files: round trip of the exported form, and errors that name the line."""

from __future__ import annotations

import csv
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dirtcone.errors import InputDataError
from dirtcone.timelapse.picks import PICK_COLUMNS, read_picks, write_picks_rows

coordinate = st.one_of(st.floats(-1e4, 1e4, allow_nan=False), st.just(math.nan))


@settings(max_examples=30, deadline=None)
@given(points=st.lists(st.tuples(coordinate, coordinate), min_size=3, max_size=3))
def test_exported_picks_read_back(tmp_path_factory, points):
    path = tmp_path_factory.mktemp("picks") / "picks.csv"
    named = dict(zip(("top", "left_base", "right_base"), points, strict=True))
    with open(path, "w", newline="") as fh:
        fh.write("# provenance line\n")
        writer = csv.writer(fh)
        writer.writerow(PICK_COLUMNS)
        write_picks_rows(writer, "IMG_1.jpg", "cone-1", named)
    picks = read_picks(path, cones=("cone-1",))
    for name, (x, y) in named.items():
        key = ("IMG_1.jpg", "cone-1", name)
        if math.isnan(x) or math.isnan(y):
            assert key not in picks  # left empty for a person to pick
        else:
            assert picks[key] == pytest.approx((x, y), abs=6e-4)


@pytest.mark.parametrize(("text", "message"), [
    ("frame,cone,x_px,y_px\n", "missing column.*point"),
    ("frame,cone,point,x_px,y_px\na.jpg,cone-1,summit,1,2\n", r"line 2.*unknown point 'summit'"),
    ("frame,cone,point,x_px,y_px\na.jpg,cone-9,top,1,2\n", r"line 2.*unknown cone 'cone-9'"),
    ("frame,cone,point,x_px,y_px\na.jpg,cone-1,top,1,2\na.jpg,cone-1,top,x,2\n",
     r"line 3.*not a number"),
])
def test_bad_picks_name_the_line(tmp_path, text, message):
    path = tmp_path / "picks.csv"
    path.write_text(text)
    with pytest.raises(InputDataError, match=message):
        read_picks(path, cones=("cone-1",))


def test_track_refuses_to_overwrite_the_picks_it_reads(tmp_path, capsys):
    import shutil
    from pathlib import Path

    from dirtcone.cli import main

    demo = Path(__file__).resolve().parents[1] / "sample_data" / "timelapse_demo"
    shutil.copytree(demo, tmp_path / "site")
    out = tmp_path / "site" / "out"
    out.mkdir()
    picks = out / "picks_export.csv"
    picks.write_text("frame,cone,point,x_px,y_px\n")
    rc = main(["track", str(tmp_path / "site" / "site.toml"), "--out", str(out),
               "--picks", str(picks)])
    assert rc == 2 and "is the picks_export.csv this run writes" in capsys.readouterr().err
    assert picks.read_text() == "frame,cone,point,x_px,y_px\n"
