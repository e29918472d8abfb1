"""`dirtcone cone` honours its contract (CSV columns, summary keys, figure, errors)."""

from __future__ import annotations

import csv
import json

import pytest

from dirtcone.cli import main

SUMMARY_KEYS = {"h1_m", "z1_m", "vt0_over_vice", "e_t_inf_m", "H_inf_m", "z95_m", "outcome",
                "note"}


def _read_csv(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_lab_cone_from_options(tmp_path):
    out, summ, png = tmp_path / "c.csv", tmp_path / "c.json", tmp_path / "c.png"
    rc = main(["cone", "--geometry", "2d", "--R0", "0.055", "--e0", "0.01", "--theta0", "36",
               "--theta", "23.5", "--A", "0.6", "--delta", "0.0108", "--out", str(out),
               "--summary", str(summ), "--plot", str(png), "--zmax", "0.3"])
    assert rc == 0
    rows = _read_csv(out)
    assert list(rows[0]) == ["z_ice_m", "h_m", "e_t_m", "H_m", "regime"]
    assert float(rows[0]["H_m"]) == pytest.approx(0.01) and rows[0]["regime"] == "transition"
    assert float(rows[-1]["z_ice_m"]) == pytest.approx(0.3)
    assert {r["regime"] for r in rows} <= {"transition", "cone", "steady"}
    doc = json.loads(summ.read_text())
    assert SUMMARY_KEYS <= set(doc) and doc["outcome"] == "grows"
    assert doc["provenance"]["software"] == "dirtcone"
    assert png.stat().st_size > 10_000
    for r in rows:                      # H = h + e_t in the written numbers too
        assert float(r["H_m"]) == pytest.approx(float(r["h_m"]) + float(r["e_t_m"]), abs=1e-9)


def test_no_steady_state_gives_nulls(tmp_path):
    summ = tmp_path / "s.json"
    rc = main(["cone", "--geometry", "3d", "--R0", "0.26", "--e0", "0.1", "--theta0", "55",
               "--theta", "49", "--A", "0.6", "--delta", "0.05", "--alpha-ice", "0.2",
               "--alpha-dirt", "0.9", "--phi-tilde", "5", "--out", str(tmp_path / "o.csv"),
               "--summary", str(summ)])
    assert rc == 0
    doc = json.loads(summ.read_text())
    assert doc["e_t_inf_m"] is None and doc["H_inf_m"] is None and doc["z95_m"] is None
    assert doc["outcome"] == "grows" and "no steady state" in doc["note"]


def test_no_cone_and_shrinks_outcomes(tmp_path):
    summ = tmp_path / "s.json"
    main(["cone", "--geometry", "3d", "--R0", "0.26", "--e0", "0.002", "--theta0", "55",
          "--theta", "49", "--A", "0.6", "--delta", "0.05", "--alpha-ice", "0.32",
          "--alpha-dirt", "0.05", "--phi-tilde", "2.4", "--out", str(tmp_path / "o.csv"),
          "--summary", str(summ)])
    doc = json.loads(summ.read_text())
    assert doc["outcome"] == "no-cone" and doc["z1_m"] is None and doc["note"]
    assert {r["regime"] for r in _read_csv(tmp_path / "o.csv")} == {"no-cone"}
    main(["cone", "--geometry", "2d", "--R0", "0.2", "--e0", "0.001", "--theta0", "36",
          "--theta", "23.5", "--A", "0.6", "--delta", "0.0108",
          "--out", str(tmp_path / "o.csv"), "--summary", str(summ)])
    assert json.loads(summ.read_text())["outcome"] == "shrinks"


def test_params_file_with_several_cones_and_override(tmp_path, repo_dir):
    src = repo_dir / "sample_data" / "mer_de_glace" / "cones.toml"
    out, summ = tmp_path / "c.csv", tmp_path / "c.json"
    assert main(["cone", "--params", str(src), "--out", str(out), "--summary", str(summ)]) == 0
    rows = _read_csv(out)
    assert list(rows[0])[:6] == ["z_ice_m", "h_m", "e_t_m", "H_m", "regime", "cone"]
    assert {r["cone"] for r in rows} == {"cone-1", "cone-2", "cone-3"}
    doc = json.loads(summ.read_text())
    assert set(doc["cones"]) == {"cone-1", "cone-2", "cone-3"}
    assert all(SUMMARY_KEYS <= set(v) for v in doc["cones"].values())
    assert doc["provenance"]["inputs_sha256"]
    # one cone, with an override: the contract's exact columns
    assert main(["cone", "--params", str(src), "--cone", "cone-2", "--f", "1.0",
                 "--out", str(out), "--summary", str(summ)]) == 0
    doc = json.loads(summ.read_text())
    assert doc["name"] == "cone-2" and doc["params"]["f"] == 1.0


def test_bad_input_is_one_clear_line(tmp_path, capsys):
    bad = tmp_path / "p.toml"
    bad.write_text('[cone]\ngeometry = "3d"\ne_t0 = 0.1\n')
    rc = main(["cone", "--params", str(bad), "--out", str(tmp_path / "x.csv")])
    err = capsys.readouterr().err
    assert rc == 2 and "unknown key 'e_t0'" in err and "did you mean 'e_t0_m'" in err
    assert not (tmp_path / "x.csv").exists()
    rc = main(["cone", "--geometry", "3d", "--R0", "0.01", "--e0", "0.1", "--theta0", "55",
               "--theta", "49", "--A", "0.6", "--delta", "0.05", "--out",
               str(tmp_path / "x.csv")])
    err = capsys.readouterr().err
    assert rc == 2 and "too small for a trapezoidal pile" in err
    rc = main(["cone", "--geometry", "3d", "--R0", "0.3", "--e0", "0.1", "--theta0", "55",
               "--theta", "90", "--A", "0.6", "--delta", "0.05", "--out",
               str(tmp_path / "x.csv")])
    assert rc == 2 and "--theta: the cone angle" in capsys.readouterr().err
    assert not (tmp_path / "x.csv").exists()
    rc = main(["cone", "--geometry", "3d", "--R0", "0.3", "--e0", "0.1", "--theta0", "55",
               "--A", "0.6", "--delta", "0.05", "--out", str(tmp_path / "x.csv")])
    assert rc == 2 and "missing required option --theta" in capsys.readouterr().err


@pytest.mark.parametrize("bad", ["plot.xyz", "folder", "nowhere"])
def test_outputs_are_written_as_a_set_or_not_at_all(tmp_path, capsys, bad):
    (tmp_path / "folder").mkdir()
    (tmp_path / "nowhere").write_text("a file, not a folder")
    args = {"plot.xyz": ["--plot", str(tmp_path / "plot.xyz")],
            "folder": ["--plot", str(tmp_path / "folder")],
            "nowhere": ["--plot", str(tmp_path / "nowhere" / "p.png")]}[bad]
    rc = main(["cone", "--geometry", "3d", "--R0", "0.3", "--e0", "0.1", "--theta0", "55",
               "--theta", "45", "--A", "0.6", "--delta", "0.05", "--out",
               str(tmp_path / "c.csv"), "--summary", str(tmp_path / "c.json"), *args])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "c.csv").exists() and not (tmp_path / "c.json").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["folder", "nowhere"]


def test_n_points_is_capped(tmp_path, capsys):
    rc = main(["cone", "--geometry", "3d", "--R0", "0.3", "--e0", "0.1", "--theta0", "55",
               "--theta", "45", "--A", "0.6", "--delta", "0.05", "--n-points", "100000000",
               "--out", str(tmp_path / "c.csv")])
    assert rc == 2 and "--n-points: must lie between 2 and" in capsys.readouterr().err


def test_fit_cone_recovers_theta_from_a_lab_series(tmp_path):
    import numpy as np

    from dirtcone.model.cone import ConeParameters, cone_curve

    p = ConeParameters(geometry="2d", R0_m=0.055, e_t0_m=0.01, theta0_deg=36.0,
                       theta_deg=23.5, A=0.6, delta_m=0.0108)
    c = cone_curve(p, np.linspace(0, 0.15, 30))
    rng = np.random.default_rng(0)
    obs = tmp_path / "obs.csv"
    with open(obs, "w") as fh:
        fh.write("# lab run\nz_ice_m,H_m,h_m,e_t_m\n")
        for z, H, h, e in zip(c.z_ice_m, c.H_m, c.h_m, c.e_t_m, strict=True):
            fh.write(f"{z},{H + rng.normal(0, 3e-4)},{h},{e + rng.normal(0, 1e-4)}\n")
    out = tmp_path / "fit.json"
    rc = main(["fit-cone", "--obs", str(obs), "--fit", "theta", "--geometry", "2d",
               "--R0", "0.055", "--e0", "0.01", "--theta0", "36", "--theta", "30", "--A",
               "0.6", "--delta", "0.0108", "--out", str(out), "--plot",
               str(tmp_path / "fit.png")])
    assert rc == 0
    doc = json.loads(out.read_text())
    assert abs(doc["fit"]["value"] - 23.5) < 3 * doc["fit"]["stderr"] + 0.05
    assert doc["cone"]["outcome"] == "grows" and (tmp_path / "fit.png").exists()


def test_fit_cone_bad_observations_name_file_line_and_column(tmp_path, capsys):
    obs = tmp_path / "obs.csv"
    obs.write_text("z_ice_m,H_m\n0.0,0.01\n0.1,oops\n")
    rc = main(["fit-cone", "--obs", str(obs), "--fit", "f", "--geometry", "3d", "--R0", "0.26",
               "--e0", "0.1", "--theta0", "55", "--theta", "49", "--A", "0.6", "--delta",
               "0.05", "--out", str(tmp_path / "f.json")])
    err = capsys.readouterr().err
    assert rc == 2 and "obs.csv, line 3, column 'H_m'" in err and "'oops'" in err
    obs.write_text("z,H\n0,1\n")
    rc = main(["fit-cone", "--obs", str(obs), "--fit", "f", "--geometry", "3d", "--R0", "0.26",
               "--e0", "0.1", "--theta0", "55", "--theta", "49", "--A", "0.6", "--delta",
               "0.05", "--out", str(tmp_path / "f.json")])
    assert rc == 2 and "missing column 'z_ice_m'" in capsys.readouterr().err
    assert not (tmp_path / "f.json").exists()
