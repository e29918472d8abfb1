"""Small readers of the tables dirtcone writes, and the UTC time stamps they carry."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def read_csv(path: Path):
    """A CSV written by dirtcone (its provenance in `#` lines)."""
    import pandas as pd

    return pd.read_csv(path, comment="#")


def to_utc64(series) -> np.ndarray:
    """ISO time stamps (any offset) as naive UTC ``datetime64[ns]``."""
    import pandas as pd

    return pd.to_datetime(series, utc=True).dt.tz_localize(None).to_numpy(
        dtype="datetime64[ns]")


def iso_utc(times) -> list[str]:
    """UTC times as ``YYYY-MM-DDTHH:MM:SS`` strings (to the second)."""
    return [str(t)[:19] for t in np.asarray(times, dtype="datetime64[s]")]
