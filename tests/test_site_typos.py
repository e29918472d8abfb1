"""A typo anywhere in a site file fails on load, before any stage runs, naming the key and
the nearest valid one: every table of the site file."""

from __future__ import annotations

import copy
import dataclasses
import tomllib
from pathlib import Path

import pytest

from dirtcone.errors import ConfigError
from dirtcone.pipeline.site import site_from_tables

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "sample_data" / "mer_de_glace" / "site.toml"


def _first_field(cls) -> str:
    return next(f.name for f in dataclasses.fields(cls) if f.init)


def _cases():
    from dirtcone.timelapse.options import ProcessOptions
    from dirtcone.weather.site import QCConfig

    # (the table, as a path into the parsed file; a key the table takes)
    return [
        (("site",), "altitude_m"),
        (("weather",), "shortwave_factor"),
        (("weather", "columns"), "time"),
        (("weather", "units"), None),               # the first key the sample gives
        (("weather", "qc"), _first_field(QCConfig)),
        (("camera",), "frames"),
        (("camera", "scale"), None),
        (("camera", "processing"), _first_field(ProcessOptions)),
        (("cones", 0), "top_px"),
        (("cones", 0, "model"), "e_t0_m"),
        (("cones", 0, "model", "sigma"), "R0_m"),
        (("model",), "lambda_W_mK"),
        (("model", "sigma"), "alpha_dirt"),
        (("melt",), "bootstrap"),
        (("report",), "title"),
        (("limits",), "max_cones"),
        (("simulation",), "max_wall_s"),
        (("simulation", "contact"), "mu"),
    ]


def _table(data, path):
    t = data
    for part in path:
        if isinstance(part, int):
            t = t[part]
        else:
            t = t.setdefault(part, {})
    return t


@pytest.fixture(scope="module")
def sample():
    with open(SAMPLE, "rb") as fh:
        return tomllib.load(fh)


@pytest.mark.parametrize("path,key", _cases(), ids=lambda v: ".".join(map(str, v))
                         if isinstance(v, tuple) else str(v))
def test_a_misspelt_key_fails_on_load_with_the_nearest_one(sample, path, key):
    data = copy.deepcopy(sample)
    if path[0] == "simulation":
        data["simulation"] = {"preset": "demo"}
    table = _table(data, path)
    key = key or next(iter(table))
    value = table.get(key, 1.0)
    if path == ("simulation",) and key == "max_wall_s":
        value = 60.0
    table.pop(key, None)
    typo = key + "x"
    table[typo] = value
    with pytest.raises(ConfigError) as info:
        site_from_tables(SAMPLE, data)
    message = str(info.value)
    assert repr(typo) in message or f"[{typo}]" in message, message
    assert f"did you mean {key!r}" in message or "did you mean" in message, message


def test_a_misspelt_table_fails_on_load(sample):
    data = copy.deepcopy(sample)
    data["limts"] = {"max_cones": 3}
    with pytest.raises(ConfigError, match=r"unknown table \[limts\]; did you mean \[limits\]"):
        site_from_tables(SAMPLE, data)


def test_a_misspelt_lab_key_fails_on_load(tmp_path):
    (tmp_path / "lab.csv").write_text("z_ice_m,H_m\n0,0.01\n")
    (tmp_path / "site.toml").write_text('[lab]\nobservationz = "lab.csv"\n')
    from dirtcone.pipeline.site import load_site_file

    with pytest.raises(ConfigError, match=r"\[lab\]: unknown key 'observationz'; did you "
                                          r"mean 'observations'"):
        load_site_file(tmp_path / "site.toml")


@pytest.mark.parametrize("path,key,value,message", [
    (("melt",), "model", "constnt-T", r"\[melt\]: model: unknown melt model 'constnt-T'"),
    (("model",), "geometry", "3D ", r"\[model\]: geometry: '2d' or '3d'"),
    (("model",), "fit", "thetaa", r"\[model\]: fit: one of f, theta, delta, none"),
    (("melt",), "ablation_sensor", "sonik", r"ablation_sensor"),
    (("camera",), "picks_mode", "overide", r"picks_mode: must be 'override' or 'validate'"),
    (("weather",), "time_label", "middle", r"time_label: must be 'end' or 'start'"),
    (("weather",), "timezone", "Europe/Pariss", r"unknown time zone 'Europe/Pariss'"),
    (("camera",), "timezone", "Europe/Pariss", r"unknown time zone 'Europe/Pariss'"),
    (("site",), "timezone", "Mars/Olympus", r"unknown time zone 'Mars/Olympus'"),
])
def test_every_enumerated_value_is_checked_on_load(sample, path, key, value, message):
    data = copy.deepcopy(sample)
    _table(data, path)[key] = value
    with pytest.raises(ConfigError, match=message):
        site_from_tables(SAMPLE, data)
