"""The HTML report is self-contained and opens in a real browser with every image loaded."""

from __future__ import annotations

import re
import shutil
import subprocess

import pytest

from dirtcone.pipeline.report import Figure, Section, Table, write_report


def _figure():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4, 3))
    ax.plot([0, 1, 2], [0, 1, 4])
    return Figure.from_matplotlib(fig, "A curve", "y = x^2 at three points.")


def _report(tmp_path):
    sections = [
        Section("Cones", text=["H against z_ice <with> the model."],
                tables=[Table(["cone", "f", "stderr"], [["cone-1", 1.4, 0.1234567],
                                                        ["cone-2", None, float("nan")]])],
                figures=[_figure(), _figure()], warnings=["cone-2: fit at bound"]),
        Section("Stages", tables=[Table(["stage", "seconds"], [["track", 1.5]])]),
    ]
    return write_report(tmp_path / "report.html", sections, title="Field report: test",
                        warnings=["cone-2: fit at bound"], errors=["site B failed: missing"])


def test_report_is_self_contained_and_escaped(tmp_path):
    path = _report(tmp_path)
    html = path.read_text()
    assert html.count("data:image/png;base64,") == 2
    assert not re.search(r"""(src|href)=["']https?://""", html)      # nothing fetched
    assert "&lt;with&gt;" in html and "<with>" not in html             # text is escaped
    assert "0.1235" in html and "–" in html                            # numbers formatted
    assert "site B failed" in html and html.count("fit at bound") == 2


def _chromium():
    for name in ("chromium", "chromium-browser", "google-chrome"):
        exe = shutil.which(name)
        if exe:
            return exe
    return None


@pytest.mark.slow
def test_report_in_headless_chromium(tmp_path):
    exe = _chromium()
    if exe is None:
        pytest.skip("chromium is not installed (apt-get install chromium)")
    path = _report(tmp_path)
    probe = tmp_path / "probe.html"
    probe.write_text(path.read_text().replace(
        "</body>", "<script>document.title = [...document.images].every("
                   "i => i.complete && i.naturalWidth > 0) && document.images.length === 2"
                   " ? 'IMAGES_OK' : 'IMAGES_BROKEN';</script></body>"))
    common = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
              "--allow-file-access-from-files"]
    dom = subprocess.run([*common, "--virtual-time-budget=5000", "--dump-dom",
                          probe.as_uri()], capture_output=True, text=True, timeout=120)
    assert "<title>IMAGES_OK</title>" in dom.stdout, dom.stderr[-2000:]
    shot = tmp_path / "report.png"
    subprocess.run([*common, f"--screenshot={shot}", "--window-size=1200,1600",
                    path.as_uri()], capture_output=True, timeout=120)
    assert shot.stat().st_size > 20_000
