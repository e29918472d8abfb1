"""The weather vocabulary: CF standard names, their canonical units, and unit conversion.

Every reader maps the source's column names onto these names and converts the values to
the canonical unit once, where the data enter; everything downstream is unit-free floats
in these units. Units are read by pint, with a small table of the spellings that loggers
and their exports write (:data:`LOGGER_ALIASES`).
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Quantity:
    """One variable of the vocabulary."""

    standard_name: str
    units: str
    long_name: str
    #: Physically plausible range in ``units`` (values outside are flagged out_of_range).
    valid_min: float
    valid_max: float


QUANTITIES: dict[str, Quantity] = {q.standard_name: q for q in (
    # -60..+40 degC: the plausible air temperatures at a glacier station (issue 16)
    Quantity("air_temperature", "degC", "air temperature", -60.0, 40.0),
    Quantity("surface_downwelling_shortwave_flux_in_air", "W m-2",
             "incoming (global) shortwave radiation", -20.0, 1500.0),
    Quantity("surface_upwelling_shortwave_flux_in_air", "W m-2",
             "reflected shortwave radiation", -20.0, 1400.0),
    Quantity("surface_downwelling_longwave_flux_in_air", "W m-2",
             "incoming longwave radiation", 50.0, 600.0),
    Quantity("surface_upwelling_longwave_flux_in_air", "W m-2",
             "outgoing longwave radiation", 100.0, 700.0),
    Quantity("wind_speed", "m s-1", "wind speed", 0.0, 75.0),
    Quantity("wind_from_direction", "degree", "wind direction (from)", 0.0, 360.0),
    Quantity("relative_humidity", "%", "relative humidity", 0.0, 105.0),
    Quantity("air_pressure", "hPa", "air pressure", 300.0, 1100.0),
    # not a CF standard name: the station's own ablation sensor (sonic ranger: distance
    # from the sensor down to the surface; stake: the exposed length), [melt] ablation_column
    Quantity("distance_to_surface", "m", "distance from the ablation sensor to the surface",
             0.0, 30.0),
)}

#: The ablation sensor's reading (not a CF standard name; see :data:`QUANTITIES`).
DISTANCE_TO_SURFACE = "distance_to_surface"

#: Shortwave fluxes: small negative night values are a sensor offset (set to 0, flagged).
SHORTWAVE = ("surface_downwelling_shortwave_flux_in_air",
             "surface_upwelling_shortwave_flux_in_air")

#: The canonical units as pint spells them.
_PINT_CANONICAL = {"degC": "degC", "W m-2": "W/m^2", "m s-1": "m/s", "degree": "degree",
                   "%": "percent", "hPa": "hPa", "m": "m", "mm": "mm"}

#: Logger and export spellings that pint does not read as they are written (Campbell
#: Short Cut / CRBasic, HOBOware, Davis WeatherLink, UDUNITS/CF), keyed in lower case,
#: mapped to a spelling pint reads. Everything else goes to pint as written (after CF
#: exponents such as ``m s-1`` are rewritten ``m*s**-1``).
LOGGER_ALIASES: dict[str, str] = {
    # temperature (Campbell "Deg C", "Celsius"; HOBO "°C"; CF "degree_Celsius"/"Celsius")
    "deg c": "degC", "degc": "degC", "deg_c": "degC", "°c": "degC", "º c": "degC",
    "ºc": "degC", "c": "degC", "celsius": "degC", "degrees c": "degC",
    "degree_celsius": "degC", "degrees_celsius": "degC", "deg. c": "degC",
    "deg f": "degF", "degf": "degF", "°f": "degF", "ºf": "degF", "f": "degF",
    "fahrenheit": "degF", "degree_fahrenheit": "degF", "k": "K", "kelvin": "K",
    "deg k": "K",
    # angles (Campbell "Deg", "degrees"; CF "degree", "degrees"; HOBO "ø" in old exports)
    "deg": "degree", "degs": "degree", "degrees": "degree", "°": "degree", "º": "degree",
    "deg.": "degree", "degrees_true": "degree", "degree_true": "degree",
    # radiation (Campbell "W/meter^2", "W/meter2", "W/m2"; HOBO "W/m²"; CF "W m-2")
    "w/m2": "W/m^2", "w/meter2": "W/m^2", "w/meter^2": "W/m^2", "w/m²": "W/m^2",
    "wm-2": "W/m^2", "w.m-2": "W/m^2", "w m^-2": "W/m^2", "w/sq m": "W/m^2",
    "watts/meter^2": "W/m^2", "watts/m^2": "W/m^2", "watt/m2": "W/m^2",
    # speed (Campbell "meters/second"; Davis "mph", "km/h", "knots")
    "meters/second": "m/s", "m/sec": "m/s", "meters/sec": "m/s", "mps": "m/s",
    "kph": "km/h", "kmh": "km/h", "kt": "knot", "kts": "knot", "knots": "knot",
    "mph": "mile/hour",
    # humidity and fractions ("%RH" of HOBO, CF "1")
    "%": "percent", "% rh": "percent", "%rh": "percent", "rh%": "percent",
    "percent": "percent", "1": "dimensionless", "fraction": "dimensionless",
    # pressure (Campbell "mbar", "hPa"; Davis "in Hg", "mb"; HOBO "kPa")
    "mb": "mbar", "millibar": "mbar", "millibars": "mbar", "in hg": "inch_Hg",
    "inhg": "inch_Hg", "in": "inch", "mmhg": "mmHg", "mm hg": "mmHg",
    # lengths (precipitation, sonic rangers)
    "meters": "m", "metres": "m", "millimeters": "mm", "millimetres": "mm",
}

_CF_EXPONENT = re.compile(r"(?<=[A-Za-z])(-?\d+)(?![\w.])")


@functools.lru_cache(maxsize=1)
def _registry():
    import pint

    return pint.UnitRegistry(autoconvert_offset_to_baseunit=True)


#: The longest unit spelling read: a longer header field is no unit, and the readers refuse
#: it naming the line (pint's parser is superlinear in the length: 2, 4 and 8 kB took 0.5,
#: 1.4 and 7 s, loaded; a 140 kB field drawn by the reader fuzz ran for minutes). The longest
#: real spelling seen is about 20 characters.
MAX_UNIT_CHARS = 64


@functools.lru_cache(maxsize=512)
def parse_unit(unit: str):
    """The pint unit of a spelling (logger alias, pint or CF/UDUNITS form), or None.

    ``unit`` is matched case-insensitively against :data:`LOGGER_ALIASES` first; otherwise
    pint reads it, with CF exponents (``m s-1``, ``W m-2``, ``meter2``) rewritten as powers.
    """
    text = str(unit).strip().replace("²", "^2").replace("³", "^3").replace("µ", "u")
    if not text or len(text) > MAX_UNIT_CHARS:
        return None   # (pint's parser takes minutes on a 100 kB field: no unit is that long)
    text = LOGGER_ALIASES.get(text.lower(), text)
    ureg = _registry()
    for candidate in (text, _CF_EXPONENT.sub(r"**\1", text).replace(" ", "*")):
        try:
            parsed = ureg.parse_units(candidate)
        except Exception:  # pint raises several types for strings it cannot read
            continue
        return parsed
    return None


def unit_conversion(unit: str, standard_name: str) -> tuple[float, float]:
    """(scale, offset) with value_canonical = value * scale + offset, for ``unit`` given
    for ``standard_name`` (its canonical unit: :data:`QUANTITIES`).

    Raises :class:`UnknownUnitError` when no spelling of ``unit`` is known, and
    ``ValueError`` when it measures another quantity (e.g. ``W/m2`` for a temperature,
    ``degree`` for a humidity: pint counts both angles and percent as dimensionless, so
    their root units are compared, not only their dimensions).
    """
    target = QUANTITIES[standard_name].units
    parsed = parse_unit(unit)
    if parsed is None:
        raise UnknownUnitError(f"unknown unit {unit!r} for {standard_name} (neither pint nor "
                               f"the logger spellings know it; {standard_name} is in "
                               f"{target!r})")
    ureg = _registry()
    goal = ureg.parse_units(_PINT_CANONICAL[target])
    if ureg.get_root_units(parsed)[1] != ureg.get_root_units(goal)[1]:
        raise ValueError(f"unit {unit!r} is not a unit of {standard_name} (expected a unit "
                         f"convertible to {target!r})")
    zero, one = ureg.Quantity(np.array([0.0, 1.0]), parsed).to(goal).magnitude
    return float(one - zero), float(zero)


class UnknownUnitError(ValueError):
    """A unit spelling that neither pint nor the logger aliases can read."""


def convert_to_canonical(values: np.ndarray, unit: str, standard_name: str) -> np.ndarray:
    """Convert ``values`` given in ``unit`` to the canonical unit of ``standard_name``.

    Raises ``ValueError`` (the caller adds file and column) when the unit is unknown or
    measures another quantity (see :func:`unit_conversion`).
    """
    scale, offset = unit_conversion(unit, standard_name)
    if scale == 1.0 and offset == 0.0:
        return values
    return values * scale + offset


def same_unit(a: str, b: str, standard_name: str) -> bool | None:
    """Whether two spellings give the same conversion for ``standard_name`` (None when
    either cannot be read as a unit of it)."""
    try:
        ca, cb = unit_conversion(a, standard_name), unit_conversion(b, standard_name)
    except ValueError:
        return None
    return bool(np.allclose(ca, cb, rtol=1e-9, atol=1e-9))
