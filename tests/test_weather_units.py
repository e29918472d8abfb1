"""Unit spellings of real loggers and exports (Campbell, HOBO, Davis, CF-netCDF), read by
pint with a small alias table; a declared unit against the header's."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import xarray as xr

from dirtcone.errors import ConfigError, InputDataError
from dirtcone.weather.readers import read_csv, read_netcdf, read_toa5, unit_in_column_name
from dirtcone.weather.site import WeatherConfig
from dirtcone.weather.vocabulary import parse_unit, unit_conversion

SHORTCUT_HEADER = ('"TOA5","HEF","CR1000X","1","os","CPU:shortcut.CR1X","0","Table1"\n'
                   '"TIMESTAMP","RECORD","AirTC_Avg","SlrW_Avg","WS_ms_Avg","WindDir",'
                   '"BP_mbar_Avg","RH","Rain_mm_Tot","SWup_Avg"\n'
                   '"TS","RN","Deg C","W/meter^2","meters/second","Deg","mbar","%","mm",'
                   '"W/meter2"\n'
                   '"","","Avg","Avg","Avg","Smp","Avg","Smp","Tot","Avg"\n')

SHORTCUT_COLUMNS = {"time": "TIMESTAMP", "air_temperature": "AirTC_Avg",
                    "surface_downwelling_shortwave_flux_in_air": "SlrW_Avg",
                    "surface_upwelling_shortwave_flux_in_air": "SWup_Avg",
                    "wind_speed": "WS_ms_Avg", "wind_from_direction": "WindDir",
                    "air_pressure": "BP_mbar_Avg", "relative_humidity": "RH"}


def _shortcut_rows(n=6):
    t = pd.date_range("2019-06-07 00:10", periods=n, freq="10min")
    return "".join(f'"{x:%Y-%m-%d %H:%M:%S}",{i},{3.5 + i},{200 + i},{2.0 + 0.1 * i},'
                   f'{180 + i},{745.2},{70},{0},{50 + i}\n' for i, x in enumerate(t))


def test_shortcut_default_spellings_read_without_declared_units(tmp_path):
    path = tmp_path / "shortcut.dat"
    path.write_text(SHORTCUT_HEADER + _shortcut_rows())
    ds = read_toa5(path, columns=SHORTCUT_COLUMNS)
    assert ds.air_temperature.attrs["source_units"] == "Deg C"
    assert ds.wind_speed.attrs["units"] == "m s-1"
    assert ds.wind_speed.attrs["source_units"] == "meters/second"
    np.testing.assert_allclose(ds.air_temperature.values[:2], [3.5, 4.5])
    np.testing.assert_allclose(ds.air_pressure.values[0], 745.2)     # mbar = hPa
    np.testing.assert_allclose(ds.surface_upwelling_shortwave_flux_in_air.values[0], 50)
    np.testing.assert_allclose(ds.wind_from_direction.values[0], 180)


@pytest.mark.parametrize("spelling, quantity, scale, offset", [
    ("meters/second", "wind_speed", 1.0, 0.0), ("m s-1", "wind_speed", 1.0, 0.0),
    ("km/h", "wind_speed", 1 / 3.6, 0.0), ("mph", "wind_speed", 0.44704, 0.0),
    ("knots", "wind_speed", 1852 / 3600, 0.0),
    ("Deg C", "air_temperature", 1.0, 0.0), ("degC", "air_temperature", 1.0, 0.0),
    ("°C", "air_temperature", 1.0, 0.0), ("degree_Celsius", "air_temperature", 1.0, 0.0),
    ("K", "air_temperature", 1.0, -273.15), ("°F", "air_temperature", 5 / 9, -160 / 9),
    ("W/m^2", "surface_downwelling_shortwave_flux_in_air", 1.0, 0.0),
    ("W/meter^2", "surface_downwelling_shortwave_flux_in_air", 1.0, 0.0),
    ("W/meter2", "surface_downwelling_shortwave_flux_in_air", 1.0, 0.0),
    ("W m-2", "surface_downwelling_shortwave_flux_in_air", 1.0, 0.0),
    ("W/m²", "surface_downwelling_shortwave_flux_in_air", 1.0, 0.0),
    ("mbar", "air_pressure", 1.0, 0.0), ("hPa", "air_pressure", 1.0, 0.0),
    ("Pa", "air_pressure", 0.01, 0.0), ("kPa", "air_pressure", 10.0, 0.0),
    ("in Hg", "air_pressure", 33.8638864, 0.0),
    ("%", "relative_humidity", 1.0, 0.0), ("1", "relative_humidity", 100.0, 0.0),
    ("Deg", "wind_from_direction", 1.0, 0.0), ("degrees", "wind_from_direction", 1.0, 0.0),
])
def test_unit_conversions_by_pint(spelling, quantity, scale, offset):
    s, o = unit_conversion(spelling, quantity)
    assert s == pytest.approx(scale, rel=1e-6)
    assert o == pytest.approx(offset, abs=1e-9)


def test_angle_and_percent_are_not_confused():
    # pint counts both as dimensionless; the root units tell them apart
    with pytest.raises(ValueError, match="not a unit of relative_humidity"):
        unit_conversion("degree", "relative_humidity")
    with pytest.raises(ValueError, match="not a unit of air_temperature"):
        unit_conversion("Deg", "air_temperature")
    assert parse_unit("no such unit!") is None
    assert parse_unit("mm") is not None


def test_unparseable_undeclared_header_unit_names_file_line_column(tmp_path):
    header = SHORTCUT_HEADER.replace('"meters/second"', '"furlongs per fortnight x"')
    path = tmp_path / "bad.dat"
    path.write_text(header + _shortcut_rows())
    with pytest.raises(InputDataError) as err:
        read_toa5(path, columns=SHORTCUT_COLUMNS)
    text = str(err.value)
    assert "bad.dat" in text and "line 3" in text and "WS_ms_Avg" in text
    assert "unknown unit 'furlongs per fortnight x'" in text
    assert "[weather.units] wind_speed" in text


def test_a_header_unit_far_too_long_is_no_unit_and_is_refused_at_once(tmp_path):
    """A units field of 140 kB (a damaged or hostile log: the reader fuzz drew one) is no
    unit: pint's parser, superlinear in the length, spent over 20 min on it; the guard
    refuses it unread, with the file, line and column."""
    from dirtcone.weather.vocabulary import MAX_UNIT_CHARS

    long_but_valid = " * ".join(["m"] * 30) + " / s ** 30"     # pint: m ** 30 / s ** 30
    assert len(long_but_valid) > MAX_UNIT_CHARS and parse_unit(long_but_valid) is None
    assert parse_unit(" * ".join(["m"] * 3) + " / s ** 3") is not None
    header = SHORTCUT_HEADER.replace('"meters/second"', '"' + "x" * 140_000 + '"')
    path = tmp_path / "huge.dat"
    path.write_text(header + _shortcut_rows())
    from dirtcone.weather.readers import read_station

    with pytest.raises(InputDataError) as err:   # (read_station: fields over 128 kB read)
        read_station(path, format="toa5", columns=SHORTCUT_COLUMNS)
    text = str(err.value)
    assert "huge.dat" in text and "line 3" in text and "WS_ms_Avg" in text


def test_declared_unit_wins_over_unparseable_header_and_both_are_recorded(tmp_path):
    header = SHORTCUT_HEADER.replace('"meters/second"', '"mtrs/scnd"')
    path = tmp_path / "odd.dat"
    path.write_text(header + _shortcut_rows())
    ds = read_toa5(path, columns=SHORTCUT_COLUMNS, units={"wind_speed": "m s-1"})
    attrs = ds.wind_speed.attrs
    assert attrs["source_units"] == "m s-1"
    assert attrs["source_header_units"] == "mtrs/scnd"
    assert attrs["declared_units"] == "m s-1"


def test_parseable_header_and_declared_unit_that_disagree_is_an_error(tmp_path):
    path = tmp_path / "sc.dat"
    path.write_text(SHORTCUT_HEADER + _shortcut_rows())
    with pytest.raises(InputDataError, match=r"line 3, column 'WS_ms_Avg': the header gives "
                                             r"unit 'meters/second' but the site file "
                                             r"declares 'km/h'"):
        read_toa5(path, columns=SHORTCUT_COLUMNS, units={"wind_speed": "km/h"})
    # the same unit in another spelling is no conflict
    ds = read_toa5(path, columns=SHORTCUT_COLUMNS, units={"wind_speed": "m/s"})
    assert ds.wind_speed.attrs["source_units"] == "meters/second"


def test_declared_unit_that_cannot_be_read_is_refused_on_load(tmp_path):
    with pytest.raises(ConfigError, match=r"\[units\] wind_speed = 'mtrs/scnd'"):
        WeatherConfig(file=tmp_path / "x.dat", station_altitude_m=2000.0,
                      units={"wind_speed": "mtrs/scnd"})


@pytest.mark.parametrize("name, unit", [
    ("Temp, °C (LGR S/N: 10234567, SEN S/N: 10234567)", "°C"),
    ("Wind Speed, m/s (LGR S/N: 10234567)", "m/s"), ("RH, %", "%"),
    ("Date Time, GMT+01:00", ""), ("Temp - °C", "°C"), ("Solar Rad - W/m^2", "W/m^2"),
    ("Tair [degC]", "degC"), ("Tair (K)", "K"), ("Tair_Avg", ""),
])
def test_units_in_export_column_names(name, unit):
    assert unit_in_column_name(name) == unit


def test_hobo_export_reads_with_units_from_its_column_names(tmp_path):
    path = tmp_path / "hobo.csv"
    t = pd.date_range("2019-06-07 12:00", periods=5, freq="10min")
    rows = "".join(f'{i + 1},{x:%m/%d/%y %I:%M:%S %p},{40.1 + i:.1f},{3.0},{300.5}\n'
                   for i, x in enumerate(t))
    path.write_text('"Plot Title: 10234567 "\n'
                    '"#","Date Time, GMT+01:00","Temp, °F (LGR S/N: 10234567, SEN S/N: 1)",'
                    '"Wind Speed, m/s (LGR S/N: 10234567)",'
                    '"Solar Radiation, W/m² (LGR S/N: 10234567)"\n' + rows, encoding="utf-8")
    columns = {"time": "Date Time, GMT+01:00",
               "air_temperature": "Temp, °F (LGR S/N: 10234567, SEN S/N: 1)",
               "wind_speed": "Wind Speed, m/s (LGR S/N: 10234567)",
               "surface_downwelling_shortwave_flux_in_air":
                   "Solar Radiation, W/m² (LGR S/N: 10234567)"}
    ds = read_csv(path, columns=columns, timezone="Etc/GMT-1",
                  time_format="%m/%d/%y %I:%M:%S %p")
    assert str(ds.time.values[0])[:16] == "2019-06-07T11:00"
    np.testing.assert_allclose(ds.air_temperature.values[0], (40.1 - 32) * 5 / 9)
    assert "Plot Title" in ds.attrs["source_comments"]


def test_davis_export_reads_with_units_from_its_column_names(tmp_path):
    path = tmp_path / "davis.csv"
    t = pd.date_range("2019-06-07 12:00", periods=5, freq="10min")
    rows = "".join(f'{x:%Y-%m-%d %H:%M},{5.0 + i},{10.8},{1012.0}\n' for i, x in enumerate(t))
    path.write_text("Date & Time,Temp - °C,Wind Speed - km/h,Barometer - mb\n" + rows,
                    encoding="utf-8")
    ds = read_csv(path, columns={"time": "Date & Time", "air_temperature": "Temp - °C",
                                 "wind_speed": "Wind Speed - km/h",
                                 "air_pressure": "Barometer - mb"})
    np.testing.assert_allclose(ds.wind_speed.values[0], 3.0)
    np.testing.assert_allclose(ds.air_pressure.values[0], 1012.0)


def test_netcdf_with_cf_units(tmp_path):
    t = pd.date_range("2019-06-07", periods=4, freq="10min")
    ds = xr.Dataset({
        "ta": ("time", np.full(4, 278.15), {"standard_name": "air_temperature", "units": "K"}),
        "ws": ("time", np.full(4, 2.0), {"standard_name": "wind_speed", "units": "m s-1"}),
        "rsds": ("time", np.full(4, 500.0),
                 {"standard_name": "surface_downwelling_shortwave_flux_in_air",
                  "units": "W m-2"}),
        "hur": ("time", np.full(4, 0.8), {"standard_name": "relative_humidity", "units": "1"}),
        "ps": ("time", np.full(4, 74000.0), {"standard_name": "air_pressure", "units": "Pa"}),
    }, coords={"time": t})
    path = tmp_path / "cf.nc"
    ds.to_netcdf(path)
    back = read_netcdf(path)
    np.testing.assert_allclose(back.air_temperature.values, 5.0, atol=1e-9)
    np.testing.assert_allclose(back.relative_humidity.values, 80.0)
    np.testing.assert_allclose(back.air_pressure.values, 740.0)


def test_fahrenheit_labelled_celsius_is_refused(tmp_path):
    """A whole series in Fahrenheit under a Celsius label (41.6 'degC' on a glacier): each
    value passes QC's range, the series' median does not."""
    from dirtcone.weather.readers import read_station

    ok = tmp_path / "celsius.dat"
    ok.write_text(SHORTCUT_HEADER + _shortcut_rows())
    assert read_station(ok, format="toa5", columns=SHORTCUT_COLUMNS).air_temperature.size == 6
    t = pd.date_range("2019-06-07 00:10", periods=6, freq="10min")
    rows = "".join(f'"{x:%Y-%m-%d %H:%M:%S}",{i},{38.3 + 1.8 * i},{200 + i},2.0,180,745.2,'
                   f'70,0,50\n' for i, x in enumerate(t))
    bad = tmp_path / "fahrenheit.dat"
    bad.write_text(SHORTCUT_HEADER + rows)
    with pytest.raises(InputDataError, match=r"fahrenheit\.dat.*column 'AirTC_Avg'.*median "
                                             r"is 42\.8 degC.*Fahrenheit"):
        read_station(bad, format="toa5", columns=SHORTCUT_COLUMNS)
