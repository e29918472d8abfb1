"""A cone entry can be pasted between cones.toml's [[cones]] and site.toml's [cones.model]."""

from __future__ import annotations

import shutil
import tomllib
from pathlib import Path

import pytest

from dirtcone.errors import ConfigError
from dirtcone.pipeline.cone_job import load_cone_file
from dirtcone.pipeline.site import cone_curve_options, cone_parameters, load_site_file

SAMPLE = Path(__file__).resolve().parents[1] / "sample_data" / "mer_de_glace"


def _toml_table(d: dict) -> str:
    lines = []
    for k, v in d.items():
        if isinstance(v, dict):
            continue
        lines.append(f"{k} = {v!r}".replace("'", '"'))
    return "\n".join(lines)


def _site_with_cone_model(tmp_path, table: dict) -> Path:
    """The sample site with cone-2's [cones.model] (and its sigma) replaced by ``table``."""
    site = tmp_path / "site"
    shutil.copytree(SAMPLE, site)
    text = (site / "site.toml").read_text()
    data = tomllib.loads(text)
    names = [c["name"] for c in data["cones"]]
    assert "cone-2" in names
    start = text.index('name = "cone-2"')
    block = text.index("[cones.model]", start)
    end = text.find("[[cones]]", block)
    end = len(text) if end < 0 else end
    sigma = table.get("sigma", {})
    new = ("[cones.model]\n" + _toml_table(table) + "\n"
           + ("[cones.model.sigma]\n" + _toml_table(sigma) + "\n" if sigma else "") + "\n")
    (site / "site.toml").write_text(text[:block] + new + text[end:])
    return site / "site.toml"


def test_a_cones_toml_entry_pasted_into_a_site_gives_the_same_cone(tmp_path):
    data = tomllib.loads((SAMPLE / "cones.toml").read_text())
    entry = {**data["model"], **next(c for c in data["cones"] if c["name"] == "cone-2")}
    spec = next(e for e in load_cone_file(SAMPLE / "cones.toml") if e.name == "cone-2")
    site = load_site_file(_site_with_cone_model(tmp_path, entry))
    # the entry's own delta_m, alpha_ice, phi_tilde win over what a melt fit would give
    p = cone_parameters(site, "cone-2", delta_m=0.06, alpha_ice=0.4, phi_tilde=1.0)
    assert p == spec.params()
    assert cone_curve_options(site, "cone-2") == (spec.zmax_m, site.model.n_points)
    assert {**site.model.sigma, **site.cone_models["cone-2"].sigma} == dict(spec.sigma)


def test_a_site_cone_model_pasted_into_cones_toml_gives_the_same_pile(tmp_path):
    site_data = tomllib.loads((SAMPLE / "site.toml").read_text())
    table = next(c for c in site_data["cones"] if c["name"] == "cone-2")["model"]
    cones = tmp_path / "cones.toml"
    cones.write_text((SAMPLE / "cones.toml").read_text().split("[[cones]]")[0]
                     + '[[cones]]\nname = "cone-2"\n' + _toml_table(table) + "\n"
                     + ("[cones.sigma]\n" + _toml_table(table["sigma"]) + "\n"
                        if "sigma" in table else ""))
    (spec,) = load_cone_file(cones)
    site = load_site_file(SAMPLE / "site.toml")
    p_site = cone_parameters(site, "cone-2", delta_m=spec.delta_m, alpha_ice=spec.alpha_ice,
                             phi_tilde=spec.phi_tilde)
    for key in ("e_t0_m", "R0_m", "V0_m3", "theta0_deg", "theta_deg", "A", "geometry"):
        assert getattr(spec, key) == getattr(p_site, key), key


def test_a_pasted_entry_with_another_name_is_refused(tmp_path):
    data = tomllib.loads((SAMPLE / "cones.toml").read_text())
    entry = {**data["model"], **data["cones"][0]}          # cone-1 pasted into cone-2
    with pytest.raises(ConfigError, match="'cone-1' is not the cone's name 'cone-2'"):
        load_site_file(_site_with_cone_model(tmp_path, entry))
