"""Provenance records attached to every output (CSV header comments, netCDF and JSON)."""

from __future__ import annotations

import datetime as _dt
import os
import platform
import sys
from collections.abc import Iterable, Mapping
from typing import Any

from dirtcone import __version__
from dirtcone.config import to_mapping
from dirtcone.io import sha256_file


def provenance(*, config: Any = None, inputs: Iterable[str | os.PathLike] = (),
               seeds: Mapping[str, int] | None = None, command: str | None = None,
               extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """A JSON-ready record: dirtcone's version, Python, time, config, input hashes, seeds."""
    record: dict[str, Any] = {
        "software": "dirtcone",
        "version": __version__,
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "created_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
    }
    if command is not None:
        record["command"] = command
    if config is not None:
        record["config"] = to_mapping(config)
    hashes = {str(p): sha256_file(p) for p in inputs}
    if hashes:
        record["inputs_sha256"] = hashes
    if seeds:
        record["seeds"] = dict(seeds)
    if extra:
        record.update(extra)
    return record


def csv_header_lines(record: Mapping[str, Any]) -> list[str]:
    """Provenance as ``# key: value`` comment lines for the top of a CSV file.

    pandas reads such files with ``pd.read_csv(path, comment="#")``.
    """
    import json

    return [f"# {key}: {json.dumps(value, default=str)}" for key, value in record.items()]
