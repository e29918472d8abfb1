"""docs/reproduction.md is generated from ../shared/reference/paper_values.toml."""

from __future__ import annotations

import tomllib

import pytest

from dirtcone.pipeline.reproduce import reproduction_rows, write_reproduction


def _table(text):
    return [line for line in text.splitlines() if line.startswith("|")]


def test_every_stated_result_is_recomputed(shared_dir, tmp_path):
    values_path = shared_dir / "reference" / "paper_values.toml"
    values = tomllib.loads(values_path.read_text())
    rows = reproduction_rows(values)
    by_name = {r.quantity: r for r in rows}
    # each stated_* claim of the cone model has a row
    assert by_name["field steady thickness e_t,inf (fixed point of Eq. 8)"].paper == 0.034
    assert by_name["cone 2 final height H_inf"].paper == 0.57
    assert by_name["temperature factor TF (mm w.e. d-1 K-1)"].computed == pytest.approx(
        3.83, abs=0.01)
    assert by_name["2021 cone: final volume V"].paper == 0.030
    assert by_name["Table I: V0 of cone 1"].verdict == "agrees"
    assert all(r.reason for r in rows if r.verdict == "**differs**")
    out = tmp_path / "repro.md"
    write_reproduction(values_path, out)
    assert "| quantity |" in out.read_text()


def test_committed_reproduction_is_current(shared_dir, repo_dir, tmp_path):
    out = tmp_path / "repro.md"
    write_reproduction(shared_dir / "reference" / "paper_values.toml", out)
    committed = (repo_dir / "docs" / "reproduction.md").read_text()
    assert _table(committed) == _table(out.read_text()), (
        "docs/reproduction.md is stale: rerun `dirtcone reproduce`")
