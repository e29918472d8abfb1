"""``dirtcone pick``: the page in headless Chromium, driven by real mouse clicks (Selenium and
chromium-driver), produces the site-file tables of the points clicked."""

from __future__ import annotations

import shutil
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest

from dirtcone.cli import main


@pytest.fixture()
def frame(tmp_path):
    rng = np.random.default_rng(0)
    img = (rng.random((300, 400, 3)) * 255).astype(np.uint8)
    path = tmp_path / "CONE_20190607_120000.jpg"
    cv2.imwrite(str(path), img)
    return path


def _driver(width=1280, height=900):
    webdriver = pytest.importorskip("selenium.webdriver")
    exe = shutil.which("chromedriver")
    browser = next((shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome")
                    if shutil.which(n)), None)
    if exe is None or browser is None:
        pytest.skip("chromium and chromium-driver are not installed")
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = browser
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
              f"--window-size={width},{height}"):
        opts.add_argument(a)
    return webdriver.Chrome(service=Service(exe), options=opts)


def _offset(driver, canvas, x, y):
    """The offset from the canvas's centre (as Selenium counts, whole CSS pixels) of the
    image pixel (x, y), through the page's own view transform (which the wheel changes)."""
    v = driver.execute_script("return window.pickView")
    w, h = driver.execute_script("const r = arguments[0].getBoundingClientRect();"
                                 "return [r.width, r.height]", canvas)
    return (round((x + 0.5) * v["zoom"] + v["ox"] - w / 2),
            round((y + 0.5) * v["zoom"] + v["oy"] - h / 2))


def _click_image(driver, x, y):
    """A real mouse click on the canvas at the image pixel (x, y); returns the zoom."""
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    canvas = driver.find_element(By.ID, "canvas")
    ActionChains(driver).move_to_element_with_offset(
        canvas, *_offset(driver, canvas, x, y)).click().perform()
    return driver.execute_script("return window.pickView.zoom")


def test_pick_page_clicks_give_the_site_tables(frame, tmp_path, capsys):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.actions.wheel_input import ScrollOrigin
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    page = tmp_path / "pick.html"
    assert main(["pick", str(frame), "--out", str(page)]) == 0
    assert "wrote" in capsys.readouterr().out
    html = page.read_text()
    assert "http://" not in html and "https://" not in html          # nothing fetched
    driver = _driver()
    try:
        driver.get(page.as_uri())
        WebDriverWait(driver, 20).until(
            lambda d: d.execute_script("return document.body.dataset.ready === '1'"))
        # a cone, named by the user
        driver.find_element(By.ID, "mode-cone").click()
        name = driver.find_element(By.ID, "cone-name")
        name.clear()
        name.send_keys("left cone")
        zooms = [_click_image(driver, 100, 150), _click_image(driver, 120, 180)]
        # zoom in at the pointer with the wheel, then the right base (drawn larger now)
        canvas = driver.find_element(By.ID, "canvas")
        ox, oy = _offset(driver, canvas, 80, 181)
        ActionChains(driver).scroll_from_origin(ScrollOrigin.from_element(canvas, ox, oy),
                                                0, -400).perform()
        zooms.append(_click_image(driver, 80, 181))
        assert zooms[2] > 1.5 * zooms[0]                              # the wheel zoomed
        driver.find_element(By.TAG_NAME, "body").send_keys("f")      # fit again
        # the scale
        driver.find_element(By.ID, "mode-scale").click()
        length = driver.find_element(By.ID, "scale-length")
        length.clear()
        length.send_keys("1.5")
        _click_image(driver, 350, 280)
        _click_image(driver, 350, 130)
        # a mask polygon, closed with the button
        driver.find_element(By.ID, "mode-mask").click()
        for x, y in ((0, 0), (399, 0), (399, 60), (0, 60)):
            _click_image(driver, x, y)
        driver.find_element(By.ID, "close-poly").click()
        text = driver.find_element(By.ID, "toml").get_attribute("value")
        status = driver.find_element(By.ID, "status").text
        driver.save_screenshot(str(tmp_path / "pick.png"))
    finally:
        driver.quit()
    assert "polygon 1 closed" in status
    site = tomllib.loads(text)
    cam = site["camera"]
    assert cam["reference_frame"] == frame.name
    (poly,) = cam["static_mask"]
    assert np.allclose(poly, [[0, 0], [399, 0], [399, 60], [0, 60]], atol=1.0)
    assert cam["scale"]["length_m"] == 1.5
    assert np.allclose(cam["scale"]["points_px"], [[350, 280], [350, 130]], atol=1.0)
    (cone,) = site["cones"]
    assert cone["name"] == "left cone"
    assert np.allclose(cone["top_px"], [100, 150], atol=1.0)
    # the base points were clicked right then left: the page orders them by x
    assert np.allclose(cone["left_base_px"], [80, 181], atol=0.5)     # clicked zoomed in
    assert np.allclose(cone["right_base_px"], [120, 180], atol=1.0)
    # the tables load as a site file's [camera] and [[cones]]
    from dirtcone.timelapse.site import timelapse_site_from_mapping

    frames = tmp_path / "frames"
    frames.mkdir()
    shutil.copy(frame, frames / frame.name)
    site["camera"]["frames"] = "frames"
    site["camera"]["timestamp"] = "CONE_%Y%m%d_%H%M%S.jpg"
    tl = timelapse_site_from_mapping(site, base_dir=tmp_path)
    assert tl.cones[0].name == "left cone" and tl.camera.scale.length_m == 1.5


def test_pick_page_of_a_site_file_shows_its_points(tmp_path, repo_dir):
    from selenium.webdriver.support.ui import WebDriverWait

    site = repo_dir / "sample_data" / "timelapse_demo" / "site.toml"
    page = tmp_path / "pick.html"
    assert main(["pick", str(site), "--out", str(page)]) == 0
    driver = _driver(800, 700)
    try:
        driver.get(page.as_uri())
        WebDriverWait(driver, 20).until(
            lambda d: d.execute_script("return document.body.dataset.ready === '1'"))
        text = driver.execute_script("return document.getElementById('toml').value")
        driver.save_screenshot(str(tmp_path / "pick_site.png"))
    finally:
        driver.quit()
    picked = tomllib.loads(text)
    given = tomllib.loads(site.read_text())
    assert [c["name"] for c in picked["cones"]] == [c["name"] for c in given["cones"]]
    for a, b in zip(picked["cones"], given["cones"], strict=True):
        assert np.allclose(a["top_px"], b["top_px"], atol=0.05)
    assert np.allclose(picked["camera"]["scale"]["points_px"],
                       given["camera"]["scale"]["points_px"], atol=0.05)


def test_pick_refuses_other_files(tmp_path, capsys):
    bad = tmp_path / "notes.txt"
    bad.write_text("x")
    assert main(["pick", str(bad), "--out", str(tmp_path / "p.html")]) == 2
    assert "give a site file (.toml) or a frame" in capsys.readouterr().err


# ------------------------------------------------------------ the page's outputs, no browser

#: what the page's "Download picks.toml" gives (the page's toml())
PICKS = """# picked with dirtcone pick on IMG_20190607_070000.jpg (800x750 px)
[camera]
reference_frame = "IMG_20190607_070000.jpg"
static_mask = [[[0.0, 0.0], [799.0, 0.0], [799.0, 300.0], [0.0, 310.0]],
               [[10.0, 400.0], [60.0, 400.0], [60.0, 450.0]]]

[camera.scale]
points_px = [[700.0, 700.0], [700.0, 500.0]]
length_m = 2.0

[[cones]]
name = "cone-2"
top_px = [401.0, 409.0]
left_base_px = [367.0, 421.0]
right_base_px = [433.0, 421.0]

[[cones]]
name = "cone-4"
top_px = [500.0, 300.0]
left_base_px = [480.0, 320.0]
right_base_px = [520.0, 320.0]
"""


def _headers(text: str) -> list[str]:
    from dirtcone.pipeline.site_merge import _sections

    return [s.header[0].strip() for s in _sections(text, "t") if s.header]


def test_merge_replaces_the_tables_and_declares_nothing_twice(tmp_path, repo_dir):
    from dirtcone.pipeline.site_merge import merge_site_text

    site_text = (repo_dir / "sample_data" / "mer_de_glace" / "site.toml").read_text()
    # a multi-line mask in the site file, whose second line starts with "[["
    site_text = site_text.replace(
        "static_mask = [[[0, 0], [800, 0], [800, 345.0], [0, 345.0]]]",
        "static_mask = [[[0, 0], [800, 0], [800, 345.0], [0, 345.0]],\n"
        "[[1, 1], [5, 1], [5, 5]]]   # two polygons")
    merged = merge_site_text(site_text, PICKS)
    doc, given, picks = (tomllib.loads(t) for t in (merged, site_text, PICKS))
    heads = _headers(merged)
    assert heads.count("[camera]") == 1 and heads.count("[camera.scale]") == 1
    assert [c["name"] for c in doc["cones"]] == ["cone-1", "cone-2", "cone-3", "cone-4"]
    cam = doc["camera"]
    assert cam["static_mask"] == picks["camera"]["static_mask"]
    assert cam["reference_frame"] == "IMG_20190607_070000.jpg"
    assert cam["scale"] == {**given["camera"]["scale"], **picks["camera"]["scale"]}
    assert cam["focal_px"] == 880 and cam["timezone"] == "Europe/Paris"      # kept
    c2 = doc["cones"][1]
    assert c2["top_px"] == [401.0, 409.0] and c2["model"] == given["cones"][1]["model"]
    assert doc["cones"][3]["top_px"] == [500.0, 300.0] and "model" not in doc["cones"][3]
    assert {k: v for k, v in doc.items() if k not in ("camera", "cones")} == \
        {k: v for k, v in given.items() if k not in ("camera", "cones")}
    assert "# Synthetic Mer de Glace site" in merged                   # comments kept
    assert merge_site_text(merged, PICKS) == merged                   # twice: the same


def test_merge_adds_a_scale_table_the_site_file_lacks():
    from dirtcone.pipeline.site_merge import merge_site_text

    site = '[site]\nname = "x"\n\n[camera]\nframes = "f"\n\n[model]\nf = 1.0\n'
    merged = merge_site_text(site, PICKS)
    assert _headers(merged) == ["[site]", "[camera]", "[camera.scale]", "[[cones]]",
                                "[[cones]]", "[model]"]
    assert tomllib.loads(merged)["camera"]["frames"] == "f"


def test_pick_merge_command_writes_the_merged_site_and_never_overwrites(tmp_path, repo_dir,
                                                                        capsys):
    site = tmp_path / "site.toml"
    shutil.copy(repo_dir / "sample_data" / "mer_de_glace" / "site.toml", site)
    before = site.read_text()
    picks = tmp_path / "picks.toml"
    picks.write_text(PICKS)
    assert main(["pick", str(site), "--merge", str(picks)]) == 0
    out = tmp_path / "site_picked.toml"
    assert f"wrote {out}" in capsys.readouterr().out
    assert tomllib.loads(out.read_text())["camera"]["scale"]["length_m"] == 2.0
    assert site.read_text() == before
    assert main(["pick", str(site), "--merge", str(picks), "--out", str(site)]) == 2
    assert "is the site file" in capsys.readouterr().err


def test_timestamp_patterns_are_guessed_from_the_names():
    from dirtcone.pipeline.pick import guess_timestamp

    assert guess_timestamp(["AK10_20090803_055410.JPG", "AK10_20090804_055410.JPG"]) == \
        "AK10_%Y%m%d_%H%M%S"
    assert guess_timestamp(["IMG_2019-06-07_06-00-00.jpg"]) == "IMG_%Y-%m-%d_%H-%M-%S"
    assert guess_timestamp(["CONE_201906071200.jpg"]) == "CONE_%Y%m%d%H%M"
    assert guess_timestamp(["DSC0001.JPG"]) is None
    assert guess_timestamp(["A_20190607_120000.jpg", "B_20190607_130000.jpg"]) is None


def _skeleton_site(tmp_path, frame_folder, picked: str) -> Path:
    """The page's new site file (head, what the page's JS puts between, tail), saved
    beside the page, with the station log it names."""
    from dirtcone.pipeline.pick import skeleton_parts

    frame = sorted(frame_folder.iterdir())[0]
    head, tail = skeleton_parts(frame, tmp_path)
    site = tmp_path / "site.toml"
    site.write_text(head + picked + tail)
    return site


def test_the_new_site_file_is_complete(tmp_path, repo_dir):
    from dirtcone.pipeline.site import load_site_file

    src = repo_dir / "sample_data" / "mer_de_glace"
    shutil.copytree(src / "frames", tmp_path / "frames")
    (tmp_path / "aws").mkdir()
    shutil.copy(src / "aws" / "station.dat", tmp_path / "aws" / "station.dat")
    picked = ('reference_frame = "IMG_20190607_060000.jpg"\n'
              "static_mask = [[[0.0, 0.0], [799.0, 0.0], [799.0, 300.0]]]\n\n"
              "[camera.scale]\npoints_px = [[744.0, 712.5], [744.0, 525.0]]\n"
              "length_m = 1.5\n\n[[cones]]\nname = \"cone-1\"\ntop_px = [199.8, 525.5]\n"
              "left_base_px = [145.0, 535.7]\nright_base_px = [255.0, 535.7]\n")
    site = _skeleton_site(tmp_path, tmp_path / "frames", picked)
    doc = tomllib.loads(site.read_text())
    assert doc["camera"]["frames"] == "frames"
    assert doc["camera"]["timestamp"] == "IMG_%Y%m%d_%H%M%S"
    assert doc["camera"]["timezone"] == "UTC" and "CHECK: the camera clock" in site.read_text()
    for table, keys in {"site": ["name", "altitude_m", "latitude_deg", "longitude_deg"],
                        "weather": ["file", "format", "station_altitude_m", "timezone"],
                        "model": ["lambda_W_mK"]}.items():
        assert set(keys) <= set(doc[table]), table
    loaded = load_site_file(site)                      # every table checked, files found
    assert loaded.kind == "field"


def test_the_new_site_file_takes_the_zone_from_exif_offset_time(tmp_path):
    from PIL import Image

    folder = tmp_path / "cam"
    folder.mkdir()
    exif = Image.Exif()
    exif.get_ifd(0x8769)[36867] = "2019:06:07 12:00:00"
    exif.get_ifd(0x8769)[0x9011] = "+02:00"
    Image.new("RGB", (40, 30)).save(folder / "DSC0001.JPG", exif=exif)
    site = _skeleton_site(tmp_path, folder, 'reference_frame = "DSC0001.JPG"\n')
    cam = tomllib.loads(site.read_text())["camera"]
    assert cam["timezone"] == "Etc/GMT-2" and cam["timestamp"] == "exif"   # UTC+2
    assert cam["frames"] == "cam"


# ------------------------------------------------------------ the page's edges and a phone

def _ready_page(frame, tmp_path, width, height):
    from selenium.webdriver.support.ui import WebDriverWait

    page = tmp_path / "pick.html"
    assert main(["pick", str(frame), "--out", str(page)]) == 0
    driver = _driver(max(width, 500), height)
    if width < 500:                # a window is 500 px at least: emulate a phone's viewport
        driver.execute_cdp_cmd("Emulation.setDeviceMetricsOverride", {
            "width": width, "height": height, "deviceScaleFactor": 1, "mobile": False})
    driver.get(page.as_uri())
    WebDriverWait(driver, 20).until(
        lambda d: d.execute_script("return document.body.dataset.ready === '1'"))
    return driver


def test_clicks_at_the_frame_edge_snap_onto_it_and_the_page_gives_a_site_file(frame,
                                                                            tmp_path):
    from selenium.webdriver.common.by import By

    driver = _ready_page(frame, tmp_path, 1280, 900)
    try:
        driver.find_element(By.ID, "mode-mask").click()
        # zoomed out a little (the fit view fills the canvas's width: no room outside)
        z = driver.execute_script(
            "const v = window.pickView, r = arguments[0].getBoundingClientRect();"
            "v.zoom *= 0.7; v.ox = (r.width - 400 * v.zoom) / 2;"
            "v.oy = (r.height - 300 * v.zoom) / 2; draw(); return v.zoom",
            driver.find_element(By.ID, "canvas"))
        out = 3.0 / z                                 # 3 screen px outside the frame
        for x, y in ((-0.5 - out, -0.5 - out), (399.5 + out, -0.5 - out),
                     (399.5 + out, 299.5 + out)):
            _click_image(driver, x, y)
        _click_image(driver, 200, 299.5 + 30 / z)      # 30 screen px below: refused
        refused = driver.find_element(By.ID, "status").text
        _click_image(driver, 1, 150)                   # inside, 1 px from the edge: snapped
        driver.find_element(By.ID, "close-poly").click()
        driver.find_element(By.ID, "mode-cone").click()
        for x, y in ((200, 100), (180, 130), (220, 131)):
            _click_image(driver, x, y)
        tables = driver.find_element(By.ID, "toml").get_attribute("value")
        new_site = driver.find_element(By.ID, "skeleton").get_attribute("value")
    finally:
        driver.quit()
    assert "outside the frame" in refused
    (poly,) = tomllib.loads(tables)["camera"]["static_mask"]
    assert np.allclose(poly, [[0, 0], [399, 0], [399, 299], [0, 150]], atol=1.0)
    assert poly[:3] == [[0.0, 0.0], [399.0, 0.0], [399.0, 299.0]]      # exactly the edge
    assert poly[3][0] == 0.0
    site = tomllib.loads(new_site)
    assert set(site) == {"site", "weather", "camera", "cones", "model"}
    assert site["camera"]["frames"] == "." and site["camera"]["timezone"] == "UTC"
    assert site["camera"]["timestamp"] == "CONE_%Y%m%d_%H%M%S"
    assert site["camera"]["static_mask"] == [poly]
    assert np.allclose(site["cones"][0]["top_px"], [200, 100], atol=1.0)
    assert "CHECK: click the two scale points" in new_site          # none clicked yet


def test_the_page_at_a_phone_width_puts_the_panel_below_the_image(frame, tmp_path):
    from selenium.webdriver.common.by import By

    driver = _ready_page(frame, tmp_path, 390, 844)
    try:
        inner = driver.execute_script("return document.documentElement.clientWidth")
        view, side = (driver.execute_script(
            "const r = document.getElementById(arguments[0]).getBoundingClientRect();"
            "return [r.left, r.top, r.width, r.height]", name) for name in ("view", "side"))
        for x, y in ((200, 100), (180, 130), (220, 131)):    # picking works there too
            _click_image(driver, x, y)
        tables = driver.find_element(By.ID, "toml").get_attribute("value")
        driver.save_screenshot(str(tmp_path / "pick_390.png"))
    finally:
        driver.quit()
    assert 350 <= inner <= 390, inner
    # the image: all the width, and the height the frame's shape asks (300 / 400; CSS vw
    # counts the scroll bar)
    assert view[2] >= inner - 2 and view[3] == pytest.approx(view[2] * 300 / 400, rel=0.06)
    assert side[1] >= view[1] + view[3] - 1 and side[2] >= inner - 2  # the panel below
    assert np.allclose(tomllib.loads(tables)["cones"][0]["top_px"], [200, 100], atol=1.0)
