"""The site-file loader of the time-lapse part: strict on its tables, blind to others."""

from __future__ import annotations

import pytest

from dirtcone.errors import ConfigError, InputNotFoundError
from dirtcone.timelapse.site import load_timelapse_site

SITE = """
[site]
name = "Mer de Glace"
altitude_m = 2000.0

[weather]
station = "Requin"

[camera]
frames = "frames"
timestamp = "IMG_%Y%m%d_%H%M%S"
timezone = "Europe/Paris"
static_mask = [[[0, 0], [4608, 0], [4608, 900], [0, 900]]]

[camera.scale]
points_px = [[2100.0, 2500.0], [2100.0, 1400.0]]
length_m = 1.5

[[cones]]
name = "cone-1"
top_px = [2300.0, 1800.0]
left_base_px = [2150.0, 2000.0]
right_base_px = [2450.0, 2000.0]
"""


def _write(tmp_path, text):
    (tmp_path / "frames").mkdir(exist_ok=True)
    path = tmp_path / "site.toml"
    path.write_text(text)
    return path


def test_loads_the_issue_example_and_ignores_other_tables(tmp_path):
    site = load_timelapse_site(_write(tmp_path, SITE))
    assert site.camera.scale.px_per_m == pytest.approx(1100.0 / 1.5)
    assert site.cones[0].top_px == (2300.0, 1800.0)
    assert site.frames_dir == (tmp_path / "frames").resolve()
    assert site.camera.reference_frame is None
    assert len(site.camera.static_mask[0]) == 4


@pytest.mark.parametrize(("old", "new", "message"), [
    ('length_m = 1.5', 'lenght_m = 1.5', r"\[camera\] \[scale\]: unknown key 'lenght_m'.*did "
                                         r"you mean 'length_m'"),
    ('timezone = "Europe/Paris"', 'timezone = "Europe/Pariss"', "unknown time zone"),
    ('top_px = [2300.0, 1800.0]', 'top_px = [2300.0, 2100.0]', "top must lie above"),
    ('length_m = 1.5', 'length_m = -1.5', "length_m: must be positive"),
    ('timestamp = "IMG_%Y%m%d_%H%M%S"', 'timestamp = "file name"', "strptime pattern"),
    ('left_base_px = [2150.0, 2000.0]', 'left_base_px = [2150.0]', "expected 2 values"),
    ('[camera]\n', '[cameras]\n', r"did you mean \[camera\] instead of \[cameras\]"),
    ('[[cones]]', '[[cone]]', r"did you mean \[\[cones\]\] instead of \[cone\]"),
])
def test_mistakes_are_named(tmp_path, old, new, message):
    assert old in SITE
    with pytest.raises(ConfigError, match=message):
        load_timelapse_site(_write(tmp_path, SITE.replace(old, new)))


def test_missing_frames_folder_and_cones(tmp_path):
    path = tmp_path / "site.toml"
    path.write_text(SITE)
    with pytest.raises(InputNotFoundError, match="frames folder"):
        load_timelapse_site(path)
    no_cones = SITE.split("[[cones]]")[0]
    with pytest.raises(ConfigError, match=r"at least one \[\[cones\]\]"):
        load_timelapse_site(_write(tmp_path, no_cones))
    twice = SITE + SITE.split("[camera.scale]")[1].split("length_m = 1.5")[1]
    with pytest.raises(ConfigError, match="unique"):
        load_timelapse_site(_write(tmp_path, twice))


def test_a_combined_site_file_with_cone_models_loads(tmp_path):
    # dirtcone run's site file keeps each cone's model inputs in [cones.model]: the
    # tracker leaves them to the pipeline, and stays strict on its own keys
    text = SITE + "[cones.model]\ne_t0_m = 0.045\nR0_m = 0.24\n"
    site = load_timelapse_site(_write(tmp_path, text))
    assert site.cones[0].name == "cone-1"
    with pytest.raises(ConfigError, match="unknown key 'top_pix'"):
        load_timelapse_site(_write(tmp_path, text.replace("top_px", "top_pix")))


def test_processing_options_come_from_the_site_file(tmp_path, caplog):
    import logging
    import shutil
    from pathlib import Path

    from dirtcone.timelapse.process import run_track

    text = SITE.replace("[camera.scale]", "[camera.processing.tracking]\nsilhouette = \"off\"\n"
                        "[camera.processing.quality]\ndark_median = 30\n\n[camera.scale]")
    site = load_timelapse_site(_write(tmp_path, text))
    assert site.camera.processing.tracking.silhouette == "off"
    with pytest.raises(ConfigError, match=r"\[camera\] \[processing\] \[tracking\]: unknown "
                                          r"key 'silhouete'; did you mean 'silhouette'"):
        load_timelapse_site(_write(tmp_path, text.replace("silhouette =", "silhouete =")))
    # the jobs take them when no options are passed
    demo = Path(__file__).resolve().parents[1] / "sample_data" / "timelapse_demo"
    (tmp_path / "demo" / "frames").mkdir(parents=True)
    for p in sorted((demo / "frames").iterdir())[:3]:
        shutil.copy(p, tmp_path / "demo" / "frames" / p.name)
    demo_text = (demo / "site.toml").read_text()
    for mode in ("off", "auto"):
        (tmp_path / "demo" / "site.toml").write_text(demo_text.replace(
            "[camera.scale]", f"[camera.processing.tracking]\nsilhouette = \"{mode}\"\n\n"
                              f"[camera.scale]"))
        caplog.clear()
        with caplog.at_level(logging.INFO, logger="dirtcone.timelapse"):
            run_track(load_timelapse_site(tmp_path / "demo" / "site.toml"), tmp_path / mode)
        notes = [r.getMessage() for r in caplog.records if "silhouette" in r.getMessage()]
        assert (not notes) if mode == "off" else any("silhouette on" in n for n in notes), notes


def _second_cone(dx: float) -> str:
    return (f'\n[[cones]]\nname = "cone-2"\ntop_px = [{2300.0 + dx}, 1800.0]\n'
            f'left_base_px = [{2150.0 + dx}, 2000.0]\nright_base_px = [{2450.0 + dx}, 2000.0]\n')


def test_cones_whose_windows_overlap_are_refused_naming_both(tmp_path):
    # the windows are each cone's points grown by half its base width (150 px here):
    # 300 px wide cones need 600 px between their middles
    with pytest.raises(ConfigError, match=r"'cone-1' and 'cone-2' are too close"):
        load_timelapse_site(_write(tmp_path, SITE + _second_cone(550.0)))
    site = load_timelapse_site(_write(tmp_path, SITE + _second_cone(650.0)))
    assert [c.name for c in site.cones] == ["cone-1", "cone-2"]


def test_a_sloping_base_line_is_accepted_with_the_top_above_it(tmp_path):
    # perspective or roll: the base slopes; the top lies below the right base point but
    # above the base line where it stands
    text = SITE.replace('right_base_px = [2450.0, 2000.0]', 'right_base_px = [2450.0, 1750.0]')
    site = load_timelapse_site(_write(tmp_path, text))
    assert site.cones[0].right_base_px == (2450.0, 1750.0)
    with pytest.raises(ConfigError, match="above the base line"):
        load_timelapse_site(_write(tmp_path, text.replace('top_px = [2300.0, 1800.0]',
                                                          'top_px = [2300.0, 1900.0]')))
