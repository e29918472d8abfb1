"""The station's own ablation sensor as the observation: the sonic ranger's sound-speed
correction, maintenance resets joined (or refused), and the fit beside the tracked one."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from dirtcone.errors import ConfigError, InputDataError
from dirtcone.model.melt import ice_height_m, parse_model
from dirtcone.pipeline.melt_job import run_fit_melt
from dirtcone.weather.ablation import ablation_from_sensor
from dirtcone.weather.correction import sonic_distance_corrected_m
from dirtcone.weather.site import load_site
from dirtcone.weather.station import load_weather
from dirtcone.weather.synthetic import (
    Truth,
    synthetic_station,
    truth_forcing,
    write_ablation_csv,
    write_toa5,
)

SITE = """\
[site]
altitude_m = 2000.0

[weather]
file = "station.dat"
station_altitude_m = 2600.0

[weather.units]
distance_to_surface = "m"

[melt]
{melt}
"""


def test_sound_speed_correction_is_sqrt_T_over_273():
    assert sonic_distance_corrected_m(1.0, 0.0) == pytest.approx(1.0)
    assert sonic_distance_corrected_m(2.0, 5.0) == pytest.approx(2.0 * np.sqrt(278.15 / 273.15))
    assert sonic_distance_corrected_m(1.0, -10.0) < 1.0


def _sensor_site(tmp_path, *, resets=((6.5, -0.8),), gap_rows=0, sensor="sonic",
                 melt_extra=""):
    """A synthetic station with an SR50 column: 1.5 m above the ice at the start, the
    lowering of a constant-T truth, read with the speed of sound at 0 °C, lowered by the
    given amounts at the given days (maintenance)."""
    st = synthetic_station(days=9.0, seed=3, gaps=False)
    forcing, origin = truth_forcing(st, station_altitude_m=2600.0, site_altitude_m=2000.0)
    truth = Truth(model="constant-T")
    stamps = pd.DatetimeIndex(pd.to_datetime(st.frame["TIMESTAMP"]))
    mid = (stamps - pd.Timedelta(minutes=5) - origin).total_seconds().to_numpy()
    T_mean = forcing.mean(forcing.air_temperature_C, mid[0], mid[-1])
    lowering = -ice_height_m(parse_model("constant-T"), forcing, truth.params(), mid,
                             T_mean_C=T_mean)
    distance = 1.5 + lowering
    days = (stamps - stamps[0]).total_seconds().to_numpy() / 86400
    for day, jump in resets:
        distance[days >= day] += jump
    raw = distance
    if sensor == "sonic":
        raw = distance / np.sqrt((st.frame["Tair_Avg"].to_numpy() + 273.15) / 273.15)
    frame = st.frame.assign(SR50_Avg=raw)
    if gap_rows:
        i0 = int(np.searchsorted(days, resets[0][0]))
        frame = frame.drop(index=frame.index[i0 - gap_rows:i0]).reset_index(drop=True)
    write_toa5(frame, tmp_path / "station.dat", extra_columns=(("SR50_Avg", "m", "Avg"),))
    melt = f'ablation_column = "SR50_Avg"\nablation_sensor = "{sensor}"\n' + melt_extra
    (tmp_path / "site.toml").write_text(SITE.format(melt=melt))
    return tmp_path / "site.toml", stamps, lowering


@pytest.mark.parametrize("sensor", ["sonic", "stake"])
def test_sensor_series_is_corrected_and_its_resets_joined(tmp_path, sensor):
    site_path, stamps, lowering = _sensor_site(tmp_path, resets=((3.5, -0.6), (6.5, -0.8)),
                                               sensor=sensor)
    site = load_site(site_path)
    ds = load_weather(site)
    abl, notes = ablation_from_sensor(ds, site.sensor)
    assert len(notes) == 2 and all("reset" in n for n in notes)
    # the joined series is the lowering since the first reading, to within the melt of
    # one interval across each join (the rate of the 6 h before it)
    np.testing.assert_allclose(abl.z_ice_m, lowering - lowering[0], atol=2e-3)
    assert abl.times[0] == np.datetime64(stamps[0] - pd.Timedelta(minutes=5))


def test_uncorrected_sound_speed_would_bias_the_lowering(tmp_path):
    site_path, _, lowering = _sensor_site(tmp_path, resets=())
    text = site_path.read_text().replace('ablation_sensor = "sonic"', 'ablation_sensor = "stake"')
    site_path.write_text(text)
    site = load_site(site_path)
    abl, _ = ablation_from_sensor(load_weather(site), site.sensor)
    # read as a stake the raw ranger drifts with the temperature by centimetres
    assert np.max(np.abs(abl.z_ice_m - (lowering - lowering[0]))) > 0.01


def test_a_reset_that_cannot_be_joined_is_an_error_naming_line_and_column(tmp_path):
    site_path, _, _ = _sensor_site(tmp_path, resets=((4.5, -0.7),), gap_rows=60)
    site = load_site(site_path)
    ds = load_weather(site)
    with pytest.raises(InputDataError, match=r"station\.dat, line \d+, column 'SR50_Avg': the "
                                             r"ablation sensor jumps by -0\.\d+ m .* cannot "
                                             r"be joined"):
        ablation_from_sensor(ds, site.sensor)
    out = tmp_path / "fit.json"
    with pytest.raises(InputDataError, match="cannot be joined"):
        run_fit_melt(site_path, None, out=out, model="constant-T", bootstrap=0)
    assert not out.exists()


def test_fit_to_the_sensor_and_side_by_side_with_an_ablation_file(tmp_path):
    site_path, stamps, lowering = _sensor_site(tmp_path)
    fit = run_fit_melt(site_path, None, out=tmp_path / "sensor.json", model="constant-T",
                       bootstrap=0)
    assert fit["ablation_source"].startswith("station sensor 'SR50_Avg'")
    assert fit["params"]["alpha_ice"]["value"] == pytest.approx(0.32, abs=0.01)
    assert fit["params"]["h_eff_W_m2K"]["value"] == pytest.approx(14.8, abs=0.5)
    hourly = pd.DataFrame({"time": stamps[5::6], "z_ice_m": lowering[5::6] + 0.01})
    write_ablation_csv(hourly, tmp_path / "obs.csv")
    both = run_fit_melt(site_path, tmp_path / "obs.csv", out=tmp_path / "both.json",
                        model="constant-T", bootstrap=0)
    pair = both["side_by_side"]
    assert set(pair) == {"observed", "station_sensor"}
    for side in pair.values():
        assert side["params"]["alpha_ice"]["value"] == pytest.approx(0.32, abs=0.02)
    assert json.loads((tmp_path / "both.json").read_text())["side_by_side"]["station_sensor"][
        "column"] == "SR50_Avg"


def test_sensor_options_need_the_column(tmp_path):
    (tmp_path / "station.dat").write_text("x")
    (tmp_path / "site.toml").write_text(SITE.format(melt='ablation_sensor = "sonic"'))
    with pytest.raises(ConfigError, match="ablation_sensor and its options need "
                                          "ablation_column"):
        load_site(tmp_path / "site.toml")
    (tmp_path / "site.toml").write_text(SITE.format(
        melt='ablation_column = "SR50"\nablation_sensor = "laser"'))
    with pytest.raises(ConfigError, match="ablation_sensor"):
        load_site(tmp_path / "site.toml")
