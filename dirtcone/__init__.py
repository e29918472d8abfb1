"""dirtcone: dirt cones on glaciers, from time-lapse frames and station logs to a field report.

Subpackages (each a room with one door):

- :mod:`dirtcone.timelapse`: frames -> stabilised camera -> tracked cone points, H(t), z_ice(t).
- :mod:`dirtcone.weather`: station logs -> checked, site-corrected CF series.
- :mod:`dirtcone.model`: the paper's physics as plain functions on SI floats and arrays
  (cone growth, melt models, the DEM-thermal simulator). It reads no files.
- :mod:`dirtcone.pipeline`: wires the others into jobs, outputs and reports.

The physics follows Hénot, Langlois, Plihon & Taberlet, "How dirt cones form on glaciers:
field observation, laboratory experiments and modeling".
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("dirtcone")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0+unknown"

__all__ = ["__version__"]
