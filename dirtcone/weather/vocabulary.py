"""The weather vocabulary: CF standard names, their canonical units, and unit conversion.

Every reader maps the source's column names onto these names and converts the values to
the canonical unit once, where the data enter; everything downstream is unit-free floats
in these units.
"""

from __future__ import annotations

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
    Quantity("air_temperature", "degC", "air temperature", -60.0, 50.0),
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
)}

#: Shortwave fluxes: small negative night values are a sensor offset (set to 0, flagged).
SHORTWAVE = ("surface_downwelling_shortwave_flux_in_air",
             "surface_upwelling_shortwave_flux_in_air")

#: Spellings of units seen in logger headers, mapped to (canonical unit, scale, offset):
#: value_canonical = value * scale + offset.
_UNIT_ALIASES: dict[str, tuple[str, float, float]] = {
    # temperature
    "degc": ("degC", 1.0, 0.0), "celsius": ("degC", 1.0, 0.0), "deg c": ("degC", 1.0, 0.0),
    "°c": ("degC", 1.0, 0.0), "c": ("degC", 1.0, 0.0), "deg_c": ("degC", 1.0, 0.0),
    "k": ("degC", 1.0, -273.15), "kelvin": ("degC", 1.0, -273.15),
    "degf": ("degC", 5.0 / 9.0, -32.0 * 5.0 / 9.0), "°f": ("degC", 5.0 / 9.0, -32.0 * 5.0 / 9.0),
    # radiation
    "w/m2": ("W m-2", 1.0, 0.0), "w m-2": ("W m-2", 1.0, 0.0), "w/m^2": ("W m-2", 1.0, 0.0),
    "w m^-2": ("W m-2", 1.0, 0.0), "wm-2": ("W m-2", 1.0, 0.0), "w.m-2": ("W m-2", 1.0, 0.0),
    # speed
    "m/s": ("m s-1", 1.0, 0.0), "m s-1": ("m s-1", 1.0, 0.0), "m s^-1": ("m s-1", 1.0, 0.0),
    "km/h": ("m s-1", 1.0 / 3.6, 0.0), "km h-1": ("m s-1", 1.0 / 3.6, 0.0),
    "kt": ("m s-1", 0.514444, 0.0), "knots": ("m s-1", 0.514444, 0.0),
    # direction
    "degree": ("degree", 1.0, 0.0), "degrees": ("degree", 1.0, 0.0), "deg": ("degree", 1.0, 0.0),
    "°": ("degree", 1.0, 0.0),
    # humidity
    "%": ("%", 1.0, 0.0), "percent": ("%", 1.0, 0.0), "1": ("%", 100.0, 0.0),
    # pressure
    "hpa": ("hPa", 1.0, 0.0), "mbar": ("hPa", 1.0, 0.0), "mb": ("hPa", 1.0, 0.0),
    "pa": ("hPa", 0.01, 0.0), "kpa": ("hPa", 10.0, 0.0),
}


def canonical_unit(unit: str) -> tuple[str, float, float] | None:
    """(canonical unit, scale, offset) for a unit spelling, or None when unknown."""
    return _UNIT_ALIASES.get(unit.strip().lower())


def convert_to_canonical(values: np.ndarray, unit: str, standard_name: str) -> np.ndarray:
    """Convert ``values`` given in ``unit`` to the canonical unit of ``standard_name``.

    Raises ``ValueError`` (the caller adds file and column) when the unit is unknown or
    measures another quantity (e.g. ``W/m2`` for a temperature).
    """
    target = QUANTITIES[standard_name].units
    spec = canonical_unit(unit)
    if spec is None:
        raise ValueError(f"unknown unit {unit!r} (known for {standard_name}: "
                         f"{', '.join(sorted(known_spellings(target)))})")
    canon, scale, offset = spec
    if canon != target:
        raise ValueError(f"unit {unit!r} is not a unit of {standard_name} (expected a unit "
                         f"convertible to {target!r})")
    if scale == 1.0 and offset == 0.0:
        return values
    return values * scale + offset


def known_spellings(canonical: str) -> list[str]:
    """The unit spellings that convert to ``canonical``."""
    return [k for k, (c, _, _) in _UNIT_ALIASES.items() if c == canonical]
