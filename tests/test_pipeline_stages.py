"""The run's stages as data: a stage is one function and one declaration."""

from __future__ import annotations

import json

import pytest

from dirtcone.errors import ConfigError
from dirtcone.pipeline import stages
from dirtcone.pipeline.outputs import CONES_SUMMARY, SITE_OUTPUT_FILES, Output
from dirtcone.pipeline.run import run_sites


def make_lab_site(root):
    """A lab site (no camera, no station: its run takes seconds)."""
    import numpy as np

    from dirtcone.model.cone import ConeParameters, cone_curve

    root.mkdir(parents=True, exist_ok=True)
    p = ConeParameters(geometry="3d", R0_m=0.064, e_t0_m=0.012, theta0_deg=36.0,
                       theta_deg=23.5, A=0.6, delta_m=0.0108)
    c = cone_curve(p, np.linspace(0, 0.08, 25))
    lines = ["z_ice_m,H_m"] + [f"{z},{H}" for z, H in zip(c.z_ice_m, c.H_m, strict=True)]
    (root / "lab.csv").write_text("\n".join(lines) + "\n")
    (root / "site.toml").write_text("""
[site]
name = "lab"
[lab]
observations = "lab.csv"
[model]
theta0_deg = 36.0
delta_m = 0.0108
fit = "theta"
band_samples = 0
[[cones]]
name = "pile"
[cones.model]
R0_m = 0.064
e_t0_m = 0.012
""")
    return root / "site.toml"


# ---- a newcomer's stage: this function and the declaration below, nothing else

def stage_tally(site_path: str, out: str, config: dict) -> dict:
    """The fitted theta of each cone, one line each, in tally.txt."""
    from pathlib import Path

    summary = json.loads(CONES_SUMMARY.at(out).read_text())
    lines = [f"{name} {s['fit']['value']:.3f}" for name, s in summary["cones"].items()]
    TALLY.at(out).write_text("\n".join(lines) + "\n")
    return {"n": len(lines), "fit_name": config["model"]["fit"],
            "warnings": [f"tallied {Path(site_path).name}"]}


TALLY = Output("tally.txt", "each cone's fitted value, one line each")
TALLY_STAGE = stages.Stage("tally", stage_tally, after=("lab",), tables=("model",),
                           reads=(CONES_SUMMARY,), writes=(TALLY,))


def test_adding_a_stage_is_one_function_and_one_declaration(tmp_path, monkeypatch):
    site = make_lab_site(tmp_path / "site")
    monkeypatch.setattr(stages, "STAGES", (*stages.STAGES, TALLY_STAGE))
    out = tmp_path / "out"
    result = run_sites([site], out, quiet=True)
    assert result.ok, result.failed
    order = [r.stage for r in result.results]
    # after the stage it reads; the report (after every other stage) after it
    assert order.index("lab") < order.index("tally") < order.index("report")
    theta = json.loads((out / "cones_summary.json").read_text())["cones"]["pile"]["fit"]
    assert (out / "tally.txt").read_text() == f"pile {theta['value']:.3f}\n"
    tally = next(r for r in result.results if r.stage == "tally")
    assert tally.value["fit_name"] == "theta"           # its declared table, and only it
    record = json.loads((out / "provenance.json").read_text())
    assert record["stages"]["tally[lab]"]["status"] == "done"
    assert "tallied site.toml" in next((out / "logs").glob("run-*.log")).read_text()
    # cached by its declaration: resume skips it; editing a table it reads reruns it
    again = run_sites([site], out, quiet=True, resume=True)
    assert {r.stage: r.status for r in again.results}["tally"] == "cached"
    site.write_text(site.read_text().replace("delta_m = 0.0108", "delta_m = 0.011"))
    third = run_sites([site], out, quiet=True, resume=True)
    assert {r.stage: r.status for r in third.results}["tally"] == "done"


def test_a_declared_output_is_protected_as_an_input(tmp_path, monkeypatch):
    """A stage's declared file is an output like the registry's: an input of that name in
    the output folder is refused before anything runs."""
    site = make_lab_site(tmp_path / "site")
    clash = stages.Stage("tally", stage_tally, after=("lab",), writes=(Output(
        "lab.csv", "a file the lab site reads"),))
    monkeypatch.setattr(stages, "STAGES", (*stages.STAGES, clash))
    with pytest.raises(ConfigError, match=r"lab\.csv is \[lab\] observations .* also the "
                                          r"output lab\.csv"):
        run_sites([site], tmp_path / "site", quiet=True)
    assert not (tmp_path / "site" / "provenance.json").exists()


def test_declarations_name_known_stages_and_form_no_cycle(tmp_path, monkeypatch):
    from dirtcone.pipeline.graph import site_nodes
    from dirtcone.pipeline.site import load_site_file

    site = load_site_file(make_lab_site(tmp_path / "site"))
    typo = stages.Stage("tally", stage_tally, after=("lba",))
    with pytest.raises(ValueError, match=r"runs after \['lba'\], which no stage declares"):
        site_nodes(site, (*stages.STAGES, typo))
    loop = stages.Stage("tally", stage_tally, after=("report",))
    with pytest.raises(ValueError, match="form a cycle"):
        site_nodes(site, (*stages.STAGES, loop))
    labels = [n.label for n in site_nodes(site)]
    assert labels == ["lab[lab]", "report[lab]"]


def test_the_registry_lists_every_file_a_stage_writes():
    from dirtcone.pipeline.outputs import SITE_OUTPUTS

    declared = {o for s in stages.STAGES for o in s.writes}
    assert declared <= set(SITE_OUTPUTS)
    assert "tracks.csv" in SITE_OUTPUT_FILES and "report.html" in SITE_OUTPUT_FILES
    for o in SITE_OUTPUTS:
        assert o.description, o.name
