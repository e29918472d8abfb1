"""Shared fixtures. Tests that need ../shared skip cleanly when it is absent."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    if not SHARED.is_dir():
        pytest.skip("../shared is not present (CI has it)")
    return SHARED


@pytest.fixture(scope="session")
def repo_dir() -> Path:
    return REPO


# ------------------------------------------------------------------ the two workers' balance

#: Test files by measured cost, longest first. `--dist loadfile` hands each worker a whole
#: file and the next one when it is done; xdist's default order (most tests first) left
#: the few-but-long files (the DEM demo runs, the 10,000-case fuzz, the kill test, the
#: pipeline runs) to the end, where one worker ran them while the other sat idle. Longest
#: first (LPT scheduling) ends both workers within about the last file's time. Measured:
#: the tmp_path timelines of full `-n 2 --dist loadfile` runs (loaded 2-core machine,
#: 2026-12-17/18) and docs/reliability.md. A file not named keeps xdist's order after
#: these, those with slow tests first.
LONGEST_FIRST = (
    "test_readers_fuzz.py", "test_dem_slow.py", "test_pipeline_interrupt.py",
    "test_pipeline_run.py", "test_pipeline_sample_site.py",
    "test_dem_pipeline.py", "test_pipeline_safety.py", "test_pipeline_bad_input.py",
    "test_timelapse_pipeline.py", "test_melt_models.py", "test_melt_uncertainty.py",
    "test_timelapse_geometry.py", "test_timelapse_fullres.py", "test_timelapse_pinhole.py",
    "test_dem_resume.py", "test_weather_site.py", "test_report_field.py", "test_cli_cone.py",
    "test_timelapse_stress.py", "test_timelapse_real.py", "test_pipeline_domain.py",
)


def pytest_configure(config):
    if hasattr(config.option, "loadscopereorder"):   # pytest-xdist >= 3.8
        config.option.loadscopereorder = False       # keep the order made below


def pytest_collection_modifyitems(config, items):
    """Whole files in the order above (each file's tests keep their order)."""
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    files: dict[str, list] = {}
    for item in items:
        files.setdefault(item.path.name, []).append(item)
    by_count = sorted(files, key=lambda f: -len(files[f]))      # xdist's own order

    def key(name: str) -> tuple[int, int]:
        if name in rank:
            return (0, rank[name])
        slow = any(item.get_closest_marker("slow") for item in files[name])
        return (1 if slow else 2, by_count.index(name))

    items[:] = [item for name in sorted(files, key=key) for item in files[name]]
