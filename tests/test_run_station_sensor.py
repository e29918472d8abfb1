"""`[melt] ablation_column` works in `dirtcone run` as in `fit-melt`: the weather stage's
tables include the sensor's keys of [melt], so aws.nc holds the sensor's column
(reliability review 2, finding 6)."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
from test_pipeline_run import AWS, make_field_site

from dirtcone.pipeline.graph import stage_config
from dirtcone.pipeline.run import run_sites
from dirtcone.pipeline.site import load_site_file
from dirtcone.pipeline.stages import STAGES


def _with_sensor(tmp_path):
    site = make_field_site(tmp_path / "site", name="sensor", n_frames=6)
    station = site.parent / "station.dat"
    lines = station.read_text().splitlines()
    truth = pd.read_csv(AWS / "ablation.csv", comment="#")
    t_truth = pd.to_datetime(truth["time"]).dt.tz_localize(None).astype("int64")
    rows = []
    for i, line in enumerate(lines):
        if i == 1:
            line += ',"SR50_Avg"'
        elif i == 2:
            line += ',"m"'
        elif i == 3:
            line += ',"Avg"'
        elif i > 3:
            t = pd.Timestamp(line.split(",")[0].strip('"')).value
            z = float(np.interp(t, t_truth, truth["z_ice_m"]))
            line += f",{1.5 + z:.4f}"
        rows.append(line)
    station.write_text("\n".join(rows) + "\n")
    text = site.read_text().replace(
        '[weather.units]\n', '[weather.units]\ndistance_to_surface = "m"\n', 1)
    text = text.replace('[melt]\n', '[melt]\nablation_column = "SR50_Avg"\n'
                                    'ablation_sensor = "stake"\n', 1)
    site.write_text(text)
    return site


def test_the_weather_stage_gets_the_sensor_keys_of_melt(tmp_path):
    site = load_site_file(_with_sensor(tmp_path))
    weather = next(s for s in STAGES if s.name == "weather")
    cfg = stage_config(site, weather)
    assert cfg["melt"] == {"ablation_column": "SR50_Avg", "ablation_sensor": "stake"}
    assert "model" not in cfg["melt"]          # the melt model's keys: not weather's key


def test_ablation_column_works_in_run(tmp_path):
    site = _with_sensor(tmp_path)
    out = tmp_path / "out"
    result = run_sites([site], out, quiet=True)
    assert result.ok, result.failed
    fit = json.loads((out / "melt_fit.json").read_text())
    assert "SR50_Avg" in json.dumps(fit)
