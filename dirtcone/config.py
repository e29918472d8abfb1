"""Configuration: frozen dataclasses loaded from TOML and validated on load.

A configuration class is a frozen :func:`dataclasses.dataclass` whose fields carry
types (``float``, ``int``, ``str``, ``bool``, ``tuple[...]``, ``X | None``, nested
dataclasses). :func:`from_mapping` builds one from a parsed TOML table and names the
offending key in every message: an unknown key (with the nearest valid one), a missing
key, a value of the wrong type. Range checks live in the class's ``__post_init__`` and
raise :class:`~dirtcone.errors.ConfigError` through :func:`require`; ``from_mapping``
prefixes them with where the table came from (``site.toml [weather]``).

There is no global configuration: every function takes the objects it needs.
"""

from __future__ import annotations

import collections.abc
import dataclasses
import difflib
import math
import os
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

from dirtcone.errors import ConfigError, InputNotFoundError

T = TypeVar("T")


#: the largest configuration file read [bytes] (a site of 100 cones is about 30 kB)
MAX_TOML_BYTES = 4_000_000
#: the deepest nesting of arrays and inline tables accepted
MAX_TOML_DEPTH = 32


def _toml_text(path: Path, data: bytes) -> str:
    """The file's bytes as text: UTF-8 (a UTF-8 byte-order mark is dropped); UTF-16 and
    bytes that are not UTF-8 are a ConfigError naming the line, the column and the byte."""
    if data.startswith((b"\xff\xfe", b"\xfe\xff")):
        raise ConfigError(f"{path}: saved as UTF-16 (it starts with a UTF-16 byte-order "
                          f"mark): save it as UTF-8 (TOML files are UTF-8)")
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        before = data[:exc.start]
        line = before.count(b"\n") + 1
        column = exc.start - (before.rfind(b"\n") + 1) + 1
        byte = data[exc.start]
        guess = bytes([byte]).decode("cp1252", errors="replace")
        raise ConfigError(f"{path}, line {line}, column {column}: byte 0x{byte:02x} is not "
                          f"UTF-8 (in Latin-1 / Windows-1252 it is {guess!r}): save the "
                          f"file as UTF-8 (TOML files are UTF-8)") from None


def _nesting_depth(text: str) -> int:
    """The deepest nesting of [ and { outside strings and comments (an upper bound good
    enough to refuse a file before the recursive parser sees it)."""
    depth = most = 0
    quote = None
    i, n = 0, len(text)
    while i < n:
        c = text[i]
        if quote is not None:
            if c == "\\" and quote == '"':
                i += 2
                continue
            if c == quote:
                quote = None
        elif c in "\"'":
            quote = c
        elif c == "#":
            j = text.find("\n", i)
            i = n if j < 0 else j
            continue
        elif c in "[{":
            depth += 1
            most = max(most, depth)
        elif c in "]}":
            depth = max(0, depth - 1)
        i += 1
    return most


def load_toml(path: str | os.PathLike) -> dict[str, Any]:
    """Parse a TOML file; errors name the file and (for syntax errors) the line. A file
    over :data:`MAX_TOML_BYTES`, not UTF-8, or nested deeper than
    :data:`MAX_TOML_DEPTH` is refused with a ConfigError saying which."""
    path = Path(path)
    if not path.is_file():
        raise InputNotFoundError("configuration file", path)
    try:
        size = path.stat().st_size
        if size > MAX_TOML_BYTES:
            raise ConfigError(f"{path}: {size / 1e6:.1f} MB, over the "
                              f"{MAX_TOML_BYTES / 1e6:g} MB a configuration file may have "
                              f"(is it the right file?)")
        text = _toml_text(path, path.read_bytes())
    except OSError as exc:
        raise ConfigError(f"{path}: cannot be read ({exc.strerror})") from None
    if _nesting_depth(text) > MAX_TOML_DEPTH:
        raise ConfigError(f"{path}: arrays or inline tables nested more than "
                          f"{MAX_TOML_DEPTH} deep: not a configuration dirtcone reads")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    except (RecursionError, MemoryError):
        raise ConfigError(f"{path}: nested too deeply or too large to parse") from None


def require(condition: bool, key: str, message: str) -> None:
    """Raise ``ConfigError("key: message")`` unless ``condition`` holds."""
    if not condition:
        raise ConfigError(f"{key}: {message}")


def check_number(value: Any, key: str, *, low: float | None = None,
                 high: float | None = None, low_open: bool = False, high_open: bool = False,
                 why: str = "") -> None:
    """Refuse (naming ``key``) a value that is not a finite number in [low, high] (an open
    end with ``low_open``/``high_open``); ``why`` is added to the message (what the bound
    means, e.g. "lengths are in metres"). None passes (an option not given)."""
    if value is None:
        return
    ok = (not isinstance(value, bool) and isinstance(value, (int, float))
          and math.isfinite(value))
    if ok and low is not None:
        ok = value > low if low_open else value >= low
    if ok and high is not None:
        ok = value < high if high_open else value <= high
    if not ok:
        lo = "" if low is None else f"{'>' if low_open else '>='} {low:g}"
        hi = "" if high is None else f"{'<' if high_open else '<='} {high:g}"
        rng = " and ".join(x for x in (lo, hi) if x) or "finite"
        raise ConfigError(f"{key}: must be {rng}, got {value!r}" + (f" ({why})" if why
                                                                      else ""))


def check_int(value: Any, key: str, *, low: int, high: int, why: str = "") -> None:
    """Refuse (naming ``key``) a value that is not an integer in [low, high]."""
    if value is None:
        return
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise ConfigError(f"{key}: must be an integer from {low} to {high}, got {value!r}"
                          + (f" ({why})" if why else ""))


def nearest_key(key: str, valid: typing.Iterable[str]) -> str | None:
    """The valid key closest to a misspelled one, or None when nothing is close."""
    matches = difflib.get_close_matches(key, list(valid), n=1, cutoff=0.5)
    return matches[0] if matches else None


def did_you_mean(key: str, valid: typing.Iterable[str], *, brackets: bool = False) -> str:
    """``"; did you mean 'x'?"`` (``[x]`` with ``brackets``) for the valid key nearest to
    ``key``, or "" when none is close: the one "did you mean" of the package."""
    hint = nearest_key(key, valid)
    if hint is None:
        return ""
    return f"; did you mean [{hint}]?" if brackets else f"; did you mean {hint!r}?"


def refuse_unknown(keys: typing.Iterable[str], valid: typing.Iterable[str], *,
                   what: str = "key", where: str = "", brackets: bool = False,
                   listed: str = "valid keys") -> None:
    """ConfigError for the first of ``keys`` not in ``valid``: ``"WHERE: unknown WHAT
    'k'; did you mean 'x'? (valid keys: ...)"`` (``[k]`` with ``brackets``)."""
    valid = list(valid)
    for key in keys:
        if key not in valid:
            prefix = f"{where}: " if where else ""
            shown = f"[{key}]" if brackets else repr(key)
            raise ConfigError(f"{prefix}unknown {what} {shown}"
                              f"{did_you_mean(key, valid, brackets=brackets)} "
                              f"({listed}: {', '.join(valid)})")


def check_timezone(name: str, key: str = "timezone") -> None:
    """Refuse (naming ``key``) a time zone that is not an IANA name (``Europe/Paris``,
    ``UTC``, ``Etc/GMT-1``): the one time-zone check of the package."""
    import zoneinfo

    try:
        zoneinfo.ZoneInfo(name)
    except (zoneinfo.ZoneInfoNotFoundError, ValueError, TypeError):
        raise ConfigError(f"{key}: unknown time zone {name!r} (use an IANA name such as "
                          f"'Europe/Paris' or 'UTC', or a fixed offset such as "
                          f"'Etc/GMT-1' = UTC+1)") from None


def from_mapping(cls: type[T], data: typing.Mapping[str, Any], *, where: str = "") -> T:
    """Build the frozen dataclass ``cls`` from ``data`` (a parsed TOML table).

    ``where`` names the source for messages, e.g. ``"site.toml [camera]"``.
    """
    prefix = f"{where}: " if where else ""
    if not isinstance(data, typing.Mapping):
        raise ConfigError(f"{prefix}expected a table, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    hints = typing.get_type_hints(cls)
    refuse_unknown(data, sorted(fields), where=where)
    kwargs = {}
    for name, field in fields.items():
        if name in data:
            kwargs[name] = _coerce(data[name], hints[name], f"{prefix}{name}", where, name)
        elif (field.default is dataclasses.MISSING
              and field.default_factory is dataclasses.MISSING):
            raise ConfigError(f"{prefix}missing required key {name!r}")
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        raise ConfigError(f"{prefix}{exc}") from None


def _coerce(value: Any, hint: Any, label: str, where: str, key: str) -> Any:
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if hint is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, label, where, key)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(errors[0] if len(errors) == 1 else f"{label}: value {value!r} "
                          f"matches none of {hint}")
    if dataclasses.is_dataclass(hint):
        sub_where = f"{where} [{key}]" if where else f"[{key}]"
        return from_mapping(hint, value, where=sub_where)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{label}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{label}[{i}]", where, key)
                         for i, v in enumerate(value))
        if len(args) != len(value):
            raise ConfigError(f"{label}: expected {len(args)} values, got {len(value)}")
        return tuple(_coerce(v, a, f"{label}[{i}]", where, key)
                     for i, (v, a) in enumerate(zip(value, args, strict=True)))
    if origin in (dict, typing.Mapping, collections.abc.Mapping):
        if not isinstance(value, typing.Mapping):
            raise ConfigError(f"{label}: expected a table, got {value!r}")
        return types.MappingProxyType(
            {str(k): _coerce(v, args[1], f"{label}.{k}", where, key) for k, v in value.items()})
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{label}: expected a number, got {value!r}")
        if not math.isfinite(float(value)):    # TOML reads inf, nan, 1e400
            raise ConfigError(f"{label}: must be a finite number, got {value!r} (inf and "
                              f"nan are not values)")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{label}: expected an integer, got {value!r}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{label}: expected true or false, got {value!r}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{label}: expected a string, got {value!r}")
        return value
    if hint is Path:
        if not isinstance(value, str):
            raise ConfigError(f"{label}: expected a path string, got {value!r}")
        return Path(value)
    if isinstance(hint, type) and isinstance(value, hint):
        return value
    raise ConfigError(f"{label}: cannot read {value!r} as {hint}")


def to_mapping(obj: Any) -> Any:
    """The plain-data form of a configuration object (for provenance and JSON)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_mapping(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (tuple, list)):
        return [to_mapping(v) for v in obj]
    if isinstance(obj, typing.Mapping):
        return {k: to_mapping(v) for k, v in obj.items()}
    if isinstance(obj, Path):
        return str(obj)
    return obj
