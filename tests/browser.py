"""Open an HTML file in headless Chromium: are all images loaded? and a screenshot."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest


def chromium() -> str:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        exe = shutil.which(name)
        if exe:
            return exe
    pytest.skip("chromium is not installed (apt-get install chromium)")


def images_loaded(html: Path, n_expected: int | None = None) -> bool:
    """Load ``html`` in the browser and report whether every <img> decoded."""
    exe = chromium()
    probe = html.with_name(html.stem + ".probe.html")
    check = "[...document.images].every(i => i.complete && i.naturalWidth > 0)"
    if n_expected is not None:
        check += f" && document.images.length === {n_expected}"
    probe.write_text(html.read_text().replace(
        "</body>", f"<script>document.title = {check} ? 'IMAGES_OK' : 'IMAGES_BROKEN';"
                   f"</script></body>"))
    try:
        dom = subprocess.run([exe, *_flags(), "--virtual-time-budget=5000", "--dump-dom",
                              probe.as_uri()], capture_output=True, text=True, timeout=120)
    finally:
        probe.unlink()
    return "<title>IMAGES_OK</title>" in dom.stdout


def screenshot(html: Path, png: Path, size: str = "1200,2400") -> Path:
    subprocess.run([chromium(), *_flags(), f"--screenshot={png}", f"--window-size={size}",
                    html.as_uri()], capture_output=True, timeout=120)
    return png


def _flags() -> list[str]:
    return ["--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
            "--allow-file-access-from-files"]
