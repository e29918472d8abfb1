"""Readers of station logs: Campbell TOA5, CSV with a column map, and CF-netCDF.

Each reader returns an :class:`xarray.Dataset` on a ``time`` axis in UTC (naive
``datetime64``), one variable per CF standard name (``air_temperature``, ...) in the
canonical unit of :mod:`dirtcone.weather.vocabulary`, with ``standard_name``, ``units``,
``long_name``, ``source_column`` and ``source_units`` attributes, and the source's
metadata in the global attributes. A ``source_line`` coordinate keeps each row's line in
the file (1-based), so later checks can point at it.

Readers check, where the data enter: every mapped column exists, every timestamp
parses, every value is a number or a missing-value marker, every variable has a unit that
converts to the canonical one, and temperatures declared in degC are not plainly kelvin.
They do not judge the values otherwise: that is :mod:`dirtcone.weather.qc`'s job.
"""

from __future__ import annotations

import csv
import os
import re
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pandas as pd
import xarray as xr

from dirtcone.config import nearest_key
from dirtcone.errors import InputDataError, InputNotFoundError
from dirtcone.io import open_netcdf, reading, sha256_file
from dirtcone.weather.vocabulary import (
    MAX_UNIT_CHARS,
    QUANTITIES,
    UnknownUnitError,
    convert_to_canonical,
    same_unit,
    unit_conversion,
)

#: Campbell column names of common glacier-station programs -> CF standard names; used
#: when a TOA5 file is read without a column map (only the columns present are taken).
CAMPBELL_DEFAULT_COLUMNS: dict[str, str] = {
    "time": "TIMESTAMP",
    "air_temperature": "Tair_Avg",
    "surface_downwelling_shortwave_flux_in_air": "SWin_Avg",
    "surface_upwelling_shortwave_flux_in_air": "SWout_Avg",
    "surface_downwelling_longwave_flux_in_air": "LWinCor_Avg",
    "surface_upwelling_longwave_flux_in_air": "LWoutCor_Avg",
    "wind_speed": "Wspeed",
    "wind_from_direction": "Wdir",
    "relative_humidity": "Hum_Avg",
    "air_pressure": "Press_Avg",
}

_NA_VALUES = ["NAN", "NaN", "nan", "NA", "INF", "-INF", "inf", "-inf", ""]

TOA5_HEADER_FIELDS = ("file_format", "station_name", "logger_model", "logger_serial",
                      "logger_os", "logger_program", "program_signature", "table_name")


def read_station(path: str | os.PathLike, *, format: str = "toa5",
                 columns: Mapping[str, str] | None = None,
                 units: Mapping[str, str] | None = None,
                 timezone: str = "UTC", time_label: str = "end",
                 time_format: str | None = None,
                 station_config: str | os.PathLike | None = None) -> xr.Dataset:
    """Read a station log in ``format`` (``toa5``, ``csv`` or ``netcdf``); see module doc.

    ``time_format`` (strftime codes, e.g. ``%m/%d/%y %I:%M:%S %p`` for a HOBOware export)
    parses timestamps that are not ISO 8601 (csv only).
    """
    readers = {"toa5": read_toa5, "csv": read_csv, "netcdf": read_netcdf,
               "promice": read_promice_tx}
    if format not in readers:
        raise InputDataError(f"unknown format {format!r} (use toa5, csv, netcdf or promice)",
                             path=path)
    extra = {"time_format": time_format} if format == "csv" else {}
    if format == "promice":
        extra = {"station_config": station_config}
    with reading(path, "the station log"):    # any bytes: a clear error, no traceback
        ds = readers[format](path, columns=columns, units=units, timezone=timezone, **extra)
    _check_air_temperature_plausible(ds, path)
    ds.attrs["time_label"] = time_label
    return ds


#: The warmest median air temperature [degC] taken as a glacier station's: above it the
#: series is almost surely in another unit (Fahrenheit declared or labelled as Celsius).
MAX_MEDIAN_AIR_TEMPERATURE_C = 25.0


def _check_air_temperature_plausible(ds: xr.Dataset, path) -> None:
    """Refuse an air-temperature series whose median lies above
    :data:`MAX_MEDIAN_AIR_TEMPERATURE_C` (41.6 degC on a glacier is 5.3 degC read as
    Fahrenheit): QC range-checks single values, not a whole series in the wrong unit."""
    if "air_temperature" not in ds:
        return
    values = np.asarray(ds["air_temperature"].values, dtype=float)
    values = values[np.isfinite(values)]
    if values.size == 0:
        return
    median = float(np.median(values))
    if median > MAX_MEDIAN_AIR_TEMPERATURE_C:
        raise InputDataError(
            f"the air temperature's median is {median:.1f} degC, implausible at a glacier "
            f"station (at most {MAX_MEDIAN_AIR_TEMPERATURE_C:g} degC): is the column in "
            f"Fahrenheit? Declare its unit as [weather.units] air_temperature = 'degF' "
            f"(where the header says Celsius, correct it in a copy of the file)", path=path,
            column=str(ds["air_temperature"].attrs.get("source_column", "air_temperature")))


def toa5_default_columns(path: str | os.PathLike) -> dict[str, str]:
    """The :data:`CAMPBELL_DEFAULT_COLUMNS` present in a TOA5 file's header (line 2)."""
    path = Path(path)
    _check_file(path, "TOA5 station file")
    with open(path, newline="", encoding="utf-8", errors="replace") as fh:
        fh.readline()
        names = next(csv.reader([fh.readline()]), [])
    return {k: v for k, v in CAMPBELL_DEFAULT_COLUMNS.items() if v in names}


def _check_file(path: Path, what: str) -> None:
    if not path.is_file():
        raise InputNotFoundError(what, path)
    if path.stat().st_size == 0:
        raise InputDataError("the file is empty (0 bytes): expected a station log; check "
                             "that the logger download completed", path=path, line=1)


def read_toa5(path: str | os.PathLike, *, columns: Mapping[str, str] | None = None,
              units: Mapping[str, str] | None = None, timezone: str = "UTC") -> xr.Dataset:
    """Read a Campbell Scientific TOA5 file (4 header lines, then comma-separated rows).

    Header lines: (1) ``"TOA5"``, station, logger, serial, OS, program, signature, table;
    (2) column names; (3) units; (4) processing (Avg, Smp, ...). Missing values are
    ``"NAN"``. Units come from line 3; ``units`` fills in those left blank there.

    Parameters
    ----------
    path : The .dat file.
    columns : CF standard name -> column name; default :data:`CAMPBELL_DEFAULT_COLUMNS`
        (the columns that exist).
    units : CF standard name -> unit, for columns without a unit in the header.
    timezone : Time zone of the timestamps (IANA name).
    """
    path = Path(path)
    _check_file(path, "TOA5 station file")
    with open(path, newline="", encoding="utf-8", errors="replace") as fh:
        head = [next(csv.reader([fh.readline()]), []) for _ in range(4)]
    if not head[0] or head[0][0] != "TOA5":
        raise InputDataError(f"not a TOA5 file: line 1 should start with \"TOA5\", found "
                             f"{(head[0][:1] or [''])[0]!r} (use format = \"csv\" for other "
                             f"text logs)", path=path, line=1)
    names, unit_row, proc_row = head[1], head[2], head[3]
    if not names:
        raise InputDataError("TOA5 header line 2 (column names) is missing", path=path, line=2)
    meta = {f"source_{k}": v for k, v in zip(TOA5_HEADER_FIELDS, head[0], strict=False)}
    if columns is None:
        columns = {k: v for k, v in CAMPBELL_DEFAULT_COLUMNS.items() if v in names}
    _require_columns(path, columns, names, header_line=2)
    header_units = {n: u for n, u in zip(names, unit_row, strict=False)}
    processing = {n: p for n, p in zip(names, proc_row, strict=False)}
    frame = _read_table(path, names=names, usecols=list(dict.fromkeys(columns.values())),
                        skiprows=4, time_column=columns["time"])
    if len(frame) == 0:
        raise InputDataError("the file has a TOA5 header but no data rows (expected rows "
                             "from line 5 on)", path=path, line=5)
    ds = _to_dataset(path, frame, columns, header_units, units or {}, timezone,
                     first_data_line=5, processing=processing, units_line=3)
    ds.attrs.update(meta)
    ds.attrs["source_format"] = "toa5"
    return ds


def read_csv(path: str | os.PathLike, *, columns: Mapping[str, str] | None = None,
             units: Mapping[str, str] | None = None, timezone: str = "UTC",
             time_format: str | None = None) -> xr.Dataset:
    """Read a comma-separated log with one header line of column names.

    Leading lines starting with ``#`` are comments (kept in the ``source_comments``
    attribute), as is a HOBOware export's ``Plot Title:`` line. ``columns`` (CF name ->
    column, ``time`` required) and ``units`` (CF name -> unit) come from the site file. A
    unit written in the column name is read as the header's unit: HOBOware's
    ``Temp, °C (LGR S/N: ...)``, Davis WeatherLink's ``Temp - °C``, and ``Tair (degC)`` or
    ``Tair [degC]``. ``time_format`` (strftime) reads timestamps that are not ISO 8601.
    """
    path = Path(path)
    _check_file(path, "CSV station file")
    if not columns or "time" not in columns:
        raise InputDataError("a CSV station file needs a column map with 'time' "
                             "([weather.columns] in the site file)", path=path)
    comments = []
    with open(path, encoding="utf-8", errors="replace") as fh:
        for raw in fh:
            if raw.startswith("#") or _HOBO_TITLE.match(raw):
                comments.append(raw.lstrip("#").strip())
                continue
            header_text = raw
            break
        else:
            raise InputDataError("the file has no header line (only comments)", path=path,
                                 line=len(comments) + 1)
    header_line = len(comments) + 1
    names = next(csv.reader([header_text]))
    names = [n.strip() for n in names]
    _require_columns(path, columns, names, header_line=header_line)
    frame = _read_table(path, names=names, usecols=list(dict.fromkeys(columns.values())),
                        skiprows=header_line, time_column=columns["time"])
    if len(frame) == 0:
        raise InputDataError("the file has a header but no data rows", path=path,
                             line=header_line + 1)
    header_units = {n: unit_in_column_name(n) for n in names}
    ds = _to_dataset(path, frame, columns, header_units, units or {}, timezone,
                     first_data_line=header_line + 1, processing={}, units_line=header_line,
                     time_format=time_format)
    ds.attrs["source_format"] = "csv"
    if comments:
        ds.attrs["source_comments"] = "\n".join(comments)
    return ds


def read_netcdf(path: str | os.PathLike, *, columns: Mapping[str, str] | None = None,
                units: Mapping[str, str] | None = None, timezone: str = "UTC") -> xr.Dataset:
    """Read a CF-netCDF station series (variables found by ``standard_name`` or ``columns``).

    Times are decoded by xarray from their CF ``units``; they are taken as UTC (CF's
    convention) unless ``timezone`` says otherwise.
    """
    path = Path(path)
    _check_file(path, "netCDF station file")
    # read from memory in a helper process with a time limit (dirtcone.io.open_netcdf): a damaged
    # file gives a clear error and can neither hang this read nor a later one
    with open_netcdf(path, "the netCDF station file", decode_times=False) as src:
        if columns is None:
            columns = {"time": "time"}
            for name, var in src.variables.items():
                sn = var.attrs.get("standard_name")
                if sn in QUANTITIES and sn not in columns:
                    columns[sn] = name
        columns = dict(columns)
        columns.setdefault("time", "time")
        names = list(src.variables)
        missing = [c for c in columns.values() if c not in names]
        if missing:
            hint = nearest_key(missing[0], names)
            did = f"; did you mean {hint!r}?" if hint else ""
            raise InputDataError(f"variable not in the file{did} (variables: "
                                 f"{', '.join(names)})", path=path, column=missing[0])
        tname = columns["time"]
        times = _decode_netcdf_times(src.variables[tname])
        if times is None or not np.issubdtype(times.dtype, np.datetime64):
            raise InputDataError("the time variable could not be decoded as dates (it needs "
                                 "CF units such as 'minutes since 2019-06-01 00:00')",
                                 path=path, column=tname)
        frame = pd.DataFrame({tname: pd.to_datetime(times)})
        header_units = {}
        for cf, name in columns.items():
            if cf == "time":
                continue
            frame[name] = np.asarray(src[name].values, dtype=float).ravel()
            header_units[name] = str(src[name].attrs.get("units", ""))
        meta = {f"source_{k}": str(v) for k, v in src.attrs.items()
                if isinstance(v, (str, int, float))}
    if len(frame) == 0:
        raise InputDataError("the file has no time steps", path=path)
    ds = _to_dataset(path, frame, columns, header_units, units or {}, timezone,
                     first_data_line=None, processing={})
    ds.attrs.update(meta)
    ds.attrs["source_format"] = "netcdf"
    return ds


def _decode_netcdf_times(var: xr.Variable) -> np.ndarray | None:
    """A time variable (read with ``decode_times=False``) decoded from its CF ``units`` to
    ``datetime64``, or ``None`` where it cannot be (no or bad units, dates numpy cannot
    hold): never cftime objects, never xarray's fallback warning."""
    coder = getattr(getattr(xr, "coders", None), "CFDatetimeCoder", None)
    decode = ({"decode_times": coder(use_cftime=False)} if coder is not None
              else {"use_cftime": False})
    try:
        return xr.decode_cf(xr.Dataset({"t": var.copy()}), **decode)["t"].values
    except (ValueError, OverflowError, TypeError):
        return None


def _require_columns(path: Path, columns: Mapping[str, str], names: list[str],
                     header_line: int) -> None:
    if "time" not in columns:
        raise InputDataError("the column map has no 'time' entry (the timestamp column)",
                             path=path, line=header_line)
    for cf, name in columns.items():
        if name not in names:
            hint = nearest_key(name, names)
            did = f"; did you mean {hint!r}?" if hint else ""
            raise InputDataError(f"column for {cf} not in the header{did} (columns: "
                                 f"{', '.join(names)}); fix [weather.columns] in the site "
                                 f"file", path=path, line=header_line, column=name)


def _read_table(path: Path, *, names: list[str], usecols: list[str], skiprows: int,
                time_column: str) -> pd.DataFrame:
    _check_field_counts(path, skiprows=skiprows, n_fields=len(names))
    # numbers are parsed by the C parser; a column with text in it comes back as text and
    # _numeric() then names the first bad value
    try:
        frame = pd.read_csv(path, skiprows=skiprows, header=None, names=names,
                            usecols=usecols, na_values=_NA_VALUES, keep_default_na=False,
                            skip_blank_lines=False, dtype={time_column: str}, engine="c",
                            on_bad_lines="error")
    except pd.errors.ParserError as exc:
        raise InputDataError(f"cannot parse the rows as comma-separated values ({exc})",
                             path=path) from None
    except pd.errors.EmptyDataError:
        return pd.DataFrame(columns=usecols)
    # a blank line at the very end is harmless; drop trailing all-empty rows
    empty = frame.isna().all(axis=1).to_numpy()
    if empty.any() and empty[-1]:
        keep = len(empty) - int(np.argmin(empty[::-1]))
        if empty.all():
            keep = 0
        frame = frame.iloc[:keep]
    return frame


_QUOTED = re.compile(rb'"[^"\n]*"')
_HOBO_TITLE = re.compile(r'^\ufeff?"?Plot Title:')
_UNIT_IN_NAME = (
    re.compile(r"^[^,]+,\s*(?P<unit>[^(]+?)\s*(?:\(.*\))?$"),      # HOBO: "Temp, °C (LGR...)"
    re.compile(r"^.+?\s+-\s+(?P<unit>\S.*?)\s*$"),                # Davis: "Temp - °C"
    re.compile(r"^.+?\s*[\[(](?P<unit>[^\])]+)[\])]\s*$"),          # "Tair [degC]", "Tair (degC)"
)


def unit_in_column_name(name: str) -> str:
    """The unit written in a column name by a logger's export, or "" (see :func:`read_csv`)."""
    if "GMT" in name or "UTC" in name:      # HOBO's "Date Time, GMT+01:00" is a time zone
        return ""
    for pattern in _UNIT_IN_NAME:
        m = pattern.match(name.strip())
        if m:
            return m.group("unit").strip()
    return ""


def _check_field_counts(path: Path, *, skiprows: int, n_fields: int) -> None:
    """Every data row has as many fields as the header names (a short row would otherwise
    be padded with NaN, a cut-off download or a changed logger program unnoticed)."""
    data = _QUOTED.sub(b"", path.read_bytes())  # commas inside quotes are not separators
    arr = np.frombuffer(data, np.uint8)
    ends = np.flatnonzero(arr == ord("\n"))
    if ends.size == 0 or ends[-1] != arr.size - 1:
        ends = np.append(ends, arr.size)
    starts = np.concatenate(([0], ends[:-1] + 1))
    line_of_comma = np.searchsorted(ends, np.flatnonzero(arr == ord(",")))
    n_sep = np.bincount(line_of_comma, minlength=ends.size)[:ends.size]
    length = ends - starts - (arr[np.maximum(ends - 1, 0)] == ord("\r"))
    n_sep, length = n_sep[skiprows:], length[skiprows:]
    bad = np.flatnonzero((length > 0) & (n_sep != n_fields - 1))
    if bad.size:
        i = int(bad[0])
        raise InputDataError(f"the row has {int(n_sep[i]) + 1} fields but the header names "
                             f"{n_fields} ({bad.size} such row{'s' if bad.size > 1 else ''}): a cut-off row or a changed "
                             f"logger program; repair or remove the row, or split the file "
                             f"where the columns change", path=path, line=skiprows + i + 1)


def _parse_times(path: Path, raw: pd.Series, column: str, timezone: str,
                 first_data_line: int | None, time_format: str | None = None) -> np.ndarray:
    if pd.api.types.is_datetime64_any_dtype(raw.dtype):
        times = pd.DatetimeIndex(raw)
    else:
        text = raw.astype("string").str.strip()
        times = pd.DatetimeIndex(pd.to_datetime(text, format=time_format or "ISO8601",
                                                errors="coerce", utc=False))
        bad = np.flatnonzero(times.isna())
        if bad.size:
            i = int(bad[0])
            value = text.iloc[i]
            line = None if first_data_line is None else first_data_line + i
            shown = "an empty value" if pd.isna(value) or value == "" else repr(str(value))
            expected = (f"expected the format {time_format!r}" if time_format else
                        "expected ISO 8601, e.g. '2019-06-07 12:00:00', or set [weather] "
                        "time_format")
            raise InputDataError(f"unparseable timestamp {shown} ({expected}; {bad.size} such "
                                 f"rows)", path=path,
                                 line=line, column=column)
    if times.tz is None:
        lines = None if first_data_line is None else np.arange(times.size) + first_data_line
        times = localize(times, timezone, path=path, column=column, lines=lines)
    times = times.tz_convert("UTC").tz_localize(None)
    return times.as_unit("ns").to_numpy()


def localize(times: pd.DatetimeIndex, timezone: str, *, path: str | os.PathLike | None,
             column: str | None, lines: np.ndarray | None) -> pd.DatetimeIndex:
    """Place naive local ``times`` in ``timezone``; a time that a daylight-saving change
    skips or repeats there is an error naming its line (``lines``: each time's line)."""
    try:
        return times.tz_localize(timezone, ambiguous="raise", nonexistent="raise")
    except Exception:  # pytz/zoneinfo raise several types for DST problems
        pass
    skipped = times.tz_localize(timezone, ambiguous="NaT", nonexistent="NaT").isna()
    i = int(np.flatnonzero(skipped)[0]) if skipped.any() else 0
    in_gap = times[i:i + 1].tz_localize(timezone, ambiguous=np.array([True]),
                                        nonexistent="NaT").isna()[0]
    what = ("does not exist (the clocks jump forward over it)" if in_gap
            else "is ambiguous (the clocks fall back over it: it occurs twice)")
    n = int(skipped.sum())
    line = None if lines is None else int(lines[i])
    raise InputDataError(
        f"timestamp {times[i]:%Y-%m-%d %H:%M:%S} {what} in time zone {timezone!r}, a zone "
        f"with daylight saving time ({n} such row{'s' if n != 1 else ''}): loggers keep one fixed "
        f"offset all year, so set the time zone to a fixed-offset zone such as 'Etc/GMT-1' "
        f"(UTC+1, central European winter time) or 'Etc/GMT-2' (UTC+2)", path=path, line=line,
        column=column)


def _numeric(path: Path, raw: pd.Series, column: str,
             first_data_line: int | None) -> np.ndarray:
    if raw.dtype.kind in "fiu":
        return raw.to_numpy(dtype=float)
    values = pd.to_numeric(raw, errors="coerce")
    bad = values.isna().to_numpy() & raw.notna().to_numpy()
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        line = None if first_data_line is None else first_data_line + i
        raise InputDataError(f"not a number: {raw.iloc[i]!r} ({int(bad.sum())} such values; "
                             f"missing values should be NAN or empty)", path=path, line=line,
                             column=column)
    return values.to_numpy(dtype=float)


def _to_dataset(path: Path, frame: pd.DataFrame, columns: Mapping[str, str],
                header_units: Mapping[str, str], declared_units: Mapping[str, str],
                timezone: str, *, first_data_line: int | None,
                processing: Mapping[str, str], units_line: int | None = None,
                time_format: str | None = None) -> xr.Dataset:
    tcol = columns["time"]
    times = _parse_times(path, frame[tcol], tcol, timezone, first_data_line, time_format)
    n = len(frame)
    lines = (np.arange(n) + first_data_line) if first_data_line is not None else np.full(n, -1)
    data_vars = {}
    for cf, name in columns.items():
        if cf == "time":
            continue
        values = _numeric(path, frame[name], name, first_data_line)
        file_unit = str(header_units.get(name, "") or "").strip()
        declared = str(declared_units.get(cf, "") or "").strip()
        unit = _resolve_unit(path, cf, name, file_unit, declared, units_line)
        _, offset = unit_conversion(unit, cf)
        if cf == "air_temperature" and offset == 0.0:
            _check_not_kelvin(path, values, name, unit, first_data_line)
        converted = convert_to_canonical(values, unit, cf)
        q = QUANTITIES[cf]
        attrs = {"standard_name": cf, "long_name": q.long_name, "units": q.units,
                 "source_column": name, "source_units": unit}
        if file_unit and file_unit != unit:
            # the header's own spelling, kept beside the declared unit that was used
            attrs["source_header_units"] = file_unit
        if declared:
            attrs["declared_units"] = declared
        if processing.get(name):
            attrs["source_processing"] = processing[name]
        data_vars[cf] = ("time", np.asarray(converted, dtype=float), attrs)
    ds = xr.Dataset(data_vars, coords={
        "time": ("time", times, {"standard_name": "time", "long_name": "time (UTC)",
                                 "source_column": tcol}),
        "source_line": ("time", lines.astype(np.int64),
                        {"long_name": "line of the row in the source file (1-based; -1: n/a)"}),
    })
    ds.attrs.update({"source_file": str(path), "source_sha256": sha256_file(path),
                     "source_timezone": timezone, "Conventions": "CF-1.10"})
    return ds




def _resolve_unit(path: Path, cf: str, column: str, file_unit: str, declared: str,
                  units_line: int | None) -> str:
    """The unit a column is converted from: the header's, or the declared one.

    A declared ``[weather.units]`` entry wins over a header unit that cannot be read as a
    unit of ``cf`` (a logger spelling that neither pint nor the alias table knows); both
    parseable but different is an error, as is no readable unit at all.
    """
    where = {"path": path, "column": column}
    for unit, source in ((file_unit, "the header's"), (declared, "[weather.units]")):
        if unit and len(unit) > MAX_UNIT_CHARS:     # pint's parser is slow past all bound
            raise InputDataError(f"{source} unit for {cf} is {len(unit)} characters long "
                                 f"(a unit is a few: {QUANTITIES[cf].units!r}): a damaged "
                                 f"units line? fix it, or declare [weather.units] {cf}",
                                 line=units_line if source != "[weather.units]" else None,
                                 **where)
    if not file_unit and not declared:
        raise InputDataError(f"no unit for {cf}: the file does not say; declare it in the site "
                             f"file, e.g. [weather.units] {cf} = "
                             f"\"{QUANTITIES[cf].units}\"", **where)
    if declared:
        try:
            unit_conversion(declared, cf)
        except ValueError as exc:
            raise InputDataError(f"[weather.units] {cf} = {declared!r}: {exc}; fix "
                                 f"[weather.units] in the site file", **where) from None
        if not file_unit:
            return declared
        agree = same_unit(file_unit, declared, cf)
        if agree is False or (agree is None and _is_other_quantity(file_unit, cf)):
            raise InputDataError(f"the header gives unit {file_unit!r} but the site file "
                                 f"declares {declared!r} for {cf}; remove or correct "
                                 f"[weather.units] {cf}", line=units_line, **where)
        return declared if agree is None else file_unit
    try:
        unit_conversion(file_unit, cf)
    except UnknownUnitError:
        raise InputDataError(f"unknown unit {file_unit!r} for {cf} in the header (neither "
                             f"pint nor the logger spellings read it); declare the unit in "
                             f"the site file, e.g. [weather.units] {cf} = "
                             f"\"{QUANTITIES[cf].units}\"", line=units_line, **where) from None
    except ValueError as exc:
        raise InputDataError(f"{exc}; fix the header or the column map, or declare "
                             f"[weather.units] {cf}", line=units_line, **where) from None
    return file_unit


def _is_other_quantity(unit: str, cf: str) -> bool:
    """A readable unit that measures something else than ``cf`` (not merely unknown)."""
    try:
        unit_conversion(unit, cf)
    except UnknownUnitError:
        return False
    except ValueError:
        return True
    return False


def _check_not_kelvin(path: Path, values: np.ndarray, column: str, unit: str,
                      first_data_line: int | None) -> None:
    """Refuse air temperatures declared in degC whose values are plainly kelvin."""
    finite = values[np.isfinite(values)]
    if finite.size and np.median(finite) > 150.0:
        i = int(np.flatnonzero(values > 150.0)[0])
        line = None if first_data_line is None else first_data_line + i
        raise InputDataError(f"air temperature values around {np.median(finite):.1f} are in "
                             f"kelvin, but the unit is {unit!r}; declare the unit \"K\" "
                             f"([weather.units] air_temperature = \"K\")", path=path,
                             line=line, column=column)


#: PROMICE (GEUS) variable names -> CF standard names (pypromice's variable table)
PROMICE_NAMES = {
    "p_u": "air_pressure", "t_u": "air_temperature", "rh_u": "relative_humidity",
    "wspd_u": "wind_speed", "wdir_u": "wind_from_direction",
    "dsr": "surface_downwelling_shortwave_flux_in_air",
    "usr": "surface_upwelling_shortwave_flux_in_air",
    "dlr": "surface_downwelling_longwave_flux_in_air",
    "ulr": "surface_upwelling_longwave_flux_in_air",
}
#: The Stefan-Boltzmann constant as pypromice uses it. [W m-2 K-4]
_SIGMA_PROMICE = 5.67e-8


def read_promice_tx(path: str | os.PathLike, *, columns: Mapping[str, str] | None = None,
                    units: Mapping[str, str] | None = None, timezone: str = "UTC",
                    station_config: str | os.PathLike | None = None) -> xr.Dataset:
    """Read a PROMICE station's transmitted (TX) hourly file, with its ``station_config.toml``.

    The file is comma-separated without a header; its columns are named by the config's
    ``columns`` (``SKIP_*`` are not variables). Rows have different lengths (the hourly
    message; every 6 h or daily a longer one with the sonic rangers, ice temperatures,
    GPS...); missing trailing fields and the config's ``nodata`` codes are NaN, and fields
    beyond the named ones are ignored. The logger's engineering values are converted as
    pypromice's L0 to L1 step does: shortwave = value * 10 / ``dsr_eng_coef`` (``usr``);
    longwave = value * 10 / ``dlr_eng_coef`` + sigma (t_rad + 273.15)^4 (``ulr``; the
    thermopile's signal plus the radiometer's own emission); pressure in hPa, temperature
    in °C, humidity in %, wind in m s-1 as sent. ``columns`` may add PROMICE names under CF
    keys (e.g. ``distance_to_surface = "z_stake"``: the stake's sonic ranger, raw metres;
    the sound-speed correction is applied where the weather is loaded). Times are UTC; an
    hourly average is stamped at the end of its hour (the CR1000X logger), so
    ``time_label = "end"`` (the default).

    Parameters
    ----------
    path : The transmitted file.
    columns : Extra CF name -> PROMICE name (the radiation, temperature, humidity,
        pressure and wind are always read).
    units : Ignored beyond checking (the units are fixed by the format).
    timezone : Must be UTC (PROMICE times are).
    station_config : The station's ``station_config.toml`` (default: beside ``path``).
    """
    import tomllib

    path = Path(path)
    _check_file(path, "PROMICE transmitted file")
    cfg_path = Path(station_config) if station_config else path.parent / "station_config.toml"
    if not cfg_path.is_file():
        raise InputDataError(f"no station_config.toml at {cfg_path}: a PROMICE file needs its "
                             f"station's configuration (column names, radiometer "
                             f"coefficients); give [weather] station_config", path=path)
    try:
        cfg = tomllib.loads(cfg_path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise InputDataError(f"cannot read {cfg_path.name}: {exc}", path=cfg_path) from None
    table = next((v for v in cfg.values() if isinstance(v, dict) and "columns" in v), cfg)
    names = table.get("columns") or cfg.get("columns")
    if not names:
        raise InputDataError("the station config has no 'columns' list", path=cfg_path)
    coef = {k: float(table[k]) for k in ("dsr_eng_coef", "usr_eng_coef", "dlr_eng_coef",
                                         "ulr_eng_coef") if k in table}
    nodata = [str(v) for v in cfg.get("nodata", table.get("nodata", ["-999", "NAN"]))]
    if timezone != "UTC":
        raise InputDataError(f"PROMICE times are UTC; [weather] timezone is {timezone!r}",
                             path=path)
    wanted = dict(PROMICE_NAMES)
    for cf, name in (columns or {}).items():
        if cf != "time":
            wanted[name] = cf
    missing = [n for n in [*wanted, "t_rad"] if n not in names]
    if missing:
        raise InputDataError(f"the station config's columns lack {', '.join(missing)}",
                             path=cfg_path)
    width = len(names)
    rows, lines = [], []
    with open(path, encoding="utf-8", errors="replace") as fh:
        for number, text in enumerate(fh, start=1):
            text = text.strip()
            if not text:
                continue
            fields = text.split(",")[:width]
            if len(fields) < 13:
                raise InputDataError(f"a row of {len(fields)} fields: the hourly message has "
                                     f"13 (a cut-off transmission?)", path=path, line=number)
            rows.append(fields + [""] * (width - len(fields)))
            lines.append(number)
    if not rows:
        raise InputDataError("the file has no rows", path=path, line=1)
    frame = pd.DataFrame(rows, columns=names)
    t_text = frame["time"].str.strip()
    times = pd.to_datetime(t_text, format="%Y-%m-%d %H:%M:%S", errors="coerce")
    bad = np.flatnonzero(times.isna().to_numpy())
    if bad.size:
        i = int(bad[0])
        raise InputDataError(f"unparseable timestamp {t_text.iloc[i]!r} (expected "
                             f"YYYY-MM-DD HH:MM:SS, UTC)", path=path, line=lines[i],
                             column="time")

    def num(name):
        raw = frame[name].str.strip().replace(dict.fromkeys(nodata, ""))
        values = pd.to_numeric(raw, errors="coerce")
        text_bad = values.isna().to_numpy() & (raw != "").to_numpy()
        if text_bad.any():
            i = int(np.flatnonzero(text_bad)[0])
            raise InputDataError(f"not a number: {raw.iloc[i]!r}", path=path, line=lines[i],
                                 column=name)
        return values.to_numpy(dtype=float)

    emission = _SIGMA_PROMICE * (num("t_rad") + 273.15) ** 4
    data_vars = {}
    for name, cf in wanted.items():
        x = num(name)
        how = "as transmitted"
        if name in ("dsr", "usr") and f"{name}_eng_coef" in coef:
            x = x * 10.0 / coef[f"{name}_eng_coef"]
            how = f"value * 10 / {name}_eng_coef ({coef[f'{name}_eng_coef']:g})"
        elif name == "z_pt" and all(k in table for k in ("pt_z_coef", "pt_z_factor",
                                                          "pt_z_p_coef", "pt_antifreeze")):
            # pypromice's getPressDepth: the antifreeze column's density, the air pressure
            rho_af = {50: 1092.0, 100: 1145.0}.get(int(table["pt_antifreeze"]))
            if rho_af is None:
                raise InputDataError(f"pt_antifreeze = {table['pt_antifreeze']}: only 50 or "
                                     f"100 % are known", path=cfg_path)
            x = (x * float(table["pt_z_coef"]) * float(table["pt_z_factor"]) * 998.0 / rho_af
                 + 100.0 * (float(table["pt_z_p_coef"]) - num("p_u")) / (rho_af * 9.81))
            how = ("z_pt * pt_z_coef * pt_z_factor * 998 / rho_af + 100 (pt_z_p_coef - p_u) "
                   f"/ (rho_af g), rho_af = {rho_af:g} (the pressure transducer's depth "
                   f"below the surface)")
        elif name in ("dlr", "ulr") and f"{name}_eng_coef" in coef:
            x = x * 10.0 / coef[f"{name}_eng_coef"] + emission
            how = (f"value * 10 / {name}_eng_coef ({coef[f'{name}_eng_coef']:g}) + "
                   f"5.67e-8 (t_rad + 273.15)^4")
        q = QUANTITIES[cf]
        data_vars[cf] = ("time", x, {"standard_name": cf, "long_name": q.long_name,
                                     "units": q.units, "source_column": name,
                                     "source_units": q.units, "source_conversion": how})
    order = np.argsort(times.to_numpy(), kind="stable")
    t = times.to_numpy().astype("datetime64[ns]")[order]
    dup = np.flatnonzero(np.diff(t.astype(np.int64)) == 0)
    keep = np.ones(t.size, bool)
    keep[dup + 1] = False                       # a repeated transmission: the first copy
    ds = xr.Dataset({k: (d, v[order][keep], a) for k, (d, v, a) in data_vars.items()},
                    coords={"time": ("time", t[keep], {"standard_name": "time",
                                                       "long_name": "time (UTC)",
                                                       "source_column": "time"}),
                            "source_line": ("time", np.asarray(lines)[order][keep]
                                            .astype(np.int64),
                                            {"long_name": "line of the row in the source "
                                                          "file (1-based)"})})
    ds.attrs.update({"source_file": str(path), "source_sha256": sha256_file(path),
                     "source_timezone": "UTC", "Conventions": "CF-1.10",
                     "source_format": "promice-tx",
                     "source_station_config": str(cfg_path),
                     "source_station_id": str(cfg.get("station_id", "")),
                     "source_logger_model": str(cfg.get("logger_type", ""))})
    return ds
