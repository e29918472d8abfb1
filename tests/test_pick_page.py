"""``dirtcone pick``: the page in headless Chromium, driven by real mouse clicks (Selenium and
chromium-driver), produces the site-file tables of the points clicked."""

from __future__ import annotations

import shutil
import tomllib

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
