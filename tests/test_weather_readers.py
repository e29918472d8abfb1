"""Station-log readers and quality control: real TOA5 files, CSV, netCDF, bad inputs."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dirtcone.errors import DirtconeWarning, InputDataError
from dirtcone.weather.qc import FLAG, decode_flags, qc_summary, quality_control
from dirtcone.weather.readers import read_csv, read_netcdf, read_toa5
from dirtcone.weather.site import QCConfig
from dirtcone.weather.synthetic import synthetic_station, write_toa5

AWS = "data/aws/hintereisferner_2018"
AUG = "008_station_hintereis_lf_toa5_cr3000_a_1.dat"
MAY = "008_station_hintereis_lf_toa5_cr3000_a_small.dat"

HEADER = ('"TOA5","st","CR1000","1","os","prog","0","tab"\n'
          '"TIMESTAMP","RECORD","Tair_Avg","SWin_Avg","Wspeed"\n'
          '"TS","RN","Celsius","W/m2","m/s"\n'
          '"","","Avg","Avg","WVc"\n')


def _toa5(tmp_path, rows, header=HEADER, name="st.dat"):
    path = tmp_path / name
    path.write_text(header + "".join(r + "\n" for r in rows))
    return path


def _rows(n=10, start="2019-06-07 00:10:00", temp=5.0):
    t = pd.date_range(start, periods=n, freq="10min")
    return [f'"{x:%Y-%m-%d %H:%M:%S}",{i},{temp + 0.1 * i:.2f},{100 + i},2.5'
            for i, x in enumerate(t)]


# ------------------------------------------------------------------ real data


@pytest.mark.shared
@pytest.mark.parametrize("name, n_rows, first", [(AUG, 1333, "2018-08-01T00:00:00"),
                                                 (MAY, 1641, "2018-05-25T00:40:00")])
def test_real_toa5_parses_with_variables_units_metadata(shared_dir, name, n_rows, first):
    ds = read_toa5(shared_dir / AWS / name)
    assert ds.sizes["time"] == n_rows
    assert str(ds.time.values[0])[:19] == first
    assert np.all(np.diff(ds.time.values).astype(np.int64) == 600 * 10**9)
    expected = {"air_temperature": ("degC", "Celsius", "Tair_Avg"),
                "surface_downwelling_shortwave_flux_in_air": ("W m-2", "W/m2", "SWin_Avg"),
                "surface_upwelling_shortwave_flux_in_air": ("W m-2", "W/m2", "SWout_Avg"),
                "wind_speed": ("m s-1", "m/s", "Wspeed"),
                "relative_humidity": ("%", "%", "Hum_Avg"),
                "air_pressure": ("hPa", "mbar", "Press_Avg")}
    for cf, (units, src_units, col) in expected.items():
        attrs = ds[cf].attrs
        assert attrs["standard_name"] == cf
        assert (attrs["units"], attrs["source_units"], attrs["source_column"]) == (
            units, src_units, col)
    assert ds.attrs["source_station_name"] == "cr3000_HefStation"
    assert ds.attrs["source_logger_model"] == "CR3000"
    assert ds.attrs["source_table_name"] == "HEF"
    assert len(ds.attrs["source_sha256"]) == 64
    # first data row is line 5 of the file; values as written there
    assert int(ds.source_line[0]) == 5
    if name == AUG:
        assert ds.air_temperature.values[0] == pytest.approx(7.988)
        assert ds.air_pressure.values[0] == pytest.approx(638.0952)
    T = ds.air_temperature.values
    assert -5 < np.nanmin(T) and np.nanmax(T) < 20  # an Alpine summer at 2900 m, in °C


@pytest.mark.shared
def test_real_toa5_quality_flags(shared_dir):
    raw = read_toa5(shared_dir / AWS / AUG)
    sw_raw = raw.surface_downwelling_shortwave_flux_in_air.values
    n_nan = int(np.isnan(sw_raw).sum())
    n_neg = int((sw_raw < 0).sum())
    assert n_nan == 17 and n_neg > 400  # the README's known defects
    ds = quality_control(raw)
    sw = ds.surface_downwelling_shortwave_flux_in_air
    flags = ds["surface_downwelling_shortwave_flux_in_air_qc"]
    assert sw.attrs["ancillary_variables"] == "surface_downwelling_shortwave_flux_in_air_qc"
    assert flags.attrs["flag_meanings"].split()[0] == "missing_in_file"
    assert list(flags.attrs["flag_masks"]) == [1, 2, 4, 8, 16, 32, 64, 128]
    f = flags.values
    assert np.count_nonzero(f & FLAG["missing_in_file"]) == n_nan
    set_zero = (f & FLAG["negative_shortwave_set_to_zero"]) > 0
    assert set_zero.sum() == n_neg
    assert np.all(sw.values[set_zero] == 0.0)
    assert np.nanmin(sw.values) == 0.0
    # the night-time negatives were small (the flag is only for those)
    assert sw_raw[set_zero].min() > -20.0
    summary = qc_summary(ds)
    s = summary["variables"]["surface_downwelling_shortwave_flux_in_air"]
    assert s["flag_counts"] == {"missing_in_file": n_nan, "negative_shortwave_set_to_zero": n_neg}
    assert s["fraction_flagged_bad"] == pytest.approx(n_nan / raw.sizes["time"], abs=1e-6)
    assert summary["n_gaps"] == 0 and summary["nominal_interval_s"] == 600.0
    # temperature is clean
    assert summary["variables"]["air_temperature"]["flag_counts"] == {}


# ------------------------------------------------------------------ formats


def test_timezone_is_converted_to_utc(tmp_path):
    path = _toa5(tmp_path, _rows(5))
    ds = read_toa5(path, timezone="Etc/GMT-2")  # UTC+2
    assert str(ds.time.values[0])[:19] == "2019-06-06T22:10:00"
    assert ds.attrs["source_timezone"] == "Etc/GMT-2"


def test_a_daylight_saving_zone_names_the_line_it_cannot_place(tmp_path):
    path = _toa5(tmp_path, _rows(20, start="2019-10-27 01:00:00"))  # clocks fall back at 3
    with pytest.raises(InputDataError, match=r"st\.dat, line 11, column 'TIMESTAMP': timestamp "
                                             r"2019-10-27 02:00:00 is ambiguous .*\(6 such "
                                             r"rows\): loggers keep one fixed offset all year, "
                                             r"so set the time zone to a fixed-offset zone "
                                             r"such as 'Etc/GMT-1'"):
        read_toa5(path, timezone="Europe/Zurich")
    assert read_toa5(path, timezone="Etc/GMT-1").time.values[0] == np.datetime64(
        "2019-10-27T00:00")


def test_csv_with_column_map_and_units(tmp_path):
    path = tmp_path / "log.csv"
    path.write_text("# exported from a logger\n# second comment\n"
                    "when,T_K,glob,ws_kmh\n"
                    "2019-06-07T00:00:00Z,278.15,0.0,36\n"
                    "2019-06-07T01:00:00Z,279.15,10.0,18\n")
    ds = read_csv(path, columns={"time": "when", "air_temperature": "T_K",
                                 "surface_downwelling_shortwave_flux_in_air": "glob",
                                 "wind_speed": "ws_kmh"},
                  units={"air_temperature": "K",
                         "surface_downwelling_shortwave_flux_in_air": "W m-2",
                         "wind_speed": "km/h"})
    np.testing.assert_allclose(ds.air_temperature.values, [5.0, 6.0])
    np.testing.assert_allclose(ds.wind_speed.values, [10.0, 5.0])
    assert ds.wind_speed.attrs["units"] == "m s-1"
    assert ds.attrs["source_comments"].startswith("exported")
    assert int(ds.source_line[0]) == 4


def test_netcdf_reader_round_trips_the_weather_output(tmp_path):
    from dirtcone.weather.station import to_netcdf

    st = synthetic_station(days=1.0, seed=3, gaps=False)
    path = write_toa5(st.frame, tmp_path / "s.dat")
    ds = quality_control(read_toa5(path))
    nc = to_netcdf(ds, tmp_path / "s.nc", record={"test": True})
    back = read_netcdf(nc)
    for cf in ("air_temperature", "surface_downwelling_shortwave_flux_in_air", "wind_speed"):
        np.testing.assert_allclose(back[cf].values, ds[cf].values)
        assert back[cf].attrs["units"] == ds[cf].attrs["units"]
    np.testing.assert_array_equal(back.time.values, ds.time.values)


def test_synthetic_toa5_reads_back_the_values_written(tmp_path):
    st = synthetic_station(days=2.0, seed=5)
    path = write_toa5(st.frame, tmp_path / "syn.dat")
    ds = read_toa5(path)
    assert ds.sizes["time"] == len(st.frame)
    np.testing.assert_allclose(ds.air_temperature.values, st.frame["Tair_Avg"].to_numpy(),
                               rtol=1e-5, atol=1e-6)
    assert np.isnan(ds.surface_downwelling_shortwave_flux_in_air.values).sum() == \
        st.frame["SWin_Avg"].isna().sum()


# ------------------------------------------------------------------ QC


def test_qc_flags_spike_stuck_gap_duplicate_and_out_of_order(tmp_path):
    rows = _rows(60)
    # a spike at line 5 + 10, a stuck wind sensor (constant non-zero rows), a range error
    parts = rows[10].split(",")
    parts[2] = "25.0"
    rows[10] = ",".join(parts)
    parts = rows[20].split(",")
    parts[3] = "2500"
    rows[20] = ",".join(parts)
    rows = rows[:30] + rows[31:]            # a dropped record (gap)
    rows.insert(40, rows[38])               # a duplicate of an earlier row
    rows[50], rows[51] = rows[51], rows[50]  # two rows swapped
    path = _toa5(tmp_path, rows)
    ds = quality_control(read_toa5(path), QCConfig(stuck_samples=12))
    s = qc_summary(ds)
    assert s["n_gaps"] == 1 and s["n_duplicate_rows_dropped"] == 1
    assert s["n_time_steps"] == 60 and s["n_records_in_file"] == 60
    T_flags = decode_flags(ds["air_temperature_qc"].values)
    assert "spike" in T_flags[10] and np.isnan(ds.air_temperature.values[10])
    sw_flags = decode_flags(ds["surface_downwelling_shortwave_flux_in_air_qc"].values)
    assert "out_of_range" in sw_flags[20]
    assert "no_record" in T_flags[30] and np.isnan(ds.air_temperature.values[30])
    assert int(ds.source_line[30]) == -1
    # the wind sensor reads 2.5 throughout: stuck
    assert all("stuck_sensor" in f for f in decode_flags(ds["wind_speed_qc"].values)[:30])
    assert any("duplicate_timestamp" in f for f in T_flags)
    assert [i for i, f in enumerate(T_flags) if "timestamp_out_of_order" in f] == [50]
    assert s["n_out_of_order"] == 2  # the swapped row and the repeated one
    assert np.all(np.diff(ds.time.values).astype(np.int64) > 0)
    # nothing else is flagged in the temperature
    bad = [i for i, f in enumerate(T_flags) if f and i not in (10, 30)]
    assert all(set(T_flags[i]) <= {"duplicate_timestamp", "timestamp_out_of_order"} for i in bad)


# ------------------------------------------------------------------ bad input


def test_missing_column_names_file_line_and_column(tmp_path):
    path = _toa5(tmp_path, _rows())
    with pytest.raises(InputDataError, match=r"st\.dat, line 2, column 'Tair_avg'.*did you "
                                             r"mean 'Tair_Avg'") as info:
        read_toa5(path, columns={"time": "TIMESTAMP", "air_temperature": "Tair_avg"})
    assert info.value.line == 2 and info.value.column == "Tair_avg"


def test_unparseable_timestamp_names_line_and_column(tmp_path):
    rows = _rows()
    rows[3] = rows[3].replace("2019-06-07 00:40:00", "2019-06-07 25:99:00")
    path = _toa5(tmp_path, rows)
    with pytest.raises(InputDataError, match=r"line 8, column 'TIMESTAMP': unparseable "
                                             r"timestamp '2019-06-07 25:99:00'"):
        read_toa5(path)


def test_kelvin_declared_as_degc_is_refused(tmp_path):
    path = _toa5(tmp_path, _rows(temp=278.0))
    with pytest.raises(InputDataError, match=r"line 5, column 'Tair_Avg'.*kelvin.*"
                                             r"air_temperature = \"K\""):
        read_toa5(path)
    csv = tmp_path / "k.csv"
    csv.write_text("time,T\n2019-06-07T00:00:00,280.1\n2019-06-07T01:00:00,281.0\n")
    with pytest.raises(InputDataError, match=r"k\.csv, line 2, column 'T'.*kelvin"):
        read_csv(csv, columns={"time": "time", "air_temperature": "T"},
                 units={"air_temperature": "degC"})


def test_empty_file_and_header_only(tmp_path):
    empty = tmp_path / "empty.dat"
    empty.write_bytes(b"")
    with pytest.raises(InputDataError, match=r"empty\.dat, line 1: the file is empty"):
        read_toa5(empty)
    head = _toa5(tmp_path, [], name="head.dat")
    with pytest.raises(InputDataError, match=r"head\.dat, line 5: .*no data rows"):
        read_toa5(head)
    csv = tmp_path / "e.csv"
    csv.write_text("")
    with pytest.raises(InputDataError, match=r"e\.csv, line 1: the file is empty"):
        read_csv(csv, columns={"time": "t"})


def test_not_a_number_and_missing_unit(tmp_path):
    rows = _rows()
    rows[6] = rows[6].replace(",2.5", ",fast")
    path = _toa5(tmp_path, rows)
    with pytest.raises(InputDataError, match=r"line 11, column 'Wspeed': not a number: 'fast'"):
        read_toa5(path)
    csv = tmp_path / "u.csv"
    csv.write_text("time,T\n2019-06-07T00:00:00,1.0\n2019-06-07T01:00:00,2.0\n")
    with pytest.raises(InputDataError, match=r"column 'T': no unit for air_temperature"):
        read_csv(csv, columns={"time": "time", "air_temperature": "T"})
    with pytest.raises(InputDataError, match=r"not a unit of air_temperature"):
        read_csv(csv, columns={"time": "time", "air_temperature": "T"},
                 units={"air_temperature": "W/m2"})


def test_not_toa5(tmp_path):
    path = tmp_path / "x.dat"
    path.write_text("a,b\n1,2\n")
    with pytest.raises(InputDataError, match=r"x\.dat, line 1: not a TOA5 file"):
        read_toa5(path)


def test_netcdf_missing_variable_is_named(tmp_path):
    import xarray as xr

    t = np.arange("2019-06-07", "2019-06-08", np.timedelta64(1, "h"), dtype="datetime64[ns]")
    ds = xr.Dataset({"ta": ("time", np.zeros(t.size), {"units": "degC",
                                                      "standard_name": "air_temperature"})},
                    coords={"time": t})
    path = tmp_path / "in.nc"
    ds.to_netcdf(path)
    back = read_netcdf(path)
    assert list(back.data_vars) == ["air_temperature"]
    with pytest.raises(InputDataError, match=r"in\.nc, column 'tas': variable not in the file; "
                                             r"did you mean 'ta'"):
        read_netcdf(path, columns={"time": "time", "air_temperature": "tas"})


@settings(max_examples=25, deadline=None)
@given(values=st.lists(st.floats(-40.0, 40.0, allow_nan=False), min_size=3, max_size=40))
def test_toa5_round_trip_property(tmp_path_factory, values):
    path = tmp_path_factory.mktemp("rt") / "rt.dat"
    rows = [f'"{t:%Y-%m-%d %H:%M:%S}",{i},{v!r},0,1.0' for i, (t, v) in enumerate(
        zip(pd.date_range("2019-01-01", periods=len(values), freq="10min"), values,
            strict=True))]
    path.write_text(HEADER + "\n".join(rows) + "\n")
    ds = read_toa5(path)
    np.testing.assert_array_equal(ds.air_temperature.values, np.array(values))
    checked = quality_control(ds)
    # QC never invents values: every finite output equals its input or was removed
    out = checked.air_temperature.values
    assert np.all(np.isnan(out) | (out == np.array(values)))


def test_qc_keeps_the_grid_when_one_stamp_is_off_it(tmp_path):
    rows = _rows(60)
    rows = rows[:20] + rows[30:]                          # a 100-min gap
    rows[35] = rows[35].replace(":00:00", ":05:00", 1).replace(":10:00", ":15:00", 1) \
        .replace(":20:00", ":25:00", 1).replace(":30:00", ":35:00", 1) \
        .replace(":40:00", ":45:00", 1).replace(":50:00", ":55:00", 1)  # 5 min late
    path = _toa5(tmp_path, rows)
    ds = quality_control(read_toa5(path))
    s = qc_summary(ds)
    assert s["nominal_interval_s"] == 600.0
    assert s["n_off_grid_rows_dropped"] == 1 and s["off_grid_lines_dropped"] == [5 + 35]
    assert s["n_gaps"] == 2 and s["n_time_steps"] == 60
    flags = decode_flags(ds["air_temperature_qc"].values)
    assert [i for i, f in enumerate(flags) if "no_record" in f] == [*range(20, 30), 45]
    # a clock reset (many rows off the grid) is an error that names the first one
    clean = _rows(50)
    shifted = clean[:40] + [r.replace("0:00\"", "2:00\"") for r in clean[40:]]
    with pytest.raises(InputDataError, match=r"reset\.dat, line 45, column 'TIMESTAMP': 10 of 50 "
                                             r"timestamps are not on the logger's 600-s grid"):
        quality_control(read_toa5(_toa5(tmp_path, shifted, name="reset.dat")))


def test_stuck_rules_per_variable(tmp_path):
    header = ('"TOA5","st","CR1000","1","os","prog","0","tab"\n'
              '"TIMESTAMP","RECORD","Tair_Avg","SWin_Avg","Wspeed","Hum_Avg"\n'
              '"TS","RN","Celsius","W/m2","m/s","%"\n'
              '"","","Avg","Avg","WVc","Avg"\n')
    t = pd.date_range("2019-06-07 00:10", periods=60, freq="10min")
    rows = []
    for i, x in enumerate(t):
        wind = 0.0 if 10 <= i < 30 else 2.0 + 0.1 * np.sin(i)   # frozen for 200 min
        sw = 0.0 if i < 40 else 50.0 + i                         # a long night
        rh = 100.0 if i < 25 else 90.0 + 0.1 * i                 # fog
        rows.append(f'"{x:%Y-%m-%d %H:%M:%S}",{i},{5 + 0.01 * i:.2f},{sw},{wind:.3f},{rh:.2f}')
    ds = quality_control(read_toa5(_toa5(tmp_path, rows, header=header)),
                         QCConfig(stuck_samples=12))
    stuck = {name: [i for i, f in enumerate(decode_flags(ds[f"{name}_qc"].values))
                    if "stuck_sensor" in f]
             for name in ("wind_speed", "surface_downwelling_shortwave_flux_in_air",
                          "relative_humidity", "air_temperature")}
    assert stuck["wind_speed"] == list(range(10, 30))
    assert np.all(np.isnan(ds.wind_speed.values[10:30]))
    assert stuck["surface_downwelling_shortwave_flux_in_air"] == []
    assert stuck["relative_humidity"] == [] and stuck["air_temperature"] == []


@pytest.mark.parametrize("edit, n", [(lambda r: r.rsplit(",", 1)[0], 4),
                                     (lambda r: r + ",7.5", 6)])
def test_a_row_with_the_wrong_number_of_fields_is_named(tmp_path, edit, n):
    rows = _rows(10)
    rows[6] = edit(rows[6])  # line 5 + 6
    with pytest.raises(InputDataError, match=rf"st\.dat, line 11: the row has {n} fields but "
                                             r"the header names 5 \(1 such row\)"):
        read_toa5(_toa5(tmp_path, rows))
    # a comma inside a quoted field is not a separator; CRLF and a last row without a
    # newline are fine
    path = tmp_path / "ok.dat"
    path.write_bytes((HEADER.replace('"st"', '"st, north"') + "\r\n".join(_rows(10)))
                     .encode())
    assert read_toa5(path).sizes["time"] == 10


def test_single_air_temperatures_outside_a_glacier_range_are_masked_counted_and_warned(
        tmp_path):
    """Issue 16: -60..+40 degC at a glacier station. A single 41.6 degC (Fahrenheit slip in
    one record) and a -70 are flagged out_of_range, not used (NaN), counted in the QC
    summary with their lines, and a warning names the file, the column and the lines;
    a +39 degC (hot, but possible: the series here is 36 to 39 degC) is kept."""
    rows = _rows(30, temp=36.0)
    for i, value in ((8, "41.6"), (15, "-70.0"), (22, "39.0")):
        parts = rows[i].split(",")
        parts[2] = value
        rows[i] = ",".join(parts)
    path = _toa5(tmp_path, rows)
    with pytest.warns(DirtconeWarning) as rec:
        ds = quality_control(read_toa5(path))
    (message,) = [str(w.message) for w in rec]
    assert str(path) in message and "'Tair_Avg'" in message
    assert "2 air temperature value(s) outside the plausible -60 to 40 degC" in message
    assert "line 13: 41.6" in message and "line 20: -70" in message
    T = ds["air_temperature"].values
    assert np.isnan(T[8]) and np.isnan(T[15]) and T[22] == pytest.approx(39.0)
    flags = decode_flags(ds["air_temperature_qc"].values)
    assert "out_of_range" in flags[8] and "out_of_range" in flags[15]
    assert "out_of_range" not in flags[22]
    v = qc_summary(ds)["variables"]["air_temperature"]
    assert v["flag_counts"]["out_of_range"] == 2 and v["out_of_range_lines"] == [13, 20]
    assert v["n_usable"] == 28
