"""The site file, the site correction, daily means and the ``weather`` command."""

from __future__ import annotations

import json

import numpy as np
import pytest
import xarray as xr

from dirtcone.cli import main
from dirtcone.errors import ConfigError
from dirtcone.weather.correction import (
    daily_means,
    daily_phi_tilde,
    lapse_rate_correction_K,
    pressure_altitude_m,
    resample_to_times,
    site_correct,
)
from dirtcone.weather.site import SiteConfig, WeatherConfig, load_site
from dirtcone.weather.station import load_weather, write_weather

SITE = """
[site]
altitude_m = 2000.0
[weather]
file = "aws/station.dat"
format = "toa5"
station_altitude_m = 2600.0
timezone = "UTC"
lapse_rate_K_per_km = 6.5
[weather.columns]
time = "TIMESTAMP"
air_temperature = "Tair_Avg"
surface_downwelling_shortwave_flux_in_air = "SWin_Avg"
wind_speed = "Wspeed"
[weather.units]
air_temperature = "degC"

[camera]
interval_s = 3600
[[cones]]
index = 1
[model]
theta_deg = 49.0
"""


def test_site_file_loads_and_ignores_other_tables(tmp_path):
    path = tmp_path / "site.toml"
    path.write_text(SITE)
    site = load_site(path)
    assert site.site.altitude_m == 2000.0
    w = site.weather
    assert (w.format, w.station_altitude_m, w.timezone, w.lapse_rate_K_per_km) == (
        "toa5", 2600.0, "UTC", 6.5)
    assert w.columns["air_temperature"] == "Tair_Avg"
    assert w.units["air_temperature"] == "degC"
    assert site.weather_file == tmp_path / "aws" / "station.dat"


@pytest.mark.parametrize("edit, message", [
    (("lapse_rate_K_per_km = 6.5", "lapse_rate_K_per_kn = 6.5"),
     r"\[weather\]: unknown key 'lapse_rate_K_per_kn'; did you mean 'lapse_rate_K_per_km'"),
    (('format = "toa5"', 'format = "xls"'), r"\[weather\]: format: must be one of"),
    (('wind_speed = "Wspeed"', 'wind_sped = "Wspeed"'),
     r"unknown variable 'wind_sped'; did you mean 'wind_speed'"),
    (("station_altitude_m = 2600.0", "station_altitude_m = 'high'"),
     r"station_altitude_m: expected a number"),
    (('timezone = "UTC"', 'timezone = "Mars/Olympus"'), r"unknown time zone 'Mars/Olympus'"),
    (("altitude_m = 2000.0\n", ""), r"\[site\]: missing required key 'altitude_m'"),
])
def test_site_file_errors_name_the_key(tmp_path, edit, message):
    path = tmp_path / "site.toml"
    path.write_text(SITE.replace(*edit, 1))
    with pytest.raises(ConfigError, match=message):
        load_site(path)


def test_lapse_rate_arithmetic():
    # 600 m below the station at 6.5 K/km: 3.9 K warmer
    assert lapse_rate_correction_K(2600.0, 2000.0, 6.5) == pytest.approx(3.9)
    # a site above the station is colder
    assert lapse_rate_correction_K(2880.0, 3000.0, 6.5) == pytest.approx(-0.78)
    assert lapse_rate_correction_K(2000.0, 2000.0, 9.8) == 0.0
    np.testing.assert_allclose(lapse_rate_correction_K(3000.0, [2000.0, 2500.0], 5.0),
                               [5.0, 2.5])


def _series():
    t = np.arange("2019-06-07T00:10", "2019-06-09T00:10", np.timedelta64(10, "m"),
                  dtype="datetime64[ns]")
    T = np.full(t.size, 1.0)
    sw = np.linspace(0, 100, t.size)
    return xr.Dataset({"air_temperature": ("time", T, {"units": "degC"}),
                       "surface_downwelling_shortwave_flux_in_air": ("time", sw),
                       "wind_speed": ("time", np.full(t.size, 2.0))}, coords={"time": t})


def test_site_correct_applies_and_records_the_correction():
    ds = _series()
    site = SiteConfig(altitude_m=2000.0)
    weather = WeatherConfig(file="x", station_altitude_m=2600.0, lapse_rate_K_per_km=6.5,
                            shortwave_factor=0.9, wind_factor=0.5)
    out = site_correct(ds, site, weather)
    np.testing.assert_allclose(out.air_temperature.values, 1.0 + 3.9)
    np.testing.assert_allclose(out.surface_downwelling_shortwave_flux_in_air.values,
                               0.9 * ds.surface_downwelling_shortwave_flux_in_air.values)
    np.testing.assert_allclose(out.wind_speed.values, 1.0)
    record = json.loads(out.attrs["site_correction"])
    assert record["air_temperature_offset_K"] == pytest.approx(3.9)
    assert "6.5 K/km" in out.air_temperature.attrs["site_correction"]
    assert out.air_temperature.attrs["units"] == "degC"


def test_daily_means_and_resampling():
    ds = _series()
    ds["air_temperature"][:100] = np.nan  # most of day 1 missing
    days = daily_means(ds)
    # end-labelled 10-min means from 00:10 on day 1 to 00:00 on day 3: two whole days (the
    # sample stamped 00:00 averages 23:50-00:00, the day before)
    assert days.sizes["time"] == 2
    assert days.time.values[1] == np.datetime64("2019-06-08")
    assert np.isnan(days.air_temperature.values[0])  # coverage < 80 %: no biased mean
    assert days.air_temperature.values[1] == pytest.approx(1.0)
    assert days.air_temperature_coverage.values[0] == pytest.approx(44 / 144)
    sw = ds.surface_downwelling_shortwave_flux_in_air.values
    assert days.surface_downwelling_shortwave_flux_in_air.values[1] == pytest.approx(
        sw[144:].mean())
    # start-labelled stamps: the 00:00 sample opens its day
    start = ds.assign_attrs(time_label="start")
    assert daily_means(start).sizes["time"] == 3
    obs = np.array(["2019-06-07T06:00", "2019-06-07T12:00"], dtype="datetime64[ns]")
    sw = resample_to_times(ds, obs, "surface_downwelling_shortwave_flux_in_air")
    x = ds.surface_downwelling_shortwave_flux_in_air.to_series()
    expected = x[(x.index > obs[0]) & (x.index <= obs[1])].mean()
    assert np.isnan(sw[0]) and sw[1] == pytest.approx(expected)


def test_weather_command_writes_cf_netcdf(tmp_path, repo_dir):
    out = tmp_path / "aws.nc"
    site = repo_dir / "sample_data" / "aws_demo" / "site.toml"
    assert main(["weather", str(site), "--out", str(out)]) == 0
    with xr.open_dataset(out) as ds:
        assert ds.air_temperature.attrs["standard_name"] == "air_temperature"
        assert ds.air_temperature.attrs["ancillary_variables"] == "air_temperature_qc"
        assert "flag_meanings" in ds.air_temperature_qc.attrs
        prov = json.loads(ds.attrs["provenance"])
        assert prov["config"]["weather"]["station_altitude_m"] == 2600.0
        assert len(prov["inputs_sha256"]) == 2
        record = json.loads(ds.attrs["site_correction"])
        assert record["air_temperature_offset_K"] == pytest.approx(3.9)
        direct = load_weather(site)
        np.testing.assert_allclose(ds.air_temperature.values, direct.air_temperature.values)


def test_weather_command_reports_bad_input_in_one_line(tmp_path, capsys):
    (tmp_path / "aws").mkdir()
    (tmp_path / "aws" / "station.dat").write_text("")
    site = tmp_path / "site.toml"
    site.write_text(SITE)
    assert main(["weather", str(site), "--out", str(tmp_path / "o.nc")]) == 2
    err = capsys.readouterr().err
    assert "station.dat, line 1: the file is empty" in err
    assert not (tmp_path / "o.nc").exists()


@pytest.mark.shared
def test_real_station_corrected_to_a_glacier_site(shared_dir, tmp_path):
    path = tmp_path / "site.toml"
    dat = shared_dir / "data/aws/hintereisferner_2018/008_station_hintereis_lf_toa5_cr3000_a_1.dat"
    path.write_text(f'[site]\naltitude_m = 2500.0\n[weather]\nfile = "{dat}"\n'
                    f'station_altitude_m = 2880.0\n')
    ds = write_weather(path, tmp_path / "aws.nc")
    with xr.open_dataset(ds) as out:
        raw_T0 = 7.988
        assert out.air_temperature.values[0] == pytest.approx(raw_T0 + 6.5 * 0.38)
        record = json.loads(out.attrs["site_correction"])
    # the README's doubt: ~637 hPa is far above 2880 m in the standard atmosphere
    assert record["station_pressure_altitude_m"] == pytest.approx(3748.0, abs=5.0)
    assert "check the altitude" in record["warnings"][0]


def test_pressure_altitude_and_daily_phi_tilde():
    np.testing.assert_allclose(pressure_altitude_m([1013.25, 898.76, 701.12]),
                               [0.0, 1000.0, 3000.0], atol=1.0)  # ICAO table
    ds = _series()
    ds["air_temperature"][:] = np.where(ds.time.values < np.datetime64("2019-06-08"), -1.0, 4.0)
    phi = daily_phi_tilde(ds, 14.8)
    sw = ds.surface_downwelling_shortwave_flux_in_air.values[144:288].mean()  # day 2's
    assert np.isnan(phi.values[0])  # a day below 0 °C: undefined, not negative
    assert phi.values[1] == pytest.approx(sw / (14.8 * 4.0))


def test_daily_wind_direction_is_a_vector_mean():
    ds = _series()
    n = ds.sizes["time"]
    direction = np.where(np.arange(n) % 2 == 0, 350.0, 10.0)
    direction[144:] = np.where(np.arange(n - 144) % 2 == 0, 90.0, 180.0)
    ds["wind_from_direction"] = ("time", direction, {"units": "degree"})
    days = daily_means(ds)
    assert days.wind_from_direction.values[0] == pytest.approx(0.0, abs=1e-9)
    assert days.wind_from_direction.values[1] == pytest.approx(135.0)
    assert "vector mean" in days.wind_from_direction.attrs["cell_methods"]


def test_csv_station_through_the_site_file(tmp_path):
    (tmp_path / "log.csv").write_text(
        "time,T,SW\n" + "".join(f"2019-06-07T{h:02d}:00:00,{h / 2:.1f},{100 * h}\n"
                                 for h in range(12)))
    (tmp_path / "site.toml").write_text(
        '[site]\naltitude_m = 2100.0\n[weather]\nfile = "log.csv"\nformat = "csv"\n'
        'station_altitude_m = 2000.0\ntimezone = "Etc/GMT-1"\n'
        '[weather.columns]\ntime = "time"\nair_temperature = "T"\n'
        'surface_downwelling_shortwave_flux_in_air = "SW"\n'
        '[weather.units]\nair_temperature = "degC"\n'
        'surface_downwelling_shortwave_flux_in_air = "W m-2"\n')
    ds = load_weather(tmp_path / "site.toml")
    assert str(ds.time.values[0])[:13] == "2019-06-06T23"  # UTC+1 -> UTC
    np.testing.assert_allclose(ds.air_temperature.values[:3], np.array([0.0, 0.5, 1.0]) - 0.65)
    assert ds.attrs["source_format"] == "csv"


def test_weather_output_is_not_corrected_twice(tmp_path, repo_dir):
    from dirtcone.errors import InputDataError

    site = repo_dir / "sample_data" / "aws_demo" / "site.toml"
    write_weather(site, tmp_path / "aws.nc")
    again = tmp_path / "again.toml"
    again.write_text('[site]\naltitude_m = 2000.0\n[weather]\nfile = "aws.nc"\n'
                     'format = "netcdf"\nstation_altitude_m = 2600.0\n')
    with pytest.raises(InputDataError, match="lapse rate twice"):
        load_weather(again)
