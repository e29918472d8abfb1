"""The library draws its figures without pyplot: a notebook user's backend is untouched."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

SCRIPT = r"""
import sys
import matplotlib
matplotlib.use("svg")                           # the user's choice (a notebook: inline)
import numpy as np
from pathlib import Path
out = Path(sys.argv[1])

from dirtcone.pipeline.plots_melt import plot_melt_fit, plot_melt_ratio
from dirtcone.pipeline.report import Figure
from dirtcone.pipeline.report_figures import melt_figure

t = np.arange("2019-06-07T00", "2019-06-08T00", dtype="datetime64[h]")
z = np.linspace(0, 0.05, t.size)
plot_melt_fit({"times": t, "z_obs": z, "fits": {"constant-T": z}, "chosen": "constant-T"},
              out / "melt_fit.png", title="t")
plot_melt_ratio(out / "ratio.png")
fig = melt_figure(t, z * 100, {"constant-T": z * 100}, "constant-T")
Figure.from_matplotlib(fig, "melt", "")
print(matplotlib.get_backend().lower(), "matplotlib.pyplot" in sys.modules)
"""


def test_a_report_figure_leaves_the_users_backend_and_pyplot_alone(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(REPO), "MPLBACKEND": ""}
    done = subprocess.run([sys.executable, "-c", SCRIPT, str(tmp_path)], env=env,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    backend, pyplot = done.stdout.split()
    assert backend == "svg"                  # not switched to Agg
    assert pyplot == "False"                 # pyplot's figure manager never touched
    assert (tmp_path / "melt_fit.png").read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "ratio.png").stat().st_size > 1000


def test_no_library_module_switches_the_backend():
    offenders = [str(p.relative_to(REPO)) for p in (REPO / "dirtcone").rglob("*.py")
                 if "matplotlib.use(" in p.read_text().replace('``matplotlib.use("Agg")``', "")
                 or "import matplotlib.pyplot" in p.read_text()]
    assert offenders == []
