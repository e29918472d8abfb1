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

#: the package's version, the one place it is written (pyproject.toml reads it from here:
#: importlib.metadata took 0.1-0.4 s of every `dirtcone --help`)
__version__ = "0.1.0"

__all__ = ["__version__"]
