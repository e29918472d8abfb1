"""An output folder owns its files: the manifests, the lock and the provenance name paths
relative to --out, so a copied or moved DIR resumes in place touching nothing else, and
``--force`` moves only files inside --out (reliability review 2, findings 1, 2, 14)."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest
from test_pipeline_run import make_field_site

from dirtcone.errors import ConfigError
from dirtcone.pipeline.run import run_sites
from dirtcone.pipeline.tasks import Task, TaskRunner, retire


def _tree(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and "logs" not in p.parts}


@pytest.fixture(scope="module")
def done(tmp_path_factory):
    root = tmp_path_factory.mktemp("owns")
    site = make_field_site(root / "site", name="base", n_frames=6)
    out = root / "out"
    old = os.getcwd()
    os.chdir(root)                # a relative --out, as on the command line
    try:
        result = run_sites([Path("site/site.toml")], Path("out"), quiet=True)
    finally:
        os.chdir(old)
    assert result.ok, result.failed
    return root, site, out


def test_manifests_and_provenance_hold_paths_relative_to_out(done):
    _, _, out = done
    for m in (out / ".dirtcone" / "cache").glob("*.json"):
        manifest = json.loads(m.read_text())
        assert manifest["paths"] == "relative to --out"
        for p in manifest["outputs"]:
            assert not Path(p).is_absolute() and not p.startswith(("out/", "..")), p
            assert (out / p).is_file(), p
    prov = json.loads((out / "provenance.json").read_text())
    assert prov["sites"]["base"]["site_file"] == "../site/site.toml"


def test_resume_in_a_copied_folder_is_current_and_leaves_the_original_alone(done):
    root, _, out = done
    before = _tree(out)
    copy = root / "out_copy"
    shutil.copytree(out, copy)
    old = os.getcwd()
    os.chdir(root)
    try:
        result = run_sites([Path("site/site.toml")], Path("out_copy"), quiet=True,
                           resume=True)
    finally:
        os.chdir(old)
    assert result.ok, result.failed
    assert _tree(out) == before                      # the original: not touched
    states = {r.status for r in result.results if r.stage != "report"}
    assert states == {"cached"}, [(r.stage, r.status) for r in result.results]
    # (the report records the run's timings: it is written again, its old copy aside)
    moved = [p for p in (copy / ".dirtcone" / "stale").rglob("*") if p.is_file()]
    assert all(p.parent.name == "report-base" for p in moved), moved
    shutil.rmtree(copy)


def test_a_run_from_another_folder_with_force_moves_none_of_its_files(done, tmp_path):
    _, _, out = done
    copy = tmp_path / "s" / "out_k33"
    shutil.copytree(out.parent / "site", tmp_path / "s" / "site")
    shutil.copytree(out, copy)
    decoy = tmp_path / "decoy"
    (decoy / "out_k33").mkdir(parents=True)
    for name in ("aws.nc", "tracks.csv", "report.html"):
        (decoy / "out_k33" / name).write_text("precious")
    # an old manifest (paths relative to the cwd of the run that wrote it)
    legacy = copy / ".dirtcone" / "cache" / "weather-base.json"
    m = json.loads(legacy.read_text())
    m.pop("paths")
    m["outputs"] = {"out_k33/aws.nc": "0" * 64, "/etc/hostname": "0" * 64}
    legacy.write_text(json.dumps(m))
    old = os.getcwd()
    os.chdir(decoy)
    try:
        result = run_sites([Path("../s/site/site.toml")], Path("../s/out_k33"), quiet=True,
                           resume=True, force=True)
    finally:
        os.chdir(old)
    assert result.ok, result.failed
    for name in ("aws.nc", "tracks.csv", "report.html"):
        assert (decoy / "out_k33" / name).read_text() == "precious", name
    assert Path("/etc/hostname").exists()
    stale = copy / ".dirtcone" / "stale"
    assert not any("precious" in p.read_text(errors="replace")
                   for p in stale.rglob("*") if p.is_file())


def test_a_linked_folder_that_leads_out_of_out_is_refused(done, tmp_path):
    _, site, out = done
    copy = tmp_path / "out_sym"
    shutil.copytree(out, copy)
    victim = tmp_path / "victim"
    (victim / "qa").mkdir(parents=True)
    (victim / "qa" / "setup.png").write_text("precious-png")
    shutil.rmtree(copy / "qa")
    os.symlink(victim / "qa", copy / "qa")
    with pytest.raises(ConfigError, match=r"qa.*outside --out"):
        run_sites([site], copy, quiet=True, resume=True)
    assert (victim / "qa" / "setup.png").read_text() == "precious-png"
    os.unlink(copy / "qa")
    (copy / "qa").mkdir()
    shutil.rmtree(copy / ".dirtcone" / "stale", ignore_errors=True)
    (victim / "stale").mkdir()
    os.symlink(victim / "stale", copy / ".dirtcone" / "stale")
    with pytest.raises(ConfigError, match=r"stale.*outside --out"):
        run_sites([site], copy, quiet=True, resume=True)
    assert not list((victim / "stale").iterdir())


def _write(path: Path) -> dict:
    path.write_text("x")
    return {}


def test_retire_moves_only_files_inside_out(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    outside = tmp_path / "mine.csv"
    outside.write_text("precious")
    (out / "a.csv").write_text("old")
    task = Task("s", "e", _write, {"path": out / "a.csv"}, outputs=[out / "a.csv", outside])
    moved = retire(task, out / ".dirtcone" / "cache", out / ".dirtcone" / "stale", root=out)
    assert moved == [out / "a.csv"]
    assert outside.read_text() == "precious"
    assert (out / ".dirtcone" / "stale" / "s-e" / "a.csv").read_text() == "old"


def test_a_key_does_not_depend_on_where_out_lies(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    ta = Task("s", "e", _write, {"path": str(a / "x.csv"), "out": str(a)})
    tb = Task("s", "e", _write, {"path": str(b / "x.csv"), "out": str(b)})
    assert ta.key({}, a) == tb.key({}, b)
    assert ta.key({}) != tb.key({})
    assert TaskRunner  # (the runner passes its root to the key)


def test_a_folder_moved_to_another_depth_still_resumes(done, tmp_path):
    _, site, out = done
    deep = tmp_path / "a" / "b" / "deep"
    shutil.copytree(out, deep)
    result = run_sites([site], deep, quiet=True, resume=True)
    assert result.ok, result.failed
    assert {r.status for r in result.results if r.stage != "report"} == {"cached"}
