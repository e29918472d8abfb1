"""Site and cone names are names, not paths (issue 16 item 1): each form of traversal and
each collision is refused on load, naming the key, and no output lands outside --out."""

from __future__ import annotations

import re

import pytest
from test_pipeline_run import make_field_site

from dirtcone.errors import ConfigError
from dirtcone.io import check_inside, file_name, unique_file_names
from dirtcone.pipeline.run import run_sites
from dirtcone.pipeline.site import load_site_file

BAD_NAMES = {
    "../../x": "holds a path separator",
    "/tmp/victim": "holds a path separator",
    "a\\b": "holds a path separator",
    "..": "holds '..'",
    "x..y": "holds '..'",
    ".hidden": "starts with a dot",
    "tab\there": "control character",
    "nul\x00": "control character",
    "new\nline": "control character",
    "bidi\u202eevil": "control character",
    "": "is empty",
    "   ": "is empty",
    "x" * 101: "101 characters",
}


@pytest.mark.parametrize("name", list(BAD_NAMES))
def test_file_name_refuses_paths_naming_the_key(name):
    with pytest.raises(ConfigError, match=rf"^site.toml \[site\] name: .*{BAD_NAMES[name]}"):
        file_name(name, key="site.toml [site] name")


def test_file_name_keeps_plain_names_and_maps_the_rest():
    assert file_name("cone-1", key="k") == "cone-1"
    assert file_name("cone 1", key="k") == "cone_1"
    assert file_name("Glacier d'Argentière 2019", key="k") == "Glacier_d_Argentière_2019"
    assert file_name("x" * 100, key="k") == "x" * 100


@pytest.mark.parametrize("a,b", [("cone 1", "cone_1"), ("a:b", "a_b"), ("A", "a"),
                                 ("é?", "é*")])
def test_two_names_of_one_file_are_refused(a, b):
    with pytest.raises(ConfigError, match=re.escape(f"key-b: the cone names {a!r} (key-a) and "
                                                    f"{b!r} share the file name")):
        unique_file_names({a: "key-a", b: "key-b"}, what="cone")


def test_check_inside(tmp_path):
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "link").symlink_to(tmp_path)
    assert check_inside(tmp_path / "out" / "a" / "b", tmp_path / "out", what="x")
    for bad in (tmp_path / "out" / ".." / "x", tmp_path / "elsewhere",
                tmp_path / "out" / "link" / "y"):
        with pytest.raises(ConfigError, match="outside --out"):
            check_inside(bad, tmp_path / "out", what="x")


def _with_names(site, *, site_name=None, cones=()):
    text = site.read_text()
    if site_name is not None:
        text = text.replace('name = "demo"', f"name = {site_name!r}".replace("'", '"'), 1)
    for old, new in cones:
        text = text.replace(f'name = "{old}"', f'name = "{new}"', 1)
    site.write_text(text)
    return site


@pytest.fixture(scope="module")
def base_site(tmp_path_factory):
    return make_field_site(tmp_path_factory.mktemp("names") / "site", n_frames=2)


def _copy(base_site, tmp_path):
    import shutil

    shutil.copytree(base_site.parent, tmp_path / "s")
    return tmp_path / "s" / "site.toml"


@pytest.mark.parametrize("new", ["cone_1", "CONE 1"])
def test_cone_names_that_share_a_work_file_are_refused_on_load(base_site, tmp_path, new):
    site = _with_names(_copy(base_site, tmp_path), cones=[("cone-1", "cone 1"),
                                                          ("cone-2", new)])
    with pytest.raises(ConfigError, match=r"site.toml \[\[cones\]\] #2 name: the cone names "
                                          r"'cone 1' .* share the file name"):
        load_site_file(site)


@pytest.mark.parametrize("name", ["../../x", "a/b", ".x", "..", "c\x01"])
def test_a_cone_name_that_is_a_path_is_refused_on_load(base_site, tmp_path, name):
    text = _copy(base_site, tmp_path).read_text().replace('name = "cone-1"',
                                                          f'name = "{name}"'.replace(
                                                              "\x01", "\\u0001"), 1)
    site = tmp_path / "s" / "site.toml"
    site.write_text(text)
    with pytest.raises(ConfigError, match=r"site.toml \[\[cones\]\] #1 name: the name"):
        load_site_file(site)


@pytest.mark.parametrize("name", ["../../x", "/ABS/victim", "..", ".dirtcone", "a\\b", ""])
def test_a_site_name_that_is_a_path_writes_nothing_anywhere(base_site, tmp_path, name):
    name = name.replace("/ABS", str(tmp_path))
    a = _with_names(_copy(base_site, tmp_path), site_name="siteA")
    (tmp_path / "v").mkdir()
    import shutil

    shutil.copytree(base_site.parent, tmp_path / "v" / "s")
    victim = _with_names(tmp_path / "v" / "s" / "site.toml", site_name=name)
    before = sorted(p for p in tmp_path.rglob("*"))
    with pytest.raises(ConfigError, match=r"\[site\] name: the name"):
        run_sites([a, victim], tmp_path / "w" / "out", quiet=True)
    assert sorted(p for p in tmp_path.rglob("*")) == before


def test_site_names_sharing_a_folder_are_refused(base_site, tmp_path):
    a = _with_names(_copy(base_site, tmp_path), site_name="site A")
    import shutil

    shutil.copytree(base_site.parent, tmp_path / "b")
    b = _with_names(tmp_path / "b" / "site.toml", site_name="site_A")
    with pytest.raises(ConfigError, match=r"the site names 'site A' .* and 'site_A' share "
                                          r"the file name 'site_A'"):
        run_sites([a, b], tmp_path / "out", quiet=True)
    assert not (tmp_path / "out").exists()
