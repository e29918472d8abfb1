"""The HTML report is self-contained and opens in a real browser with every image loaded."""

from __future__ import annotations

import re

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
    assert "site B failed" in html
    assert html.count("fit at bound") == 1                              # each warning once
    assert 'href="#warnings"' in html and "1 warning about this section" in html


@pytest.mark.slow
def test_report_in_headless_chromium(tmp_path):
    from browser import images_loaded, screenshot

    path = _report(tmp_path)
    assert images_loaded(path, n_expected=2)
    assert screenshot(path, tmp_path / "report.png").stat().st_size > 20_000


def test_heat_evidence_2d_against_1d():
    from dirtcone.model.pile_heat import centre_flux_2d_over_1d

    wide = centre_flux_2d_over_1d(1.0, 0.02, 40.0, 0.02)     # R0 = 50 e_t0: 1D holds
    narrow = centre_flux_2d_over_1d(0.06, 0.03, 36.0, 0.02)  # the FreeFem case: it does not
    assert wide == pytest.approx(1.0, abs=2e-3)
    assert narrow > 1.05
