"""The site file's ``[site]`` and ``[weather]`` tables, as frozen configuration objects.

A site file (TOML) also holds tables that other parts of dirtcone own (``[camera]``,
``[[cones]]``, ``[model]``...): :func:`load_site` ignores those and validates its own
strictly (unknown keys are errors, with the nearest valid key).

Relative paths (``[weather] file``) are taken from the folder of the site file.
"""

from __future__ import annotations

import dataclasses
import os
import types
from collections.abc import Mapping
from pathlib import Path

from dirtcone.config import check_timezone, from_mapping, load_toml, refuse_unknown, require
from dirtcone.errors import ConfigError
from dirtcone.weather.vocabulary import QUANTITIES, unit_conversion

FORMATS = ("toa5", "csv", "netcdf", "promice")


def _empty() -> Mapping[str, str]:
    return types.MappingProxyType({})


_check_zone = check_timezone


@dataclasses.dataclass(frozen=True)
class SiteConfig:
    """``[site]``: where the cones are.

    Attributes
    ----------
    altitude_m : Altitude of the measurement site (the ice surface). [m a.s.l.]
    name : A label for outputs.
    latitude_deg, longitude_deg : Position, for the record. [degree]
    timezone : Time zone of timestamps without a UTC offset in the site's own observation
        files (the ablation CSV of ``fit-melt``); default UTC. IANA name; prefer a
        fixed-offset zone (``Etc/GMT-1`` = UTC+1) to one with daylight saving time.
    """

    altitude_m: float
    name: str | None = None
    latitude_deg: float | None = None
    longitude_deg: float | None = None
    timezone: str | None = None

    def __post_init__(self):
        require(-500.0 < self.altitude_m < 9000.0, "altitude_m",
                f"must lie between -500 and 9000 m, got {self.altitude_m}")
        if self.latitude_deg is not None:
            require(-90.0 <= self.latitude_deg <= 90.0, "latitude_deg",
                    f"must lie in [-90, 90], got {self.latitude_deg}")
        if self.longitude_deg is not None:
            require(-180.0 <= self.longitude_deg <= 360.0, "longitude_deg",
                    f"must lie in [-180, 360], got {self.longitude_deg}")
        if self.timezone is not None:
            _check_zone(self.timezone)


@dataclasses.dataclass(frozen=True)
class QCConfig:
    """``[weather.qc]``: thresholds of the quality control (all optional).

    Attributes
    ----------
    night_shortwave_floor_W_m2 : Negative shortwave down to this value is a sensor offset
        (set to 0 and flagged); below it the value is out of range. [W m-2]
    spike_K : A temperature that departs from its running median (7 samples) by more than
        this is a spike. [K]
    stuck_samples : This many equal consecutive values are a stuck sensor (shortwave at 0
        and humidity at 100 % exempt; wind at exactly 0 is a frozen anemometer). [-]
    max_fill_gap_minutes : Gaps (missing or flagged samples) up to this long are bridged by
        linear interpolation when the series drives a melt model (reported as a warning);
        longer gaps inside the observed period are an error. [min]
    """

    night_shortwave_floor_W_m2: float = -20.0
    spike_K: float = 5.0
    stuck_samples: int = 36
    max_fill_gap_minutes: float = 120.0

    def __post_init__(self):
        require(self.night_shortwave_floor_W_m2 <= 0.0, "night_shortwave_floor_W_m2",
                f"must be <= 0, got {self.night_shortwave_floor_W_m2}")
        require(self.spike_K > 0.0, "spike_K", f"must be positive, got {self.spike_K}")
        require(self.stuck_samples >= 3, "stuck_samples",
                f"must be at least 3, got {self.stuck_samples}")
        require(self.max_fill_gap_minutes >= 0.0, "max_fill_gap_minutes",
                f"must be >= 0, got {self.max_fill_gap_minutes}")


@dataclasses.dataclass(frozen=True)
class WeatherConfig:
    """``[weather]``: the station log and how to bring it to the site.

    Attributes
    ----------
    file : The station log (relative to the site file's folder).
    format : ``toa5`` (Campbell), ``csv`` (with ``columns``), ``netcdf`` (CF) or
        ``promice`` (a PROMICE station's transmitted file, with ``station_config``).
    station_altitude_m : Altitude of the station's temperature sensor. [m a.s.l.]
    timezone : Time zone of the file's timestamps (IANA name); outputs are in UTC. Loggers
        keep one fixed offset all year (usually winter time), so use a fixed-offset zone
        such as ``Etc/GMT-1`` (= UTC+1; note the inverted sign): a zone with daylight
        saving time (``Europe/Zurich``) would shift summer data by an hour.
    lapse_rate_K_per_km : Temperature decrease with altitude. [K km-1]
    columns : CF standard name -> column name in the file (``time`` for the timestamps).
    units : CF standard name -> unit, for columns whose header gives none.
    shortwave_factor : Site/station ratio applied to both shortwave fluxes (shading,
        sensor tilt). [-]
    wind_factor : Site/station ratio of wind speed (exposure, sensor height). [-]
    time_label : Whether a timestamp labels the ``end`` of its averaging interval
        (Campbell's convention) or its ``start``.
    time_format : strftime codes of timestamps that are not ISO 8601 (csv only), e.g.
        ``%m/%d/%y %I:%M:%S %p`` for a HOBOware export.
    qc : Quality-control thresholds.
    """

    file: Path
    station_altitude_m: float
    format: str = "toa5"
    timezone: str = "UTC"
    lapse_rate_K_per_km: float = 6.5
    columns: dict[str, str] = dataclasses.field(default_factory=_empty)
    units: dict[str, str] = dataclasses.field(default_factory=_empty)
    shortwave_factor: float = 1.0
    wind_factor: float = 1.0
    time_label: str = "end"
    time_format: str | None = None
    qc: QCConfig = dataclasses.field(default_factory=QCConfig)
    #: ``promice`` only: the station's ``station_config.toml`` (column names, radiometer
    #: coefficients; default: beside the file), relative to the site file's folder
    station_config: Path | None = None

    def __post_init__(self):
        require(self.format in FORMATS, "format",
                f"must be one of {', '.join(FORMATS)}, got {self.format!r}")
        require(-500.0 < self.station_altitude_m < 9000.0, "station_altitude_m",
                f"must lie between -500 and 9000 m, got {self.station_altitude_m}")
        require(0.0 <= self.lapse_rate_K_per_km <= 12.0, "lapse_rate_K_per_km",
                f"must lie in [0, 12] K/km (dry adiabatic is 9.8), got "
                f"{self.lapse_rate_K_per_km}")
        # site/station ratios: shading or exposure changes a flux a few fold, not more
        require(0.0 < self.shortwave_factor <= 5.0, "shortwave_factor",
                f"must lie in (0, 5] (a site/station ratio), got {self.shortwave_factor}")
        require(0.0 < self.wind_factor <= 10.0, "wind_factor",
                f"must lie in (0, 10] (a site/station ratio), got {self.wind_factor}")
        require(self.time_label in ("end", "start"), "time_label",
                f"must be 'end' or 'start', got {self.time_label!r}")
        _check_zone(self.timezone)
        if self.time_format is not None:
            require(self.format == "csv", "time_format",
                    f"applies to format = \"csv\" only (TOA5 and netCDF times are "
                    f"standard), got format {self.format!r}")
            require("%" in self.time_format, "time_format",
                    f"must be strftime codes such as '%d.%m.%Y %H:%M', got "
                    f"{self.time_format!r}")
        for key, unit in self.units.items():
            if key in QUANTITIES:
                try:
                    unit_conversion(str(unit), key)
                except ValueError as exc:
                    raise ConfigError(f"[units] {key} = {unit!r}: {exc}") from None
        valid = ("time", *QUANTITIES)
        for table, mapping in (("columns", self.columns), ("units", self.units)):
            for key in mapping:
                refuse_unknown([key], valid, what="variable", where=f"[{table}]",
                               listed="valid")
        if self.format == "csv":
            require("time" in self.columns, "columns",
                    "a csv station file needs columns.time (the timestamp column)")


SENSORS = ("sonic", "stake", "depth")


@dataclasses.dataclass(frozen=True)
class AblationSensorConfig:
    """``[melt] ablation_column`` and ``ablation_sensor``: the station's own ablation sensor.

    Attributes
    ----------
    ablation_column : Column of the station log with the sensor's reading (a distance to
        the surface, growing as the ice lowers; its unit from the header or
        ``[weather.units] distance_to_surface``).
    ablation_sensor : ``sonic`` (a sonic ranger such as the SR50: corrected for the speed
        of sound with the station's air temperature) or ``stake`` (an ablation stake's
        exposed length, or a draw-wire: no correction) or ``depth`` (a pressure
        transducer drilled into the ice: its depth below the surface, which shrinks as the
        ice lowers; readings more than 0.1 m from the median of their 24 h neighbourhood
        are dropped as spikes).
    reset_threshold_m : A jump between consecutive readings larger than this (in either
        direction) is a maintenance reset (the sensor or stake re-set), joined so that the
        lowering continues; far above the melt of one logging interval. [m]
    max_reset_gap_hours : A reset whose readings on either side are further apart than
        this cannot be joined (the melt across it is unknown): an error. [h]
    """

    ablation_column: str
    ablation_sensor: str = "sonic"
    reset_threshold_m: float = 0.15
    max_reset_gap_hours: float = 6.0

    def __post_init__(self):
        require(bool(self.ablation_column), "ablation_column", "must name a column")
        require(self.ablation_sensor in SENSORS, "ablation_sensor",
                f"must be one of {', '.join(SENSORS)}, got {self.ablation_sensor!r}")
        require(self.reset_threshold_m > 0, "reset_threshold_m",
                f"must be positive, got {self.reset_threshold_m}")
        require(self.max_reset_gap_hours > 0, "max_reset_gap_hours",
                f"must be positive, got {self.max_reset_gap_hours}")


#: The [melt] keys this module reads (the pipeline owns the rest of [melt]).
_SENSOR_KEYS = ("ablation_column", "ablation_sensor", "reset_threshold_m",
                "max_reset_gap_hours")


@dataclasses.dataclass(frozen=True)
class Site:
    """The parts of a site file that the weather and melt code use."""

    path: Path
    site: SiteConfig
    weather: WeatherConfig
    sensor: AblationSensorConfig | None = None

    @property
    def weather_file(self) -> Path:
        """The station log's path, resolved against the site file's folder."""
        f = self.weather.file
        return f if f.is_absolute() else (self.path.parent / f)

    @property
    def station_config(self) -> Path | None:
        """``[weather] station_config`` (promice), resolved like the file."""
        f = self.weather.station_config
        if f is None:
            return None
        f = Path(f)
        return f if f.is_absolute() else (self.path.parent / f)


def load_site(path: str | os.PathLike) -> Site:
    """Read ``[site]`` and ``[weather]`` from a site file (other tables are ignored)."""
    path = Path(path)
    data = load_toml(path)
    name = path.name
    for table in ("site", "weather"):
        if table not in data:
            raise ConfigError(f"{path}: missing table [{table}] (see docs/weather.md for the "
                              f"site file's layout)")
    site = from_mapping(SiteConfig, data["site"], where=f"{name} [site]")
    weather = from_mapping(WeatherConfig, data["weather"], where=f"{name} [weather]")
    melt = data.get("melt", {})
    sensor = None
    if isinstance(melt, Mapping) and "ablation_column" in melt:
        sensor = from_mapping(AblationSensorConfig,
                              {k: v for k, v in melt.items() if k in _SENSOR_KEYS},
                              where=f"{name} [melt]")
    elif isinstance(melt, Mapping) and any(k in melt for k in _SENSOR_KEYS):
        raise ConfigError(f"{name} [melt]: ablation_sensor and its options need "
                          f"ablation_column (the station log's column of the sensor)")
    return Site(path=path, site=site, weather=weather, sensor=sensor)
