"""Every value's domain is checked on load (issue 16 items 4 and 6): finite, sign,
integer-ness, plausibility, upper bounds where the work grows with the value; a frame far
outside the sequence's times is left out; a site's station log is read before its frames
are tracked."""

from __future__ import annotations

import re
import shutil
import tomllib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_pipeline_run import make_field_site

from dirtcone.cli import main
from dirtcone.errors import ConfigError, DirtconeError
from dirtcone.pipeline.melt_window import ablation_from_tracks
from dirtcone.pipeline.run import run_sites
from dirtcone.pipeline.site import load_site_file, site_from_tables
from dirtcone.weather.ablation import time_outliers


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    return make_field_site(tmp_path_factory.mktemp("domain") / "site", n_frames=3)


def _tables(base):
    with open(base, "rb") as fh:
        return tomllib.load(fh)


def _load(base, edit):
    data = _tables(base)
    edit(data)
    return site_from_tables(base, data)


def _set(table, key, value):
    def edit(data):
        t = data
        for part in table:
            t = t[part] if isinstance(t, list) else t.setdefault(part, {})
        t[key] = value
    return edit


CONE_MODEL = ("cones", 0, "model")
BAD = [
    # (where, key, value, message)
    (("camera", "scale"), "length_m", float("inf"), r"\[camera.*length_m: must be a finite"),
    (("weather",), "shortwave_factor", float("inf"), r"shortwave_factor: must be a finite"),
    (("weather",), "wind_factor", float("nan"), r"wind_factor: must be a finite"),
    (CONE_MODEL, "R0_m", 1e30, r"R0_m: must be > 0 and <= 50.*metres"),
    (CONE_MODEL, "R0_m", 240.0, r"R0_m: must be > 0 and <= 50"),            # mm for m
    (CONE_MODEL, "V0_m3", -0.001, r"V0_m3: must be > 0"),
    (CONE_MODEL, "V0_m3", 0.0, r"V0_m3: must be > 0"),
    (CONE_MODEL, "e_t0_m", float("inf"), r"e_t0_m: must be a finite"),
    (CONE_MODEL, "f", -1.0, r"f: must be > 0"),
    (CONE_MODEL, "theta_deg", 95.0, r"theta_deg: must be > 0 and < 90"),
    ((*CONE_MODEL, "sigma"), "V0_m", 0.001, r"unknown key 'V0_m'; did you mean 'V0_m3'\?"),
    ((*CONE_MODEL, "sigma"), "V0_m3", -0.001, r"sigma.V0_m3: must be >= 0"),
    ((*CONE_MODEL, "sigma"), "V0_m3", float("nan"), r"V0_m3: must be a finite"),
    (("model",), "A", -0.6, r"\[model\]: A: must be > 0"),
    (("model",), "alpha_dirt", 5.0, r"alpha_dirt: must be >= 0 and <= 1"),
    (("model",), "theta_deg", 0.0, r"theta_deg: must be > 0 and < 90"),
    (("model",), "theta_deg", 90.0, r"theta_deg: must be > 0 and < 90"),
    (("model",), "theta_deg", -49.0, r"theta_deg: must be > 0 and < 90"),
    (("model",), "lambda_W_mK", float("inf"), r"lambda_W_mK: must be a finite"),
    (("melt",), "model", "constnat-T", r"\[melt\]: model: unknown melt model 'constnat-T'"),
    (("melt",), "bootstrap", -5, r"bootstrap: must be an integer from 0"),
    (("melt",), "bootstrap", 100_000_000, r"bootstrap: 100000000 bootstrap refits would take "
                                          r"about .* h .*\[limits\] max_bootstrap"),
    (("melt",), "seed", -1, r"seed: must be an integer from 0"),
    # accepted and never read before: refused now, with where the setting lives
    (("report",), "contact_sheet_frames", -3, r"\[report\] contact_sheet_frames: not a key "
                                              r".*\[camera.processing\] contact_sheet_frames"),
    (("report",), "contact_sheet_frames", 8, r"\[report\] contact_sheet_frames: not a key"),
]


@pytest.mark.parametrize("where,key,value,message", BAD,
                         ids=[f"{'.'.join(map(str, w))}.{k}={v}" for w, k, v, _ in BAD])
def test_a_bad_value_is_refused_on_load_naming_its_key(base, where, key, value, message):
    with pytest.raises(ConfigError, match=message):
        _load(base, _set(where, key, value))


def test_a_sigma_for_a_parameter_the_cone_does_not_set_is_refused(base):
    def edit(data):
        model = data["cones"][0]["model"]
        del model["R0_m"]
        model["sigma"]["R0_m"] = 0.01
    with pytest.raises(ConfigError, match=r"sigma.R0_m: an uncertainty for R0_m, which "
                                          r"this cone's model does not set"):
        _load(base, edit)


def test_a_missing_thermal_length_is_refused_on_load(base):
    def edit(data):
        del data["model"]["lambda_W_mK"]
    with pytest.raises(ConfigError, match=r"\[model\]: give lambda_W_mK .* or delta_m"):
        _load(base, edit)


def test_the_limits_table_raises_a_limit(base):
    with pytest.raises(ConfigError, match="bootstrap refits would take"):
        _load(base, _set(("melt",), "bootstrap", 20_000))
    site = _load(base, lambda d: (d["melt"].update(bootstrap=20_000),
                                  d.update(limits={"max_bootstrap": 50_000})))
    assert site.melt.bootstrap == 20_000


def test_a_thousand_cones_are_refused_with_the_cost(base):
    def edit(data):
        data["cones"] = [dict(data["cones"][0], name=f"c{i}") for i in range(1000)]
    with pytest.raises(ConfigError, match=r"1000 \[\[cones\]\] tables; at most 100 .*"
                                          r"\[limits\] max_cones"):
        _load(base, edit)


@pytest.mark.parametrize("argv,message", [
    (["--bootstrap", "-5"], "--bootstrap: must be an integer from 0"),
    (["--bootstrap", "100000000"], "--bootstrap: 100000000 bootstrap refits would take"),
    (["--seed", "-1"], "argument --seed: -1: a seed is an integer from 0"),
])
def test_fit_melt_options_are_checked_first(tmp_path, capsys, argv, message):
    from test_pipeline_run import AWS

    rc = main(["fit-melt", str(AWS / "site.toml"), "--ablation", str(AWS / "ablation.csv"),
               "--out", str(tmp_path / "f.json"), *argv])
    assert rc == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "f.json").exists()


@pytest.mark.parametrize("table,message", [
    ("[thermal]\nn_layers = 1000000000", r"thermal.n_layers = 1000000000: about .* "
                                         r"heat-mesh nodes \(about .* GiB"),
    ("[grains]\nmean_radius_m = inf", r"mean_radius_m: must be a finite"),
    ("[run]\nz_ice_end_m = inf", r"z_ice_end_m: must be a finite"),
    ("[run]\ng_m_s2 = inf", r"g_m_s2: must be a finite"),
    ("[thermal]\nT_air_C = inf", r"T_air_C: must be a finite"),
    ("[pile]\ne_t0_over_r = 100000.0\nR0_over_r = 100000.0",
     r"pile: about .* grains .*--max-grains"),
])
def test_simulate_refuses_non_finite_and_huge_configs_at_once(tmp_path, capsys, table,
                                                               message):
    cfg = tmp_path / "sim.toml"
    cfg.write_text(f'preset = "demo"\n{table}\n')
    rc = main(["simulate", str(cfg), "--out", str(tmp_path / "out")])
    assert rc == 2 and re.search(message, capsys.readouterr().err)
    assert not (tmp_path / "out").exists()


def test_time_outliers_flag_only_frames_far_from_the_bulk():
    t = np.datetime64("2019-06-07T06:00") + np.arange(36) * np.timedelta64(1, "h")
    assert not time_outliers(t).any()
    gappy = np.concatenate([t[:10], t[10:] + np.timedelta64(2, "D")])    # a real gap
    assert not time_outliers(gappy).any()
    odd = np.concatenate([[np.datetime64("1970-01-01T00:00")], t,
                          [np.datetime64("2099-01-01T00:00")]])
    assert time_outliers(odd).tolist() == [True] + [False] * 36 + [True]
    assert not time_outliers(odd[:4]).any()                             # too few to say


def test_a_frame_with_a_reset_clock_is_left_out_of_the_fits(tmp_path):
    rows = ["# z_ice_m: bare-ice lowering, positive downward [m]", "time,frame,cone,H_m,z_ice_m"]
    rows.append("1970-01-01T00:00:00+00:00,IMG_19700101.jpg,c1,0.2,2.0")
    for i in range(8):
        rows.append(f"2019-06-07T{6 + i:02d}:00:00+00:00,f{i}.jpg,c1,0.1,{1.0 + 0.01 * i}")
    (tmp_path / "tracks.csv").write_text("\n".join(rows) + "\n")
    notes: list[str] = []
    ab = ablation_from_tracks(tmp_path / "tracks.csv", notes)
    assert ab.times.size == 8 and ab.z_ice_m[0] == pytest.approx(1.0)
    assert notes and notes[0].startswith("time_outlier: 1 frame(s)")
    assert "IMG_19700101.jpg (1970-01-01T00:00:00" in notes[0]


def test_a_misspelt_weather_column_fails_before_tracking(tmp_path):
    site = make_field_site(tmp_path / "s", n_frames=3)
    text = site.read_text()
    assert "[weather.columns]" in text
    text = re.sub(r'(\[weather.columns\]\n(?:.*\n)*?\w+ = )"([^"]+)"', r'\1"\2_typo"', text,
                  count=1)
    site.write_text(text)
    result = run_sites([site], tmp_path / "out", quiet=True)
    assert "weather[demo]" in result.failed
    status = {r.stage: r.status for r in result.results}
    assert "track" not in status                       # never started
    assert not (tmp_path / "out" / "tracks.csv").exists()


# ----------------------------------------------------------------------------- hypothesis

def _schema_slots(data, prefix=()):
    """(path, value) of every scalar of a site's tables."""
    if isinstance(data, dict):
        for k, v in data.items():
            yield from _schema_slots(v, (*prefix, k))
    elif isinstance(data, list) and data and isinstance(data[0], dict):
        for i, v in enumerate(data):
            yield from _schema_slots(v, (*prefix, i))
    else:
        yield prefix, data


VALUES = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True), st.integers(-2**63, 2**63 - 1),
    st.booleans(), st.text(max_size=30), st.none(),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=3),
    st.lists(st.integers(-10**6, 10**6), max_size=3),
    st.dictionaries(st.text(max_size=8), st.floats(), max_size=2))


def _draw_into(tables, slots, data, *, most: int) -> None:
    """Set (or remove, for a drawn None) 1 to ``most`` drawn values at drawn slots of
    ``tables``, in place."""
    for _ in range(data.draw(st.integers(1, most))):
        path = data.draw(st.sampled_from(slots))
        value = data.draw(VALUES)
        t = tables
        for part in path[:-1]:
            if isinstance(t, dict):
                t = t.setdefault(part, {})
            elif isinstance(t, list) and isinstance(part, int) and part < len(t):
                t = t[part]
            else:
                break
        else:
            if isinstance(t, dict):
                if value is None:
                    t.pop(path[-1], None)
                else:
                    t[path[-1]] = value


@pytest.fixture(scope="module")
def schema(base):
    data = _tables(base)
    slots = [p for p, _ in _schema_slots(data)]
    # keys the site file may hold but the sample leaves at their defaults
    extra = [("melt", "bootstrap"), ("melt", "seed"), ("report", "contact_sheet_frames"),
             ("model", "zmax_m"), ("model", "n_points"), ("model", "band_samples"),
             ("model", "delta_m"), ("model", "sigma"), ("limits", "max_cones"),
             ("report", "title"), ("site", "name"), ("cones", 0, "name"),
             ("simulation", "preset"), ("simulation", "max_wall_s"),
             ("cones", 0, "model", "sigma", "e_t0_m")]
    return data, sorted(set(slots) | set(extra), key=str)


@settings(max_examples=150, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_any_value_anywhere_in_the_schema_gives_a_clear_error_or_a_site(base, schema, data):
    import copy

    tables, slots = schema
    tables = copy.deepcopy(tables)
    _draw_into(tables, slots, data, most=3)
    try:
        site = site_from_tables(base, tables)
    except DirtconeError:
        return                       # a clear error (the CLI prints it on one line)
    # a site that loads is sane: its numbers finite, its names file names
    from dirtcone.config import to_mapping
    from dirtcone.io import file_name

    for _, v in _schema_slots(to_mapping(site.model)):
        assert not (isinstance(v, float) and not np.isfinite(v))
    file_name(site.name, key="site")


@pytest.fixture(scope="module")
def tracked(tmp_path_factory):
    """A 6-frame site tracked once (tracks.csv): the drawn configs run the stages after
    tracking on it."""
    from dirtcone.pipeline.stages import stage_track

    site = make_field_site(tmp_path_factory.mktemp("drawn") / "site", n_frames=6)
    out = site.parent.parent / "tracked"
    out.mkdir()
    tables = _tables(site)
    stage_track(str(site), str(out), {"camera": tables["camera"], "cones": tables["cones"]})
    return site, out / "tracks.csv"


def _finite_numbers(obj) -> bool:
    if isinstance(obj, dict):
        return all(_finite_numbers(v) for v in obj.values())
    if isinstance(obj, list | tuple):
        return all(_finite_numbers(v) for v in obj)
    return not isinstance(obj, float) or np.isfinite(obj) or obj != obj  # NaN: "no value"


@pytest.mark.slow
@settings(max_examples=40, deadline=None, derandomize=True,
          suppress_health_check=list(HealthCheck))
@given(data=st.data())
def test_any_drawn_config_that_loads_runs_to_a_clear_error_or_a_sane_result(
        tracked, schema, tmp_path_factory, data):
    """The drawn configs of the test above, run: the weather, melt and cone stages (the
    tracked series of a 6-frame site stands in for tracking, which is run once: [camera]
    and [cones] values drawn reach the cone stages and the load checks, not the tracker)
    give a clear error or a result whose numbers are finite (or NaN for "no value"), never
    another exception."""
    import copy
    import json
    import warnings

    from dirtcone.pipeline.outputs import CONE_WORK
    from dirtcone.pipeline.stages import stage_cone, stage_melt, stage_weather

    site_path, tracks = tracked
    tables, slots = schema
    tables = copy.deepcopy(_tables(site_path))
    _draw_into(tables, slots, data, most=2)
    try:
        site = site_from_tables(site_path, tables)
    except DirtconeError:
        return
    out = tmp_path_factory.mktemp("run")
    shutil.copy(tracks, out / "tracks.csv")
    sp = str(site_path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")          # a drawn value may be only implausible
        try:
            stage_weather(sp, str(out), tables)
            melt = stage_melt(sp, str(out), tables)
            assert _finite_numbers(melt)
            fit = json.loads((out / "melt_fit.json").read_text())
            assert np.isfinite(fit["rmse_m"]) and fit["rmse_m"] >= 0
            for cone in site.cone_models:
                table = [c for c in tables.get("cones", []) if c.get("name") == cone]
                done = stage_cone(sp, str(out), {**tables, "cones": table}, cone,
                                  str(CONE_WORK.at(out, cone)))
                assert _finite_numbers(done)
        except DirtconeError:
            pass                     # a clear error: its message names the key or file
    shutil.rmtree(out)


def test_a_site_file_that_loads_today_still_loads(tmp_path):
    from test_pipeline_run import REPO

    for p in (REPO / "sample_data" / "mer_de_glace" / "site.toml",):
        shutil.copytree(p.parent, tmp_path / p.parent.name)
        assert load_site_file(tmp_path / p.parent.name / "site.toml").cone_models


@pytest.mark.parametrize("edit,message", [
    (lambda i, z: -9999.0 if i == 5 else z, r"line 9, column 'z_ice_m': the height changes "
                                            r"from .* to -9999 m in 1 h"),
    (lambda i, z: z * 1000, r"column 'z_ice_m': the height changes .* heights in mm"),
])
def test_an_ablation_height_that_jumps_is_refused_naming_its_line(tmp_path, edit, message):
    from test_pipeline_run import AWS

    from dirtcone.weather.ablation import read_ablation

    lines = (AWS / "ablation.csv").read_text().splitlines()
    head = [x for x in lines if x.startswith(("#", "time"))]
    rows = [x.split(",") for x in lines if not x.startswith(("#", "time"))]
    rows = [f"{t},{edit(i, float(z))}" for i, (t, z) in enumerate(rows)]
    (tmp_path / "a.csv").write_text("\n".join(head + rows) + "\n")
    with pytest.raises(DirtconeError, match=message):
        read_ablation(tmp_path / "a.csv")
    assert read_ablation(AWS / "ablation.csv").z_ice_m.size == len(rows)


@pytest.mark.parametrize("argv,message", [
    (["cone", "--R0", "0_055"], "argument --R0: '0_055' is not a number (no '_'"),
    (["cone", "--R0", "inf"], "argument --R0: 'inf': must be a finite number"),
    (["simulate", "--preset", "demo", "--seed", "-1"], "argument --seed: -1: a seed is"),
    (["run", "x.toml", "--workers", "100000"], "argument --workers: 100000: from 1 to"),
    (["simulate", "--preset", "demo", "--max-wall-s", "nan"], "must be a finite number"),
])
def test_command_line_numbers_are_checked_by_the_parser(tmp_path, capsys, argv, message):
    assert main([*argv, "--out", str(tmp_path / "out")]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
