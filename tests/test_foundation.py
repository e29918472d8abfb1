"""The shared foundation: configuration loading, atomic writes, executors, lint."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import pytest

from dirtcone.config import from_mapping, load_toml, require
from dirtcone.errors import ConfigError, InputNotFoundError
from dirtcone.executors import SerialExecutor, make_executor
from dirtcone.io import atomic_write, sha256_json, write_json


@dataclasses.dataclass(frozen=True)
class _Inner:
    length_m: float
    points_px: tuple[tuple[float, float], ...] = ()


@dataclasses.dataclass(frozen=True)
class _Outer:
    name: str
    altitude_m: float
    inner: _Inner
    count: int = 3
    note: str | None = None

    def __post_init__(self):
        require(self.altitude_m > -500.0, "altitude_m", f"must exceed -500 m, got {self.altitude_m}")


def test_from_mapping_builds_nested_frozen_config():
    cfg = from_mapping(_Outer, {"name": "a", "altitude_m": 2000,
                                "inner": {"length_m": 1.5, "points_px": [[1, 2], [3, 4]]}})
    assert cfg.altitude_m == 2000.0 and isinstance(cfg.altitude_m, float)
    assert cfg.inner.points_px == ((1.0, 2.0), (3.0, 4.0))
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.name = "b"  # type: ignore[misc]


def test_unknown_key_names_the_nearest_valid_one():
    with pytest.raises(ConfigError, match=r"site.toml \[site\]: unknown key 'altitude_n'.*"
                                          r"did you mean 'altitude_m'"):
        from_mapping(_Outer, {"name": "a", "altitude_n": 1, "inner": {"length_m": 1}},
                     where="site.toml [site]")


def test_missing_and_mistyped_keys_are_named():
    with pytest.raises(ConfigError, match="missing required key 'altitude_m'"):
        from_mapping(_Outer, {"name": "a", "inner": {"length_m": 1}})
    with pytest.raises(ConfigError, match="altitude_m: expected a number"):
        from_mapping(_Outer, {"name": "a", "altitude_m": "high", "inner": {"length_m": 1}})
    with pytest.raises(ConfigError, match=r"\[inner\]: missing required key 'length_m'"):
        from_mapping(_Outer, {"name": "a", "altitude_m": 1.0, "inner": {}}, where="f.toml")
    with pytest.raises(ConfigError, match="altitude_m: must exceed -500"):
        from_mapping(_Outer, {"name": "a", "altitude_m": -900.0, "inner": {"length_m": 1}})


def test_load_toml_errors_name_the_file(tmp_path):
    with pytest.raises(InputNotFoundError, match=r"nope\.toml"):
        load_toml(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("a = 1\nb = = 2\n")
    with pytest.raises(ConfigError, match=r"bad.toml: not valid TOML.*line 2"):
        load_toml(bad)


def test_atomic_write_leaves_old_file_on_failure(tmp_path):
    target = tmp_path / "out.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic_write(target) as fh:
        fh.write("partial")
        raise RuntimeError("interrupted")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]
    with atomic_write(target) as fh:
        fh.write("new")
    assert target.read_text() == "new"


def test_write_json_turns_nan_into_null(tmp_path):
    import json
    import math

    write_json(tmp_path / "x.json", {"a": math.nan, "b": [1.0, math.inf]})
    assert json.loads((tmp_path / "x.json").read_text()) == {"a": None, "b": [1.0, None]}
    assert sha256_json({"b": 1, "a": 2}) == sha256_json({"a": 2, "b": 1})


def _square(x):
    return x * x


@pytest.mark.parametrize("workers", [None, 2])
def test_executors_give_the_same_results(workers):
    with make_executor(workers=workers) as ex:
        assert list(ex.map(_square, range(5))) == [0, 1, 4, 9, 16]


def test_serial_executor_delivers_exceptions_through_the_future():
    fut = SerialExecutor().submit(lambda: 1 / 0)
    with pytest.raises(ZeroDivisionError):
        fut.result()


def test_ruff_is_clean(repo_dir):
    pytest.importorskip("ruff")
    result = subprocess.run([sys.executable, "-m", "ruff", "check", "dirtcone", "tests",
                             "benchmarks"], cwd=repo_dir,
                            capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr


def test_cli_help_runs():
    result = subprocess.run([sys.executable, "-m", "dirtcone.cli", "--help"],
                            capture_output=True, text=True)
    assert result.returncode == 0 and "dirtcone" in result.stdout


def test_atomic_outputs_get_ordinary_permissions(tmp_path):
    import os
    import stat

    from dirtcone.io import atomic_path

    with atomic_write(tmp_path / "a.txt") as fh:
        fh.write("x")
    with atomic_path(tmp_path / "b.bin") as tmp:
        tmp.write_bytes(b"x")
    mask = os.umask(0)
    os.umask(mask)
    for name in ("a.txt", "b.bin"):
        mode = stat.S_IMODE((tmp_path / name).stat().st_mode)
        assert mode == 0o666 & ~mask
