"""One series, one answer (issue #23): ``dirtcone ablation tracks.csv`` writes what
``fit-melt --ablation tracks.csv`` fits (the per-frame weights included), with one sign
convention in its help, its header and its printed line."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pandas as pd
import pytest

from dirtcone.cli import main


@pytest.fixture()
def demo_tracks(tmp_path, repo_dir):
    """The demo site and a tracks.csv of two cones whose mean is the demo's z_ice, with
    per-row sigmas that differ from frame to frame (so the weights matter)."""
    src = repo_dir / "sample_data" / "aws_demo"
    dst = tmp_path / "aws_demo"
    shutil.copytree(src, dst)
    ab = pd.read_csv(dst / "ablation.csv", comment="#")
    rng = np.random.default_rng(3)
    rows = ["# z_ice_m: bare-ice lowering since the reference frame [m], positive down",
            "time,frame,cone,H_m,z_ice_m,H_sigma_m,z_ice_sigma_m"]
    for i, (t, z) in enumerate(zip(ab["time"], ab["z_ice_m"], strict=True)):
        d = float(rng.normal(0, 0.002))
        s1, s2 = rng.choice([0.002, 0.003, 0.012], 2)
        rows.append(f"{t},IMG_{i:04d}.jpg,a,0.1,{float(z + d)!r},0.001,{s1}")
        rows.append(f"{t},IMG_{i:04d}.jpg,b,0.1,{float(z - d)!r},0.001,{s2}")
    tracks = tmp_path / "tracks.csv"
    tracks.write_text("\n".join(rows) + "\n")
    return dst, tracks


def test_ablation_file_gives_the_fit_of_tracks_csv(demo_tracks, tmp_path, capsys):
    demo, tracks = demo_tracks
    abl = tmp_path / "ablation.csv"
    assert main(["ablation", str(tracks), "--out", str(abl)]) == 0
    said = capsys.readouterr().out
    header = abl.read_text()
    assert "positive downward" in header and "z_ice_sigma_m" in header
    frame = pd.read_csv(abl, comment="#")
    lowered_cm = (frame["z_ice_m"].iloc[-1] - frame["z_ice_m"].iloc[0]) * 100
    assert lowered_cm > 0                     # the ice lowered: z_ice rose
    assert f"z_ice (lowering, positive downward) {lowered_cm:+.1f} cm" in said
    fits = {}
    for name, source in (("tracks", tracks), ("file", abl)):
        out = tmp_path / f"fit_{name}.json"
        assert main(["fit-melt", str(demo / "site.toml"), "--ablation", str(source),
                     "--model", "time-T", "--bootstrap", "0", "--out", str(out), "-q"]) == 0
        fits[name] = json.loads(out.read_text())
    a, b = fits["tracks"], fits["file"]
    assert a["weights"] == b["weights"] != "uniform"
    for k in a["params"]:
        assert b["params"][k]["value"] == pytest.approx(a["params"][k]["value"], rel=1e-9)
        assert b["params"][k]["stderr"] == pytest.approx(a["params"][k]["stderr"], rel=1e-6)
    assert b["rmse_m"] == pytest.approx(a["rmse_m"], rel=1e-9)


def test_ablation_help_says_positive_downward(capsys):
    assert main(["ablation", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "positive downward" in text and "up positive" not in text


def test_an_ablation_sigma_that_is_not_positive_names_line_and_column(tmp_path):
    from dirtcone.errors import InputDataError
    from dirtcone.weather.ablation import read_ablation

    lines = ["time,z_ice_m,z_ice_sigma_m"] + [
        f"2019-06-07T{h:02d}:00:00Z,{0.01 * h},0.003" for h in range(4, 10)]
    lines[3] = lines[3].rsplit(",", 1)[0] + ",0"
    path = tmp_path / "obs.csv"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputDataError, match="z_ice_sigma_m") as err:
        read_ablation(path)
    assert "line 4" in str(err.value)
