"""The cone model's fit names, in one table (light: the CLI builds its parser from it)."""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

#: the site file's and the CLI's fit names -> the parameter they fit (None: no fit)
FIT_ALIASES: Mapping[str, str | None] = MappingProxyType({
    "f": "f", "theta": "theta_deg", "delta": "delta_m", "A": "A", "none": None,
    "theta_deg": "theta_deg", "delta_m": "delta_m"})
